"""The recurrent network of eq. (14): agreement with the exact reference, integrators against
each other, warm starts, duals of eq. (9), infeasibility and options."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import solvers
from bench.measure import metrics
from solvers import _dualnet_kernels as kernels
from solvers import _team_kernels as team_kernels
from solvers.base import Result
from solvers.dualnet import (
    DEFAULT_MAX_ITER,
    STATUS_NAMES,
    DualNet,
    DualNetParallel,
    DualNetRK4,
    default_step,
    euler_numpy,
    extrapolate_numpy,
    g,
    solve_arrays,
)
from solvers.dualnet_python import DualNetNumpy, DualNetODE
from solvers.problem import CoopQP

CLASSES = (DualNet, DualNetParallel, DualNetNumpy, DualNetRK4, DualNetODE)


def reference(qp: CoopQP) -> Result:
    """The exact solver; Clarabel at a tight tolerance if it is not there."""
    try:
        from solvers.exact import exact_solve
    except ImportError:
        import qpsolvers
        sol = qpsolvers.solve_problem(qp.stacked(), solver="clarabel", tol_feas=1e-12,
                                      tol_gap_abs=1e-12, tol_gap_rel=0.0)
        return Result(x=sol.x if sol.found else None, found=bool(sol.found),
                      status="optimal" if sol.found else "infeasible", y=sol.y, z_box=sol.z_box)
    return exact_solve(qp)


def random_qp(seed: int, k: int = 2, ms=(6, 7), n: int = 3, eta: float = 10.0,
              speed: float = 0.2) -> CoopQP:
    """k random arms; a small eta makes bounds active (possibly infeasible: see feasible_qp)."""
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((n, ms[i % len(ms)])) * 0.5 for i in range(k)]
    v = rng.standard_normal(n)
    v *= speed / np.linalg.norm(v)
    return CoopQP(jacs, v, [np.full(J.shape[1], -eta) for J in jacs],
                  [np.full(J.shape[1], eta) for J in jacs])


def active_qps(count: int = 6, **kw) -> list[tuple[CoopQP, Result]]:
    """Feasible problems where the reference has at least one joint at a bound."""
    out = []
    for seed in range(200):
        qp = random_qp(seed, eta=0.12, **kw)
        ref = reference(qp)
        if ref.found and np.any(np.isclose(np.abs(ref.x), 0.12, atol=1e-9)):
            out.append((qp, ref))
        if len(out) == count:
            return out
    raise AssertionError("no feasible problem with active bounds among 200 seeds")


def test_g_is_the_clip_of_eq8():
    x = np.array([-3.0, -0.5, 0.0, 0.7, 2.0])
    lo, hi = np.full(5, -1.0), np.array([1.0, 1.0, 1.0, 0.5, 3.0])
    assert np.array_equal(g(x, lo, hi), [-1.0, -0.5, 0.0, 0.5, 2.0])


@pytest.mark.parametrize("cls", CLASSES)
def test_matches_reference_without_active_bounds(cls):
    for seed in range(4):
        qp = random_qp(seed, k=3, ms=(6, 7, 8))
        ref = reference(qp)
        assert ref.found and np.all(np.abs(ref.x) < 10.0 - 1e-6)
        res = cls("high").solve(qp)
        assert res.found and res.status == "optimal", res.extras
        assert np.max(qp.equality_residuals(res.x)) <= 1e-9
        np.testing.assert_allclose(res.x, ref.x, atol=1e-7)


@pytest.mark.parametrize("cls", CLASSES)
def test_matches_reference_with_active_bounds(cls):
    for qp, ref in active_qps(4):
        res = cls("high").solve(qp)
        assert res.found, res.extras
        assert qp.bound_violation(res.x) == 0.0  # g keeps the output inside by construction
        np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
        np.testing.assert_allclose(res.y, ref.y, atol=1e-4 * (1 + np.max(np.abs(ref.y))))


def test_duals_follow_eq9_and_the_sign_convention():
    qp, _ = active_qps(1)[0]
    res = DualNet("high").solve(qp)
    A = qp.A()
    np.testing.assert_allclose(res.x + A.T @ res.y + res.z_box, 0.0, atol=1e-12)  # eq. (6a)
    at_hi, at_lo = res.x >= qp.ub - 1e-12, res.x <= qp.lb + 1e-12
    assert np.any(at_hi | at_lo)
    assert np.all(res.z_box[at_hi] >= 0) and np.all(res.z_box[at_lo] <= 0)
    assert np.all(res.z_box[~(at_hi | at_lo)] == 0.0)  # eq. (6c): mu = 0 strictly inside


def test_numpy_and_compiled_euler_agree_to_1e12():
    for qp, _ in active_qps(3) + [(random_qp(s), None) for s in range(3)]:
        for J, lo, hi in zip(qp.jacobians, qp.lower, qp.upper, strict=True):
            for max_iter in (7, 50, 400):  # tol -1: exactly max_iter steps, same trajectory
                a_lam, b_lam = np.zeros(qp.n), np.zeros(qp.n)
                a_th, b_th = np.empty(J.shape[1]), np.empty(J.shape[1])
                alpha = default_step(J)
                a = kernels.euler(J, qp.v_d, lo, hi, a_lam, a_th, -1.0, -1.0, alpha, max_iter)
                b = euler_numpy(J, qp.v_d, lo, hi, b_lam, b_th, -1.0, -1.0, alpha, max_iter)
                assert a == b
                np.testing.assert_allclose(a_lam, b_lam, rtol=0, atol=1e-12)
                np.testing.assert_allclose(a_th, b_th, rtol=0, atol=1e-12)
        ra, rb = DualNet("high").solve(qp), DualNetNumpy("high").solve(qp)
        assert ra.iterations == rb.iterations
        np.testing.assert_allclose(ra.x, rb.x, rtol=0, atol=1e-12)


def test_default_step_closed_form_matches_eigvalsh():
    rng = np.random.default_rng(3)
    for n, m in ((3, 6), (3, 3), (2, 5), (6, 7)):
        J = rng.standard_normal((n, m))
        w = np.linalg.eigvalsh(J @ J.T)
        expected = 2.0 / (w[-1] + max(w[0], 0.05 * w[-1]))
        assert default_step(J) == pytest.approx(expected, rel=1e-10)
        assert default_step(J, "rk4") == pytest.approx(2.5 / w[-1], rel=1e-10)


@pytest.mark.parametrize("n", [2, 6])
def test_other_task_dimensions(n):
    qp = random_qp(5, k=2, ms=(n + 1, n + 3), n=n)
    res, ref = DualNet("high").solve(qp), reference(qp)
    assert res.found
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)


@pytest.mark.parametrize("cls", [DualNetRK4, DualNetODE])
def test_rk4_and_ode_reach_the_discrete_networks_fixed_point(cls):
    for qp, _ in active_qps(2):
        euler, other = DualNet("high").solve(qp), cls("high").solve(qp)
        assert other.found
        np.testing.assert_allclose(other.x, euler.x, atol=1e-7)
        np.testing.assert_allclose(other.y, euler.y, atol=1e-5 * (1 + np.max(np.abs(euler.y))))
        # the network time to converge is a property of eq. (14), not of the integrator
        assert other.extras["time_eps"] == pytest.approx(euler.extras["time_eps"], rel=0.3)


def drifting_sequence(steps: int = 20) -> list[CoopQP]:
    """A slowly moving team, like consecutive control periods along a trajectory."""
    base = random_qp(11, eta=0.15)
    rng = np.random.default_rng(4)
    drift = [rng.standard_normal(J.shape) * 2e-3 for J in base.jacobians]
    return [CoopQP([J + s * D for J, D in zip(base.jacobians, drift, strict=True)], base.v_d,
                   base.lower, base.upper) for s in range(steps)]


@pytest.mark.parametrize("mode", ["previous", "extrapolate"])
@pytest.mark.parametrize("cls", CLASSES)
def test_warm_started_sequence_matches_cold_solves(cls, mode):
    solver, warm, saved = cls("high", warm_mode=mode), None, 0
    for qp in drifting_sequence():
        warm_res = solver.solve(qp, warm=warm)
        cold = solver.solve(qp)
        assert warm_res.found and cold.found
        np.testing.assert_allclose(warm_res.x, cold.x, atol=1e-7)
        saved += cold.iterations - warm_res.iterations
        warm = warm_res
    assert saved > 0  # tracking the moving optimum is cheaper than restarting


def test_warm_start_of_the_wrong_shape_is_cold():
    qp = random_qp(2)
    wrong = Result(x=None, found=False, status="error", y=np.ones(qp.k * qp.n + 1))
    nan = Result(x=None, found=False, status="error", y=np.full(qp.k * qp.n, np.nan))
    cold = DualNet("high").solve(qp)
    for warm in (wrong, nan):
        res = DualNet("high").solve(qp, warm=warm)
        assert res.iterations == cold.iterations and np.array_equal(res.x, cold.x)


@pytest.mark.parametrize("cls", CLASSES)
def test_infeasible_is_detected_quickly_without_nan(cls):
    for seed in range(3):
        qp = random_qp(seed, eta=0.05, speed=2.0)
        assert not reference(qp).found
        res = cls("high").solve(qp)
        assert not res.found and res.status == "infeasible" and res.x is None
        assert res.iterations < 2000 and res.solve_time < 2.0
        assert np.all(np.isfinite(res.extras["module_time_eps"]))


def test_one_infeasible_arm_makes_the_team_infeasible():
    qp = random_qp(1, k=2, eta=10.0)
    tight = CoopQP(qp.jacobians, qp.v_d, (qp.lower[0], np.full(qp.ms[1], -1e-3)),
                   (qp.upper[0], np.full(qp.ms[1], 1e-3)))
    res = DualNet("high").solve(tight)
    assert res.status == "infeasible"
    assert res.extras["module_status"] == ["optimal", "infeasible"]


def test_budget_runs_out_as_max_iter():
    qp = random_qp(3)
    for opts in ({"max_iter": 3}, {"budget_time_eps": 1.0}):
        res = DualNet("high", **opts).solve(qp)
        assert res.status == "max_iter" and not res.found
        assert np.all(np.isfinite(res.x))
    res = DualNet("high", budget_time_eps=5.0).solve(qp)
    assert res.extras["time_eps"] <= 5.0
    ode = DualNetODE("high", budget_time_eps=0.5).solve(qp)
    assert ode.status == "max_iter" and ode.extras["time_eps"] == pytest.approx(0.5)


def test_tol_and_step_options():
    qp = random_qp(6)
    loose = DualNet("high", tol=1e-4).solve(qp)
    assert loose.found and 1e-9 < np.max(qp.equality_residuals(loose.x)) <= 1e-4
    small = DualNet("high", step=0.1 * default_step(qp.jacobians[0])).solve(qp)
    assert small.found and small.iterations > DualNet("high").solve(qp).iterations
    diverging = DualNet("high", step=10.0, max_iter=200).solve(qp)  # beyond 2/|J|^2
    assert not diverging.found and diverging.status in ("max_iter", "infeasible")


def test_timings_per_module():
    qp = random_qp(7, k=3, ms=(6, 7, 8))
    res = DualNet("mid", eps=1e-3).solve(qp)
    assert len(res.extras["module_times"]) == 3
    assert res.extras["latency"] == max(res.extras["module_times"]) <= res.solve_time
    assert res.extras["time_s"] == pytest.approx(res.extras["time_eps"] * 1e-3)
    assert res.iterations == max(res.extras["module_iterations"])


def test_fast_path_matches_solver():
    qp = random_qp(8, k=1)
    res = DualNet("high").solve(qp)
    run = solve_arrays(qp.jacobians[0], qp.v_d, qp.lower[0], qp.upper[0], tol=1e-9)
    assert run.status == "optimal" and run.iterations == res.iterations
    np.testing.assert_array_equal(run.theta, res.x)
    again = solve_arrays(qp.jacobians[0], qp.v_d, qp.lower[0], qp.upper[0], lam0=run.lam)
    assert again.iterations == 0


def _same_result(a: Result, b: Result) -> None:
    assert (a.status, a.found, a.iterations) == (b.status, b.found, b.iterations)
    for part in ("x", "y", "z_box"):
        np.testing.assert_array_equal(getattr(a, part), getattr(b, part))
    assert a.extras.keys() == b.extras.keys()
    for key, value in a.extras.items():
        if key not in ("module_times", "latency"):  # measured wall times
            np.testing.assert_array_equal(value, b.extras[key], err_msg=key)
    assert (a.previous is None) == (b.previous is None)
    for mine, theirs in zip(a.previous or (), b.previous or (), strict=True):
        np.testing.assert_array_equal(mine, theirs)
    assert a.runtime > 0 and a.prepare_time >= 0


@pytest.mark.parametrize("cls, opts", [(DualNet, {}), (DualNetParallel, {}), (DualNetRK4, {}),
                                       (DualNet, {"cold_start": "least-norm"}),
                                       (DualNet, {"cold_start": "least-norm",
                                                  "warm_mode": "previous"})])
def test_the_short_path_is_the_template_exactly(cls, opts):
    """DualNet.solve's short path (a shape with its workspace) answers as Solver.solve does:
    along a warm sequence (resuming from its own last answer, or writing the start: after a
    cold start, after a solve without the prediction, from an older answer, from a copy of the
    last one), from a warm start of the wrong size, and on the answers that are not "optimal"
    (infeasible, max_iter), which it hands to the template's rules."""
    from solvers.base import Solver

    short, template = cls("high", **opts), cls("high", **opts)
    wrong = Result(x=None, found=False, status="error", y=np.ones(7))
    infeasible = random_qp(0, eta=0.05, speed=2.0)
    warm_a = warm_b = None
    answers: list[tuple[Result, Result]] = []
    resumed = 0
    for i, qp in enumerate(drifting_sequence()):
        resumed += short._resume is not None and short._resume[0] is warm_a
        a, b = short.solve(qp, warm_a), Solver.solve(template, qp, warm_b)
        _same_result(a, b)
        answers.append((a, b))
        warm_a, warm_b = (a, b)
        if i == 2:
            warm_a = warm_b = wrong
        elif i == 4:  # an older answer than the last
            warm_a, warm_b = answers[-3]
        elif i == 5:  # the last answer by value, not the same object
            warm_a = pickle.loads(pickle.dumps(a))
    assert resumed >= 12  # the steady state: the start already in the workspace
    _same_result(short.solve(infeasible), Solver.solve(template, infeasible))
    assert short.solve(infeasible).extras["reason"].startswith("v_d is out of reach")
    budget, budget_t = cls("high", max_iter=2), cls("high", max_iter=2)
    qp = random_qp(3)
    for _ in range(2):  # the second solve takes the short path
        _same_result(budget.solve(qp), Solver.solve(budget_t, qp))
    assert budget.solve(qp).status == "max_iter"


