"""CoopQP (eq. 5): stacking, modules, Remark 1 bounds, and the refusal of bad input."""

import re

import numpy as np
import pytest
import qpsolvers

from bench.world.limits import joint_limited_bounds
from solvers.problem import CoopQP, speed_bounds


def _team(ms=(6, 7), n=3, seed=0):
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((n, m)) for m in ms]
    lower = [np.full(m, -1.0) for m in ms]
    upper = [np.full(m, 1.0) for m in ms]
    return CoopQP(jacs, rng.standard_normal(n) * 0.1, lower, upper)


def test_stacked_problem_is_eq5():
    qp = _team()
    prob = qp.stacked()
    assert prob.P.shape == (13, 13) and np.allclose(prob.P, np.eye(13))
    assert np.allclose(prob.A[:3, :6], qp.jacobians[0]) and np.allclose(prob.A[3:, 6:],
                                                                          qp.jacobians[1])
    assert np.allclose(prob.A[:3, 6:], 0) and np.allclose(prob.A[3:, :6], 0)
    assert np.allclose(prob.b, np.concatenate([qp.v_d, qp.v_d]))
    sparse = qp.stacked(sparse=True)
    assert np.allclose(sparse.A.toarray(), prob.A)


def test_stacked_solution_splits_into_module_solutions():
    qp = _team()
    x = qpsolvers.solve_problem(qp.stacked(sparse=True), solver="clarabel").x
    for module, xi in zip(qp.modules(), qp.split(x), strict=True):
        xm = qpsolvers.solve_problem(module.stacked(sparse=True), solver="clarabel").x
        assert np.allclose(xi, xm, atol=1e-7)  # Remark 2: the problem separates by arm
    assert qp.objective(x) == pytest.approx(0.5 * x @ x)
    assert np.max(qp.equality_residuals(x)) < 1e-7


def test_remark1_tightens_bounds():
    lo, hi = speed_bounds(3, 1.0)
    theta = np.array([0.0, 0.95, -0.99])
    lo2, hi2 = joint_limited_bounds(lo, hi, theta, -np.ones(3), np.ones(3), c0=2.0)
    assert np.allclose(hi2, [1.0, 0.1, 1.0])
    assert np.allclose(lo2, [-1.0, -1.0, -0.02])
    # outside the limits the interval pulls the joint back and stays ordered
    lo3, hi3 = joint_limited_bounds(lo, hi, np.array([1.5, 0, 0]), -np.ones(3), np.ones(3))
    assert lo3[0] <= hi3[0] <= 0


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a.update(jacobians=[]), "k >= 1"),
        (lambda a: a.update(v_d=np.array([0.0, np.nan, 0.0])), "NaN or inf"),
        (lambda a: a.update(v_d=np.zeros(2)), "rows"),
        (lambda a: a.update(jacobians=[np.ones((3, 2))], lower=[-np.ones(2)],
                            upper=[np.ones(2)]), "m = 2 joints < n = 3"),
        (lambda a: a.update(lower=[np.ones(6)], upper=[-np.ones(6)]), "lower[0] > upper[0]"),
        (lambda a: a.update(lower=[-np.ones(5)]), "expected (6,)"),
        (lambda a: a.update(lower=-np.ones(6)), "nothing is broadcast"),
        (lambda a: a.update(upper=[np.ones(6), np.ones(6)]), "k = 1"),
        (lambda a: a.update(jacobians=[np.full((3, 6), np.inf)]), "NaN or inf"),
    ],
)
def test_bad_input_is_a_clear_value_error(mutate, message):
    args = dict(jacobians=[np.ones((3, 6))], v_d=np.zeros(3), lower=[-np.ones(6)],
                upper=[np.ones(6)])
    mutate(args)
    with pytest.raises(ValueError, match=re.escape(message)):
        CoopQP(**args)


