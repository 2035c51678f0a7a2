"""Sampled-data control with any registered solver of QP (5) (Section 5): every control period
the solver's answer drives the arms with zero-order hold; the same measures as the
continuous-time network's (bench.paper.simulate) go into a `SimRecord`."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from bench.paper.simulate import (
    SimRecord,
    bounds_fn,
    check_horizon,
    command,
    corners,
    finish,
    inside,
    measure,
    task_at,
)
from solvers import make
from solvers.base import Result, Solver


def simulate_sampled(
    scenario,
    solver: str | Solver,
    period_s: float,
    duration_s: float | None = None,
    preset: str = "mid",
    options: dict[str, Any] | None = None,
    substeps: int | None = None,
    feedback_gain: float = 0.0,
    max_wall_s: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimRecord:
    """A registered solver as a sampled-data controller with zero-order hold.

    Every `period_s` the QP (5) of the arms' current configuration is solved, warm-started from
    the last applied Result (which carries the one before in `Result.previous`, so a solver may
    extrapolate); the joint speeds are held for one period, over which theta integrates
    exactly. One untimed solve comes first, so compile-on-first-call costs (numba, cvxpy) stay
    out of the timings. Per period the record keeps the wall time of the whole `solve` call
    (`call_s`) and the solver's timed region (`runtime_s`, `Result.runtime`). Any finite
    answer is applied, also one not certified optimal (a real-time controller has nothing
    better); where a solve returns none the previous speeds are held (counted in
    meta["failed_steps"]; meta["non_optimal_steps"] counts the others).

    Args:
        solver: a registry name (made with `preset` and `options`) or a made Solver.
        period_s: the control period T_s.
        substeps: measurement points per period; as many as keep them <= 1 ms apart when None.
        max_wall_s: stop early once this much wall time is spent (meta["horizon_s"] says where).
        progress: called with the simulated time after each sample (for a progress bar).
    """
    # Over 60 lines: one control loop whose state (configurations, held answer, warm start,
    # clock, counters) lives across periods; split, every piece would take and return it all.
    horizon = check_horizon(scenario, duration_s)
    if not (np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be a positive number of seconds, got {period_s}.")
    solver_obj = make(solver, preset, **(options or {})) if isinstance(solver, str) else solver
    name = solver if isinstance(solver, str) else getattr(solver_obj, "name", "?")
    if substeps is not None and not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}.")
    sub = substeps or max(1, int(round(period_s / 1e-3)))
    bounds = bounds_fn(scenario)
    thetas = [np.array(q, dtype=float) for q in scenario.q0]
    k = len(thetas)
    held = [np.zeros_like(q) for q in thetas]
    warm: Result | None = None
    rows = {"t": [], "th": [], "td": [], "la": [], "ee": [], "ve": [], "bv": [], "ro": []}
    step_t, calls, runtimes, status = [], [], [], []
    failed, has_lam = 0, True
    n_steps = int(np.floor(horizon / period_s + 1e-9))
    solver_obj.solve(scenario.qp(thetas, 0.0))  # untimed warm-up (JIT compilation, caches)
    start = time.perf_counter()
    for step in range(n_steps):
        t_k = step * period_s
        qp = scenario.qp(thetas, t_k, v_d=command(scenario, t_k, thetas, feedback_gain))
        t0 = time.perf_counter()
        res = solver_obj.solve(qp, warm=warm)
        calls.append(time.perf_counter() - t0)
        runtimes.append(res.runtime)
        step_t.append(t_k)
        status.append(res.status)
        # a real-time controller applies whatever answer it has (also a max_iter one)
        if res.x is not None and np.shape(res.x) == (qp.size,) and np.all(np.isfinite(res.x)):
            held = qp.split(res.x)
            warm = res
        else:
            failed += 1
        lam = _lambdas(res, k, qp.n)
        has_lam = has_lam and lam is not None
        _record_period(scenario, rows, t_k, period_s, sub, thetas, held, lam,
                       (qp.lower, qp.upper))
        thetas = [q + period_s * qd for q, qd in zip(thetas, held, strict=True)]
        if progress is not None:
            progress(t_k + period_s)
        if max_wall_s is not None and time.perf_counter() - start > max_wall_s:
            break
    reached = len(step_t) * period_s
    # the last period's end, still under its held speeds
    v_end = task_at(scenario, inside(reached, reached - period_s, reached))
    measured = measure(scenario, reached, thetas, held, v_end, bounds(thetas))
    rows["t"].append(reached)
    for key, val in zip(("th", "td", "la", "ee", "ve", "bv", "ro"),
                        (thetas, held, rows["la"][-1] if rows["la"] else None, *measured),
                        strict=True):
        rows[key].append(val)
    meta = dict(wall_s=time.perf_counter() - start, failed_steps=failed, horizon_s=reached,
                non_optimal_steps=sum(st != "optimal" for st in status),
                corners_s=corners(scenario, horizon),
                complete=reached >= horizon - 1e-9, preset=preset, options=dict(options or {}),
                feedback_gain=feedback_gain, substeps=sub)
    return finish(scenario, name, float(period_s), rows["t"], rows["th"], rows["td"],
                   rows["la"] if has_lam else None, rows["ee"], rows["ve"], rows["bv"],
                   rows["ro"], step_t=np.array(step_t), call_s=np.array(calls),
                   runtime_s=np.array(runtimes, dtype=float),
                   step_status=tuple(status), meta=meta)


def _lambdas(res: Result, k: int, n: int) -> list[np.ndarray] | None:
    """Per-arm lambda_i from Result.y (k n,), or None when the solver gave none."""
    if res.y is None or np.size(res.y) != n * k:
        return None
    return list(np.asarray(res.y, dtype=float).reshape(k, n))


def _record_period(scenario, rows, t_k, period_s, sub, thetas, held, lam, bounds) -> None:
    """Measure at `sub` points of one zero-order-hold period (theta moves linearly)."""
    for j in range(sub):
        tau = j * period_s / sub
        t = t_k + tau
        qs = [q + tau * qd for q, qd in zip(thetas, held, strict=True)]
        measured = measure(scenario, t, qs, held, task_at(scenario, t), bounds)
        rows["t"].append(t)
        for key, val in zip(("th", "td", "la", "ee", "ve", "bv", "ro"),
                            (qs, held, lam, *measured), strict=True):
            rows[key].append(val)