def test_the_short_path_resumes_only_on_the_team_that_gave_the_answer():
    """A warm Result from another team shape (the last answer of the solver, of the wrong size
    here) starts the team cold, as the template does, not from the team's own old state."""
    from solvers.base import Solver

    short, template = DualNet("high"), DualNet("high")
    two, three = drifting_sequence(3), [random_qp(5, k=3, ms=(6, 7, 8)) for _ in range(2)]
    for solver in (short, template):
        solver.solve(three[0])  # the 3-arm team's workspace
    a = b = None
    for qp in two:
        a, b = short.solve(qp, a), Solver.solve(template, qp, b)
    _same_result(short.solve(three[1], a), Solver.solve(template, three[1], b))


def test_a_new_shapes_workspace_is_set_up_inside_the_timed_run():
    """Cold mode times every peer's construction: the network's workspace is made in `run`."""
    from solvers.base import COLD

    net, qp = DualNet("mid"), random_qp(3, k=2)
    job = net.prepare(qp, COLD)
    assert job[0] is None and not net._teams  # prepare leaves the set-up to run
    made = net.run(job)
    assert net.prepare(qp, COLD)[0] is made  # found again: made once per shape
    assert made.status == "optimal"


@pytest.mark.parametrize("opts", [{"stepp": 1.0}, {"step": -1.0}, {"max_iter": 0},
                                  {"eps": float("nan")}, {"tol": "tight"}])
