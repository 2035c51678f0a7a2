"""The default grid: enough problems per cell from several seeds or laps, bounds that bind,
no degenerate problem, and the slow solvers' subsets."""

from __future__ import annotations

import re

import numpy as np
import pytest

from bench.problems import budget, generator
from bench.problems.sets import ProblemItem
from bench.run import config as plan
from bench.run import recipes as sets
from bench.scenarios.registry import make_scenario


def weakly_active(item: ProblemItem, rel: float = 1e-9, mult: float = 1e-9) -> int:
    """Joints of the exact answer within `rel` (relative) of a bound with a multiplier below
    `mult`: a degenerate problem (at its bound and free at once)."""
    if not item.feasible:
        return 0
    x, lb, ub = item.solution, item.qp.lb, item.qp.ub
    near = (np.abs(x - lb) <= rel * np.abs(lb)) | (np.abs(x - ub) <= rel * np.abs(ub))
    return int(np.sum(near & (np.abs(item.z_box) < mult)))


def active_share(pset) -> float:
    return sum(bool(it.active().any()) for it in pset if it.feasible) / len(pset)


@pytest.fixture(scope="module")
def grid():
    cfg = plan.GridConfig()
    return cfg, [(spec, sets.build_set(spec, cfg)) for spec in cfg.sets()]


# --- the quantile rule's tie-break ----------------------------------------------------------
def test_quantile_on_a_sample_is_moved_into_a_gap():
    """eta exactly on the t = 0 sample's peak speed (np.quantile at rank / (n - 1)) leaves that
    joint on its bound with a zero multiplier; quantile_eta moves it into a gap."""
    base = make_scenario("random", k=1, m=6, seed=0)
    speeds = generator.lap_speeds(base, count=8)
    rank = int(np.sum(speeds < speeds[0]))
    q = rank / (speeds.size - 1)
    on_sample = float(np.quantile(speeds, q))
    assert on_sample == speeds[0]  # the near miss: the plain quantile lands on a sample

    def first_item(eta: float) -> ProblemItem:
        scenario = make_scenario("random", k=1, m=6, seed=0, eta=eta)
        return generator.problem_set(scenario, period_s=0.05, count=1)[0]

    assert weakly_active(first_item(on_sample)) >= 1  # the detector sees the degenerate QP
    eta = generator.quantile_eta(speeds, q)
    assert np.min(np.abs(speeds - eta)) > 1e-6 * eta
    assert weakly_active(first_item(eta)) == 0


def test_quantile_above_every_sample_stays_above():
    speeds = np.array([0.1, 0.2, 0.3])
    assert generator.quantile_eta(speeds, 1.0) > 0.3
    assert 0.1 < generator.quantile_eta(speeds, 0.0) < 0.2


# --- the grid binds, nothing degenerate -----------------------------------------------------
#: Cells whose bound-active share the 1% margin floor lowers (bench.problems.budget): on
#: pandas_tray 14 of 20 samples can hold an active bound only within 1.25% of infeasibility
#: (stress cases); with the floor 6 of 20 keep one (measured on the default grid).
NARROW_ACTIVE = {"pandas_tray": 0.3}


def test_every_cell_has_20_problems_half_of_them_bound_active(grid):
    cfg, cells = grid
    for spec, pset in cells:
        if spec.infeasible:  # the infeasible sets: every item infeasible on purpose
            continue
        assert len(pset) >= 20, spec.label
        floor = NARROW_ACTIVE.get(spec.label, 0.5)
        assert active_share(pset) >= floor, (spec.label, active_share(pset))


def test_no_problem_of_the_default_grid_is_weakly_active(grid):
    _, cells = grid
    bad = [(it.name, weakly_active(it)) for _, ps in cells for it in ps if weakly_active(it)]
    assert not bad


def test_random_cells_come_from_several_seeds_fixed_teams_from_several_laps(grid):
    cfg, cells = grid
    for spec, pset in cells:
        if spec.k is not None:
            seeds = {re.search(r"-seed(\d+)-", it.name).group(1) for it in pset}
            assert len(seeds) >= 3, spec.label
        elif spec.scenario in ("transport", "tracking"):
            lap = make_scenario(spec.scenario).trajectory.duration_s
            assert max(it.t for it in pset) > 2 * lap, spec.label


def test_budget_at_the_touching_scale_is_caught(monkeypatch):
    """Mutants of the budget rule fail the gates: a box that the answer just touches is
    weakly active, one 5% wider than the answer is never active."""
    ps = generator.problem_set("random", period_s=0.05, count=4, stride=40, k=2, m=6)

    def touching(item, _budget):
        parts = item.qp.split(item.solution)
        return max(budget.touch_scale(x, lo, hi)
                   for x, lo, hi in zip(parts, item.qp.lower, item.qp.upper, strict=True))

    monkeypatch.setattr(budget, "budget_scale", touching)
    assert sum(weakly_active(budget.budget_item(it)) for it in ps) >= 1
    monkeypatch.setattr(budget, "budget_scale", lambda item, b: 1.05 * touching(item, b))
    assert active_share(budget.apply_budget(ps)) < 0.5


def test_budget_box_lies_between_feasibility_and_the_free_answer():
    ps = generator.problem_set("random", period_s=0.05, count=3, stride=40, k=1, m=4)
    for it in ps:
        if not it.feasible:
            continue
        J, v = it.qp.jacobians[0], it.qp.targets[0]
        lo, hi = it.qp.lower[0], it.qp.upper[0]
        a, b = budget.feasible_scale(J, v, lo, hi), budget.touch_scale(it.solution, lo, hi)
        assert a <= b + 1e-12
        c = budget.budget_scale(it)
        assert a < c < b or c == pytest.approx(1.05 * b)
        assert budget.feasible_scale(J, v, 0.99 * a * lo, 0.99 * a * hi) > 1.0


def test_budget_must_lie_strictly_inside():
    with pytest.raises(ValueError, match="budget"):
        budget.budget_set("random", 1, 6, count=1, seeds=1, budget=1.0)


# --- the slow solvers' subsets --------------------------------------------------------------
def test_subset_is_spread_over_every_seed(grid):
    _, cells = grid
    spec, pset = next((s, p) for s, p in cells if s.k is not None)
    keep = plan.subset(len(pset), 4)
    assert len(set(keep)) == 4
    seeds = {re.search(r"-seed(\d+)-", pset[j].name).group(1) for j in keep}
    assert len(seeds) == 4  # the first four problems (one seed) would fail this
    assert plan.subset(3, 4) == [0, 1, 2] and plan.subset(5, None) == list(range(5))


def test_jobs_skip_outside_the_subset_for_the_named_solvers_only(grid):
    _, cells = grid
    cfg = plan.GridConfig(subsets={"cvxpy": 4}, presets=("mid",), modes=("cold",))
    spec, pset = cells[0]
    jobs = {j.solver: j for j in plan.jobs(cfg, [(spec, pset)], ["cvxpy", "osqp"], set())}
    assert len(pset) - len(jobs["cvxpy"].skip) == 4
    assert not jobs["osqp"].skip


def test_default_subsets_are_recorded_and_checked():
    from dataclasses import asdict

    import solvers

    cfg = plan.GridConfig()
    assert asdict(cfg)["subsets"] == plan.slow_subsets()  # meta.json stores asdict(cfg)
    assert asdict(cfg)["subsets"]["cvxpy"] == solvers.info("cvxpy").slow_subset == 4
    with pytest.raises(ValueError, match="subsets"):
        plan.GridConfig(subsets={"cvxpy": 0})
    with pytest.raises(ValueError, match="seeds"):
        plan.GridConfig(seeds=0)
