"""Peak memory of one solve: the process's resident-set high-water mark, reset before it.

On Linux, writing "5" to /proc/self/clear_refs resets the peak resident set size (VmHWM in
/proc/self/status) to the current one, so the peak after a call is that call's own, threads
included (OpenMP, numba). Elsewhere, or where /proc refuses the reset, the answer is NaN: a
peak that cannot be reset would be the whole run's, not the solve's.

The solve measured here is an extra, untimed one: reading /proc is no part of any timed region.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

PROC = Path("/proc/self")


def available_bytes() -> float:
    """This machine's available memory (MemAvailable), total memory where /proc is missing."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def _status_bytes(field: str, proc: Path) -> float:
    """A "kB" field of `proc`/status in bytes (NaN where it is missing)."""
    for line in (proc / "status").read_text().splitlines():
        if line.startswith(field + ":"):
            return float(line.split()[1]) * 1024.0
    return math.nan


def _reset_peak(proc: Path) -> bool:
    """Reset VmHWM to the current RSS; False where the kernel or the sandbox does not allow it."""
    try:
        (proc / "clear_refs").write_text("5")
    except OSError:
        return False
    return True


def peak_memory(solve: Callable[[], object], proc: Path = PROC) -> float:
    """Bytes by which the resident set rose above its level before `solve()` at its peak
    during the call (NaN where the peak cannot be reset and read, see the module docstring).

    `solve` is called once, whatever happens; its return value is dropped after the peak is
    read, so memory it returns counts in the peak.
    """
    if not _reset_peak(proc):
        solve()
        return math.nan
    try:
        before = _status_bytes("VmRSS", proc)
    except OSError:
        solve()
        return math.nan
    out = solve()
    peak = _status_bytes("VmHWM", proc)
    del out  # held until the peak is read
    return max(0.0, peak - before)
