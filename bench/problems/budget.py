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
bound with a zero multiplier (a degenerate problem).

No problem is built near infeasibility: where a + BUDGET (b - a) would leave the item less
than SAFE_MARGIN from it (the feasibility margin 1 - a / c of bench.problems.margin), c is
raised to a / (1 - SAFE_MARGIN), and to what the item's history needs where the active range
allows; where the range is too narrow the item keeps a box 5% wider than its answer needs (no
bound active, margin above 4.7%). The two earlier QPs of the item (warm mode's history) get
the same box; warm mode primes only on feasible QPs, so the history is cut to its feasible
end and the items so cut are counted ("history_skipped").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from bench.names import budget_name, parse_problem
from bench.problems.generator import concat_sets, problem_set
from bench.problems.margin import feasibility_margin, feasible_scale, kappa_free, least_scale
from bench.problems.sets import ProblemItem, ProblemSet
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
#: No problem of a set that is not a stress set lies within this margin (relative box shrink,
#: bench.problems.margin) of infeasibility; the budget builds them SAFE_MARGIN away.
MIN_MARGIN = 0.01
SAFE_MARGIN = 0.0125
#: A box scale within this (relative to b) under where the answer touches the box would leave
#: a joint at its bound with a nearly zero multiplier: the margin floor never goes there.
DEGENERATE_GAP = 1e-3


def touch_scale(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The least c with c lo <= x <= c hi (the box scale at which x reaches a bound)."""
    up = np.where(x > 0, x / np.where(hi > 0, hi, np.inf), 0.0)
    down = np.where(x < 0, x / np.where(lo < 0, lo, -np.inf), 0.0)
    return float(max(up.max(initial=0.0), down.max(initial=0.0)))


def _least_and_touch(item: ProblemItem) -> tuple[float, float]:
    """(a, b) of a feasible item: its least feasible box scale and where its answer touches."""
    qp, parts = item.qp, item.qp.split(item.solution)
    b_arm = [touch_scale(x, lo, hi) for x, lo, hi in zip(parts, qp.lower, qp.upper, strict=True)]
    b, a = max(b_arm), 0.0
    for i in np.argsort(b_arm)[::-1]:  # a_i <= b_i: arms that cannot raise a are skipped
        if b_arm[i] <= a:
            break
        a = max(a, feasible_scale(qp.jacobians[i], qp.targets[i], qp.lower[i], qp.upper[i]))
    return a, b


def budget_scale(item: ProblemItem, budget: float = BUDGET) -> float:
    """The box scale of a feasible item (see the module docstring): c = a + budget (b - a),
    raised to a / (1 - SAFE_MARGIN) where that is closer to infeasible, and further so that its
    history's QPs keep SAFE_MARGIN too where the active range allows; 1.05 b (no bound
    active) where the range cannot hold such a c."""
    a, b = _least_and_touch(item)
    if not b - a > MIN_RANGE * b:
        return 1.05 * b
    mid, top = a + budget * (b - a), b * (1.0 - DEGENERATE_GAP)
    a_all = max([a, *(least_scale(h) for h in item.history)])
    for least in (a_all, a):
        c = max(mid, least / (1.0 - SAFE_MARGIN))
        if c <= top:
            return c
    return 1.05 * b


def _scaled(qp: CoopQP, c: float) -> CoopQP:
    return CoopQP(qp.jacobians, qp.v_d, tuple(c * lo for lo in qp.lower),
                  tuple(c * hi for hi in qp.upper))


def feasible_history(history: Sequence[CoopQP]) -> tuple[CoopQP, ...]:
    """The longest run of feasible QPs that ends the history (warm mode primes on each)."""
    kept: list[CoopQP] = []
    for qp in reversed(history):
        if not least_scale(qp) < 1.0:
            break
        kept.insert(0, qp)
    return tuple(kept)


def budget_item(item: ProblemItem, budget: float = BUDGET) -> ProblemItem:
    """The item with its QP and history scaled to `budget_scale`, solved exactly again, its
    history cut to its feasible end (`feasible_history`); an infeasible item keeps its box,
    its history cut the same way."""
    if not item.feasible:
        return replace(item, history=feasible_history(item.history))
    c = budget_scale(item, budget)
    qp = _scaled(item.qp, c)
    sols = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper,
                         np.reshape(item.y, (qp.k, qp.n)))
    if not all(s.feasible for s in sols):
        raise RuntimeError(f"exact reference failed on {item.name} at box scale {c:.6g}")
    history = feasible_history([_scaled(h, c) for h in item.history])
    return ProblemItem(budget_name(item.name, budget), qp,
                       np.concatenate([s.theta_dot for s in sols]), item.configurations,
                       item.t, np.concatenate([s.lam for s in sols]),
                       np.concatenate([s.mu for s in sols]), history)


def infeasible_item(item: ProblemItem, shrink: float) -> ProblemItem | None:
    """A feasible item with every box shrunk to (1 - shrink) times its least feasible scale:
    infeasible by a margin of -shrink / (1 - shrink), certified by the exact reference; its
    history (feasible QPs, as built) kept. None where no box scale makes it infeasible."""
    a = least_scale(item.qp)
    if not (np.isfinite(a) and a > 0 and item.feasible):
        return None
    qp = _scaled(item.qp, (1.0 - shrink) * a)
    sols = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper)
    if not any(s.status == "infeasible" for s in sols):
        raise RuntimeError(f"exact reference did not certify {item.name} infeasible")
    return ProblemItem(infeasible_name(item.name, shrink), qp, None, item.configurations,
                       item.t, history=item.history)


#: The tag an infeasible set's item carries: inf<shrink> (bench.names grammar).
INFEASIBLE_TAG = "inf"


def infeasible_name(name: str, shrink: float) -> str:
    """`name` of an item made infeasible by `shrink` (`infeasible_item`): tag inf<shrink>."""
    parsed = parse_problem(name)
    return str(replace(parsed, tags=(*parsed.tags, f"{INFEASIBLE_TAG}{shrink:g}")))


def make_infeasible(ps: ProblemSet, shrink: float) -> ProblemSet:
    """`ps` as an infeasible set: each item through `infeasible_item` (those it cannot make
    infeasible dropped, their number in meta["not_infeasible"])."""
    items = [infeasible_item(it, shrink) for it in ps]
    kept = [it for it in items if it is not None]
    meta = {**ps.meta, "infeasible_shrink": shrink, "not_infeasible": len(items) - len(kept)}
    return ProblemSet(ps.scenario, ps.period_s, kept, meta)


def annotate(ps: ProblemSet, stress: bool = False) -> ProblemSet:
    """Every item with its feasibility margin and kappa of its free block (bench.problems.
    margin); the set's meta with the smallest margin, the feasible items under MIN_MARGIN,
    whether it is a stress set (only a stress set may hold such items) and the infeasible
    count."""
    items = [replace(it, margin=feasibility_margin(it.qp),
                     kappa_free=kappa_free(it.qp, it.solution)) for it in ps]
    feasible = [it.margin for it in items if it.feasible]
    meta = {**ps.meta, "stress": bool(stress),
            "margin_min": min(feasible, default=np.nan),
            "below_min_margin": sum(m < MIN_MARGIN for m in feasible),
            "infeasible": sum(not it.feasible for it in items),
            "history_skipped": int(ps.meta.get("history_skipped", 0))}
    return ProblemSet(ps.scenario, ps.period_s, items, meta)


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
                    m=list(m) if isinstance(m, tuple | list) else m,
                    history_skipped=sum(p.meta["history_skipped"] for p in parts))
    return out


def apply_budget(ps: ProblemSet, budget: float | None = BUDGET) -> ProblemSet:
    """`ps` with every item through `budget_item` (None: as it is), its meta giving the
    median and range of the upper bounds (eta for a uniform box) and the items whose warm
    history lost an infeasible QP ("history_skipped")."""
    items = ps.items if budget is None else [budget_item(it, budget) for it in ps]
    skipped = sum(len(new.history) < len(old.history) for new, old in zip(items, ps.items,
                                                                         strict=True))
    etas = [float(it.qp.ub.max()) for it in items if it.feasible]
    meta = {**ps.meta, "eta": float(np.median(etas)) if etas else np.nan,
            "eta_range": [min(etas, default=np.nan), max(etas, default=np.nan)]}
    if budget is not None:
        meta.update(budget=budget, history_skipped=skipped)
    return ProblemSet(ps.scenario, ps.period_s, items, meta)
