"""The network family beside eq. (14): momentum dual network with matrix gain, dual Newton,
LVI-PDNN (full and simplified), simplified dual network. Every answer is re-checked from x
(bench.measure.metrics) against the exact reference (solvers.exact)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import solvers
from bench.measure import metrics
from bench.problems.agreement import load as agreement_set
from solvers.base import Result
from solvers.exact import exact_solve
from solvers.problem import CoopQP

NAMES = ("dualnet-accel", "dualnet-newton", "lvi-pdnn", "lvi-pdnn-simple", "sdnn")
SET = list(agreement_set())


def pick(test) -> str:
    """The first item of the committed agreement set that passes `test` (its name)."""
    return next(item.name for item in SET if test(item))


def random_active(seed: int, k: int = 2, ms=(6, 7), eta: float = 0.12) -> CoopQP:
    """k random arms whose small eta makes bounds active (feasibility checked by the caller)."""
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((3, ms[i % len(ms)])) * 0.5 for i in range(k)]
    v = rng.standard_normal(3)
    return CoopQP(jacs, 0.2 * v / np.linalg.norm(v), [np.full(J.shape[1], -eta) for J in jacs],
                  [np.full(J.shape[1], eta) for J in jacs])


def _active(count: int = 4) -> list[CoopQP]:
    """Feasible random teams with at least one joint of the exact answer at a bound."""
    out = []
    for seed in range(100):
        qp = random_active(seed)
        ref = exact_solve(qp)
        if ref.found and np.any(np.isclose(np.abs(ref.x), 0.12, atol=1e-9)):
            out.append(qp)
        if len(out) == count:
            return out
    raise AssertionError("too few random teams with active bounds")


ITEMS = {item.name: item for item in SET}
#: a paper team, a random team of mixed m, a pose QP (n = 6), infeasible QPs (n = 3 and 6)
PAPER = pick(lambda it: it.name.startswith("transport") and it.solution is not None
             and it.history)
POSE = pick(lambda it: it.qp.n == 6 and it.solution is not None and it.history)
INFEASIBLE = pick(lambda it: it.qp.n == 3 and it.solution is None and it.history)
CASES = (PAPER, pick(lambda it: it.name.startswith("random-k3-m4_6_7") and it.history), POSE,
         INFEASIBLE, pick(lambda it: it.qp.n == 6 and it.solution is None))
#: feasible teams with bounds active, where every variant takes several steps
ACTIVE = _active()


def verdict(qp: CoopQP, result: Result, preset: str = "mid") -> bool:
    """The harness's success rule, from x (and the solver's duals), against solvers.exact."""
    ref = exact_solve(qp)
    m = metrics.evaluate(qp, result, ref.x if ref.found else None, preset)
    return metrics.is_success(result.found, m, preset, ref.found, result.status)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("name", NAMES)
def test_answers_pass_the_harness_check_from_x(name, case):
    qp = ITEMS[case].qp
    result = solvers.make(name, "mid").solve(qp)
    assert verdict(qp, result)
    if exact_solve(qp).found:
        assert result.status == "optimal" and np.all(np.isfinite(result.x))
        assert np.max(np.abs(result.x - exact_solve(qp).x)) < 1e-3
    else:
        assert result.status == "infeasible" and result.x is None
        assert "Farkas" in result.extras["reason"]


@pytest.mark.parametrize("name", NAMES)
def test_found_claims_hold_at_the_high_preset(name):
    for qp in [ITEMS[case].qp for case in CASES[:3]] + ACTIVE:
        result = solvers.make(name, "high").solve(qp)
        if result.found:
            assert verdict(qp, result, "high")


@pytest.mark.parametrize("case", (PAPER, POSE, INFEASIBLE))
@pytest.mark.parametrize("name", NAMES)
def test_warm_and_cold_give_the_same_verdict(name, case):
    item = ITEMS[case]
    solver = solvers.make(name, "mid")
    warm = None
    for qp in item.history:  # the periods before, each warm-started from the last
        warm = solver.solve(qp, warm)
    warm_res = solver.solve(item.qp, warm)
    cold = solvers.make(name, "mid").solve(item.qp)
    assert verdict(item.qp, warm_res) == verdict(item.qp, cold) is True
    assert warm_res.status == cold.status
    if cold.found:
        np.testing.assert_allclose(warm_res.x, cold.x, atol=1e-4)
        assert warm_res.previous is not None  # the history is handed on


@pytest.mark.parametrize("name", NAMES)
def test_a_loosened_tolerance_fails_the_gate(name):
    """Near-miss mutant: the module's tolerance 100 times the preset's must be caught."""
    failed = 0
    for qp in ACTIVE:
        assert verdict(qp, solvers.make(name, "high").solve(qp), "high")
        failed += not verdict(qp, solvers.make(name, "high", tol=1e-7).solve(qp), "high")
    assert failed >= 1


@pytest.mark.parametrize("name", NAMES)
def test_one_step_less_fails_the_gate(name):
    """Near-miss mutant: the iterate one step before the stop, claimed as found, fails the
    harness's check: the stopping rule is no looser than the success rule."""
    for qp in ACTIVE:
        full = solvers.make(name, "mid").solve(qp)
        assert full.found and full.iterations >= 2
        cut = solvers.make(name, "mid", max_iter=full.iterations - 1).solve(qp)
        assert cut.status == "max_iter"
        assert not verdict(qp, replace(cut, found=True))


