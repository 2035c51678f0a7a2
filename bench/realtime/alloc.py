"""Allocation audit: heap allocations per tick after set-up.

`per_call` counts, with `tracemalloc`, the Python-level allocations of `Solver.solve` over a
closed-loop sequence of QPs: the bytes a call holds at its peak above what was held before it
(transient) and what it leaves behind (retained). tracemalloc sees only Python's allocator:
memory a C or C++ library takes with its own malloc (OSQP's, ProxSuite's, Clarabel's and
DAQP's workspaces, BLAS buffers) is invisible to it. For the network's compiled team call,
`compiled_allocations` also reads numba's own allocator statistics (NRT): both must stay at
zero per tick.
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Sequence

import numpy as np

from solvers.problem import CoopQP


def per_call(ctl, qps: Sequence[CoopQP]) -> dict[str, float]:
    """Median and maximum transient bytes, and mean retained bytes, per warm `step` of a
    tick's controller (`bench.realtime.controllers`) over `qps` (stepped once untimed
    first, so set-up is done)."""
    for qp in qps:
        ctl.step(qp)
    peaks, start = [], None
    was = tracemalloc.is_tracing()
    if not was:
        tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for qp in qps:
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            ctl.step(qp)
            peaks.append(tracemalloc.get_traced_memory()[1] - before)
        start = tracemalloc.get_traced_memory()[0] - base
    finally:
        if not was:
            tracemalloc.stop()
    return {"alloc_peak_b": float(np.median(peaks)), "alloc_peak_max_b": float(max(peaks)),
            "alloc_retained_b": float(start) / len(qps)}


def _boundary():
    """A compiled function of six arrays that does nothing: what crossing from Python into
    numba costs in NRT allocations (one meminfo per array argument), kernel work excluded."""
    import numba

    @numba.njit(cache=False)
    def touch(a, b, c, d, e, f):
        return 0

    return touch


def _count(fn, args: tuple, calls: int) -> tuple[int, int]:
    """(NRT allocations, tracemalloc peak bytes) of `calls` calls of fn(*args)."""
    from numba.core.runtime import _nrt_python as nrt

    fn(*args)
    was = nrt.memsys_stats_enabled()
    nrt.memsys_enable_stats()
    tracemalloc.start()
    try:
        a0 = nrt.memsys_get_stats_alloc()
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(calls):
            fn(*args)
        peak = tracemalloc.get_traced_memory()[1] - before
        allocs = nrt.memsys_get_stats_alloc() - a0
    finally:
        tracemalloc.stop()
        if not was:
            nrt.memsys_disable_stats()
    return int(allocs), int(peak)


def compiled_allocations(qp: CoopQP, calls: int = 50, kernel=None,
                         **options) -> dict[str, float]:
    """Allocations per call of the network's compiled team call (`solvers.team_api.
    NetworkTeam`: the kernel on its own buffers; `kernel` replaces it, for tests), after one
    untimed solve: numba's allocator (NRT) less what the Python-to-numba boundary itself
    costs (a do-nothing compiled function of the same arrays), and Python's (tracemalloc peak
    bytes). Both are 0 for an allocation-free kernel."""
    from solvers.team_api import NetworkTeam

    team = NetworkTeam(qp.ms, qp.n, **options)
    team.solve(qp.jacobians, qp.targets, qp.lower, qp.upper)
    args = (team.J, team.lower, team.upper, team.v, team.B, team.W)
    allocs, peak = _count(kernel or team._call, args, calls)
    edge, _ = _count(_boundary(), args, calls)
    return {"nrt_allocations_per_call": (allocs - edge) / calls,
            "boundary_allocations_per_call": edge / calls,
            "python_peak_bytes": peak}
