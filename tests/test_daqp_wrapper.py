"""DAQP's warm start (solvers/daqp_.py): the Model resumes its own working set only from the
answer it gave last, recognised by identity in-process and by value for a copy."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np

import solvers
from solvers.base import WarmStart
from solvers.problem import CoopQP


def _qp(scale: float, seed: int = 0) -> CoopQP:
    rng = np.random.default_rng(seed)
    J = [rng.standard_normal((3, 6)) for _ in range(2)]
    return CoopQP(J, scale * np.array([0.8, -0.5, 0.2]),
                  [-0.4 * np.ones(6)] * 2, [0.4 * np.ones(6)] * 2)


def _resumed(solver, qp: CoopQP, warm) -> bool:
    return solver.prepare(qp, WarmStart.of(warm, qp))[2] is None


def test_the_last_answer_resumes_by_identity_and_a_copy_by_value():
    solver = solvers.make("daqp", "high")
    first = solver.solve(_qp(0.7))
    assert first.found
    assert _resumed(solver, _qp(0.705), first)
    assert _resumed(solver, _qp(0.705), pickle.loads(pickle.dumps(first)))


def test_the_near_miss_another_answer_starts_from_its_active_bounds():
    """A Result that is not the Model's last answer (x moved by 1e-12, or an older answer)
    must not resume the Model's working set."""
    solver = solvers.make("daqp", "high")
    older = solver.solve(_qp(0.5, seed=1))
    first = solver.solve(_qp(0.7))
    moved = dataclasses.replace(first, x=first.x + 1e-12)
    assert not _resumed(solver, _qp(0.705), moved)
    assert not _resumed(solver, _qp(0.705), older)


def test_a_warm_solve_gives_the_cold_answer():
    solver, cold = solvers.make("daqp", "high"), solvers.make("daqp", "high")
    warm = solver.solve(_qp(0.7))
    for scale in (0.705, 0.71, 0.72, 0.6):
        qp = _qp(scale)
        warm = solver.solve(qp, warm)
        np.testing.assert_allclose(warm.x, cold.solve(qp).x, atol=1e-9)
