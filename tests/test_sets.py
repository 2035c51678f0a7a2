"""Problem sets that say what they are: the feasibility margin and kappa of every item, the
margin rule (no problem within 1% of infeasibility outside a stress set), the history rule
(warm mode primes only on feasible QPs), the grid's infeasible problems, the recipe."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.problems import budget, cache, margin
from bench.problems.sets import ProblemSet
from bench.run import config as plan
from bench.run import recipes as sets
from solvers.exact import solve_modules
from solvers.problem import CoopQP


def margin_violations(psets) -> list[str]:
    """Feasible items under MIN_MARGIN, recomputed from the QP, in sets not named stress."""
    return [it.name for ps in psets if not ps.meta.get("stress") for it in ps
            if it.feasible and margin.feasibility_margin(it.qp) < budget.MIN_MARGIN]


def history_violations(psets) -> list[str]:
    """Items whose warm history holds a QP with no solution (LP, recomputed)."""
    return [it.name for ps in psets for it in ps
            if any(margin.least_scale(h) >= 1.0 for h in it.history)]


def _box_qp(v, eta, J=None) -> CoopQP:
    J = np.eye(3) if J is None else J
    m = J.shape[1]
    return CoopQP((J,), np.asarray(v, float), (np.full(m, -eta),), (np.full(m, eta),))


# --- the margin and kappa, exactly ----------------------------------------------------------
def test_margin_is_the_closed_form_of_a_square_arm():
    """J = I forces x = v: the box can shrink to max|v| / eta, so margin = 1 - max|v| / eta."""
    assert margin.feasibility_margin(_box_qp([0.3, -0.5, 0.1], 1.0)) == pytest.approx(0.5)
    assert margin.feasibility_margin(_box_qp([0.3, -0.5, 0.1], 0.4)) == pytest.approx(-0.25)
    # near miss: the box exactly at the answer is feasible by a margin of 0
    assert margin.feasibility_margin(_box_qp([0.3, -0.5, 0.1], 0.5)) == pytest.approx(0, abs=1e-7)


def test_margin_of_a_team_is_its_tightest_arm():
    loose, tight = _box_qp([0.1, 0, 0], 1.0), _box_qp([0.9, 0, 0], 1.0)
    team = CoopQP(loose.jacobians + tight.jacobians, np.array([[0.1, 0, 0], [0.9, 0, 0]]),
                  loose.lower + tight.lower, loose.upper + tight.upper)
    assert margin.feasibility_margin(team) == pytest.approx(0.1)


def test_kappa_free_drops_the_joints_at_their_bounds():
    J = np.hstack([np.diag([1.0, 0.5, 0.1]), np.array([[0.0], [0.0], [1.0]])])
    qp = _box_qp([0.0, 0.0, 0.0], 1.0, J)
    free = np.zeros(4)
    s = np.linalg.svd(J, compute_uv=False)
    assert margin.kappa_free(qp, free) == pytest.approx((s[0] / s[2]) ** 2)
    at_bound = np.array([0.0, 0.0, 0.0, 1.0])  # joint 4 on its upper bound
    assert margin.kappa_free(qp, at_bound) == pytest.approx(100.0)
    assert margin.kappa_free(qp, np.array([1.0, 0, 0, 1.0])) == np.inf  # J_F 3 x 2
    assert np.isnan(margin.kappa_free(qp, None))


# --- the budget's margin floor and the history rule -------------------------------------------
@pytest.fixture(scope="module")
def small():
    cfg = plan.GridConfig(scenarios=("random",), ks=(2,), ms=(6,), count=4, seeds=1,
                          cache=False)
    return cfg, sets.build_set(cfg.sets()[0], cfg)


def test_every_item_carries_its_margin_and_kappa(small):
    _, ps = small
    for it in ps:
        assert it.margin == pytest.approx(margin.feasibility_margin(it.qp), abs=1e-9)
        assert it.kappa_free == pytest.approx(margin.kappa_free(it.qp, it.solution))
    assert ps.meta["stress"] is False and ps.meta["below_min_margin"] == 0


def test_the_margin_gate_sees_a_box_near_infeasibility(small):
    """Near-miss mutant: an item's box shrunk to 1.005 times its least feasible scale (0.5%
    from infeasible) is caught; the same set named a stress set passes."""
    _, ps = small
    it = ps[0]
    c = 1.005 * margin.least_scale(it.qp)
    qp = CoopQP(it.qp.jacobians, it.qp.v_d, tuple(c * lo for lo in it.qp.lower),
                tuple(c * hi for hi in it.qp.upper))
    near = ProblemSet(ps.scenario, ps.period_s, [dataclasses.replace(it, qp=qp)], {})
    assert margin_violations([ps]) == []
    assert margin_violations([near]) == [it.name]
    near.meta["stress"] = True
    assert margin_violations([near]) == []


def test_the_budget_floor_lifts_a_narrow_range(monkeypatch, small):
    """With budget 0.002 the plain rule c = a + budget (b - a) puts the box 0.1-0.5% from
    infeasible; the floor keeps every item at SAFE_MARGIN or more (and the mutant without the
    floor is caught by the gate)."""
    cfg, _ = small
    raw = sets.recipe(cfg.sets()[0], cfg)
    tight = dataclasses.replace(raw, budget=0.002)
    ps = cache.generate(tight)
    assert min(it.margin for it in ps) >= budget.SAFE_MARGIN - 1e-9
    monkeypatch.setattr(budget, "SAFE_MARGIN", 0.0)
    assert margin_violations([cache.generate(tight)])


def test_the_history_gate_and_the_history_rule(small):
    _, ps = small
    it = next(it for it in ps if it.history)
    h = it.history[-1]
    c = 0.9 * margin.least_scale(h)
    bad = CoopQP(h.jacobians, h.v_d, tuple(c * lo for lo in h.lower),
                 tuple(c * hi for hi in h.upper))
    mutant = ProblemSet(ps.scenario, ps.period_s,
                        [dataclasses.replace(it, history=(*it.history[:-1], bad))], {})
    assert history_violations([ps]) == [] and history_violations([mutant]) == [it.name]
    assert budget.feasible_history([it.history[0], bad]) == ()  # cut at the infeasible end
    assert budget.feasible_history([bad, h]) == (h,)


# --- infeasible sets ------------------------------------------------------------------------
def test_an_infeasible_item_is_certified_and_keeps_a_feasible_history(small):
    _, ps = small
    it = next(it for it in ps if it.history)
    bad = budget.infeasible_item(it, 0.1)
    assert not bad.feasible and bad.name.endswith("-inf0.1-" + it.name.rsplit("-", 1)[1])
    assert margin.feasibility_margin(bad.qp) == pytest.approx(-0.1 / 0.9, rel=1e-5)
    sols = solve_modules(bad.qp.jacobians, bad.qp.targets, bad.qp.lower, bad.qp.upper)
    assert any(s.status == "infeasible" for s in sols)
    assert bad.history == it.history and history_violations([ProblemSet("x", 1, [bad])]) == []


# --- the recipe -----------------------------------------------------------------------------
def test_the_recipe_is_frozen_and_names_one_bound_policy():
    r = sets.recipe(plan.SetSpec("random", 2, 6), plan.GridConfig())
    assert (r.bounds, r.budget, r.seeds, r.laps) == ("benchmark", budget.BUDGET, 4, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.count = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="bounds must be one of benchmark, paper"):
        dataclasses.replace(r, bounds="plain")
    fixed = sets.recipe(plan.SetSpec("transport"), plan.GridConfig())
    assert (fixed.k, fixed.laps, fixed.seeds) == (2, budget.FIXED_TEAM_LAPS, 1)
    assert sets.recipe(plan.SetSpec("random", 2, 6, infeasible=True),
                       plan.GridConfig()).infeasible == 0.1
    assert cache.cache_key(r) != cache.cache_key(dataclasses.replace(r, infeasible=0.1))


def test_the_entry_is_looked_up_once_when_a_recipe_is_resolved(monkeypatch):
    calls, cfg = [], plan.GridConfig()
    real = sets.scenarios.entry
    monkeypatch.setattr(sets.scenarios, "entry", lambda name: calls.append(name) or real(name))
    sets.recipe(plan.SetSpec("pandas_tray"), cfg)
    assert calls == ["pandas_tray"]


def test_the_default_grid_holds_infeasible_sets_and_small_grids_none():
    specs = plan.GridConfig().sets()
    assert [s.label for s in specs if s.infeasible] == ["random-k2-m6-infeasible",
                                                        "pandas_tray-infeasible"]
    assert not any(s.infeasible for s in plan.quick_config().sets())
    assert not any(s.infeasible for s in plan.GridConfig(infeasible=0.0).sets())
    with pytest.raises(ValueError, match="infeasible must be a box shrink"):
        plan.GridConfig(infeasible=1.0)


# --- the committed grid ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def grid_sets():
    cfg = plan.GridConfig()
    return [(spec, sets.build_set(spec, cfg)) for spec in cfg.sets()]


def test_the_grid_has_no_unlabelled_item_near_infeasibility(grid_sets):
    psets = [ps for _, ps in grid_sets]
    assert margin_violations(psets) == []
    assert not any(ps.meta["stress"] for ps in psets)  # none is needed


def test_the_grid_primes_warm_mode_on_feasible_qps_only(grid_sets):
    psets = [ps for _, ps in grid_sets]
    assert history_violations(psets) == []
    assert all(isinstance(ps.meta["history_skipped"], int) for ps in psets)


def test_the_grid_holds_at_least_20_certified_infeasible_problems(grid_sets):
    bad = [it for spec, ps in grid_sets if spec.infeasible for it in ps]
    assert len(bad) >= 20 and not any(it.feasible for it in bad)
    assert all(margin.feasibility_margin(it.qp) < 0 for it in bad)
    assert len({it.name for _, ps in grid_sets for it in ps}) == sum(len(ps) for _, ps in
                                                                      grid_sets)


# --- conditioning sets and their analysis -----------------------------------------------------
def test_a_conditioning_set_hits_its_sigma_targets_with_certified_answers():
    from bench.problems import conditioning
    from bench.world.urdf import load_robot

    ps = cache.generate(cache.SetRecipe("conditioning", 1, None, 0, 1, 0.0, "paper",
                                        robot="panda"))
    arm = load_robot("panda")
    families = {it.name.split("-")[5] for it in ps}
    assert families == {"free", "bound4"} and ps.meta["stress"] is True
    for it in ps:
        drop = None if "-free-" in it.name else conditioning.BOUND_JOINT
        sigma = conditioning.sigma_n(arm, it.configurations[0], drop)
        assert min(abs(np.log(sigma / s)) for s in conditioning.SIGMAS) < 1e-6, it.name
        assert int(it.active().sum()) == (drop is not None)
        x = it.solution
        assert np.abs(it.qp.jacobians[0] @ x - it.qp.targets[0]).max() < 1e-8
        assert it.qp.bound_violation(x) <= 1e-12
    kappas = [it.kappa_free for it in ps if "-free-" in it.name]
    assert kappas == sorted(kappas, reverse=True) and kappas[0] > 1e8 > kappas[-1]


def _cond_frame(rates: dict[float, tuple[int, int]]):
    import pandas as pd

    rows = []
    for kappa, (ok, n) in rates.items():
        rows += [{"problem": f"conditioning-k1-m7-n6-panda-free-{len(rows):04d}",
                  "scenario": "conditioning", "solver": "s", "kappa_free": kappa * 2,
                  "margin": 0.3, "success": j < ok, "iterations": 10} for j in range(n)]
    return pd.DataFrame(rows)


def test_the_kappa_where_success_drops_below_90_percent():
    from bench.analysis import conditioning as analysis

    exact = analysis.conditioning_rows(_cond_frame({1e2: (10, 10), 1e4: (9, 10), 1e6: (0, 4)}))
    assert analysis.drop_kappa(exact)["drops_below_90pct_at_kappa"].iloc[0] == 1e6
    near = analysis.conditioning_rows(_cond_frame({1e2: (10, 10), 1e4: (8, 9), 1e6: (0, 4)}))
    assert analysis.drop_kappa(near)["drops_below_90pct_at_kappa"].iloc[0] == 1e4
    table = analysis.success_by_margin_kappa(_cond_frame({1e2: (1, 2)}))
    assert table[["margin_bin", "kappa_bin", "n", "success"]].values.tolist() == \
        [[">=20%", 100.0, 2, 0.5]]