@pytest.mark.parametrize("name", NAMES)
def test_the_cap_stops_unfinished(name):
    qp = ACTIVE[0]
    capped = solvers.make(name, "high", max_iter=1).solve(qp)
    assert capped.status == "max_iter" and not capped.found and np.all(np.isfinite(capped.x))
    assert not verdict(qp, capped, "high")
    infeasible = solvers.make(name, "mid", max_iter=1).solve(ITEMS[INFEASIBLE].qp)
    assert not infeasible.found and infeasible.status in ("max_iter", "infeasible")


@pytest.mark.parametrize("name", NAMES)
def test_time_limit_stops_a_long_run(name):
    """A tolerance no run can meet: the clock (looked at every CHUNK steps) stops it."""
    solver = solvers.make(name, "high", max_iter=10**9, tol=1e-300, time_limit_s=1e-3)
    res = solver.solve(ACTIVE[0])
    assert res.status == "time_limit" and not res.found and np.all(np.isfinite(res.x))
    assert "time_limit" in res.extras["module_status"]


def test_gain_and_form_options_change_the_trajectory():
    qp = ACTIVE[1]
    matrix = solvers.make("dualnet-accel", "mid").solve(qp)
    jacobi = solvers.make("dualnet-accel", "mid", gain="jacobi").solve(qp)
    plain = solvers.make("dualnet-accel", "mid", momentum=0.0, restart=False).solve(qp)
    assert verdict(qp, jacobi) and verdict(qp, plain)
    assert len({matrix.iterations, jacobi.iterations, plain.iterations}) == 3
    full = solvers.make("lvi-pdnn", "mid").solve(qp)
    simple = solvers.make("lvi-pdnn", "mid", simplified=True).solve(qp)
    twin = solvers.make("lvi-pdnn-simple", "mid").solve(qp)
    assert verdict(qp, simple) and full.iterations != simple.iterations
    assert twin.iterations == simple.iterations and np.array_equal(twin.x, simple.x)


def test_newton_takes_few_steps():
    for qp in [ITEMS[case].qp for case in CASES[:3]] + ACTIVE:
        res = solvers.make("dualnet-newton", "high").solve(qp)
        assert res.found and res.iterations <= 30


@pytest.mark.parametrize(("name", "opts", "option"), [
    ("dualnet-accel", {"step": -1.0}, "step"),
    ("dualnet-accel", {"step": 1.5}, "step"),
    ("dualnet-accel", {"momentum": 1.0}, "momentum"),
    ("dualnet-accel", {"momentum": -0.1}, "momentum"),
    ("dualnet-accel", {"gain": "inverse"}, "gain"),
    ("dualnet-accel", {"restart": 1}, "restart"),
    ("dualnet-newton", {"max_iter": 0}, "max_iter"),
    ("dualnet-newton", {"step": 1.0}, "step"),
    ("lvi-pdnn", {"relax": 2.0}, "relax"),
    ("lvi-pdnn", {"step": 0.0}, "step"),
    ("lvi-pdnn-simple", {"warm_mode": "extrapolate"}, "warm_mode"),
    ("sdnn", {"step": -0.5}, "step"),
    ("sdnn", {"tol": float("nan")}, "tol"),
])
def test_bad_options_are_one_sentence_naming_the_option(name, opts, option):
    with pytest.raises(ValueError) as err:
        solvers.make(name, "mid", **opts)
    text = str(err.value)
    assert option in text and name in text
    assert "\n" not in text and text.endswith(".") and text.count(". ") == 0


def test_every_variant_is_registered_and_says_what_it_is():
    import solvers.dualnet_accel as accel
    import solvers.dualnet_newton as newton
    import solvers.lvi_pdnn as lvi
    import solvers.sdnn as sdnn

    assert set(NAMES) <= set(solvers.available())
    for module in (accel, newton, lvi, sdnn):
        assert "Not eq. (14)." in module.__doc__
    assert "second-order dual network with matrix gain" in accel.__doc__.lower()
    assert "not a network: the ceiling of the dual formulation" in \
        " ".join(newton.__doc__.lower().split())