def test_bad_options_are_clear_errors(opts):
    with pytest.raises(ValueError, match="dualnet"):
        DualNet("mid", **opts)


def test_bad_ode_method():
    with pytest.raises(ValueError, match="RK45|choose one of"):
        DualNetODE("mid", method="RK45")


def test_registered_names():
    import solvers
    names = solvers.available()
    for name in ("dualnet", "dualnet-numpy", "dualnet-rk4", "dualnet-ode"):
        assert name in names
    assert isinstance(solvers.make("dualnet-rk4", "low"), DualNetRK4)


@pytest.mark.parametrize("name", ["dualnet", "dualnet-numpy", "dualnet-rk4", "dualnet-ode"])
def test_found_means_the_duality_gap_is_within_the_preset(name):
    # |lambda| ~ 16 (sigma_min(J) = 0.05) and k = 3: |r|_inf <= tol alone leaves a gap
    # |sum_i lambda_i^T r_i| of ~5e-5 > 1e-6; the rule |lambda_i^T r_i| <= tol / k bounds it
    J = np.array([[1.0, 0.0, 0.3], [0.0, 0.05, 0.0]])
    lo, hi = -np.ones(3), np.ones(3)
    qp = CoopQP((J, J.copy(), J.copy()), np.array([0.5, 0.04]), (lo,) * 3, (hi,) * 3)
    res = solvers.make(name, "mid").solve(qp)
    assert res.found
    m = metrics.evaluate(qp, res, None, "mid")
    assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 1e-6
    gap = abs(sum(lam @ (Ji @ x - qp.v_d) for lam, Ji, x in
                  zip(np.split(res.y, 3), qp.jacobians, qp.split(res.x), strict=True)))
    assert m.duality_gap == pytest.approx(gap, rel=1e-6)  # the identity of the docstring