def test_arrays_are_read_only_copies():
    J = np.ones((3, 6))
    qp = CoopQP([J], np.zeros(3), [-np.ones(6)], [np.ones(6)])
    J[0, 0] = 5.0
    assert qp.jacobians[0][0, 0] == 1.0
    with pytest.raises(ValueError):
        qp.v_d[0] = 1.0


@pytest.mark.parametrize("box", [(), (1.0,), (1.0, -1.0)])
def test_csc_keeps_a_fixed_pattern(box):
    """Zeros of J stay stored entries: the pattern depends on the shape only, so a workspace
    set up for one QP takes another's values as `.data`."""
    qp = _team(ms=(3, 5))
    sparse_qp = CoopQP([np.where(np.abs(J) < 0.5, 0.0, J) for J in qp.jacobians], qp.v_d,
                       qp.lower, qp.upper)
    A, B = qp.csc(box), sparse_qp.csc(box)
    dense = np.vstack([sparse_qp.A_dense] + [s * np.eye(qp.size) for s in box])
    assert np.array_equal(B.toarray(), dense)
    assert np.array_equal(A.indices, B.indices) and np.array_equal(A.indptr, B.indptr)
    assert A is qp.csc(box)  # computed once


def test_stacked_forms_are_cached_and_read_only():
    qp = _team()
    for arr in (qp.A_dense, qp.b, qp.lb, qp.ub, qp.csc((1.0,)).data, qp.targets, qp.team.J,
                qp.team.data):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr.setflags(write=True)
    assert qp.A_dense is qp.A_dense and qp.stacked() is qp.stacked()


def test_the_teams_packed_data_is_what_the_compiled_call_reads():
    """TeamArrays.data holds J, lower, upper, targets back to back (padded to m_max), and the
    views the compiled call makes of it (`solvers._team_calls.arms`) are those four."""
    from solvers import _team_calls as calls
    from solvers import _team_kernels as team

    qp = _team(ms=(6, 7, 5))
    t = qp.team
    for part in (t.J, t.lower, t.upper, t.targets):
        assert np.shares_memory(part, t.data)
    _, W, _ = team.workspace(qp.ms, qp.n)
    read = calls.arms(t.data, W, qp.n, 7, 0)
    for mine, kernels in zip((t.J, t.lower, t.upper, t.targets), read[:4], strict=True):
        np.testing.assert_array_equal(mine, kernels)
    assert read[4] == t.data.size
    for i, (J, lo, hi) in enumerate(zip(qp.jacobians, qp.lower, qp.upper, strict=True)):
        m = J.shape[1]
        np.testing.assert_array_equal(t.J[i, :, :m], J)
        np.testing.assert_array_equal(t.lower[i, :m], lo)
        np.testing.assert_array_equal(t.upper[i, :m], hi)
        assert not t.J[i, :, m:].any() and not t.lower[i, m:].any() and not t.upper[i, m:].any()
    np.testing.assert_array_equal(t.targets, qp.targets)


def test_per_arm_targets_stack_into_b():
    qp = _team()
    v = np.array([[0.1, 0.2, 0.3], [-0.3, 0.0, 0.5]])
    per_arm = CoopQP(qp.jacobians, v, qp.lower, qp.upper)
    np.testing.assert_array_equal(per_arm.b, v.ravel())
    assert not per_arm.shared_task and _team().shared_task


def test_the_per_problem_cache_builds_once_and_freezes():
    qp, calls = _team(), []

    def build(q):
        calls.append(q)
        return np.concatenate([q.b, q.ub]), np.ones(2)

    first = qp.cached("t-rhs", build)
    assert qp.cached("t-rhs", build) is first and calls == [qp]
    assert all(not arr.flags.writeable for arr in first)
    assert _team().cached("t-rhs", build) is not first and len(calls) == 2  # per QP


def test_no_backend_writes_into_the_problem():
    from pathlib import Path

    import solvers

    folder = Path(solvers.__file__).parent
    writers = [p.name for p in folder.glob("*.py")
               if p.name != "problem.py" and "__dict__" in p.read_text()]
    assert writers == []
