"""Metrics on hand-made one- and two-arm QPs whose answers are worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.measure import distance, metrics
from solvers.base import Result
from solvers.problem import CoopQP

# One arm, n = 1, m = 2: J = [1 1], v_d = 1.  min 1/2|x|^2 s.t. x1 + x2 = 1.
# Unbounded optimum x* = (0.5, 0.5); from (6a) x = -J^T lam: lam = -0.5; f* = 0.25.
J = np.array([[1.0, 1.0]])


def qp(upper=(1.0, 1.0), lower=(-1.0, -1.0), v_d=1.0) -> CoopQP:
    return CoopQP((J,), np.array([v_d]), (np.array(lower),), (np.array(upper),))


def answer(x, y=None, z=None, found=True) -> Result:
    as_arr = lambda v: None if v is None else np.array(v, dtype=float)  # noqa: E731
    return Result(x=as_arr(x), found=found, status="optimal" if found else "max_iter",
                  y=as_arr(y), z_box=as_arr(z))


def test_exact_answer_with_duals_has_zero_residuals():
    m = metrics.evaluate(qp(), answer([0.5, 0.5], [-0.5], [0, 0]), np.array([0.5, 0.5]), "high")
    assert m.duals == "solver"
    assert m.primal_residual == m.dual_residual == m.duality_gap == 0.0
    assert m.optimality_gap == 0.0 and m.x_error == 0.0 and m.bound_violation == 0.0
    assert metrics.is_success(True, m, "high")
    assert not metrics.found_disagrees(True, m, "high")


def test_active_upper_bound_recovered_multiplier_has_the_hand_value():
    # upper x1 <= 0.2: x* = (0.2, 0.8), lam = -0.8, mu1 = -x1 - lam = 0.6 > 0 (upper, eq. 6c)
    y, z = metrics.recover_duals(qp(upper=(0.2, 1.0)), np.array([0.2, 0.8]), tol=1e-9)
    np.testing.assert_allclose(y, [-0.8], atol=1e-12)
    np.testing.assert_allclose(z, [0.6, 0.0], atol=1e-12)


def test_missing_duals_are_recovered_and_a_correct_x_passes():
    m = metrics.evaluate(qp(upper=(0.2, 1.0)), answer([0.2, 0.8]), np.array([0.2, 0.8]), "high")
    assert m.duals == "recovered"
    assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 1e-12
    assert metrics.is_success(True, m, "high")


def test_feasible_but_suboptimal_x_fails_on_the_dual_side():
    # x = (0, 1) satisfies J x = v_d and the bounds, but is not stationary (no bound active)
    m = metrics.evaluate(qp(), answer([0.0, 1.0]), np.array([0.5, 0.5]), "low")
    assert m.primal_residual == 0.0
    assert m.dual_residual == pytest.approx(0.5)  # best lam = -0.5 leaves (0.5, -0.5)
    assert m.optimality_gap == pytest.approx(0.25)  # (0.5 - 0.25) / max(1, 0.25)
    assert m.x_error == pytest.approx(0.5)
    assert not metrics.is_success(True, m, "low")
    assert metrics.found_disagrees(True, m, "low")


def test_multiplier_of_the_wrong_sign_is_not_allowed():
    # lower x1 >= 0.2, x = (0.2, 0.8): stationarity needs mu1 = +0.6, but a lower bound only
    # admits mu1 <= 0 (6c), so no dual makes this x optimal (the optimum is (0.5, 0.5)).
    m = metrics.evaluate(qp(lower=(0.2, -1.0)), answer([0.2, 0.8]), np.array([0.5, 0.5]), "low")
    assert m.dual_residual > 0.1


def test_wrong_solver_duals_give_the_qpsolvers_residuals():
    # y off by 0.1: dual residual |x + J^T y| = 0.1, gap |x.x + b y| = |0.5 - 0.6| = 0.1
    m = metrics.evaluate(qp(), answer([0.5, 0.5], [-0.6], [0, 0]), np.array([0.5, 0.5]), "low")
    assert m.dual_residual == pytest.approx(0.1)
    assert m.duality_gap == pytest.approx(0.1)
    assert m.primal_residual == 0.0


def test_bound_violation_and_primal_residual():
    m = metrics.evaluate(qp(upper=(0.2, 1.0)), answer([0.5, 0.5]), np.array([0.2, 0.8]), "low")
    assert m.bound_violation == pytest.approx(0.3)
    assert m.primal_residual == pytest.approx(0.3)
    assert m.x_error == pytest.approx(0.3)


def test_two_arms_stack_and_separate():
    two = CoopQP((J, 2 * J), np.array([1.0]), (np.full(2, -1.0),) * 2, (np.ones(2),) * 2)
    x_star = np.array([0.5, 0.5, 0.25, 0.25])  # arm 2: 2(x1 + x2) = 1; x = -2 lam2: lam2 = -0.125
    m = metrics.evaluate(two, answer(x_star), x_star, "high")
    assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 1e-12
    y, _ = metrics.recover_duals(two, x_star, 1e-9)
    np.testing.assert_allclose(y, [-0.5, -0.125], atol=1e-12)


@pytest.mark.parametrize("x", [None, [0.5], [np.nan, 0.5], [np.inf, 0.0]])
def test_garbage_x_has_no_metrics(x):
    m = metrics.evaluate(qp(), answer(x), np.array([0.5, 0.5]), "low")
    assert m == metrics.NO_ANSWER
    assert not metrics.is_success(True, m, "low")


def test_duals_of_the_wrong_size_are_replaced_by_recovered_ones():
    m = metrics.evaluate(qp(), answer([0.5, 0.5], [1.0, 2.0], [0.0]), np.array([0.5, 0.5]), "high")
    assert m.duals == "recovered" and m.dual_residual <= 1e-12


def test_infeasible_problem_success_means_reported_infeasibility():
    infeasible = qp(v_d=3.0)  # |x_i| <= 1 cannot reach x1 + x2 = 3
    m = metrics.evaluate(infeasible, answer(None, found=False), None, "high")
    assert metrics.is_success(False, m, "high", feasible=False, status="infeasible")
    assert not metrics.found_disagrees(False, m, "high", feasible=False)
    # giving up any other way is a failure: nothing found is not a certificate
    for status in ("error", "time_limit", "max_iter", "optimal"):
        assert not metrics.is_success(False, m, "high", feasible=False, status=status), status
    with pytest.raises(ValueError, match="needs the solver's status"):
        metrics.is_success(False, m, "high", feasible=False)
    claimed = metrics.evaluate(infeasible, answer([1.0, 1.0]), None, "high")
    assert math.isnan(claimed.x_error) and math.isnan(claimed.optimality_gap)
    assert claimed.primal_residual == pytest.approx(1.0)
    assert not metrics.is_success(True, claimed, "high", feasible=False, status="infeasible")
    assert metrics.found_disagrees(True, claimed, "high", feasible=False)


def test_solver_that_gives_up_on_a_good_point_disagrees():
    m = metrics.evaluate(qp(), answer([0.5, 0.5], found=False), np.array([0.5, 0.5]), "mid")
    assert not metrics.is_success(False, m, "mid")
    assert metrics.found_disagrees(False, m, "mid")


def test_shifted_geometric_mean_hand_values():
    # exp(mean(log 10, log 40)) - 10 = sqrt(400) - 10 = 10
    assert metrics.shifted_geometric_mean([0.0, 30.0]) == pytest.approx(10.0)
    assert metrics.shifted_geometric_mean([5.0, 5.0], shift=0.0) == pytest.approx(5.0)
    assert metrics.shifted_geometric_mean([1.0, math.inf]) == math.inf
    with pytest.raises(ValueError, match="NaN"):
        metrics.shifted_geometric_mean([1.0, math.nan])


def test_failed_solve_counts_as_time_limit():
    assert metrics.runtime_sgm([0.0, 1e-6], [True, False], time_limit=30.0) == pytest.approx(10.0)


def test_residuals_are_floored_at_the_tolerance():
    # 1e-15 counts as 1e-9: sqrt(1e-9 * 1e-3) = 1e-6
    assert metrics.residual_gm([1e-15, 1e-3], tol=1e-9) == pytest.approx(1e-6)
    assert metrics.residual_gm([math.inf, 1e3], tol=1e-9, cap=1e3) == pytest.approx(1e3)


def test_x_tolerance_covers_a_point_with_residuals_at_tol():
    # J = [1 1], both joints free: sigma_1 = sqrt(2), base = tol (sqrt 2 + 1/sqrt 2). At x*,
    # y* = -0.5: G = tol (1 + 0.5 + 1) = 2.5 tol; the nearest bound is 0.5 away, so a passing
    # answer's multipliers sum to at most G / 0.5 (the linear-term side of the split)
    tol = 1e-6
    base = tol * (np.sqrt(2) + 1 / np.sqrt(2))
    bound = distance.x_tolerance(qp(), np.array([0.5, 0.5]), tol)
    assert bound == pytest.approx(base + 2.5 * tol / 0.5, rel=1e-6)
    # the exact answer for v_d + tol (equality residual tol, as the network stops) lies inside
    moved = np.array([0.5, 0.5]) + tol / 2
    assert np.max(np.abs(moved - 0.5)) <= bound
    # x1 at its upper bound 0.2 (zeta1 = 0.6, y* = -0.8): only x2 is free, sigma = 1,
    # c_j = 1 + 1/1 = 2, G = 2.8 tol; x2's nearest bound is 0.2 away: slack G / 0.2
    up = qp(upper=(0.2, 1.0))
    x_star = np.array([0.2, 0.8])
    base = tol * (np.sqrt(2) + 1.0)
    G = 2.8 * tol
    assert distance.x_tolerance(up, x_star, tol, x_star) == pytest.approx(base + G / 0.2, rel=1e-6)
    # x1 kept d = 1e-7 short of its bound: that bound moved by d adds c1 d
    inside = x_star - np.array([1e-7, 0.0])
    assert distance.x_tolerance(up, x_star, tol, inside) == pytest.approx(
        base + G / 0.2 + 2e-7, rel=1e-6)
    # far inside (1e-3): the firm multiplier caps d1 at G / (zeta1 - c1 E), E the fixed point
    # E = base + G / 0.2 + c1 G / (0.6 - c1 E): the distance buys no more
    E = distance.x_tolerance(up, x_star, tol, x_star - np.array([1e-3, 0.0]))
    assert (E - base - G / 0.2) * (0.6 - 2 * E) == pytest.approx(2 * G, rel=1e-6)
    assert E < 1e-4


def test_x_tolerance_takes_no_multiplier_from_the_solver():
    # the bound takes no input from the solver (no z_box), so a solver's inflated multipliers
    # cannot buy slack: only x* (harness-recovered duals) and tol count
    import inspect

    assert list(inspect.signature(distance.x_tolerance).parameters) == ["qp", "x_star", "tol",
                                                                        "x"]


def test_a_degenerate_bound_honestly_allows_sqrt_tol():
    # x1 <= 0.5 is exactly where the unbounded optimum (0.5, 0.5) sits: zero multiplier. The
    # answer x = (0.5 - d, 0.5 + d), y = -(0.5 + d), z1 = 2 d has primal and dual residual 0
    # and gap z1 d = 2 d^2: at d = sqrt(tol / 2) it passes at tol, d off the exact x*.
    tol = 1e-9
    degenerate = qp(upper=(0.5, 1.0))
    x_star = np.array([0.5, 0.5])
    d = np.sqrt(tol / 2)
    honest = answer([0.5 - d, 0.5 + d], [-(0.5 + d)], [2 * d, 0.0])
    m = metrics.evaluate(degenerate, honest, x_star, tol_preset(tol))
    assert metrics.max_kkt(m) <= tol * (1 + 1e-9)
    assert distance.x_tolerance(degenerate, x_star, tol, honest.x) >= d
    # a firm multiplier has no such room: x1 <= 0.2 (zeta1 = 0.6), the same distance d fails
    firm = qp(upper=(0.2, 1.0))
    inside = np.array([0.2 - d, 0.8 + d])
    assert distance.x_tolerance(firm, np.array([0.2, 0.8]), tol, inside) < d / 100


def tol_preset(tol: float):
    from solvers.base import Tolerance

    return Tolerance(f"tol{tol:g}", tol)


def test_x_tolerance_is_infinite_for_a_rank_deficient_arm():
    flat = CoopQP((np.array([[1.0, 1.0], [1.0, 1.0]]),), np.array([1.0, 1.0]),
                  (np.full(2, -1.0),), (np.ones(2),))
    assert distance.x_tolerance(flat, np.array([0.5, 0.5]), 1e-6) == math.inf


def test_failures_are_charged_at_the_limit_at_either_shift():
    charged = metrics.charged_runtimes([1e-6, 2e-6, np.nan], [True, False, True], 0.5)
    np.testing.assert_array_equal(charged, [1e-6, 0.5, 0.5])  # unmeasured counts as failed
    # shift 10 us, one of two failed at 1 s: exp(mean(log(11e-6), log(1 + 1e-5))) - 1e-5
    got = metrics.runtime_sgm([1e-6, 1e-6], [True, False], 1.0, shift=metrics.WORK_SHIFT_S)
    assert got == pytest.approx(np.sqrt(11e-6 * (1 + 1e-5)) - 1e-5)
    with pytest.raises(ValueError, match="time_limit"):
        metrics.charged_runtimes([1.0], [True], math.inf)


def test_bootstrap_interval_is_seeded_and_covers_the_statistic():
    rng = np.random.default_rng(1)
    v = rng.lognormal(size=50)
    lo, hi = metrics.bootstrap_interval(v, np.median, seed=3)
    assert (lo, hi) == metrics.bootstrap_interval(v, np.median, seed=3)
    assert lo < np.median(v) < hi
    assert metrics.bootstrap_interval(v, np.median, seed=4) != (lo, hi)
    # a wider level gives a wider interval; a single value gives a point
    lo99, hi99 = metrics.bootstrap_interval(v, np.median, level=0.99, seed=3)
    assert lo99 <= lo and hi99 >= hi
    assert metrics.bootstrap_interval([2.0], np.mean) == (2.0, 2.0)
    assert all(math.isnan(b) for b in metrics.bootstrap_interval([], np.mean))
    with pytest.raises(ValueError, match="level"):
        metrics.bootstrap_interval(v, np.mean, level=95)


def test_sgm_statistic_matches_the_shifted_mean():
    v = np.array([1e-6, 3e-5, 2e-4])
    stat = metrics.sgm_statistic(1e-5)
    assert stat(v[None, :], axis=1)[0] == pytest.approx(metrics.shifted_geometric_mean(v, 1e-5))


def test_max_kkt_is_the_largest_residual():
    m = metrics.Metrics(1e-9, 3e-9, 2e-9, 0.0, 0.0, 0.0, "solver")
    assert metrics.max_kkt(m) == 3e-9


def test_residuals_arm_by_arm_match_qpsolvers_dense_formulas() -> None:
    import qpsolvers
    from conftest import random_qp

    rng = np.random.default_rng(1)
    qp = random_qp(rng, ms=(5, 9, 7))
    x, y, z = rng.normal(size=qp.size), rng.normal(size=qp.k * qp.n), rng.normal(size=qp.size)
    sol = qpsolvers.Solution(qp.stacked())
    sol.found, sol.x, sol.y, sol.z, sol.z_box = True, x, y, np.empty(0), z
    dense = (sol.primal_residual(), sol.dual_residual(), sol.duality_gap())
    assert np.allclose(metrics.kkt_residuals(qp, x, y, z), dense, rtol=1e-12, atol=1e-12)


def test_residuals_of_a_large_team_build_no_stacked_form(monkeypatch) -> None:
    from solvers.problem import CoopQP

    k, m = 1024, 30
    rng = np.random.default_rng(0)
    qp = CoopQP([rng.normal(size=(3, m)) for _ in range(k)], rng.normal(size=3),
                [-np.ones(m)] * k, [np.ones(m)] * k)
    for name in ("stacked", "csc"):
        monkeypatch.setattr(CoopQP, name, lambda *a, **kw: pytest.fail("built a stacked form"))
    x = np.zeros(qp.size)
    primal, dual, gap = metrics.kkt_residuals(qp, x, np.zeros(3 * k), np.zeros(qp.size))
    assert primal == pytest.approx(float(np.max(np.abs(qp.targets))))
    assert dual == 0.0 and gap == 0.0


def test_one_success_rule_for_rows_and_columns() -> None:
    found = np.array([True, True, True, False, False, True])
    status = np.array(["optimal", "max_iter", "optimal", "infeasible", "error", "optimal"])
    res = np.array([1e-10, 1e-10, 1e-10, np.nan, np.nan, 1e-10])
    bound = np.array([0.0, 0.0, 2e-9, np.nan, np.nan, 0.0])
    feasible = np.array([True, True, True, False, False, False])
    mask = metrics.success_rule(found, status, res, res, res, bound, feasible, 1e-9)
    assert mask.tolist() == [True, False, False, True, False, False]
    rows = [metrics.success_rule(*(a[i] for a in (found, status, res, res, res, bound,
                                                    feasible)), 1e-9) for i in range(6)]
    assert rows == mask.tolist() and all(isinstance(r, bool) for r in rows)
