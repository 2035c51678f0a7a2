"""The grid's benchmark sets: problems from several seeds or laps, each with a speed budget.

A constant eta tight enough to make bounds active leaves many problems of a lap infeasible
(a team with little redundancy has a narrow range of feasible, bound-active speed limits), and
a lap at a looser one is mostly the closed-form pseudo-inverse case. So each problem gets its
own limit: the arms move as at their built bounds (the paper's eta = 1 rad/s: the exact answer
is the unconstrained one), and the QP (5) of a kept sample has its box scaled by

    c = a + BUDGET (b - a),

where a is the least scale at which the task is still feasible (an LP per arm, eq. 5's
constraints with the box c [lower, upper]) and b the scale at which the sample's exact answer
touches the box. With 0 < BUDGET < 1 every problem is feasible and has an active bound by
construction, and c lies a margin (1 - BUDGET)(b - a) away from where a joint would reach its
bound with a zero multiplier (a degenerate problem). The two earlier QPs of the item (warm
mode's history) get the same box.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linprog

from bench.names import budget_name
from bench.problems.generator import ProblemItem, ProblemSet, concat_sets, problem_set
from bench.scenarios.registry import BENCHMARK_PERIOD_S, entry, make_scenario
from solvers.exact import solve_modules
from solvers.problem import CoopQP

#: Where a problem's box scale lies between feasibility (0) and the unconstrained answer (1).
BUDGET = 0.5
#: Laps of a fixed team's task that its problems are spread over (a random team: one lap per
#: seed). The laps differ: the joints drift in the null space of the task from lap to lap.
FIXED_TEAM_LAPS = 3
#: A problem whose feasible-and-active range of scales is narrower than this (relative to b)
#: keeps a box 5% wider than its answer needs instead: it is never made degenerate.
MIN_RANGE = 1e-5


def feasible_scale(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The least c with J x = v, c lo <= x <= c hi for some x (one arm, eq. 5); inf if none."""
    n, m = J.shape
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    eye = np.eye(m)
    a_ub = np.block([[eye, -hi[:, None]], [-eye, lo[:, None]]])  # x - c hi <= 0, c lo - x <= 0
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2 * m), A_eq=np.hstack([J, np.zeros((n, 1))]),
                  b_eq=v, bounds=[(None, None)] * m + [(0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else np.inf


def touch_scale(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The least c with c lo <= x <= c hi (the box scale at which x reaches a bound)."""
    up = np.where(x > 0, x / np.where(hi > 0, hi, np.inf), 0.0)
    down = np.where(x < 0, x / np.where(lo < 0, lo, -np.inf), 0.0)
    return float(max(up.max(initial=0.0), down.max(initial=0.0)))


def budget_scale(item: ProblemItem, budget: float = BUDGET) -> float:
    """The box scale c = a + budget (b - a) of a feasible item (see the module docstring)."""
    qp, parts = item.qp, item.qp.split(item.solution)
    b_arm = [touch_scale(x, lo, hi) for x, lo, hi in zip(parts, qp.lower, qp.upper, strict=True)]
    b, a = max(b_arm), 0.0
    for i in np.argsort(b_arm)[::-1]:  # a_i <= b_i: arms that cannot raise a are skipped
        if b_arm[i] <= a:
            break
        a = max(a, feasible_scale(qp.jacobians[i], qp.targets[i], qp.lower[i], qp.upper[i]))
    if not b - a > MIN_RANGE * b:
        return 1.05 * b
    return a + budget * (b - a)


def _scaled(qp: CoopQP, c: float) -> CoopQP:
    return CoopQP(qp.jacobians, qp.v_d, tuple(c * lo for lo in qp.lower),
                  tuple(c * hi for hi in qp.upper))


def budget_item(item: ProblemItem, budget: float = BUDGET) -> ProblemItem:
    """The item with its QP and history scaled to `budget_scale`, solved exactly again;
    an infeasible item is kept as it is."""
    if not item.feasible:
        return item
    c = budget_scale(item, budget)
    qp = _scaled(item.qp, c)
    sols = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper,
                         np.reshape(item.y, (qp.k, qp.n)))
    if not all(s.feasible for s in sols):
        raise RuntimeError(f"exact reference failed on {item.name} at box scale {c:.6g}")
    return ProblemItem(budget_name(item.name, budget), qp, np.concatenate([s.theta_dot for s in sols]),
                       item.configurations, item.t,
                       np.concatenate([s.lam for s in sols]),
                       np.concatenate([s.mu for s in sols]),
                       tuple(_scaled(h, c) for h in item.history))


def split_count(count: int, parts: int) -> list[int]:
    """`count` problems over `parts` seeds, as evenly as possible (the first ones one more)."""
    return [count // parts + (i < count % parts) for i in range(parts)]


def budget_set(name: str, k: int | None = None, m: int | Sequence[int] | None = None,
               seed: int = 0, count: int = 20, seeds: int = 4,
               period_s: float = BENCHMARK_PERIOD_S, budget: float = BUDGET,
               laps: int = FIXED_TEAM_LAPS) -> ProblemSet:
    """A grid set of `count` problems: a team of any size from `seeds` seeds (seed, seed + 1,
    ...), each seed's share spread over one lap; a fixed team's over `laps` laps. Each item is
    a sample of the rollout at the built bounds, its box scaled by `budget_item`."""
    if not 0 < budget < 1:
        raise ValueError(f"budget must lie strictly between 0 and 1, got {budget}.")
    if entry(name).any_team:
        runs = [(seed + i, c, 1) for i, c in enumerate(split_count(count, seeds)) if c]
    else:
        runs = [(seed, count, laps)]
    parts = []
    for s, c, n_laps in runs:
        scenario = make_scenario(name, k=k, m=m, seed=s)
        stride = max(1, int(n_laps * scenario.trajectory.duration_s / period_s) // c)
        ps = problem_set(scenario, period_s=period_s, count=c, seed=s, stride=stride)
        parts.append(apply_budget(ps, budget))
    out = apply_budget(concat_sets(parts[0].scenario, parts), None)
    out.meta.update(budget=budget, seeds=[r[0] for r in runs], laps=runs[0][2], k=k,
                    m=list(m) if isinstance(m, tuple | list) else m)
    return out


def apply_budget(ps: ProblemSet, budget: float | None = BUDGET) -> ProblemSet:
    """`ps` with every item through `budget_item` (None: as it is), its meta giving the
    median and range of the upper bounds (eta for a uniform box)."""
    items = ps.items if budget is None else [budget_item(it, budget) for it in ps]
    etas = [float(it.qp.ub.max()) for it in items if it.feasible]
    meta = {**ps.meta, "eta": float(np.median(etas)) if etas else np.nan,
            "eta_range": [min(etas, default=np.nan), max(etas, default=np.nan)]}
    if budget is not None:
        meta["budget"] = budget
    return ProblemSet(ps.scenario, ps.period_s, items, meta)
