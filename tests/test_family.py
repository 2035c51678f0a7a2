"""The network family beside eq. (14): momentum dual network with matrix gain, dual Newton,
LVI-PDNN (full and simplified), simplified dual network. Every answer is re-checked from x
(bench.measure.metrics) against the exact reference (solvers.exact)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import solvers
from bench.measure import metrics
from bench.problems.generator import agreement_set
from solvers.base import Result
from solvers.exact import exact_solve
from solvers.problem import CoopQP

NAMES = ("dualnet-accel", "dualnet-newton", "lvi-pdnn", "lvi-pdnn-simple", "sdnn")
ITEMS = {item.name: item for item in agreement_set()}
#: a paper team, random teams (one of mixed m), a pose QP (n = 6) and two infeasible QPs
CASES = ("transport-k2-m6-eta0.06759-0000", "random-k3-m4_6_7-seed0-eta0.1244-0234",
         "random-k2-m6-seed0-eta0.131-0117", "pandas_tray-k2-m7-n6-eta0.14-jl-0156",
         "random-k1-m4-seed0-eta0.1137-0117", "pandas_tray-k2-m7-n6-eta0.14-jl-0078")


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
    for case in CASES[:4]:
        qp = ITEMS[case].qp
        result = solvers.make(name, "high").solve(qp)
        if result.found:
            assert verdict(qp, result, "high")


@pytest.mark.parametrize("case", ("transport-k2-m6-eta0.06759-0159",
                                  "pandas_tray-k2-m7-n6-eta0.14-jl-0156",
                                  "random-k2-m5_8-seed0-eta0.1375-0351"))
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


#: feasible items with bounds active, where every variant takes several steps
ACTIVE = ("random-k1-m4-seed0-eta0.1137-0234", "random-k3-m4_6_7-seed0-eta0.1244-0234",
          "random-k4-m7-seed0-eta0.1265-0234", "tracking-k3-m6-eta0.05528-0104")


@pytest.mark.parametrize("name", NAMES)
def test_a_loosened_tolerance_fails_the_gate(name):
    """Near-miss mutant: the module's tolerance 100 times the preset's must be caught."""
    failed = 0
    for case in ACTIVE:
        qp = ITEMS[case].qp
        assert verdict(qp, solvers.make(name, "high").solve(qp), "high")
        failed += not verdict(qp, solvers.make(name, "high", tol=1e-7).solve(qp), "high")
    assert failed >= 1


@pytest.mark.parametrize("name", NAMES)
def test_one_step_less_fails_the_gate(name):
    """Near-miss mutant: the iterate one step before the stop, claimed as found, fails the
    harness's check: the stopping rule is no looser than the success rule."""
    for case in ACTIVE:
        qp = ITEMS[case].qp
        full = solvers.make(name, "mid").solve(qp)
        assert full.found and full.iterations >= 2
        cut = solvers.make(name, "mid", max_iter=full.iterations - 1).solve(qp)
        assert cut.status == "max_iter"
        assert not verdict(qp, replace(cut, found=True))


@pytest.mark.parametrize("name", NAMES)
def test_the_cap_stops_unfinished(name):
    qp = ITEMS["random-k2-m6-seed0-eta0.131-0351"].qp  # ill-conditioned: many steps at high
    capped = solvers.make(name, "high", max_iter=1).solve(qp)
    assert capped.status == "max_iter" and not capped.found and np.all(np.isfinite(capped.x))
    assert not verdict(qp, capped, "high")
    infeasible = solvers.make(name, "mid", max_iter=1).solve(
        ITEMS["random-k1-m4-seed0-eta0.1137-0117"].qp)
    assert not infeasible.found  # Newton certifies in its first step, the networks later
    assert infeasible.status == ("infeasible" if name == "dualnet-newton" else "max_iter")


@pytest.mark.parametrize("name", ("lvi-pdnn", "lvi-pdnn-simple"))
def test_time_limit_stops_a_long_run(name):
    qp = ITEMS["random-k2-m6-seed0-eta0.131-0351"].qp
    res = solvers.make(name, "high", max_iter=10**9, time_limit_s=1e-3).solve(qp)
    assert res.status == "time_limit" and not res.found and np.all(np.isfinite(res.x))
    assert "time_limit" in res.extras["module_status"]


def test_gain_and_form_options_change_the_trajectory():
    qp = ITEMS["random-k4-m7-seed0-eta0.1265-0234"].qp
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
    for case in CASES[:4]:
        res = solvers.make("dualnet-newton", "high").solve(ITEMS[case].qp)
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