def run_sequence(solver: DualNet, qps: list[CoopQP]) -> list[Result]:
    out, warm = [], None
    for qp in qps:
        warm = solver.solve(qp, warm=warm)
        out.append(warm)
    return out


def test_extrapolation_saves_steps_on_a_smooth_path():
    # the team drifts linearly: 2 lambda_k - lambda_{k-1} is near the next optimum
    seq = drifting_sequence()
    prev = run_sequence(DualNet("high", warm_mode="previous"), seq)
    extra = run_sequence(DualNet("high", warm_mode="extrapolate"), seq)
    assert DualNet("high").warm_mode == "extrapolate"  # the default
    assert prev[0].previous is None and extra[0].previous is None  # cold starts
    np.testing.assert_array_equal(extra[2].previous[1], extra[1].y)  # WarmStart.y_prev
    assert sum(r.iterations for r in extra[2:]) < sum(r.iterations for r in prev[2:])
    for a, b in zip(prev, extra, strict=True):
        np.testing.assert_allclose(a.x, b.x, atol=1e-7)


def test_numpy_and_compiled_extrapolation_agree_to_1e12():
    seq = drifting_sequence(8)
    for a, b in zip(run_sequence(DualNet("high"), seq), run_sequence(DualNetNumpy("high"), seq),
                    strict=True):
        assert a.iterations == b.iterations
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-12)
    qp = seq[3]
    for J, lo, hi in zip(qp.jacobians, qp.lower, qp.upper, strict=True):
        rng = np.random.default_rng(J.shape[1])
        for _ in range(5):  # both branches of the guard, same trajectory afterwards
            lam, prev = rng.standard_normal(3), rng.standard_normal(3)
            a_lam, a_prev, b_lam, b_prev = lam.copy(), prev.copy(), lam.copy(), prev.copy()
            a_th, b_th = np.empty(J.shape[1]), np.empty(J.shape[1])
            alpha = default_step(J)
            a = kernels.euler_extrapolated(J, qp.v_d, lo, hi, a_lam, a_prev, a_th, -1.0, -1.0,
                                           alpha, 30)
            extrapolate_numpy(J, qp.v_d, lo, hi, b_lam, b_prev)
            b = euler_numpy(J, qp.v_d, lo, hi, b_lam, b_th, -1.0, -1.0, alpha, 30)
            assert a == b
            np.testing.assert_array_equal(a_prev, lam)
            np.testing.assert_allclose(a_lam, b_lam, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", [DualNet, DualNetNumpy])
def test_guard_keeps_the_plain_start_after_a_corner(cls):
    # v_d turns by 90 degrees at period 2 (a corner of the square): at period 3 the prediction
    # 2 lambda_2 - lambda_1 overshoots by the jump, the plain lambda_2 is already the optimum
    base = random_qp(11, eta=0.15)
    turned = CoopQP(base.jacobians, np.roll(base.v_d, 1), base.lower, base.upper)
    seq = [base, base, turned, turned]
    extra = run_sequence(cls("high", warm_mode="extrapolate"), seq)
    prev = run_sequence(cls("high", warm_mode="previous"), seq)
    lam2, lam1 = np.split(extra[2].y, 2), np.split(extra[1].y, 2)
    for i, (J, lo, hi) in enumerate(zip(base.jacobians, base.lower, base.upper, strict=True)):
        guess = 2 * lam2[i] - lam1[i]
        bad = np.max(np.abs(J @ g(-J.T @ guess, lo, hi) - turned.v_d))
        assert bad > 1e-3  # without the guard the run would start far off
        start, before = lam2[i].copy(), lam1[i].copy()
        assert not kernels.extrapolate(J, turned.v_d, lo, hi, start, before, np.empty(J.shape[1]))
        np.testing.assert_array_equal(start, lam2[i])
    assert extra[3].iterations == prev[3].iterations == 0  # same start: already converged
    cold = cls("high").solve(turned)
    np.testing.assert_allclose(extra[3].x, cold.x, atol=1e-7)


def test_bad_warm_mode_is_a_clear_error():
    with pytest.raises(ValueError, match="warm_mode must be one of 'extrapolate', 'previous'"):
        DualNet("mid", warm_mode="linear")


def test_packed_kernel_is_the_unpacked_one():
    seq = drifting_sequence(6)
    J0 = seq[0].jacobians[0]
    S = np.zeros(6 + J0.shape[1])
    lam, prev, theta = np.zeros(3), np.zeros(3), np.empty(J0.shape[1])
    for s, qp in enumerate(seq):
        J, lo, hi = qp.jacobians[0], qp.lower[0], qp.upper[0]
        P = np.zeros((6, J.shape[1]))
        P[:3], P[3], P[4], P[5, :3] = J, lo, hi, qp.v_d
        predict = s > 1
        a = kernels.euler_packed(P, S, 1e-9, 1e-9, 10**6, predict)
        if predict:
            b = kernels.euler_extrapolated(J, qp.v_d, lo, hi, lam, prev, theta, 1e-9, 1e-9,
                                           0.0, 10**6)
        else:
            prev[:] = lam
            b = kernels.euler(J, qp.v_d, lo, hi, lam, theta, 1e-9, 1e-9, 0.0, 10**6)
        assert a == b[:2] and a[1] == kernels.OPTIMAL
        np.testing.assert_array_equal(S[:3], lam)
        np.testing.assert_array_equal(S[6:], theta)
        if not predict:
            S[3:6] = prev  # the caller keeps lambda_{k-1} when it does not predict


def test_fused_and_chunked_extrapolation_agree():
    # without a limit each module is one fused call; with one, chunks with a look at the clock
    seq = drifting_sequence(6)
    limited = DualNet("high")
    limited.time_limit_s = 60.0
    for a, b in zip(run_sequence(DualNet("high"), seq), run_sequence(limited, seq),
                    strict=True):
        assert a.iterations == b.iterations
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.y, b.y)


