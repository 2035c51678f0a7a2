"""Solution agreement of every registered QP solver with the exact reference.

Problems: random teams built here (several k, m and n; heterogeneous m; bounds inactive,
active, and infeasible v_d) and the scenario part of the committed agreement set
(`bench.problems.agreement.load()`). The network solvers ("dualnet*") are tested to their own
tolerance in their own tests; "exact" is the reference; "pinv" is checked for what it claims.

- `high`: found, and |x - x*|_inf <= 1e-6. Where x* is degenerate (a joint at its bound with
  a zero multiplier, or nearly so: max(slack, |mu|) < 1e-3) no KKT tolerance pins x to 1e-6:
  P = I makes f 1-strongly convex, so a point with duality gap g is only known to lie within
  sqrt(2 g) of x* (interior-point methods end there: g = 1e-9 gives ~1e-5). There the bound is
  max(1e-6, sqrt(2 g)) with g the gap of the returned point.
- `low`/`mid`: found; primal, dual residual and duality gap (qpsolvers' definitions) within
  10 eps (backends test their own, scaled residuals); |x - x*|_inf within 10 times what the
  residuals allow given the conditioning of the free columns (`distance.x_tolerance`), plus the
  sqrt(2 g) of the gap.
- KNOWN_FAILURES: backend failures on named problems, which must stay honest (found False,
  status not "optimal"); the test fails when one starts to succeed, so the list stays true.
- infeasible problems: found False at `high`, no exception; at `low`/`mid` a QP infeasible by
  less than the preset may get a claimed point, which must then meet the preset (within 10 eps),
  as ProxQP's does at `low` on a pose QP infeasible by ~1e-3 (the benchmark still counts it a
  failure: on an infeasible problem only a reported infeasibility succeeds).
- warm-started sequences give the same solutions as cold solves.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import solvers
from bench.analysis import check
from bench.measure.distance import x_tolerance
from bench.measure.metrics import evaluate
from bench.problems import agreement
from solvers.exact import exact_solve
from solvers.problem import CoopQP

SKIP = ("exact", "pinv")
QP_SOLVERS = [n for n in solvers.available() if n not in SKIP and not n.startswith("dualnet")]
SHAPES = (((7,), 3), ((6, 6), 3), ((6, 7, 8), 3), ((3, 5, 7, 9), 3), ((4, 4), 2), ((6,) * 3, 3))
SCALES = (0.3, 0.8, 1.2, 2.0, 30.0)  # |v_d| / typical reach: inactive, active, infeasible
#: (solver, problem name, preset) -> why the backend fails there (checked to still fail).
KNOWN_FAILURES = {
    (name, problem, preset): reason
    for (name, problem), reason in check.KNOWN_FAILURES.items() if name == "qpsolvers:highs"
    for preset in ("mid", "high")
}


def random_qp(rng: np.random.Generator, ms: tuple[int, ...], n: int, scale: float) -> CoopQP:
    """A random team QP (5): Gaussian J_i, |v_d| = scale, asymmetric-free random bounds."""
    J = [rng.standard_normal((n, m)) for m in ms]
    v = rng.standard_normal(n)
    eta = [rng.uniform(0.5, 1.5, m) for m in ms]
    return CoopQP(J, v * scale / np.linalg.norm(v), [-e for e in eta], eta)


Problem = tuple[str, CoopQP, np.ndarray | None, bool]  # name, qp, x* (None: infeasible), degenerate


def _degenerate(qp: CoopQP, x: np.ndarray | None, z: np.ndarray | None) -> bool:
    """x* has a joint whose bound is (nearly) weakly active: small slack and small multiplier."""
    if x is None or z is None:
        return False
    slack = np.minimum(x - qp.lb, qp.ub - x)
    return bool(np.min(np.maximum(slack, np.abs(z))) < 1e-3)


def _random_set() -> list[Problem]:
    rng = np.random.default_rng(7)
    qps = [random_qp(rng, ms, n, s) for ms, n in SHAPES for s in SCALES]
    refs = [exact_solve(qp) for qp in qps]
    return [(f"random-{i}", qp, r.x, _degenerate(qp, r.x, r.z_box))
            for i, (qp, r) in enumerate(zip(qps, refs, strict=True))]


def _agreement_set() -> list[Problem]:
    items = agreement.load()
    # the scenario part: the drawn envelope teams (k up to 64) are `dualnet-bench check`'s,
    # with its documented misses (tests/test_check.py)
    return [(item.name, item.qp, item.solution, _degenerate(item.qp, item.solution, item.z_box))
            for item in items if not item.name.startswith("envelope-")]


@pytest.fixture(scope="module", params=["random", "agreement"])
def problem_set(request) -> list[Problem]:
    return _random_set() if request.param == "random" else _agreement_set()


def test_set_covers_the_cases(problem_set):
    """The set has infeasible problems, active bounds and several k, m, n."""
    feasible = [(qp, x) for _, qp, x, _ in problem_set if x is not None]
    assert len(feasible) < len(problem_set)
    active = [np.any(np.isclose(np.abs(x), np.abs(qp.ub))) for qp, x in feasible]
    assert any(active) and not all(active)
    assert len({p[1].k for p in problem_set}) >= 3
    assert any(len(set(p[1].ms)) > 1 for p in problem_set)


def _solve_all(name: str, preset: str, problem_set):
    solver = solvers.make(name, preset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # backends warn on every infeasible problem
        return [solver.solve(p[1]) for p in problem_set]


def _known_failure(name: str, problem: str, preset: str, res) -> bool:
    """True (after checking the failure is reported honestly) for a listed backend failure;
    False for one that a machine decides (`check.AT_THE_LINE`) where it solves (then judged
    as every answer is)."""
    if (name, problem, preset) not in KNOWN_FAILURES:
        return False
    if res.found and (name, problem) in check.AT_THE_LINE:
        return False
    assert not res.found and res.status != "optimal", f"{name} now solves {problem}: unlist it"
    return True


@pytest.mark.parametrize("name", QP_SOLVERS)
def test_high_matches_exact(name, problem_set):
    results = _solve_all(name, "high", problem_set)
    for (label, qp, x_star, degenerate), res in zip(problem_set, results, strict=True):
        if x_star is None:
            assert not res.found, f"{name} claims a solution of infeasible problem {label}"
            continue
        if _known_failure(name, label, "high", res):
            continue
        assert res.found and res.status == "optimal", (label, res.status, res.extras)
        bound = 1e-6
        if degenerate:
            bound = max(bound, math.sqrt(2 * max(evaluate(qp, res, x_star, "high").duality_gap, 0)))
        assert np.max(np.abs(res.x - x_star)) <= bound, (label, degenerate)


@pytest.mark.parametrize("preset", ["low", "mid"])
@pytest.mark.parametrize("name", QP_SOLVERS)
def test_low_mid_keep_the_preset_promise(name, preset, problem_set):
    tol = solvers.get_preset(preset).eps_abs
    results = _solve_all(name, preset, problem_set)
    for (label, qp, x_star, _), res in zip(problem_set, results, strict=True):
        if x_star is None:  # a claim on a QP infeasible by less than the preset must hold
            if res.found:
                m = evaluate(qp, res, None, preset)
                assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 10 * tol, label
            continue
        if _known_failure(name, label, preset, res):
            continue
        assert res.found, (label, res.status, res.extras)
        m = evaluate(qp, res, x_star, preset)
        assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= 10 * tol, (label, m)
        bound = 10 * x_tolerance(qp, x_star, tol) + math.sqrt(2 * max(m.duality_gap, 0.0))
        assert m.x_error <= bound, (label, m)


def test_pinv_is_right_only_where_no_bound_is_active(problem_set):
    solver = solvers.make("pinv", "high")
    for _, qp, x_star, _ in problem_set:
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


@pytest.mark.parametrize("name", [n for n in ("proxsuite", "proxsuite-modules")
                                  if n in QP_SOLVERS])
def test_proxsuite_resumes_from_a_pickled_copy_as_from_its_own_result(name):
    """Warm start by value: a copy of the last Result (as an --isolate worker gets it back)
    resumes ProxQP's own state exactly as the object itself does; another solver's equal
    answer would not be its state, so 'extrapolate' (from x and y) is a different start."""
    import pickle

    qps = _trajectory()
    own, copied, vectors = (solvers.make(name, "high", warm_mode="previous"),
                            solvers.make(name, "high", warm_mode="previous"),
                            solvers.make(name, "high", warm_mode="extrapolate"))
    differs = 0
    for before, qp in zip(qps[:-1], qps[1:], strict=True):
        a = own.solve(qp, own.solve(before))
        b = copied.solve(qp, pickle.loads(pickle.dumps(copied.solve(before))))
        c = vectors.solve(qp, vectors.solve(before))
        assert a.found and b.found and c.found
        assert a.iterations == b.iterations and np.array_equal(a.x, b.x)
        differs += a.iterations != c.iterations or not np.array_equal(a.x, c.x)
    assert differs  # the test can tell a resumed start from a vectors one
