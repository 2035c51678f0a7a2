"""The problem set of each grid point: its `SetRecipe`, resolved once from the scenario's
registry entry and the grid's config, then built (or read back) by bench.problems.cache."""

from __future__ import annotations

import functools
import os

from bench.problems import budget, cache, sets
from bench.problems.cache import MAX_ROBOT_JOINTS, SetRecipe
from bench.run.config import GridConfig, SetSpec
from bench.scenarios import registry as scenarios

#: Most control periods one set may simulate (a lap at a tiny period_s never ends).
MAX_STEPS = 100_000
#: Peak memory per joint per QP while a set is built (the lap's samples and the items with
#: their history, exact solutions included): measured as the growth of peak RSS building random
#: sets at k = 1024 and 2048, m = 6, count = 3 (about 205 kB per arm).
BYTES_PER_JOINT_QP = 320


def recipe(spec: SetSpec, cfg: GridConfig) -> SetRecipe:
    """The recipe of one grid point, the scenario's entry looked up once: its bounds
    ("benchmark": several seeds or laps; "paper": from t = 0 or over its span) and period
    unless cfg asks for the paper's bounds everywhere; each box scaled by the speed budget
    (bench.problems.budget) unless cfg asks for the paper's bounds; an infeasible set's boxes
    shrunk by cfg.infeasible; a conditioning set (spec.robot) of cfg.count items."""
    if spec.robot is not None:
        return SetRecipe("conditioning", 1, None, cfg.seed, cfg.count, 0.0, "paper",
                         robot=spec.robot)
    entry = scenarios.entry(spec.scenario)
    bounds = "paper" if cfg.paper_bounds else entry.bounds
    own = entry.period_s if entry.bounds == bounds else scenarios.PAPER_PERIOD_S
    m = spec.m if entry.any_team else entry.m
    benchmark = bounds == "benchmark"
    return SetRecipe(spec.scenario, spec.k or entry.k,
                     tuple(m) if isinstance(m, list | tuple) else m, cfg.seed, cfg.count,
                     cfg.period_s or own, bounds, span_s=entry.span_s,
                     budget=None if cfg.paper_bounds else budget.BUDGET,
                     seeds=cfg.seeds if benchmark and entry.any_team else 1,
                     laps=budget.FIXED_TEAM_LAPS if benchmark and not entry.any_team else 1,
                     infeasible=cfg.infeasible if spec.infeasible else 0.0)


def span_count(name: str, period_s: float | None = None) -> int | None:
    """Most items one period apart that fit the scenario's certified span (None: no span)."""
    entry = scenarios.entry(name)
    if entry.span_s is None:
        return None
    return int(entry.span_s / (period_s or entry.period_s) + 1e-9) + 1


def check_size(spec: SetSpec, cfg: GridConfig) -> None:
    """Refuse, before any work, a set that would simulate over MAX_STEPS periods or whose
    estimated memory exceeds half of this machine's (the team itself is checked as it is made)."""
    check_recipe(recipe(spec, cfg), spec)


def check_recipe(r: SetRecipe, spec: SetSpec) -> None:
    """`check_size` of a resolved recipe (the registry's team check, the span, steps, memory)."""
    if r.robot is not None:
        return
    scenarios.check_team(spec.scenario, spec.k, spec.m)
    _check_span(r)
    span = r.span_s or (_duration_s(r.scenario) if r.bounds == "benchmark" else 0.0)
    steps = max(r.count, span / r.period_s)
    if steps > MAX_STEPS:
        raise ValueError(f"the {spec.label} set at period_s = {r.period_s:g} s would "
                         f"simulate {steps:.3g} periods of its {span:g} s task (at most "
                         f"{MAX_STEPS}); choose a longer --period-s or a smaller --count.")
    m = r.m if r.m is not None else MAX_ROBOT_JOINTS  # real robots: the longest arm
    joints = float(sum(m) / len(m)) if isinstance(m, tuple) else float(m)
    qps = 3 * r.count
    need = BYTES_PER_JOINT_QP * r.k * joints * qps
    have = _memory_bytes()
    if have and need > have / 2:
        raise ValueError(f"the {spec.label} set would need about {need / 1e9:.3g} GB to build "
                         f"({r.k} arms x {joints:g} joints x {qps} QPs x "
                         f"{BYTES_PER_JOINT_QP} B), over half of this machine's "
                         f"{have / 1e9:.3g} GB; use fewer arms or problems.")


def _check_span(r: SetRecipe) -> None:
    """Refuse a paper-bounds set whose items would run past its certified span (`span_s`)."""
    if r.span_s is not None and r.bounds == "paper" and \
            (r.count - 1) * r.period_s > r.span_s + 1e-12:
        raise ValueError(f"the {r.scenario} set spans at most {r.span_s} s (the exact "
                         f"reference fails later): count x period_s = {r.count} x "
                         f"{r.period_s} s is too long; lower --count or --period-s.")


@functools.cache
def _duration_s(name: str) -> float:
    """Length of one lap of the scenario's task, s (its default team: the lap is the task's)."""
    return float(scenarios.make_scenario(name).trajectory.duration_s)


def _memory_bytes() -> float:
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0.0


def build_set(spec: SetSpec, cfg: GridConfig) -> sets.ProblemSet:
    """The problem set of one grid point (`recipe`), from the verified cache unless cfg
    turns it off (bench.problems.cache.build)."""
    r = recipe(spec, cfg)
    check_recipe(r, spec)
    return cache.build(r, use_cache=cfg.cache)