def test_chunks_under_a_time_limit_keep_the_trajectory():
    # a step 1/2500 of the default: > 2 chunks of steps, each followed by a look at the clock
    qp = random_qp(9, k=2)
    step = default_step(qp.jacobians[0]) / 2500
    free = DualNet("high", step=step, max_iter=10**6)
    limited = DualNet("high", step=step, max_iter=10**6)
    limited.time_limit_s = 60.0
    a, b = free.solve(qp), limited.solve(qp)
    assert a.found and a.iterations > 2 * team_kernels.CHUNK
    assert a.iterations == b.iterations
    np.testing.assert_array_equal(a.x, b.x)


def mixed_team(seed: int, n: int, per_arm: bool = True) -> CoopQP:
    """Arms of different m (the team arrays are padded) with their own targets v_i, each
    bound at 0.9 of the largest joint speed of the arm's min-norm answer (bounds active)."""
    ms = (n + 1, 2 * n + 1, n + 3, 9)
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((n, m)) * 0.5 for m in ms]
    v = rng.standard_normal((len(ms), n)) * 0.1 if per_arm else rng.standard_normal(n) * 0.1
    targets = v if per_arm else [v] * len(ms)
    eta = [0.9 * np.max(np.abs(np.linalg.pinv(J) @ vi)) for J, vi in zip(jacs, targets,
                                                                          strict=True)]
    return CoopQP(jacs, v, [np.full(m, -e) for m, e in zip(ms, eta, strict=True)],
                  [np.full(m, e) for m, e in zip(ms, eta, strict=True)])


