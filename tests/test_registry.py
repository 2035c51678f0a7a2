"""The solver registry, the interface every QP backend keeps, and the timing protocol's rules
(solvers/base.py: prepare untimed, run timed, convert and finish untimed)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import qpsolvers
from conftest import two_arm_qp

import solvers
from solvers.base import STATUSES, Result
from solvers.clarabel_ import ClarabelSolver
from solvers.osqp_ import OSQPSolver
from solvers.proxsuite_ import ProxSuiteSolver
from solvers.qpsolvers_ import tolerance_options

BACKENDS = ("osqp", "proxsuite", "proxsuite-modules", "clarabel", "cvxpy", "daqp", "pinv")
#: The native wrappers, each with the name of its preset table (`Solver.tolerance_options`).
NATIVE = ("osqp", "proxsuite", "clarabel", "daqp")
QP_NAMES = [n for n in solvers.available() if not n.startswith("dualnet")]


def test_available_lists_every_backend():
    names = solvers.available()
    assert set(BACKENDS) <= set(names)
    for backend in qpsolvers.available_solvers:
        assert f"qpsolvers:{backend}" in names
    assert solvers.unavailable() == {} or all(isinstance(v, str)
                                              for v in solvers.unavailable().values())


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ValueError, match="unknown solver 'nope'.*osqp.*qpsolvers:daqp"):
        solvers.make("nope")


def test_unknown_preset_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown preset 'tight'.*low, mid, high"):
        solvers.make("osqp", "tight")


@pytest.mark.parametrize("name", QP_NAMES)
def test_every_solver_keeps_the_interface(name):
    solver = solvers.make(name, "mid")
    versions = solver.versions()
    assert versions and all(isinstance(k, str) and isinstance(v, str)
                            for k, v in versions.items())
    qp = two_arm_qp()
    res = solver.solve(qp)
    assert isinstance(res, Result) and res.status in STATUSES
    assert res.found and res.x.shape == (qp.size,)
    assert res.prepare_time >= 0 and res.runtime > 0
    assert math.isnan(res.solve_time) or res.solve_time > 0
    if res.y is not None:
        assert res.y.shape == (qp.k * qp.n,) and res.z_box.shape == (qp.size,)
        # the sign convention of eq. (6a): x + A^T y + z_box = 0
        assert np.max(np.abs(res.x + qp.A().T @ res.y + res.z_box)) <= 1e-5


def test_presets_map_to_backend_options():
    tol = solvers.get_preset("high")
    assert OSQPSolver.tolerance_options(tol) == {"eps_abs": 1e-9, "eps_rel": 0.0}
    assert ClarabelSolver.tolerance_options(tol)["tol_gap_abs"] == 1e-9
    assert ProxSuiteSolver.tolerance_options(tol)["check_duality_gap"] is True
    assert tolerance_options("proxqp", tol)["eps_duality_gap_abs"] == 1e-9
    assert tolerance_options("quadprog", tol) == {}
    assert solvers.make("daqp", "low").settings["primal_tol"] == 1e-3
    assert solvers.make("osqp", "low").settings["eps_abs"] == 1e-3
    assert solvers.make("qpsolvers:piqp", "mid").settings["eps_duality_gap_abs"] == 1e-6


def test_options_by_hand_override_the_preset():
    assert solvers.make("osqp", "high", eps_abs=1e-4).settings["eps_abs"] == 1e-4
    assert solvers.make("clarabel", "high", tol_feas=1e-5).settings.tol_feas == 1e-5
    assert solvers.make("proxsuite", "low", eps_abs=1e-7).settings["eps_abs"] == 1e-7
    assert solvers.make("cvxpy", "mid", backend="osqp").backend == "OSQP"


@pytest.mark.parametrize("name, options, match", [
    ("clarabel", {"tol_nonsense": 1.0}, "unknown clarabel option.s. tol_nonsense; accepted: "),
    ("cvxpy", {"backend": "NOPE"}, "CVXPY backend 'NOPE' is not installed"),
    ("proxsuite", {"warm_mode": "sometimes"}, "warm_mode must be one of 'extrapolate'"),
    ("osqp", {"warm_mode": "vectors"}, "warm_mode must be one of 'extrapolate'"),
    ("daqp", {"warm_mode": 1}, "warm_mode must be one of"),
])
def test_bad_options_are_clear_errors(name, options, match):
    with pytest.raises(ValueError, match=match):
        solvers.make(name, "mid", **options)


#: Backends whose option names cannot be listed: they pass through, the backend judges them.
UNLISTED = {"qpsolvers:scs"}


@pytest.mark.parametrize("name", [n for n in solvers.available() if n not in UNLISTED])
def test_unknown_option_is_one_sentence_listing_the_accepted_ones(name):
    with pytest.raises(ValueError) as info:
        solvers.make(name, "mid", no_such_option=1)
    msg = str(info.value)
    assert msg.startswith(f"unknown {name.split(':')[0]}") and "no_such_option" in msg
    assert "accepted: " in msg and msg.endswith(".") and "\n" not in msg


@pytest.mark.parametrize("name", [n for n in solvers.available() if n.startswith("qpsolvers:")
                                  or n in NATIVE])
def test_the_presets_own_backend_names_are_accepted_by_hand(name):
    tol = solvers.get_preset("mid")
    if name.startswith("qpsolvers:"):
        options = tolerance_options(name.removeprefix("qpsolvers:"), tol)
    else:
        options = type(solvers.make(name)).tolerance_options(tol)
    assert options or name == "qpsolvers:quadprog"
    result = solvers.make(name, "mid", **options).solve(two_arm_qp())
    assert result.found, (name, result.extras)


def test_unlisted_backend_options_pass_through_to_the_backend():
    if "qpsolvers:scs" not in solvers.available():
        pytest.skip("scs is not installed")
    result = solvers.make("qpsolvers:scs", "mid", no_such_option=1).solve(two_arm_qp())
    assert result.status == "error" and "no_such_option" in result.extras["reason"]


def test_highs_prints_nothing(capfd):
    # a fresh process (HiGHS prints its banner once per process) writing to capfd's fd 1
    if "qpsolvers:highs" not in solvers.available():
        pytest.skip("highspy is not installed")
    code = ("import numpy as np, solvers; from solvers.problem import CoopQP; "
            "J = np.eye(3); qp = CoopQP((J,), np.full(3, 0.1), (-np.ones(3),), (np.ones(3),)); "
            "assert solvers.make('qpsolvers:highs', 'mid').solve(qp).found")
    subprocess.run([sys.executable, "-c", code], check=True)
    out, _ = capfd.readouterr()
    assert out == ""


def test_backend_exception_is_an_error_result(monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("backend exploded")

    monkeypatch.setattr(qpsolvers, "solve_problem", boom)
    res = solvers.make("qpsolvers:daqp").solve(two_arm_qp())
    assert res.status == "error" and not res.found and res.x is None
    assert "backend exploded" in res.extras["reason"]


@pytest.mark.parametrize("name", QP_NAMES)
def test_infeasible_is_not_found_and_raises_nothing(name):
    res = solvers.make(name, "mid").solve(two_arm_qp(scale=40.0))
    assert not res.found and res.status != "optimal"


@pytest.mark.parametrize("name", ["osqp", "proxsuite", "proxsuite-modules", "clarabel", "cvxpy",
                                  "daqp"])
def test_reused_workspace_answers_as_a_fresh_one(name):
    """Set-up is reused per shape; alternating shapes must not mix workspaces up."""
    reused = solvers.make(name, "high")
    for seed, ms in enumerate([(6, 7), (4, 5, 6), (6, 7), (4, 5, 6), (6, 7)]):
        qp = two_arm_qp(scale=0.9, seed=seed, ms=ms)
        a, b = reused.solve(qp), solvers.make(name, "high").solve(qp)
        assert a.found and b.found
        assert np.max(np.abs(a.x - b.x)) <= 1e-6
    # one workspace per shape; proxsuite-modules: the team's plus one per module (2 + 3)
    assert len(reused._cache) == (2 if name != "proxsuite-modules" else 2 + 5)


def test_proxsuite_warm_from_vectors_of_another_solver():
    qp = two_arm_qp(scale=1.5)
    other = solvers.make("osqp", "high").solve(qp)
    for mode in ("previous", "extrapolate"):
        res = solvers.make("proxsuite", "high", warm_mode=mode).solve(qp, warm=other)
        assert res.found and np.max(np.abs(res.x - other.x)) <= 1e-6


def test_pinv_says_when_clipping_breaks_the_task():
    solver = solvers.make("pinv", "mid")
    inside = solver.solve(two_arm_qp(scale=0.2))
    assert inside.found and not inside.extras["clipped"]
    clipped = solver.solve(two_arm_qp(scale=3.0))
    assert clipped.extras["clipped"] and not clipped.found
    assert clipped.extras["equality_residual"] > 1e-6


@pytest.mark.parametrize("preset", ["mid", "high"])
def test_decentralised_proxsuite_meets_the_team_duality_gap(preset):
    # the team's gap is the sum of the k modules' gaps: each module must check eps/k
    from bench.measure.metrics import evaluate

    qp = two_arm_qp(scale=1.5, seed=2, ms=(6,) * 32)  # feasible, 4 bounds active
    result = solvers.make("proxsuite-modules", preset).solve(qp)
    m = evaluate(qp, result, None, preset)
    assert result.found and m.duality_gap <= solvers.get_preset(preset).eps_abs


@pytest.mark.parametrize("name", ["osqp", "proxsuite", "proxsuite-modules", "daqp", "exact"])
def test_warm_modes_agree(name):
    """Every warm mode a solver offers reaches the same answer along a path of QPs."""
    modes = {"exact": (None,)}.get(name, ("previous", "extrapolate"))
    answers = []
    for mode in modes:
        solver = solvers.make(name, "high", **({} if mode is None else {"warm_mode": mode}))
        warm, xs = None, []
        for t in range(4):
            warm = solver.solve(two_arm_qp(scale=0.9 + 0.05 * t, seed=0), warm)
            assert warm.found, (mode, t, warm.extras)
            xs.append(warm.x)
        answers.append(np.array(xs))
    for other in answers[1:]:
        assert np.max(np.abs(other - answers[0])) <= 1e-6


# --- the registry finds the solver modules itself ---------------------------------------------
def test_registry_finds_every_solver_module():
    modules = solvers.solver_modules()
    assert "solvers.daqp_" in modules and "solvers.osqp_" in modules
    assert not {"solvers.base", "solvers.problem"} & set(modules)
    assert not any(m.split(".")[1].startswith("_") for m in modules)


def test_missing_optional_backend_is_skipped_with_its_reason(monkeypatch):
    import importlib

    real = importlib.import_module

    def fake(name, *args):
        if name == "solvers.fake_":
            raise ImportError("No module named 'fakelib'", name="fakelib")
        return real(name, *args)

    monkeypatch.setattr(solvers, "solver_modules", lambda: ["solvers.fake_"])
    monkeypatch.setattr(importlib, "import_module", fake)
    monkeypatch.setattr(solvers, "_loaded", False)
    monkeypatch.setattr(solvers, "_MISSING", {})
    assert "fakelib" in solvers.unavailable()["fake"]


def test_a_broken_solver_module_is_a_bug_not_a_missing_backend(monkeypatch):
    import importlib

    def fake(name, *args):
        raise ImportError("cannot import name 'x' from 'solvers.base'", name="solvers.base")

    monkeypatch.setattr(solvers, "solver_modules", lambda: ["solvers.fake_"])
    monkeypatch.setattr(importlib, "import_module", fake)
    monkeypatch.setattr(solvers, "_loaded", False)
    monkeypatch.setattr(solvers, "_MISSING", {})
    with pytest.raises(ImportError):
        solvers.unavailable()


@pytest.mark.parametrize("name, realtime, warm", [
    ("osqp", True, True), ("proxsuite", True, True), ("clarabel", True, False),
    ("daqp", True, True), ("cvxpy", False, False), ("qpsolvers:osqp", False, True),
    ("qpsolvers:quadprog", False, False), ("exact", True, True), ("pinv", True, False),
])
def test_class_tables(name, realtime, warm):
    solver = solvers.make(name)
    assert solver.realtime is realtime and solver.warm_starts is warm
    assert solver.versions() and "unknown" not in solver.versions().values()
