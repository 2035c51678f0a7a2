"""Solution agreement of every registered QP solver with the exact reference (issue 3).

Problems: random teams built here (several k, m and n; heterogeneous m; bounds inactive,
active, and infeasible v_d) and, once it is committed, the fixed `agreement_set()` of
bench/generator.py. The network solvers ("dualnet*") are tested to their own tolerance in
their own tests; "exact" is the reference; "pinv" is checked for what it claims.

- `high`: found, and |x - x*|_inf <= 1e-6.
- `low`/`mid`: found; primal, dual residual and duality gap (qpsolvers' definitions) within
  10 eps (backends test their own, scaled residuals); |x - x*|_inf within 10 times what those
  residuals allow given the conditioning of the free columns (`metrics.x_tolerance`).
- infeasible problems: found False, no exception.
- warm-started sequences give the same solutions as cold solves.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import solvers
from bench.metrics import evaluate, x_tolerance
from bench.problem import CoopQP
from solvers.exact import exact_solve

SKIP = ("exact", "pinv")
QP_SOLVERS = [n for n in solvers.available() if n not in SKIP and not n.startswith("dualnet")]
SHAPES = (((7,), 3), ((6, 6), 3), ((6, 7, 8), 3), ((3, 5, 7, 9), 3), ((4, 4), 2), ((6,) * 3, 3))
SCALES = (0.3, 0.8, 1.2, 2.0, 30.0)  # |v_d| / typical reach: inactive, active, infeasible


def random_qp(rng: np.random.Generator, ms: tuple[int, ...], n: int, scale: float) -> CoopQP:
    """A random team QP (5): Gaussian J_i, |v_d| = scale, asymmetric-free random bounds."""
    J = [rng.standard_normal((n, m)) for m in ms]
    v = rng.standard_normal(n)
    eta = [rng.uniform(0.5, 1.5, m) for m in ms]
    return CoopQP(J, v * scale / np.linalg.norm(v), [-e for e in eta], eta)


def _random_set() -> list[tuple[CoopQP, np.ndarray | None]]:
    rng = np.random.default_rng(7)
    qps = [random_qp(rng, ms, n, s) for ms, n in SHAPES for s in SCALES]
    return [(qp, exact_solve(qp).x) for qp in qps]


def _agreement_set() -> list[tuple[CoopQP, np.ndarray | None]]:
    generator = pytest.importorskip("bench.generator")
    if not hasattr(generator, "agreement_set"):
        pytest.skip("bench.generator has no agreement_set() yet")
    try:
        items = generator.agreement_set()
    except FileNotFoundError as exc:
        pytest.skip(f"agreement set not committed yet: {exc}")
    return [(item.qp, item.solution) for item in items]


@pytest.fixture(scope="module", params=["random", "agreement"])
def problem_set(request) -> list[tuple[CoopQP, np.ndarray | None]]:
    return _random_set() if request.param == "random" else _agreement_set()


def test_set_covers_the_cases(problem_set):
    """The set has infeasible problems, active bounds and several k, m, n."""
    feasible = [(qp, x) for qp, x in problem_set if x is not None]
    assert len(feasible) < len(problem_set)
    active = [np.any(np.isclose(np.abs(x), np.abs(qp.ub))) for qp, x in feasible]
    assert any(active) and not all(active)
    assert len({qp.k for qp, _ in problem_set}) >= 3
    assert any(len(set(qp.ms)) > 1 for qp, _ in problem_set)


def _solve_all(name: str, preset: str, problem_set):
    solver = solvers.make(name, preset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # backends warn on every infeasible problem
        return [solver.solve(qp) for qp, _ in problem_set]


@pytest.mark.parametrize("name", QP_SOLVERS)
def test_high_matches_exact(name, problem_set):
    results = _solve_all(name, "high", problem_set)
    for i, ((_qp, x_star), res) in enumerate(zip(problem_set, results, strict=True)):
        if x_star is None:
            assert not res.found, f"{name} claims a solution of infeasible problem {i}"
            continue
        assert res.found and res.status == "optimal", (i, res.status, res.extras)
        assert np.max(np.abs(res.x - x_star)) <= 1e-6, i


@pytest.mark.parametrize("preset", ["low", "mid"])
@pytest.mark.parametrize("name", QP_SOLVERS)
def test_low_mid_keep_the_preset_promise(name, preset, problem_set):
    tol = solvers.get_preset(preset).eps_abs
    results = _solve_all(name, preset, problem_set)
    for i, ((qp, x_star), res) in enumerate(zip(problem_set, results, strict=True)):
        if x_star is None:
            assert not res.found, i
            continue
        assert res.found, (i, res.status, res.extras)
        m = evaluate(qp, res, x_star, preset)
        assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 10 * tol, (i, m)
        assert m.x_error <= 10 * x_tolerance(qp, x_star, tol), (i, m)


def test_pinv_is_right_only_where_no_bound_is_active(problem_set):
    solver = solvers.make("pinv", "high")
    for qp, x_star in problem_set:
        res = solver.solve(qp)
        assert res.x is not None and qp.bound_violation(res.x) == 0.0
        if not res.extras["clipped"]:
            assert res.found
            if x_star is not None:
                assert np.max(np.abs(res.x - x_star)) <= 1e-9
        residual = float(np.max(qp.equality_residuals(res.x)))
        assert res.found == (residual <= 1e-9)
        if x_star is None:
            assert not res.found


def _trajectory(k: int = 3, m: int = 7, steps: int = 12) -> list[CoopQP]:
    """Slowly varying QPs, as a controller sees them at 1 kHz, some with active bounds."""
    rng = np.random.default_rng(3)
    J0 = [rng.standard_normal((3, m)) for _ in range(k)]
    dJ = [0.02 * rng.standard_normal((3, m)) for _ in range(k)]
    qps = []
    for t in range(steps):
        v = np.array([np.cos(0.2 * t), np.sin(0.2 * t), 0.3]) * 1.6
        qps.append(CoopQP([J + t * d for J, d in zip(J0, dJ, strict=True)], v,
                          [-np.ones(m)] * k, [np.ones(m)] * k))
    return qps


@pytest.mark.parametrize("name", QP_SOLVERS)
def test_warm_sequence_equals_cold(name):
    qps = _trajectory()
    warm_solver, cold_solver = solvers.make(name, "high"), solvers.make(name, "high")
    previous = None
    for i, qp in enumerate(qps):
        warm = warm_solver.solve(qp, warm=previous)
        cold = cold_solver.solve(qp)
        assert warm.found and cold.found, (i, warm.status, cold.status)
        assert np.max(np.abs(warm.x - cold.x)) <= 1e-6, i
        previous = warm