#: Seeds of `mixed_team` that are feasible (the others certify an arm infeasible).
FEASIBLE = {3: (1, 2, 3), 6: (2,)}


def numpy_modules(qp: CoopQP, lam0: np.ndarray, max_iter: int, tol: float):
    """Each module by the numpy reference alone: (x, lambda, mu, iterations, codes)."""
    xs, lams, mus, its, codes = [], [], [], [], []
    for J, v, lo, hi, l0 in zip(qp.jacobians, qp.targets, qp.lower, qp.upper,
                                np.split(lam0, qp.k), strict=True):
        lam, theta = l0.copy(), np.empty(J.shape[1])
        it, code, _ = euler_numpy(J, v, lo, hi, lam, theta, tol, tol / qp.k, 0.0, max_iter)
        s = -(J.T @ lam)
        xs.append(theta), lams.append(lam), mus.append(s - g(s, lo, hi))
        its.append(it), codes.append(code)
    return np.concatenate(xs), np.concatenate(lams), np.concatenate(mus), its, codes


@pytest.mark.parametrize("n", [3, 6])
@pytest.mark.parametrize("max_iter", [5, 77, DEFAULT_MAX_ITER])
def test_team_kernel_is_the_numpy_reference_module_by_module(n, max_iter):
    qp = mixed_team(FEASIBLE[n][-1], n)
    assert len(set(qp.ms)) > 1 and not qp.shared_task
    lam0 = np.random.default_rng(1).standard_normal(qp.k * n) * 0.1
    warm = Result(x=np.zeros(qp.size), found=True, status="optimal", y=lam0)
    res = DualNet("high", max_iter=max_iter, warm_mode="previous").solve(qp, warm)
    x, lam, mu, its, codes = numpy_modules(qp, lam0, max_iter, 1e-9)
    assert list(res.extras["module_iterations"]) == its
    assert res.extras["module_status"] == [STATUS_NAMES[c] for c in codes]
    np.testing.assert_allclose(res.x, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.y, lam, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.z_box, mu, rtol=0, atol=1e-12)
    if max_iter == DEFAULT_MAX_ITER:
        assert res.found and np.max(qp.equality_residuals(res.x)) <= 1e-9  # v_i per arm
        np.testing.assert_allclose(res.x, reference(qp).x, atol=1e-6)


