"""proxsuite-batch: one dense ProxQP per arm (Remark 2), solved by one solve_in_parallel call."""

from __future__ import annotations

import numpy as np
import pytest

import solvers
from bench.measure.metrics import evaluate
from bench.problems import agreement
from solvers.base import Result
from solvers.exact import exact_solve
from solvers.problem import CoopQP

NAME = "proxsuite-batch"


def _qp(scale: float = 0.5, seed: int = 0, ms: tuple[int, ...] = (6, 7),
        targets: np.ndarray | None = None) -> CoopQP:
    rng = np.random.default_rng(seed)
    J = [rng.standard_normal((3, m)) for m in ms]
    v = scale * np.array([1.0, -0.5, 0.2]) if targets is None else targets
    return CoopQP(J, v, [-np.ones(m) for m in ms], [np.ones(m) for m in ms])


def test_registered():
    assert NAME in solvers.available()


def test_high_matches_exact_on_the_agreement_set():
    solver = solvers.make(NAME, "high")
    items = agreement.load()
    infeasible = 0
    for item in items:
        res = solver.solve(item.qp)
        if item.solution is None:
            infeasible += 1
            assert not res.found and res.status in ("infeasible", "max_iter"), item.name
            continue
        assert res.found and res.status == "optimal", (item.name, res.status, res.extras)
        assert np.max(np.abs(res.x - item.solution)) <= 1e-6, item.name
        assert len(res.extras["module_status"]) == item.qp.k
    assert infeasible and infeasible < len(items)  # both kinds were checked


def test_team_order_and_duals_on_heterogeneous_arms():
    rng = np.random.default_rng(0)
    ms = (3, 5, 7, 4)
    J = [rng.standard_normal((3, m)) for m in ms]
    # v_i = J_i theta_i for a theta_i inside the bounds: feasible, and some bounds are active
    theta = [rng.choice([-1.0, 1.0], m) * rng.uniform(0.7, 1.0, m) for m in ms]
    qp = CoopQP(J, np.array([j @ t for j, t in zip(J, theta, strict=True)]),
                [-np.ones(m) for m in ms], [np.ones(m) for m in ms])
    res = solvers.make(NAME, "high").solve(qp)
    ref = exact_solve(qp)
    assert res.found and ref.found and np.sum(np.abs(ref.z_box) > 1e-6) >= 2
    assert np.max(np.abs(res.x - ref.x)) <= 1e-6
    # eq. (6a): x + A^T y + z_box = 0 in the team's order
    assert np.max(np.abs(res.x + qp.A_dense.T @ res.y + res.z_box)) <= 1e-6


def test_an_infeasible_arm_is_reported_with_its_module():
    targets = np.tile([0.3, -0.2, 0.1], (3, 1))
    targets[1] *= 100.0  # arm 1's task is far beyond its joint speeds
    res = solvers.make(NAME, "high").solve(_qp(ms=(6, 7, 6), targets=targets))
    assert not res.found and res.status == "infeasible" and res.x is None
    assert res.extras["module_status"] == ["optimal", "infeasible", "optimal"]


@pytest.mark.parametrize("preset", ["mid", "high"])
def test_the_team_meets_the_duality_gap(preset):
    # the team's gap is the sum of the k modules': each module checks eps/k
    eps = solvers.get_preset(preset).eps_abs
    qp = _qp(scale=1.5, seed=2, ms=(6,) * 32)  # feasible, bounds active
    result = solvers.make(NAME, preset).solve(qp)
    assert result.found and evaluate(qp, result, None, preset).duality_gap <= eps
    # the near miss: modules that check eps each leave the team above eps on this QP
    loose = solvers.make(NAME, preset, eps_duality_gap_abs=eps * qp.k).solve(qp)
    assert evaluate(qp, loose, None, preset).duality_gap > eps


def test_warm_start_reaches_the_modules():
    qp = _qp(scale=1.2, seed=1, ms=(7, 7, 7))
    solver = solvers.make(NAME, "high")
    cold = solver.solve(qp)
    good = Result(cold.x, True, "optimal", cold.y, cold.z_box)
    bad = Result(10.0 + cold.x, True, "optimal", -5.0 - cold.y, 3.0 + cold.z_box)
    from_good, from_bad = solver.solve(qp, good), solver.solve(qp, bad)
    assert from_good.found and from_bad.found
    assert np.max(np.abs(from_bad.x - cold.x)) <= 1e-6
    # a start that was ignored would give both the same iterations
    assert sum(from_good.extras["module_iterations"]) < sum(from_bad.extras["module_iterations"])
    again = solver.solve(qp)  # cold after warm: ProxQP's own first guess again
    assert again.iterations == cold.iterations and np.allclose(again.x, cold.x, atol=1e-12)


def test_threads_give_the_same_answer():
    qp = _qp(scale=1.2, seed=5, ms=(7,) * 16)
    one = solvers.make(NAME, "high", threads=1).solve(qp)
    two = solvers.make(NAME, "high", threads=2).solve(qp)
    assert one.found and two.found and np.array_equal(one.x, two.x)
    assert solvers.make(NAME).threads >= 1


@pytest.mark.parametrize("threads", [0, -2, 1.5, True, "2"])
def test_bad_threads_are_refused(threads):
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        solvers.make(NAME, threads=threads)


def test_unknown_option_is_refused():
    with pytest.raises(ValueError, match="unknown proxsuite-batch option"):
        solvers.make(NAME, threadz=2)


def test_one_batch_per_shape_updated_in_place():
    solver = solvers.make(NAME, "high")
    a, b, c = _qp(seed=0), _qp(seed=1), _qp(ms=(5, 6, 7))
    for qp in (a, b, c, a):
        res = solver.solve(qp)
        assert res.found and np.max(np.abs(res.x - exact_solve(qp).x)) <= 1e-6
    assert len(solver._cache) == 2
