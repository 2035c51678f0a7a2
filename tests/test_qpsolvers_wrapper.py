"""The qpsolvers paths (solvers/qpsolvers_.py) and the stacked Problem they read
(`CoopQP.stacked`): warnings recorded outside the clock and always released, and a Problem no
solver can change (P = I, q = 0 of eq. 5 read-only, sparse and dense)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers

import solvers
from solvers.base import COLD, Outcome, Solver
from solvers.problem import CoopQP

J = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])


def _qp(v=(0.3, -0.2)) -> CoopQP:
    return CoopQP((J,), np.array(v), (-np.ones(3),), (np.ones(3),))


def _state() -> tuple:
    return list(warnings.filters), warnings.showwarning


def test_a_backend_warning_is_read_for_the_status_and_the_filters_come_back():
    """qpsolvers' "Clarabel.rs terminated with status ..." reaches us only as a warning: it
    must be recorded (in the backend status) and the process's warning state left as it was."""
    solver = solvers.make("qpsolvers:clarabel", "high", max_iter=1)
    solver.solve(_qp())  # first solve: the lazy imports add their own filters
    before = _state()
    res = solver.solve(_qp())
    assert res.status == "max_iter" and not res.found
    assert "terminated with status" in res.extras["backend_status"]
    assert _state() == before


def test_a_raising_call_releases_the_recording(monkeypatch):
    """The call raises after a warning: an error Result, and the warning state restored (the
    near miss, a recording left entered, would keep "always" in the process's filters)."""
    def explode(*args, **kw):
        warnings.warn("about to fail", stacklevel=2)
        raise RuntimeError("backend exploded")

    solver = solvers.make("qpsolvers:daqp", "high")
    before = _state()
    monkeypatch.setattr(qpsolvers, "solve_problem", explode)
    res = solver.solve(_qp())
    assert res.status == "error" and "backend exploded" in res.extras["reason"]
    assert _state() == before


def test_the_timed_call_runs_inside_a_recording_entered_before_it(monkeypatch):
    """`run` holds the qpsolvers call alone: the recording ("always", to a list) is already in
    place when the call starts, and is gone once the Result is made."""
    seen = []
    real = qpsolvers.solve_problem

    def spy(*args, **kw):
        seen.append(warnings.filters[0][0])
        warnings.warn("max iterations reached", stacklevel=2)
        return real(*args, **kw)

    solver = solvers.make("qpsolvers:daqp", "high")
    before = _state()
    job = solver.prepare(_qp(), COLD)
    monkeypatch.setattr(qpsolvers, "solve_problem", spy)
    out = solver.convert(solver.run(job))
    assert seen == ["always"] and "max iterations" in out.extras["backend_status"]
    assert _state() == before


# --- the stacked Problem is read-only ---------------------------------------------------------
class Writer(Solver):
    """A backend double that writes into the stacked Problem it reads, then answers."""

    name = "t-writer"

    def __init__(self, attack) -> None:
        super().__init__("mid")
        self.attack = attack

    def run(self, job):
        qp, _ = job
        self.attack(qp)
        return Outcome("optimal", np.zeros(qp.size), np.zeros(qp.k * qp.n), np.zeros(qp.size))


def _forms(qp: CoopQP) -> list[np.ndarray]:
    sparse, dense = qp.stacked(sparse=True), qp.stacked()
    return [sparse.P.toarray(), sparse.q.copy(), dense.P.copy(), dense.q.copy()]


@pytest.mark.parametrize("attack", [
    lambda qp: qp.stacked(sparse=True).P.data.__setitem__(0, 2.0),
    lambda qp: qp.stacked(sparse=True).P.indices.__setitem__(0, 1),
    lambda qp: qp.stacked(sparse=True).P.indptr.__setitem__(1, 0),
    lambda qp: qp.stacked(sparse=True).q.__setitem__(0, 1.0),
    lambda qp: qp.stacked().P.__setitem__((0, 0), 2.0),
], ids=["sparse P data", "sparse P indices", "sparse P indptr", "sparse q", "dense P"])
def test_a_solver_that_writes_into_the_stacked_problem_is_caught(attack):
    qp = _qp()
    before = _forms(qp)
    res = Writer(attack).solve(qp)
    assert res.status == "error" and "read-only" in res.extras["reason"], res.extras
    for a, b in zip(before, _forms(qp), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(qp.stacked(sparse=True).P.toarray(), np.eye(qp.size))


def test_the_near_miss_reading_the_stacked_problem_is_allowed():
    qp = _qp()
    res = Writer(lambda qp: float(qp.stacked(sparse=True).P.sum())).solve(qp)
    assert res.status == "optimal"
    sol = qpsolvers.solve_problem(qp.stacked(sparse=True), solver="clarabel")
    np.testing.assert_allclose(J @ sol.x, [0.3, -0.2], atol=1e-7)
