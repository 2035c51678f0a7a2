"""The conditions a timing was measured under, and a pre-flight check for contention.

`conditions()` gathers what decides a tail latency besides the solver: the CPU, its cores and
frequency governor, the load average, the thread settings (OMP_NUM_THREADS, OMP_WAIT_POLICY,
numba's threads), the garbage collector's state, Python and library versions. It is stored in
meta.json at the start of a run (`load_after` added at its end) and printed at the top of
every report. `contention()` measures how much of a core this process really gets: a busy
machine is named in one line, and reports mark their timing sections as measured under it.
"""

from __future__ import annotations

import gc
import importlib.metadata as md
import os
import platform
import time
from pathlib import Path
from typing import Any

from bench.measure.timing import cpu_model

#: Distributions whose versions a timing depends on.
LIBRARIES = ("numpy", "scipy", "numba", "osqp", "proxsuite", "clarabel", "daqp", "pin",
             "qpsolvers", "dask", "distributed")
#: Thread settings read from the environment.
THREAD_VARS = ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "NUMBA_NUM_THREADS",
               "NUMBA_THREADING_LAYER", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: The share of one core the pre-flight loop must get to call the machine quiet.
QUIET_SHARE = 0.9
#: 1-minute load average per core above which the machine counts as busy.
BUSY_LOAD_PER_CORE = 0.5


def load_average() -> tuple[float, float, float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS does not say)."""
    try:
        return tuple(round(v, 2) for v in os.getloadavg())  # type: ignore[return-value]
    except OSError:
        return None


def governor() -> str | None:
    """The CPU frequency governor of cpu0 (None where unreadable, e.g. in a VM)."""
    path = Path("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


def _versions() -> dict[str, str]:
    out = {}
    for dist in LIBRARIES:
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            continue
    return out


def _numba_threads() -> int | None:
    try:
        import numba
    except ImportError:
        return None
    return int(numba.config.NUMBA_NUM_THREADS)


def conditions() -> dict[str, Any]:
    """The measurement conditions as plain JSON data (see the module docstring)."""
    return {
        "cpu": cpu_model(), "cores": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "governor": governor(), "load_before": load_average(),
        "threads": {var: os.environ.get(var) for var in THREAD_VARS},
        "numba_threads": _numba_threads(),
        "gc": {"enabled": gc.isenabled(), "thresholds": list(gc.get_threshold())},
        "python": platform.python_version(), "platform": platform.platform(),
        "libraries": _versions(),
    }


def cpu_share(seconds: float = 0.2) -> float:
    """The share of one core a busy loop of `seconds` wall time gets (process CPU time over
    wall time): about 1 on a quiet core, less when other processes take turns on it."""
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}.")
    wall0, cpu0 = time.perf_counter(), time.process_time()
    x = 0
    while time.perf_counter() - wall0 < seconds:
        x += 1
    return (time.process_time() - cpu0) / (time.perf_counter() - wall0)


def contention(seconds: float = 0.2, load: tuple[float, ...] | None = None,
               share: float | None = None, own: float = 0.0) -> str | None:
    """One line when the machine is busy (this process gets under QUIET_SHARE of a core, or
    the 1-minute load per core is above BUSY_LOAD_PER_CORE), None when it is quiet. `own`:
    the load the run itself still holds in the 1-minute average (a check right after a run
    of one busy process: 1.0), left out of the busy load."""
    share = cpu_share(seconds) if share is None else share
    load = load_average() if load is None else load
    cores = os.cpu_count() or 1
    per_core = (max(load[0] - own, 0.0) / cores) if load else 0.0
    if share >= QUIET_SHARE and per_core <= BUSY_LOAD_PER_CORE:
        return None
    return (f"measured under contention: this process got {share:.0%} of a core and the "
            f"load average is {load[0] if load else float('nan'):.2f} on {cores} cores; "
            "tails and misses include other processes' turns.")


def conditions_line(meta: dict[str, Any]) -> str:
    """The conditions as one line for the top of a report or the terminal."""
    th = meta.get("threads", {})
    before, after = meta.get("load_before"), meta.get("load_after")
    gc_on = "on" if meta.get("gc", {}).get("enabled") else "off"
    return (f"{meta.get('cpu')}, {meta.get('cores')} cores, governor "
            f"{meta.get('governor') or 'unreadable'}; load {before and before[0]} before, "
            f"{after and after[0]} after; OMP_NUM_THREADS={th.get('OMP_NUM_THREADS')}, "
            f"OMP_WAIT_POLICY={th.get('OMP_WAIT_POLICY')}, numba threads "
            f"{meta.get('numba_threads')}; GC {gc_on}; Python {meta.get('python')}")
