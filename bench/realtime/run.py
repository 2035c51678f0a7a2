"""A real-time run: cells measured into a resumable CSV, conditions in meta.json.

Each cell's first PRERUN kept ticks are its pre-run: a solver whose median whole call there
fits the budget can meet the deadline and gets `ticks` kept ticks, any other `ticks_other`
(the pre-run's ticks among them); both stop
early once the miss rate's Wilson lower bound passes 1% (`stats.should_stop`). The cells of
one team and period take turns, a few hundred ticks each (`bench.realtime.loop.interleave`), so
that a change of the machine's speed during the run cannot rank them. A finished cell is one
CSV row, written whole and fsynced as it ends; `resume` skips the rows already there, so an
interrupted run loses at most the unfinished cells of the group it was in. Threaded solvers
run alone, in a spawned process of their own with OMP_WAIT_POLICY=passive, so their spinning
threads time no other solver.
With `workers` >= 2 the groups run on a local Dask cluster (bench.run.executor.Dask).
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from bench.measure.conditions import conditions, contention, load_average
from bench.realtime import alloc
from bench.realtime.cells import KEY, THREADED, Cell
from bench.realtime.controllers import controller
from bench.realtime.loop import SETTLE, TURN, WARMUP, TickRun, Ticks, interleave, summarize
from bench.realtime.teams import Plant
from bench.run.store import ResultsLock, csv_line, results_dir, write_json

#: Ticks of the pre-run that decides whether a solver can meet the deadline.
PRERUN = 300
#: QPs of the allocation audit (after as many untimed solves).
AUDIT_QPS = 50
CSV_NAME, META_NAME = "cells.csv", "meta.json"
_STAT = ("p50", "p90", "p99", "p999")
COLUMNS: tuple[str, ...] = (
    *KEY, "label", "family", "k", "n_task", "api", "budget_s", "preset", "can_meet", "n",
    "stopped_early", "laps", "warmup", "call_block_len",
    *(f"call_{s}{e}" for s in _STAT for e in ("", "_lo", "_hi")), "call_max",
    *(f"rt_{s}{e}" for s in _STAT for e in ("", "_lo", "_hi")), "rt_max",
    "miss_rate", "miss_lo", "miss_hi", "longest_miss_run", "meet_rate", "accurate_share",
    "iter_p50", "iter_p99", "iter_max", "iter_hist", "task_err_max_m", "task_err_rms_m",
    "orient_err_max_rad", "bound_viol_max", "alloc_peak_b", "alloc_peak_max_b",
    "alloc_retained_b", "wall_s")


def _audit(cell: Cell) -> dict[str, float]:
    """The allocation audit of the tick's call on AUDIT_QPS ticks of the cell's path (zero
    speeds held: the QPs move with the path only)."""
    plant = Plant(cell.team.build())
    qps = []
    for i in range(AUDIT_QPS):
        qp, _, _ = plant.tick(i * cell.period_s)
        qps.append(qp)
    return alloc.per_call(controller(cell, qps[0]), qps)


def _compiled(cells: Sequence[Cell]) -> dict | None:
    """The network's compiled-path audit on the first team of the run."""
    if not cells:
        return None
    plant = Plant(cells[0].team.build())
    qp, _, _ = plant.tick(0.0)
    return {"team": cells[0].team.label, **alloc.compiled_allocations(qp)}


def _row(cell: Cell, t: Ticks) -> dict:
    """A finished cell's CSV row: tail statistics and its allocation audit."""
    row = summarize(cell, t)
    row.update(_audit(cell))
    return {c: row.get(c, "") for c in COLUMNS}


def _tick_run(cell: Cell, ticks: int, ticks_other: int, stop_early: bool) -> TickRun:
    return TickRun(cell, max(ticks, ticks_other), stop_early=stop_early,
                   fewer=(min(PRERUN, ticks, ticks_other), ticks_other))


def measure(cells: Sequence[Cell], ticks: int, ticks_other: int, stop_early: bool = True,
            failed: list[str] | None = None) -> Iterator[dict]:
    """The CSV rows of `cells`, taking turns (`bench.realtime.loop.interleave`), as each
    cell ends: pre-run, kept ticks, tail statistics, allocation audit. A cell that raises is
    named in `failed` (when given; else the error propagates) and has no row."""
    def fault(cell: Cell, exc: BaseException) -> None:
        if failed is None:
            raise exc
        failed.append(f"{'/'.join(cell.key)}: {type(exc).__name__}: {exc}")

    runs, kept = [], []
    for cell in cells:
        try:
            runs.append(_tick_run(cell, ticks, ticks_other, stop_early))
            kept.append(cell)
        except Exception as exc:  # a cell that cannot start loses that cell alone
            fault(cell, exc)
    for i, run in interleave(runs):
        if isinstance(run, BaseException):
            fault(kept[i], run)
            continue
        try:
            yield _row(kept[i], run.ticks())
        except Exception as exc:
            fault(kept[i], exc)


def groups(cells: Sequence[Cell]) -> list[list[Cell]]:
    """The cells that take turns: those of one team and period, in the plan's order; a
    threaded solver's cell alone (it runs in its own process)."""
    together: dict[tuple, list[Cell]] = {}
    for c in cells:
        key = (c.key,) if c.solver in THREADED else (c.team.label, c.period_s)
        together.setdefault(key, []).append(c)
    return list(together.values())