@pytest.mark.parametrize("n", [3, 6])
def test_parallel_team_is_the_serial_team_exactly(n):
    qp = CoopQP(*(lambda t: (t.jacobians * 4, np.tile(t.targets, (4, 1)), t.lower * 4,
                             t.upper * 4))(mixed_team(2, n)))
    serial, parallel = DualNet("high"), DualNetParallel("high", threads=2)
    warm_s = warm_p = None
    for _ in range(3):  # cold, previous, extrapolated
        a, b = serial.solve(qp, warm_s), parallel.solve(qp, warm_p)
        for field in ("x", "y", "z_box"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert a.status == b.status and a.iterations == b.iterations
        np.testing.assert_array_equal(a.extras["module_iterations"],
                                      b.extras["module_iterations"])
        warm_s, warm_p = a, b


def stopping_rule_holds(qp: CoopQP, res: Result, tol: float) -> bool:
    """Every module: |r_i|_inf <= tol and |lambda_i^T r_i| <= tol / k (module docstring)."""
    for J, v, x, lam in zip(qp.jacobians, qp.targets, qp.split(res.x), np.split(res.y, qp.k),
                            strict=True):
        r = J @ x - v
        if np.max(np.abs(r)) > tol or abs(lam @ r) > tol / qp.k:
            return False
    return True


@pytest.mark.parametrize("cls", [DualNet, DualNetParallel, DualNetNumpy])
def test_each_module_stops_by_the_rule_and_an_early_stop_fails_it(cls):
    qps = [mixed_team(seed, 3) for seed in FEASIBLE[3]]
    for qp in qps:
        res = cls("high").solve(qp)
        assert res.found and stopping_rule_holds(qp, res, 1e-9)
        assert np.any(np.isclose(np.abs(res.x), qp.ub))  # bounds active
    # near miss: a module that stops at 10 tol is caught by the same check
    early = [cls("high", tol=1e-8).solve(qp) for qp in qps]
    assert all(r.found for r in early)
    assert not all(stopping_rule_holds(qp, r, 1e-9) for qp, r in zip(qps, early, strict=True))


@pytest.mark.parametrize("cls", [DualNet, DualNetParallel, DualNetNumpy])
def test_time_limit_stops_the_team(cls):
    qp = random_qp(9, k=3, ms=(6, 7, 8))
    slow = cls("high", step=default_step(qp.jacobians[0]) * 1e-6, max_iter=10**9)
    slow.time_limit_s = 0.02
    res = slow.solve(qp)
    assert res.status == "time_limit" and not res.found and "time limit" in res.extras["reason"]
    assert "time_limit" in res.extras["module_status"]
    assert res.x is not None and np.all(np.isfinite(res.x))
    assert 0.02 <= res.runtime < 1.0


@pytest.mark.parametrize("cls", [DualNet, DualNetParallel, DualNetNumpy])
def test_latency_is_measured_per_module(cls):
    qp = random_qp(7, k=3, ms=(6, 7, 8))
    res = cls("high").solve(qp)
    times = np.asarray(res.extras["module_times"])
    assert times.shape == (3,) and np.all(times > 0)
    assert res.extras["latency"] == np.max(times) <= res.runtime
    if cls is not DualNetParallel:  # one after another: the modules' times add up
        assert np.sum(times) <= res.runtime
    if cls is not DualNetNumpy:  # the compiled call without its clock: same answer
        off = cls("high", latency=False).solve(qp)
        assert np.isnan(off.extras["latency"]) and np.array_equal(off.x, res.x)


def test_clock_cost_is_small_and_positive():
    cost = team_kernels.clock_cost(np.zeros(2, dtype=np.int64), 1000)
    assert 0 < cost < 1e-5


@pytest.mark.parametrize("opts", [{"threads": 0}, {"threads": 10**6}, {"threads": 1.5},
                                  {"latency": "yes"}])
def test_bad_parallel_options_are_clear_errors(opts):
    with pytest.raises(ValueError, match="dualnet"):
        DualNetParallel("mid", **opts)


def test_network_solvers_say_if_they_run_in_real_time():
    assert DualNet.realtime and DualNetParallel.realtime and DualNetRK4.realtime
    assert not DualNetNumpy.realtime and not DualNetODE.realtime


def test_the_compiled_start_checks_the_warm_parts_as_warm_start_does():
    """lambda_k and lambda_{k-1} reach the kernel through one compiled check: a list or a
    strided y is the same start as the array, a y_prev with NaN or of the wrong size turns
    the prediction off (the "previous" start), exactly."""
    seq = drifting_sequence()
    first, second = run_sequence(DualNet("high"), seq[:2])
    plain = DualNet("high").solve(seq[2], second)
    previous = DualNet("high", warm_mode="previous").solve(seq[2], second)
    assert plain.iterations != previous.iterations  # the prediction matters here
    y = second.y
    strided = np.repeat(y, 2)[::2]
    for y_given, y_prev in ((y.tolist(), first.y), (strided, first.y.tolist())):
        warm = Result(x=second.x, found=True, status="optimal", y=y_given,
                      previous=(first.x, y_prev, None))
        res = DualNet("high").solve(seq[2], warm)
        assert np.array_equal(res.x, plain.x) and res.iterations == plain.iterations
    for bad in (np.full_like(y, np.nan), np.ones(y.size + 1)):
        warm = Result(x=second.x, found=True, status="optimal", y=y, previous=(None, bad, None))
        res = DualNet("high").solve(seq[2], warm)
        assert np.array_equal(res.x, previous.x) and res.iterations == previous.iterations


def test_fresh_solvers_share_the_compiled_team_call():
    """The kernel is read through the class: a fresh solver finds the entry looked up once,
    instead of a new key (a bound method) per instance."""
    from solvers import dualnet

    qp = random_qp(0)
    DualNet("mid").solve(qp)
    before = dict(dualnet._ENTRIES)
    for _ in range(3):
        DualNet("mid").solve(qp)
    assert dualnet._ENTRIES == before and id(DualNet.kernel) in before


# --- the least-norm cold start -------------------------------------------------------------
LEAST_NORM_CLASSES = (DualNet, DualNetParallel, DualNetNumpy, DualNetRK4)


@pytest.mark.parametrize("cls", LEAST_NORM_CLASSES)
def test_least_norm_cold_start_is_the_optimum_when_no_bound_is_active(cls):
    for seed in range(3):
        qp = random_qp(seed, k=3, ms=(6, 7, 8))  # eta = 10: no bound active
        zero, least = cls("high").solve(qp), cls("high", cold_start="least-norm").solve(qp)
        assert zero.found and least.found and zero.iterations > 0
        assert least.iterations == 0
        np.testing.assert_allclose(least.x, reference(qp).x, atol=1e-8)


@pytest.mark.parametrize("cls", LEAST_NORM_CLASSES)
def test_least_norm_cold_start_reaches_the_same_optimum_with_active_bounds(cls):
    for qp, ref in active_qps(3):
        res = cls("high", cold_start="least-norm").solve(qp)
        assert res.found
        np.testing.assert_allclose(res.x, ref.x, atol=1e-6)


def test_least_norm_start_twins_agree_and_refuse_a_nearly_singular_J():
    from solvers.dualnet import least_norm_numpy

    rng = np.random.default_rng(4)
    for n, m in ((3, 7), (6, 7), (2, 5)):
        J, v = rng.standard_normal((n, m)), rng.standard_normal(n)
        compiled, numpy = np.zeros(n), np.zeros(n)
        assert kernels.least_norm_start(J, v, compiled) and least_norm_numpy(J, v, numpy)
        np.testing.assert_allclose(compiled, numpy, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(-J.T @ compiled, np.linalg.pinv(J) @ v, atol=1e-10)
    J = rng.standard_normal((3, 7))
    J[2] = J[0] + 1e-4 * rng.standard_normal(7)  # smallest / largest eigenvalue of J J^T 6e-10
    for start in (kernels.least_norm_start, least_norm_numpy):
        lam = np.full(3, 7.0)
        assert not start(J, np.ones(3), lam) and np.all(lam == 7.0)


def test_least_norm_is_only_the_cold_start():
    """From the same warm Result a solve is the same with either option, bit for bit; cold,
    the least-norm start saves steps."""
    seq = drifting_sequence()
    zero, least = DualNet("high"), DualNet("high", cold_start="least-norm")
    warm = None
    for qp in seq:
        a, b = zero.solve(qp, warm), least.solve(qp, warm)
        if warm is not None:
            assert a.iterations == b.iterations
            np.testing.assert_array_equal(a.x, b.x)
        warm = a
    assert least.solve(seq[0]).iterations < zero.solve(seq[0]).iterations


def test_bad_cold_start_is_a_clear_error():
    with pytest.raises(ValueError, match="cold_start must be one of 'zero', 'least-norm'"):
        DualNet("mid", cold_start="pinv")


def test_status_words_are_the_kernels_codes():
    """One table of status words for the kernels' codes, shared by the solvers and the thin
    API."""
    from solvers import team_api

    assert STATUS_NAMES is team_api.STATUS_NAMES is team_kernels.STATUS_NAMES
    codes = (kernels.OPTIMAL, kernels.INFEASIBLE, kernels.MAX_ITER, team_kernels.TIME_LIMIT)
    assert [STATUS_NAMES[c] for c in codes] == ["optimal", "infeasible", "max_iter",
                                                "time_limit"]
