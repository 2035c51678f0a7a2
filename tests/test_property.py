"""Property: on random QPs (5), feasible or not, every available solver either
returns an answer that satisfies the KKT conditions (6) at its preset, checked from x by
bench.measure.metrics, or reports a failure (found False); never an uncaught exception, never a
claimed solution of an infeasible QP (judged by the exact reference)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import solvers
from bench.analysis.check import BASELINES
from bench.measure import metrics
from solvers.base import STATUSES, Result
from solvers.exact import exact_solve
from solvers.problem import CoopQP

PRESET = "mid"
NAMES = [n for n in solvers.available() if n != "exact"]
#: Baselines that do not claim to solve (5) with active bounds: checked for honesty only.
HONESTY_ONLY = BASELINES


@st.composite
def coop_qps(draw) -> CoopQP:
    """k = 1..3 arms, n = 2..3, m_i = n..7; Gaussian J_i, sometimes with a repeated row (rank
    deficient); bounds of random widths, some joints with lower = upper; |v_d| from well
    inside the reachable set to far outside it."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    k, n = draw(st.integers(1, 3)), draw(st.integers(2, 3))
    ms = [draw(st.integers(n, 7)) for _ in range(k)]
    degenerate = draw(st.booleans())
    jacs, lower, upper = [], [], []
    for m in ms:
        J = rng.standard_normal((n, m))
        if degenerate:
            J[-1] = J[0]  # a redundant equality row: J_i loses rank
        lo = -rng.uniform(0.1, 1.5, m)
        hi = rng.uniform(0.1, 1.5, m)
        fixed = rng.random(m) < 0.15
        lo[fixed] = hi[fixed] = rng.uniform(-0.3, 0.3, fixed.sum())
        jacs.append(J)
        lower.append(lo)
        upper.append(hi)
    v = rng.standard_normal(n)
    if degenerate:
        v[-1] = v[0]  # stays in the range of every J_i
    scale = draw(st.sampled_from([0.05, 0.5, 1.5, 5.0]))
    return CoopQP(tuple(jacs), scale * v / np.linalg.norm(v), tuple(lower), tuple(upper))


def _check(name: str, qp: CoopQP, reference: Result) -> str:
    """'' when the solver's answer is acceptable, else what is wrong."""
    solver = solvers.make(name, PRESET)
    result = solver.solve(qp)  # an exception here fails the test: it must be a Result
    if not isinstance(result, Result) or result.status not in STATUSES:
        return f"returned {result!r}"
    if not result.found:
        return ""
    if reference.status == "infeasible":
        return "claims a solution of an infeasible QP"
    if name in HONESTY_ONLY:
        return ""
    m = metrics.evaluate(qp, result, reference.x, PRESET)
    tol = float(getattr(solver, "tol", solver.tolerance.eps_abs))
    worst = max(m.primal_residual, m.dual_residual, m.duality_gap)
    if worst > max(tol, metrics.get_preset(PRESET).eps_abs):
        return f"found=True but KKT residual {worst:.2e} > {PRESET} tolerance"
    return ""


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(qp=coop_qps())
def test_every_solver_answers_correctly_or_reports_failure(name, qp):
    reference = exact_solve(qp)
    if reference.status not in ("optimal", "infeasible"):
        return  # the reference could not decide: nothing to judge against
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = _check(name, qp, reference)
    assert problem == "", f"{name}: {problem} (reference {reference.status})"
