"""A run's meta JSON beside its CSV: the machine, solver versions, config and timing protocol
as the run starts, the BLAS pools and facts once it is done; the check that a resume measures
what the stored run measured."""

from __future__ import annotations

import json
import os
import platform
import time
import uuid
from dataclasses import asdict
from pathlib import Path
from typing import Any

import solvers
from bench.measure.conditions import conditions, contention, load_average
from bench.measure.timing import cpu_model
from bench.run.config import GridConfig
from bench.run.store import _exists, _read_text, write_json


def machine_meta() -> dict[str, Any]:
    """CPU, cores, OS, Python and library versions, stored beside the CSV."""
    import importlib.metadata as md

    libs = {}
    for dist in ("numpy", "scipy", "qpsolvers", "osqp", "proxsuite", "clarabel", "cvxpy",
                 "numba", "pin", "daqp", "quadprog", "piqp", "highspy", "scs"):
        try:
            libs[dist] = md.version(dist)
        except md.PackageNotFoundError:
            continue
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "libraries": libs}


#: Config fields that decide the values of the rows: a resume must use the stored run's.
MEASURED = ("count", "period_s", "seed", "paper_bounds", "repeats", "target_time_s",
            "max_repeats", "max_repeat_wall_s", "time_limit_s", "long_solve_s", "solver_options")


def _plain(value: Any) -> Any:
    """`value` as it reads back from JSON (tuples as lists), for comparing configs."""
    return json.loads(json.dumps(value, default=str))


def stored_run(meta_path: Path, csv_path: Path) -> dict[str, Any]:
    """The meta JSON of the run that wrote `csv_path`: refused (one line naming the file) when
    it is missing, not JSON, or not an object holding a config."""
    if not _exists(meta_path):
        raise ValueError(f"{csv_path} has rows but no {meta_path.name} beside it, so the run "
                         "that wrote them is unknown; start afresh with --force or use another "
                         "--out.")
    try:
        meta = json.loads(_read_text(meta_path))
    except ValueError as exc:
        raise ValueError(f"{meta_path} is not valid JSON ({exc}); cannot resume.") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise ValueError(f"{meta_path} is not a run's meta JSON (an object with its config, "
                         f"got a {type(meta).__name__}); cannot resume.")
    return meta


def check_resume(meta_path: Path, csv_path: Path, cfg: GridConfig) -> dict[str, Any]:
    """The stored run's meta, after checking that `cfg` measures what it measured (MEASURED:
    same problems, same timing protocol); refused otherwise, naming the first field."""
    meta = stored_run(meta_path, csv_path)
    old, new = meta["config"], _plain(asdict(cfg))
    for key in MEASURED:
        if _plain(old.get(key)) != new[key]:
            raise ValueError(f"cannot resume: the stored run used {key} = {old.get(key)!r}, "
                             f"this one {new[key]!r}; use the same value or a new --out.")
    return meta


def solver_versions(name: str) -> dict[str, str]:
    try:
        return dict(solvers.make(name, "mid").versions())
    except Exception as exc:  # versions are information, never a reason to lose a run
        return {"error": f"{type(exc).__name__}: {exc}"}


def start_meta(path: Path, cfg: GridConfig, names: list[str],
               resumed: dict[str, Any] | None = None) -> dict[str, Any]:
    """meta.json as the run starts (status "running"): a run id (kept by a resume), the date,
    machine, solver versions, the config (with its sets) and the clock and timing protocol."""
    clock = time.get_clock_info("perf_counter")
    now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    old = resumed or {}
    meta = {
        "run_id": old.get("run_id") or uuid.uuid4().hex, "status": "running",
        "started": old.get("started", now), "date": now, "resumes": old.get("resumes", -1) + 1,
        "machine": machine_meta(), "solvers": {n: solver_versions(n) for n in names},
        "conditions": conditions(), "contention": contention(0.05),
        "config": {**asdict(cfg), "sets": [s.label for s in cfg.sets()]},
        "timing": {"clock": clock.implementation, "resolution_s": clock.resolution,
                   "repeats": asdict(cfg.timing_repeats()), "long_solve_s": cfg.long_solve_s,
                   "runtime": "median of Result.runtime (the timed region) over the calls",
                   "call_time": "median wall time of the whole solve() call",
                   "warm": "each timed call primed by its history (t - 2 T_s, t - T_s)"},
    }
    write_json(path, meta)
    return meta


def finish_meta(path: Path, meta: dict[str, Any], blas: list[dict[str, Any]],
                own: float = 0.0, **facts: Any) -> Path:
    """meta.json once the run is done (status "finished"): also the BLAS libraries as the
    solves saw them (threadpoolctl's info) and `facts` (overhead, rows, wall time...); `own`:
    the run's own busy processes, left out of the after-run contention check's load."""
    return write_json(path, {
        **meta, "status": "finished", "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "conditions": {**meta.get("conditions", {}), "load_after": load_average()},
        "contention_after": contention(0.05, own=own),
        "blas_threads": [{k: v for k, v in lib.items()
                          if k in ("internal_api", "num_threads", "version")} for lib in blas],
        **facts})
