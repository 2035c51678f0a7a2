"""A benchmark run: config (bench.run.config) -> executor (bench.run.executor) -> store.

Rows are appended as they finish, one whole line per write, so an interrupted run loses no
finished row and `resume=True` skips the rows already there; a run never truncates rows it was
not told to replace (`force`).
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from threadpoolctl import threadpool_info, threadpool_limits

from bench.measure.timing import harness_overhead
from bench.names import m_label
from bench.run import config as plan
from bench.run import meta as meta_json
from bench.run import recipes as sets
from bench.run import store
from bench.run.executor import Executor, make_executor, sigterm_as_interrupt
from bench.scenarios import registry as scenarios
from bench.world import models


@dataclass(frozen=True)
class RunOutput:
    """What a run wrote: rows written now and kept from before, the two files, its wall time."""

    rows: int
    skipped: int
    csv: Path
    meta: Path
    wall_s: float


def _busy_here(executor: Executor) -> float:
    """The busy processes the run kept on this machine (their load is still in the 1-minute
    average when the run ends): a local cluster's workers, else the one solving process; a
    remote cluster's none."""
    if not hasattr(executor, "workers"):
        return 1.0
    return float(executor.workers()) if getattr(executor, "cluster", None) is not None else 0.0


def run(cfg: plan.GridConfig, out: str | os.PathLike, resume: bool = False,
        progress: Callable[[int], None] | None = None,
        on_start: Callable[[int], None] | None = None, isolate: bool = False,
        executor: Executor | None = None, force: bool = False) -> RunOutput:
    """Run the grid into `out`/results.csv and `out`/meta.json.

    Everything is checked before any file is opened (the grid, its sizes, the folder); a
    results CSV with rows is never truncated unless `force`: `resume` appends to it (after
    checking that its rows and meta.json are this run's), otherwise the run is refused
    (with `force` the old CSV and meta.json are kept as <name>.bak).
    meta.json (config, run id) is written atomically as the run starts and again at its end.
    `on_start(total_jobs)` is called once the folder is held, `progress(1)` after each job
    (the CLI hangs a progress bar on them). `isolate`: solves in a worker process
    (bench.run.executor.Local). A lock beside the CSV refuses a second run into the folder.
    SIGTERM ends the run as Ctrl-C does (KeyboardInterrupt): finished rows stay, lock released.
    """
    t_start = time.perf_counter()
    names, specs, csv_path, meta_path, lock, writer, meta = _hold(cfg, out, executor, resume,
                                                                  force)
    skipped, written, first_qps = len(writer.done), 0, []
    if on_start:
        on_start(len(specs) * len(names) * len(cfg.presets) * len(cfg.modes))
    executor = executor or make_executor(isolate)

    def built() -> Iterator[tuple[plan.SetSpec, object]]:
        for spec in specs:
            pset = sets.build_set(spec, cfg)
            first_qps.append(pset[0].qp)
            gc.collect()
            gc.freeze()  # long-lived objects out of the way: later collections stay short
            yield spec, pset

    try:
        with sigterm_as_interrupt(), threadpool_limits(1):
            for rows in executor.map(plan.jobs(cfg, built(), names, set(writer.done))):
                for row in rows:
                    writer.write(row)
                    written += 1
                if progress:
                    progress(1)
            overhead = harness_overhead(first_qps) if first_qps else {}
            blas = threadpool_info()
            own = _busy_here(executor)
    finally:
        executor.close()
        writer.close()
        lock.release()
        gc.unfreeze()
    wall_s = time.perf_counter() - t_start
    meta_json.finish_meta(meta_path, meta, blas, own, harness_overhead=overhead,
                          sets=[s.label for s in specs], isolate=isolate,
                          rows=written + skipped, wall_s=wall_s)
    return RunOutput(written, skipped, csv_path, meta_path, wall_s)


def _hold(cfg: plan.GridConfig, out: str | os.PathLike, executor: Executor | None,
          resume: bool, force: bool) -> tuple:
    """Everything checked before any file is opened (the grid, its sizes, the folder), then the
    folder's lock, the writer and the meta: (names, specs, csv_path, meta_path, lock, writer,
    meta). On any failure the lock is released and the executor closed."""
    try:
        names = cfg.solver_names()
        specs = cfg.sets()
        for spec in specs:
            sets.check_size(spec, cfg)
        out = store.results_dir(out)
        csv_path, meta_path = out / store.CSV_NAME, out / store.META_NAME
        lock = store.ResultsLock(csv_path)
    except BaseException:
        if executor is not None:
            executor.close()
        raise
    try:
        writer, meta = _open(cfg, names, specs, csv_path, meta_path, resume, force)
    except BaseException:
        lock.release()
        if executor is not None:
            executor.close()
        raise
    return names, specs, csv_path, meta_path, lock, writer, meta


def _open(cfg: plan.GridConfig, names: list[str], specs: list[plan.SetSpec], csv_path: Path,
          meta_path: Path, resume: bool, force: bool) -> tuple[store.RowWriter, dict]:
    """The writer and the run's meta, once the folder holds nothing this run would lose."""
    if os.path.islink(csv_path):
        raise ValueError(f"{csv_path} is a symlink; results are written only to a plain file.")
    rows = store.has_rows(csv_path)
    resumed, done = None, set()
    if resume and rows:
        resumed = meta_json.check_resume(meta_path, csv_path, cfg)
        done = store.read_done(csv_path, _allowed(cfg, names, specs))
    elif rows and not force:
        raise ValueError(f"{csv_path} already holds results; add --resume to complete that "
                         "run, --force to replace it, or choose another --out.")
    elif rows:  # replaced, but kept once beside it until this run writes its own
        for path in (csv_path, meta_path):
            if os.path.lexists(path):
                os.replace(path, path.with_name(path.name + ".bak"))
    meta = meta_json.start_meta(meta_path, cfg, names, resumed)
    return store.RowWriter(csv_path, resume=bool(resumed), done=done), meta


def _allowed(cfg: plan.GridConfig, names: list[str], specs: list[plan.SetSpec]
             ) -> dict[str, set[str]]:
    """What this grid writes in the columns that place a row: anything else is another run's."""
    entries = {s.scenario: scenarios.entry(s.scenario) for s in specs if s.robot is None}
    teams = {(s.scenario, str(entries[s.scenario].k if s.k is None else s.k),
              m_label(entries[s.scenario].m if s.m is None else s.m)) for s in specs
             if s.robot is None}
    teams |= {(s.scenario, "1", m_label(len(models.spec(s.robot).joints))) for s in specs
              if s.robot is not None}  # conditioning sets: one arm of the shipped robot
    return {"solver": set(names), "preset": set(cfg.presets), "mode": set(cfg.modes),
            "scenario": {t[0] for t in teams}, "k": {t[1] for t in teams},
            "m": {t[2] for t in teams}}
