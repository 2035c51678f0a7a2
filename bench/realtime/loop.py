"""The tick loop: a solver drives its own team in closed loop, every tick timed twice.

Each tick builds QP (5) at the arms' current state (`Plant.tick`, untimed), calls
`Solver.solve(qp, warm)` (the whole call as a controller makes it: `call_s`; the solver's
timed region: `runtime_s`; for the network, DAQP, OSQP, ProxQP and Clarabel the call is
their thin team API, `bench.realtime.controllers`), and holds the answer for one period (zero-order
hold; where a solve returns no x, the last speeds are held). A lap is the scenario's
trajectory; laps repeat it from the start configuration. The first `warmup` ticks are run but
not kept. The cells of a team and period take turns (`interleave`). A tick meets its deadline
when its whole call takes at most the budget; it is accurate when x satisfies the constraints
of (5) to 10x the preset's tolerance (primal residual |J_i x_i - v_i|_inf and bound violation,
recomputed here from x, never read from the status).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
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
#: Ticks of a cell's turn when the cells of a team and period take turns (`interleave`), and
#: the ticks before each turn that are run but not kept (another cell's code and data left
#: the caches): turns of ~0.1-0.5 s at these rates, short beside the machine's changes of
#: speed.
TURN, SETTLE = 500, 20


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


class TickRun:
    """One cell's closed loop, run in turns of ticks (`advance`), so that the cells of a team
    and period can take turns (`interleave`); `ticks()` is what it kept.

    `warmup + ticks` ticks in all (fewer once `stats.should_stop` says so, checked every
    STOP_EVERY kept ticks when `stop_early`); `thin`: the team API where there is one
    (`bench.realtime.controllers`). `fewer` = (pre, other): after `pre` kept ticks, a cell
    whose median call is over the budget (it cannot meet the deadline) keeps `other` ticks
    in all (`Ticks.can_meet` says which)."""

    def __init__(self, cell: Cell, ticks: int, warmup: int = WARMUP, stop_early: bool = True,
                 thin: bool = True, fewer: tuple[int, int] | None = None) -> None:
        if not (isinstance(ticks, int) and ticks >= 1):
            raise ValueError(f"ticks must be a positive integer, got {ticks!r}.")
        self.cell, self.warmup, self.stop_early, self.fewer = cell, warmup, stop_early, fewer
        self.plant = plant = Plant(cell.team.build())
        self.tol = SLACK * get_preset(cell.preset).eps_abs
        self.lap = max(1, int(math.floor(plant.lap_s / cell.period_s + 1e-9)))
        qp, _, _ = plant.tick(0.0)
        controller(cell, qp, thin).step(qp)  # compile-on-first-call stays out of every tick
        self.ctl = controller(cell, qp, thin)  # and the history starts afresh
        self.held = np.zeros(qp.size)
        self.arr = {name: np.zeros(ticks) for name in ("call", "rt", "pos", "rot", "viol")}
        self.its, self.ok = np.zeros(ticks, dtype=np.int64), np.zeros(ticks, dtype=bool)
        self.i, self.kept, self.misses, self.limit = 0, 0, 0, warmup + ticks
        self.stopped, self.can, self.wall = False, True, 0.0

    @property
    def done(self) -> bool:
        return self.stopped or self.i >= self.limit

    def advance(self, count: int, settle: int = 0) -> bool:
        """Up to `count` more ticks, after `settle` ticks run but not kept (the caches after
        another cell's turn); whether the cell goes on."""
        start = time.perf_counter()
        for _ in range(settle):
            if self.done:
                break
            self._tick(keep=False)
        for _ in range(count):
            if self.done:
                break
            self._tick(keep=self.i >= self.warmup)
        self.wall += time.perf_counter() - start
        return not self.done

    def _tick(self, keep: bool) -> None:
        plant, T, clock = self.plant, self.cell.period_s, time.perf_counter
        j = self.i % self.lap
        if j == 0 and self.i > 0:
            plant.reset()
        qp, pos, rot = plant.tick(j * T)
        t0 = clock()
        x, runtime, iterations, _ = self.ctl.step(qp)
        call = clock() - t0
        good = x is not None
        if good:
            self.held = x
        viol = plant.apply(qp, self.held, T)
        self.i += 1
        if not keep:
            if self.i > self.warmup:  # a settling tick: the cell's ticks run one more
                self.limit += 1
            return
        arr, n = self.arr, self.kept
        arr["call"][n], arr["rt"][n], self.its[n] = call, runtime, iterations
        arr["pos"][n], arr["rot"][n], arr["viol"][n] = pos, rot, viol
        self.ok[n] = good and viol <= self.tol and plant.residual(qp, self.held) <= self.tol
        self.misses += call > self.cell.budget_s
        self.kept = n = n + 1
        if self.fewer and n == self.fewer[0]:
            self.can = bool(np.median(arr["call"][:n]) <= self.cell.budget_s)
            self.limit = self.limit if self.can else self.i + max(self.fewer) - n
        if self.stop_early and n % stats.STOP_EVERY == 0 and stats.should_stop(self.misses, n):
            self.stopped = True

    def ticks(self) -> Ticks:
        """The kept ticks so far."""
        n, plant = self.kept, self.plant
        cut = {k: v[:n] for k, v in self.arr.items()}
        return Ticks(cut["call"], cut["rt"], self.its[:n], self.ok[:n], cut["pos"], cut["rot"],
                     cut["viol"], n, self.stopped, self.i / self.lap, self.wall, plant.sc.k,
                     plant.n, self.ctl.api, self.can)


def run_ticks(cell: Cell, ticks: int, warmup: int = WARMUP, stop_early: bool = True,
              thin: bool = True, fewer: tuple[int, int] | None = None) -> Ticks:
    """One cell's ticks, run alone (`TickRun`)."""
    run = TickRun(cell, ticks, warmup, stop_early, thin, fewer)
    run.advance(run.limit)
    return run.ticks()


def interleave(runs: Sequence[TickRun], turn: int = TURN, settle: int = SETTLE,
               seed: int = 0) -> Iterator[tuple[int, TickRun | BaseException]]:
    """Run the cells `runs` in turns of `turn` ticks, in a new random order each round, each
    turn after `settle` ticks not kept (none where a cell follows its own turn): the machine's
    changes of speed (this VM runs 1.5-2x faster or slower for minutes at a time) fall on
    every cell alike, where cells run one after another let them decide a ranking. Yields
    (index, run) as each cell ends, or (index, exception) for a cell whose tick raised (the
    others go on)."""
    live, order, last = list(range(len(runs))), np.random.default_rng(seed), None
    while live:
        order.shuffle(live)
        for i in list(live):
            try:
                going = runs[i].advance(turn, settle if last not in (None, i) else 0)
            except Exception as exc:  # one cell's failure loses that cell, not its group
                live.remove(i)
                yield i, exc
                continue
            last = i
            if not going:
                live.remove(i)
                yield i, runs[i]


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
