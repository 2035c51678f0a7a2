"""The thin API for OSQP, ProxQP and Clarabel (`solvers.team_peers`): the library's own data
written exactly as its wrapper builds it, answers as the exact ones and as the wrapper's, warm
from the team's own history, bad input one ValueError sentence before the library runs."""

from __future__ import annotations

import numpy as np
import pytest

import solvers
from solvers.exact import exact_solve
from solvers.team_peers import ClarabelTeam, OsqpTeam, ProxqpTeam
from tests.test_team_api import MESSAGES, bad, data, path, team_qp

PEERS = [OsqpTeam, ProxqpTeam, ClarabelTeam]


@pytest.mark.parametrize("ms", [(6, 7, 6), (7, 7)])
def test_the_libraries_data_are_their_wrappers(ms):
    """Ax and the right-hand sides as `CoopQP.csc` and the wrappers make them, entry for entry
    (a layout off by one entry fails here before any answer is compared)."""
    qp = team_qp(0.3, ms=ms)
    osqp_team, clarabel_team = OsqpTeam(ms), ClarabelTeam(ms)
    osqp_team.solve(*data(qp))
    clarabel_team.solve(*data(qp))
    assert np.array_equal(osqp_team.Ax, qp.csc((1.0,)).data)
    assert np.array_equal(osqp_team.l, np.concatenate([qp.b, qp.lb]))
    assert np.array_equal(osqp_team.u, np.concatenate([qp.b, qp.ub]))
    assert np.array_equal(clarabel_team.Ax, qp.csc((1.0, -1.0)).data)
    assert np.array_equal(clarabel_team.rhs, np.concatenate([qp.b, qp.ub, -qp.lb]))


@pytest.mark.parametrize("team_class", PEERS)
def test_answers_are_the_exact_ones_along_a_path(team_class):
    qps = path(6, eta=0.45)  # some bounds active
    thin = team_class(qps[0].ms, tol=1e-9)
    for qp in qps:
        x = thin.solve(*data(qp))
        assert thin.status == "optimal"
        assert np.max(np.abs(x - exact_solve(qp).x)) < 1e-6


@pytest.mark.parametrize("name, team_class", [("osqp", OsqpTeam), ("proxsuite", ProxqpTeam),
                                              ("clarabel", ClarabelTeam)])
def test_a_cold_solve_is_the_wrappers(name, team_class):
    """The same settings as the registered wrapper: the same answer from the same start."""
    qp = team_qp(0.7, eta=0.45)
    res = solvers.make(name, "high").solve(qp)
    thin = team_class(qp.ms, tol=1e-9)
    x = thin.solve(*data(qp))
    assert thin.iterations == res.iterations and np.allclose(x, res.x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name, team_class", [("osqp", OsqpTeam), ("proxsuite", ProxqpTeam)])
def test_the_warm_start_is_the_prediction_of_the_teams_own_answers(name, team_class):
    """Warm from 2 a_k - a_{k-1} of the team's own answers: along a path, the wrapper's warm
    sequence (the same start information) step for step; reset forgets it."""
    qps = path(5, eta=0.45)
    thin, wrapper, res = team_class(qps[0].ms, tol=1e-9), solvers.make(name, "high"), None
    assert thin.start() == (None, None)  # cold
    for qp in qps:
        res = wrapper.solve(qp, res)
        x = thin.solve(*data(qp))
        assert thin.iterations == res.iterations and np.allclose(x, res.x, rtol=0, atol=1e-12)
    (x0, y0), (x1, y1) = thin._history
    assert all(np.array_equal(a, b) for a, b in zip(thin.start(), (2 * x1 - x0, 2 * y1 - y0),
                                                     strict=True))
    thin.reset()
    assert thin.start() == (None, None)


def test_osqp_team_warm_takes_fewer_iterations_than_cold():
    qps = path(3, eta=0.45)
    thin, cold = OsqpTeam(qps[0].ms, tol=1e-9), OsqpTeam(qps[0].ms, tol=1e-9)
    for qp in qps:
        thin.solve(*data(qp))
    cold.solve(*data(qps[-1]))
    assert thin.iterations < cold.iterations


@pytest.mark.parametrize("team_class", PEERS)
def test_an_infeasible_team_then_a_cold_start(team_class):
    qp = team_qp(0.0, eta=1e-3)  # v out of reach
    thin = team_class(qp.ms)
    thin.solve(*data(qp))
    assert thin.status == "infeasible" and thin.start() == (None, None)


@pytest.mark.parametrize("team_class", PEERS)
@pytest.mark.parametrize("kind", list(MESSAGES))
def test_bad_input_is_one_sentence_before_the_library_runs(team_class, kind):
    qps = path(3)
    probe = team_class(qps[0].ms)
    with pytest.raises(ValueError, match=MESSAGES[kind]) as err:
        probe.solve(*bad(kind, qps[2]))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")
    assert probe.x is None and probe.status == "error"  # the library was not called
    ref = team_class(qps[0].ms)
    assert np.array_equal(probe.solve(*data(qps[2])), ref.solve(*data(qps[2])))


def test_stacked_input_and_the_buffers_path():
    qp = team_qp(0.2, ms=(7, 7))
    J, lo, hi = np.stack(qp.jacobians), np.stack(qp.lower), np.stack(qp.upper)
    for team_class in PEERS:
        a, b = team_class((7, 7), tol=1e-9), team_class((7, 7), tol=1e-9)
        xa = a.solve(J, qp.v_d, lo, hi).copy()
        b.copy_in(*data(qp))
        assert np.array_equal(xa, b.solve())