def _listed(args: tuple) -> list[dict]:
    return list(measure(*args))


def _passive_env() -> dict[str, str]:
    return {"OMP_WAIT_POLICY": "passive", "KMP_BLOCKTIME": "0"}


def measure_isolated(cells: Sequence[Cell], ticks: int, ticks_other: int,
                     stop_early: bool = True) -> list[dict]:
    """`measure` in a spawned process of its own, its OpenMP threads waiting passively."""
    saved = {k: os.environ.get(k) for k in _passive_env()}
    os.environ.update(_passive_env())
    try:
        with mp.get_context("spawn").Pool(1) as pool:
            return pool.apply(_listed, ((cells, ticks, ticks_other, stop_early),))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def group_rows(cells: Sequence[Cell], ticks: int, ticks_other: int, stop_early: bool = True,
               failed: list[str] | None = None) -> Iterator[dict]:
    """The rows of a group (`groups`) as its cells end: `measure`, or `measure_isolated` for
    a threaded solver's cell (whose failure raises)."""
    if any(c.solver in THREADED for c in cells):
        yield from measure_isolated(cells, ticks, ticks_other, stop_early)
    else:
        yield from measure(cells, ticks, ticks_other, stop_early, failed)


def measure_any(args: tuple) -> list[dict]:
    """`group_rows` of (cells, ticks, ticks_other, stop_early) as a list (a picklable entry
    for a pool)."""
    return list(group_rows(*args))


def _old_meta(path: Path) -> dict:
    """The meta.json a resumed run found (empty when unreadable: facts, not a reason to stop)."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def read_done(path: Path) -> set[tuple[str, ...]]:
    """Keys of the finished cells of a CSV this module wrote (its header checked)."""
    text = path.read_text()
    if text and not text.endswith("\n"):
        raise ValueError(f"{path} ends in a partial line; remove it or start afresh.")
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or tuple(rows[0]) != COLUMNS:
        raise ValueError(f"{path} does not have the header of `dualnet-bench realtime`; "
                         "cannot resume it.")
    return {tuple(r[:len(KEY)]) for r in rows[1:] if r}


def _append(fd: int, row: dict) -> None:
    os.write(fd, csv_line(row[c] for c in COLUMNS))
    os.fsync(fd)


def _rows(cells: Sequence[Cell], ticks: int, ticks_other: int, workers: int,
          stop_early: bool, failed: list[str]) -> Iterator[dict]:
    """The cells' rows as they finish, group by group (`groups`); a cell that raises is
    named in `failed` and left out (no row: a resume measures it again)."""
    jobs = [(g, ticks, ticks_other, stop_early) for g in groups(cells)]
    if workers <= 1:
        for job in jobs:
            try:
                yield from group_rows(*job, failed=failed)
            except Exception as exc:  # one group's failure loses that group, not the run
                failed.append(f"{'/'.join(job[0][0].key)} and its group: "
                              f"{type(exc).__name__}: {exc}")
        return
    from bench.run.executor import Dask

    pool = Dask(workers)
    try:
        for _, rows in pool.imap_unordered(measure_any, jobs):
            yield from rows
    finally:
        pool.close()


def run(out: str | os.PathLike, cells: Sequence[Cell], ticks: int, ticks_other: int,
        resume: bool = False, workers: int = 1, stop_early: bool = True,
        progress: Callable[[dict], None] | None = None, config: dict | None = None) -> Path:
    """Measure every cell not yet in `out`/cells.csv; returns the CSV's path."""
    for what, value in (("ticks", ticks), ("ticks_other", ticks_other), ("workers", workers)):
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{what} must be a positive integer, got {value!r}.")
    folder = results_dir(out)
    path, meta_path = folder / CSV_NAME, folder / META_NAME
    lock = ResultsLock(path)
    try:
        done = read_done(path) if resume and path.exists() else set()
        todo = [c for c in cells if c.key not in done]
        warning = contention()
        before = _old_meta(meta_path) if done else {}
        now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        meta = {"status": "running", "started": before.get("started", now), "resumed": now,
                "earlier_wall_s": before.get("wall_s", 0.0) + before.get("earlier_wall_s", 0.0),
                "conditions": conditions(), "contention": warning,
                "config": {**(config or {}), "ticks": ticks, "ticks_other": ticks_other,
                           "prerun": PRERUN, "warmup": WARMUP, "turn": TURN,
                           "settle": SETTLE, "workers": workers,
                           "cells": len(cells), "resumed_with": len(done)}}
        write_json(meta_path, meta)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW |
                     (os.O_APPEND if done else os.O_TRUNC), 0o644)
        start, failed = time.perf_counter(), []
        try:
            if not done:
                os.write(fd, csv_line(COLUMNS))
            for row in _rows(todo, ticks, ticks_other, workers, stop_early, failed):
                _append(fd, row)
                if progress:
                    progress(row)
        finally:
            os.close(fd)
        meta["conditions"]["load_after"] = load_average()
        meta["compiled_allocations"] = _compiled(cells)
        write_json(meta_path, {**meta, "status": "finished", "wall_s": round(
            time.perf_counter() - start, 1), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "contention_after": contention(own=float(workers)), "failed_cells": failed})
    finally:
        lock.release()
    return path
