"""The tick loop: a solver drives its own team in closed loop, every tick timed twice.

Each tick builds QP (5) at the arms' current state (`Plant.tick`, untimed), calls
`Solver.solve(qp, warm)` (the whole call as a controller makes it: `call_s`; the solver's
timed region: `runtime_s`; for the network, DAQP, OSQP, ProxQP and Clarabel the call is
their thin team API, `bench.realtime.controllers`), and holds the answer for one period (zero-order
hold; where a solve returns no x, the last speeds are held). A lap is the scenario's
trajectory; laps repeat it from the start configuration. The first `warmup` ticks are run but
not kept. A tick meets its deadline when its whole call takes at most the budget; it is
accurate when x satisfies the constraints of (5) to 10x the preset's tolerance (primal
residual |J_i x_i - v_i|_inf and bound violation, recomputed here from x, never read from
the status).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from bench.realtime import stats
from bench.realtime.cells import Cell
from bench.realtime.controllers import controller
from bench.realtime.teams import Plant
from solvers.base import get_preset

#: Ticks run before the kept ones (caches, branch predictors, the path's start-up).
WARMUP = 200
#: Accuracy slack: a tick is accurate within this many times the preset's tolerance.
SLACK = 10.0


@dataclass
class Ticks:
    """The kept ticks of one cell (arrays of the ticks run, `n` of them)."""

    call_s: np.ndarray
    runtime_s: np.ndarray
    iterations: np.ndarray
    accurate: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    bound_violation: np.ndarray
    n: int
    stopped_early: bool
    laps: float
    wall_s: float
    k: int = 0
    n_task: int = 0
    api: str = ""
    can_meet: bool = True


def run_ticks(cell: Cell, ticks: int, warmup: int = WARMUP, stop_early: bool = True,
              thin: bool = True, fewer: tuple[int, int] | None = None) -> Ticks:
    """Run `warmup + ticks` ticks of `cell` (fewer once `stats.should_stop` says so, checked
    every STOP_EVERY kept ticks when `stop_early`); `thin`: the team API where there is one
    (`bench.realtime.controllers`). `fewer` = (pre, other): after `pre` kept ticks, a cell
    whose median call is over the budget (it cannot meet the deadline) keeps `other` ticks
    in all (`Ticks.can_meet` says which)."""
    if not (isinstance(ticks, int) and ticks >= 1):
        raise ValueError(f"ticks must be a positive integer, got {ticks!r}.")
    plant = Plant(cell.team.build())
    T, budget = cell.period_s, cell.budget_s
    tol = SLACK * get_preset(cell.preset).eps_abs
    lap = max(1, int(math.floor(plant.lap_s / T + 1e-9)))
    qp, _, _ = plant.tick(0.0)
    ctl = controller(cell, qp, thin)
    ctl.step(qp)  # compile-on-first-call stays out of every tick
    ctl = controller(cell, qp, thin)  # and the history starts afresh
    held = np.zeros(qp.size)
    arr = {name: np.zeros(ticks) for name in ("call", "rt", "pos", "rot", "viol")}
    its, ok = np.zeros(ticks, dtype=np.int64), np.zeros(ticks, dtype=bool)
    kept, misses, stopped, can, limit = 0, 0, False, True, warmup + ticks
    clock = time.perf_counter
    start = clock()
    for i in range(warmup + ticks):
        if i >= limit:
            break
        j = i % lap
        if j == 0 and i > 0:
            plant.reset()
        qp, pos, rot = plant.tick(j * T)
        t0 = clock()
        x, runtime, iterations, _ = ctl.step(qp)
        call = clock() - t0
        good = x is not None
        if good:
            held = x
        viol = plant.apply(qp, held, T)
        if i < warmup:
            continue
        arr["call"][kept], arr["rt"][kept], its[kept] = call, runtime, iterations
        arr["pos"][kept], arr["rot"][kept], arr["viol"][kept] = pos, rot, viol
        ok[kept] = good and viol <= tol and plant.residual(qp, held) <= tol
        misses += call > budget
        kept += 1
        if fewer and kept == fewer[0]:
            can = bool(np.median(arr["call"][:kept]) <= budget)
            limit = limit if can else warmup + max(fewer)
        if stop_early and kept % stats.STOP_EVERY == 0 and stats.should_stop(misses, kept):
            stopped = True
            break
    wall = clock() - start
    cut = {k: v[:kept] for k, v in arr.items()}
    return Ticks(cut["call"], cut["rt"], its[:kept], ok[:kept], cut["pos"], cut["rot"],
                 cut["viol"], kept, stopped, (warmup + kept) / lap, wall, plant.sc.k, plant.n,
                 ctl.api, can)


def _nanmax(x: np.ndarray) -> float:
    return float(np.nanmax(x)) if x.size and not np.all(np.isnan(x)) else float("nan")


def summarize(cell: Cell, t: Ticks) -> dict:
    """One CSV row: the cell, tail statistics of the whole call and of the timed region,
    misses with their Wilson interval and longest run, iterations, accuracy, task errors."""
    missed = t.call_s > cell.budget_s
    misses = int(missed.sum())
    lo, hi = stats.wilson(misses, t.n)
    met = (~missed) & t.accurate
    row = {"team": cell.team.label, "solver": cell.solver, "period_s": f"{cell.period_s:g}",
           "mode": cell.mode, "iterations": str(cell.iterations), "label": cell.label,
           "family": cell.team.family, "k": t.k, "n_task": t.n_task,
           "budget_s": cell.budget_s, "preset": cell.preset, "n": t.n, "api": t.api,
           "can_meet": t.can_meet,
           "stopped_early": t.stopped_early, "laps": round(t.laps, 3), "warmup": WARMUP}
    row.update({f"call_{k}": v for k, v in stats.quantiles(t.call_s).items()})
    rt = t.runtime_s[np.isfinite(t.runtime_s)]
    if rt.size:
        row.update({f"rt_{k}": v for k, v in stats.quantiles(rt).items() if k != "block_len"})
    row.update({"miss_rate": misses / t.n, "miss_lo": lo, "miss_hi": hi,
                "longest_miss_run": stats.longest_run(missed),
                "meet_rate": float(met.mean()), "accurate_share": float(t.accurate.mean()),
                "iter_p50": float(np.median(t.iterations)), "iter_p99":
                float(np.quantile(t.iterations, 0.99)), "iter_max": int(t.iterations.max()),
                "iter_hist": stats.histogram(t.iterations),
                "task_err_max_m": _nanmax(t.position_error),
                "task_err_rms_m": float(np.sqrt(np.mean(t.position_error ** 2))),
                "orient_err_max_rad": _nanmax(t.orientation_error),
                "bound_viol_max": _nanmax(t.bound_violation), "wall_s": round(t.wall_s, 2)})
    return row
