"""The timing protocol's rules, on doubles and real backends (solvers/base.py: prepare untimed,
run timed, convert and finish untimed; the keep rule, statuses, time limits, warm starts, and
a read-only problem no solver can change)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import two_arm_qp

import solvers
from solvers.base import Solver
from solvers.problem import CoopQP

QP_NAMES = [n for n in solvers.available() if not n.startswith("dualnet")]


# --- the protocol's rules, on doubles --------------------------------------------------------
class Double(Solver):
    """A backend double: `run` returns `outcome(qp)`; `fail` raises in prepare or run."""

    name = "t-double"

    def __init__(self, outcome=None, fail: str = "", delay_s: float = 0.0, **kw) -> None:
        super().__init__("mid")
        self.outcome, self.fail, self.delay_s = outcome, fail, delay_s
        self.seen = None

    def prepare(self, qp, start):
        if self.fail == "prepare":
            raise RuntimeError("prepare exploded")
        self.seen = start
        return qp

    def run(self, qp):
        if self.fail == "run":
            raise RuntimeError("run exploded")
        if self.delay_s:
            import time

            time.sleep(self.delay_s)
        return self.outcome(qp)


def _ok(qp, **kw):
    from solvers.base import Outcome

    return Outcome(kw.pop("status", "optimal"), kw.pop("x", np.zeros(qp.size)),
                   np.zeros(qp.k * qp.n), np.zeros(qp.size), **kw)


@pytest.mark.parametrize("where", ["prepare", "run"])
def test_an_exception_is_an_error_result(where):
    res = Double(_ok, fail=where).solve(two_arm_qp())
    assert res.status == "error" and not res.found and res.x is None
    assert f"{where} exploded" in res.extras["reason"]
    assert (res.runtime >= 0) == (where == "run")


@pytest.mark.parametrize("x, kept", [
    (lambda qp: np.zeros(qp.size), True),  # the near miss: finite and of the right size
    (lambda qp: np.full(qp.size, np.nan), False),
    (lambda qp: np.r_[np.zeros(qp.size - 1), np.inf], False),
    (lambda qp: np.zeros(qp.size - 1), False),
    (lambda qp: np.zeros(qp.size + 1), False),
])
def test_keep_rule_nan_or_wrong_size_x_is_an_error(x, kept):
    res = Double(lambda qp: _ok(qp, x=x(qp))).solve(two_arm_qp())
    assert (res.status == "optimal") is kept and res.found is kept
    assert (res.x is not None) is kept
    if not kept:
        assert "wrong size" in res.extras["reason"]


@pytest.mark.parametrize("status, ours", [("optimal", "optimal"), ("OPTIMAL", "error"),
                                          ("solved", "error"), (3, "error")])
def test_unknown_backend_status_is_an_error(status, ours):
    res = Double(lambda qp: _ok(qp, status=status)).solve(two_arm_qp())
    assert res.status == ours
    if ours == "error":
        assert "unknown backend status" in res.extras["reason"] and res.x is None


@pytest.mark.parametrize("delay_s, limit_s, ours", [(0.02, 0.01, "time_limit"),
                                                    (0.0, 10.0, "max_iter")])
def test_max_iter_past_the_limit_is_time_limit(delay_s, limit_s, ours):
    solver = Double(lambda qp: _ok(qp, status="max_iter"), delay_s=delay_s)
    solver.time_limit_s = limit_s
    res = solver.solve(two_arm_qp())
    assert res.status == ours and not res.found and res.x is not None


def test_optimal_past_the_limit_stays_optimal():
    solver = Double(_ok, delay_s=0.02)
    solver.time_limit_s = 0.01
    assert solver.solve(two_arm_qp()).status == "optimal"


def test_warm_start_history_and_previous_are_carried():
    qp = two_arm_qp()
    solver = Double(lambda qp: _ok(qp, x=np.full(qp.size, float(solver.calls))))
    solver.calls = 1
    first = solver.solve(qp)
    assert solver.seen.cold and first.previous is None
    solver.calls = 3
    second = solver.solve(qp, first)
    start = solver.seen
    assert not start.cold and start.result is first and start.x_prev is None
    np.testing.assert_array_equal(start.extrapolated()[0], first.x)  # one answer: a_k
    np.testing.assert_array_equal(second.previous[0], first.x)
    solver.calls = 7
    solver.solve(qp, second)
    start = solver.seen
    np.testing.assert_array_equal(start.x_prev, first.x)
    np.testing.assert_array_equal(start.extrapolated()[0], 2 * second.x - first.x)  # = 5
    assert np.all(start.extrapolated()[0] == 5.0)


def test_warm_start_of_the_wrong_size_is_dropped():
    qp, other = two_arm_qp(), two_arm_qp(ms=(4, 5, 6))
    solver = Double(_ok)
    warm = solver.solve(other)
    solver.solve(qp, warm)
    assert solver.seen.x is None and solver.seen.y is None and solver.seen.cold


def _snapshot(qp: CoopQP) -> list[np.ndarray]:
    return [a.copy() for a in (*qp.jacobians, qp.v_d, *qp.lower, *qp.upper, qp.A_dense, qp.b)]


@pytest.mark.parametrize("attack", [
    lambda qp: qp.jacobians[0].setflags(write=True),
    lambda qp: qp.A_dense.__setitem__((0, 0), 0.0),
    lambda qp: np.copyto(qp.b, 0.0),
    lambda qp: qp.csc((1.0,)).data.__setitem__(0, 0.0),
    lambda qp: qp.stacked().A.__setitem__((0, 0), 0.0),
])
def test_a_solver_cannot_change_the_qp(attack):
    qp = two_arm_qp()
    before = _snapshot(qp)

    def run(qp):
        attack(qp)
        return _ok(qp)

    res = Double(run).solve(qp)
    reason = res.extras["reason"]
    assert res.status == "error" and res.x is None
    assert any(w in reason for w in ("read-only", "not writeable", "cannot set WRITEABLE")), reason
    for a, b in zip(before, _snapshot(qp), strict=True):
        np.testing.assert_array_equal(a, b)
    assert solvers.make("exact", "high").solve(qp).found  # the next solver sees the real QP


def test_a_harmless_solver_leaves_the_qp_alone():
    """The near miss of the attacks above: reading is allowed and leaves the QP as it was."""
    qp = two_arm_qp()
    before = _snapshot(qp)
    res = Double(lambda qp: _ok(qp, x=np.zeros(qp.size) + qp.A_dense.sum() * 0)).solve(qp)
    assert res.status == "optimal"
    for a, b in zip(before, _snapshot(qp), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", ["osqp", "proxsuite", "proxsuite-modules", "clarabel", "daqp",
                                  "cvxpy"])
def test_the_next_solve_does_not_change_a_returned_result(name):
    solver = solvers.make(name, "high")
    first = solver.solve(two_arm_qp(scale=0.5))
    kept = [None if v is None else v.copy() for v in (first.x, first.y, first.z_box)]
    solver.solve(two_arm_qp(scale=0.9, seed=1))
    for a, b in zip(kept, (first.x, first.y, first.z_box), strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", QP_NAMES)
def test_solving_other_qps_leaves_a_qps_cached_forms_alone(name):
    """A workspace set up on one QP and updated with others must not write (or rebind) into
    the first QP's cached stacked forms: OSQP keeps the matrix it was set up with and rebinds
    its `.data` on every update, so it gets a copy."""
    solver = solvers.make(name, "mid")
    first, others = two_arm_qp(seed=0), [two_arm_qp(seed=s) for s in (1, 2)]
    forms = {box: first.csc(box).toarray() for box in ((), (1.0,), (1.0, -1.0))}
    solver.solve(first)
    for qp in others:
        solver.solve(qp)
    for box, dense in forms.items():
        np.testing.assert_array_equal(first.csc(box).toarray(), dense, err_msg=str(box))
    np.testing.assert_array_equal(first.stacked(sparse=True).A.toarray(), forms[()])
