"""Bad input at every public entry, and hard problems handled and recorded.

Every user mistake is one ValueError sentence (library) or exit code 2 with one line on stderr
and no traceback (CLI). Hard QPs (infeasible v_d, rank-deficient J_i, redundant equality rows,
a single feasible point, lower = upper) give every solver's Result a valid status, and the
runner and report record and count them.
"""

from __future__ import annotations

import csv
import warnings

import numpy as np
import pytest
import qpsolvers

import solvers
from bench.analysis import report
from bench.cli import main as cli
from bench.measure import metrics
from bench.paper import sampled, simulate
from bench.problems import generator
from bench.problems.sets import ProblemItem, ProblemSet
from bench.run import config as plan
from bench.run import recipes as sets
from bench.run import runner, store
from bench.scenarios import registry as scenarios
from bench.world.robots import dh_arm, puma560, serial_arm
from bench.world.urdf import from_urdf
from solvers.base import STATUSES
from solvers.exact import exact_solve
from solvers.problem import CoopQP

J6 = np.arange(18.0).reshape(3, 6) % 5 + np.eye(3, 6)
LO, HI, V = -np.ones(6), np.ones(6), np.array([0.1, 0.0, -0.1])


def qp_kw(**change):
    kw = dict(jacobians=(J6,), v_d=V, lower=(LO,), upper=(HI,))
    kw.update(change)
    return kw


# --- CoopQP -------------------------------------------------------------------------------
@pytest.mark.parametrize("change, words", [
    (dict(jacobians=()), "k >= 1"),
    (dict(jacobians=J6), "not one array"),
    (dict(jacobians=(J6[0],)), "2-D"),
    (dict(jacobians=(J6[:2],)), "rows but v_d has n = 3"),
    (dict(jacobians=(J6[:, :2],), lower=(LO[:2],), upper=(HI[:2],)), "m = 2 joints < n = 3"),
    (dict(jacobians=(np.where(J6 == 0, np.nan, J6),)), "NaN or inf"),
    (dict(jacobians=(np.full((3, 6), np.inf),)), "NaN or inf"),
    (dict(v_d=np.array([np.nan, 0, 0])), "v_d contains NaN or inf"),
    (dict(v_d=np.zeros((3, 1))), "v_d has 3 per-arm rows but there are k = 1 arms"),
    (dict(v_d=np.zeros(0)), "at least one component"),
    (dict(lower=(np.full(6, -np.inf),)), "lower[0] contains NaN or inf"),
    (dict(upper=(np.full(6, np.nan),)), "upper[0] contains NaN or inf"),
    (dict(lower=(LO[:5],)), "shape (5,), expected (6,)"),
    (dict(lower=LO), "sequence of k = 1 per-arm arrays"),
    (dict(lower=(LO, LO)), "2 entries but there are k = 1"),
    (dict(lower=(HI + 0.5,)), "lower[0] > upper[0]"),
    (dict(upper=(LO - 1,)), "bounds need lower <= upper"),
])
def test_coopqp_rejects_bad_input(change, words):
    with pytest.raises(ValueError, match=None) as err:
        CoopQP(**qp_kw(**change))
    assert words in str(err.value)


def test_lower_equal_upper_is_accepted():
    lo = LO.copy()
    lo[2] = HI[2] = 0.25
    qp = CoopQP(**qp_kw(lower=(lo,), upper=(HI,)))
    assert qp.lb[2] == qp.ub[2]


# --- arms, scenarios ----------------------------------------------------------------------
def test_arm_entries_reject_bad_input(tmp_path):
    with pytest.raises(ValueError, match="m must be an integer >= 1"):
        serial_arm(0)
    with pytest.raises(ValueError, match="base must be a finite position"):
        puma560(base=(np.inf, 0, 0))
    with pytest.raises(ValueError, match="q must have shape"):
        puma560().jacobian(np.zeros(5))
    with pytest.raises(ValueError, match="NaN or inf"):
        puma560().fk(np.full(6, np.nan))
    with pytest.raises(ValueError, match="does not exist"):
        from_urdf(tmp_path / "none.urdf", "tool")
    bad = tmp_path / "bad.urdf"
    bad.write_text("this is not xml")
    with pytest.raises(ValueError, match="could not parse URDF"):
        from_urdf(bad, "tool")
    with pytest.raises(ValueError, match="unknown end-effector frame"):
        dh_arm([(0.3, 0.0, 0.0)], [(-1.0, 1.0)]).__class__(puma560().model, "nope")


def test_an_arm_with_m_below_n_is_refused_at_the_scenario_or_qp():
    arm = dh_arm([(0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], [(-3.0, 3.0)] * 2)
    with pytest.raises(ValueError, match="m = 2 joints < n = 3"):
        sc = scenarios.Scenario("planar", (arm,), (np.array([0.3, 0.4]),), (np.zeros(3),),
                                scenarios.CirclePath(), (-np.ones(2),), (np.ones(2),))
        sc.qp(sc.q0, 0.0)


@pytest.mark.parametrize("name, kw, words", [
    ("nope", {}, "unknown scenario 'nope'; choose one of transport"),
    ("random", dict(k=0), "k must be an integer >= 1"),
    ("random", dict(k=2, m=2), "each m must be an integer from 4"),
    ("random", dict(k=2, m=(6, 6, 6)), "m lists 3 joint counts for k = 2"),
    ("random", dict(k=2, eps=0.0), "eps must be a positive"),
    ("random", dict(k=2, eta=-1.0), "eta must be a positive"),
    ("transport", dict(speed_scale=0.0), "speed_scale must be a positive"),
    ("transport", dict(eta=np.nan), "eta must be a positive"),
    ("tracking", dict(k=2), "has k = 3 arms"),
    ("singular", dict(m=7), "m = 6 joints"),
    ("transport", dict(bogus=1), "unknown option(s) bogus"),
    ("transport", dict(c0=0.0, joint_limits=True), "c0 must be positive"),
])
def test_scenarios_reject_bad_input(name, kw, words):
    with pytest.raises(ValueError) as err:
        scenarios.make_scenario(name, **kw)
    assert words in str(err.value)


# --- solvers.make --------------------------------------------------------------------------
@pytest.mark.parametrize("name, preset, options, words", [
    ("nope", "mid", {}, "unknown solver 'nope'; available:"),
    ("osqp", "ultra", {}, "unknown preset 'ultra'; choose one of low, mid, high"),
    ("dualnet", "mid", dict(eps=0.0), "eps must be a positive finite"),
    ("dualnet", "mid", dict(eps=-1e-3), "eps must be a positive finite"),
    ("dualnet", "mid", dict(step=0.0), "step must be a positive finite"),
    ("dualnet-rk4", "mid", dict(step=np.nan), "step must be a positive finite"),
    ("dualnet", "mid", dict(max_iter=0), "max_iter must be a positive integer"),
    ("dualnet", "mid", dict(bogus=1), "unknown dualnet option(s) bogus"),
    ("clarabel", "mid", dict(bogus=1), "unknown clarabel option(s) bogus"),
])
def test_solvers_make_rejects_bad_input(name, preset, options, words):
    with pytest.raises(ValueError) as err:
        solvers.make(name, preset, **options)
    assert words in str(err.value)


# --- problem sets -------------------------------------------------------------------------
@pytest.mark.parametrize("kw, words", [
    (dict(count=0), "count must be a positive integer"),
    (dict(count=-3), "count must be a positive integer"),
    (dict(count=1.5), "count must be a positive integer"),
    (dict(count=None), "count must be a positive integer"),
    (dict(count="4"), "count must be a positive integer"),
    (dict(period_s=0.0), "period_s must be a positive finite"),
    (dict(period_s=-0.01), "period_s must be a positive finite"),
    (dict(period_s=np.inf), "period_s must be a positive finite"),
    (dict(period_s="0.01"), "period_s must be a positive finite"),
    (dict(stride=0), "stride must be a positive integer"),
])
def test_problem_set_rejects_bad_arguments(kw, words):
    with pytest.raises(ValueError) as err:
        generator.problem_set("transport", **kw)
    assert words in str(err.value)


def test_problem_set_rejects_unknown_scenario_and_options():
    with pytest.raises(ValueError, match="unknown scenario"):
        generator.problem_set("nope", count=1)
    with pytest.raises(ValueError, match="unknown option"):
        generator.problem_set("transport", count=1, bogus=2)
    with pytest.raises(ValueError, match="apply only when the scenario is given by name"):
        generator.problem_set(scenarios.paper_transport(), count=1, eta=2.0)


# --- simulate -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def transport():
    return scenarios.paper_transport()


@pytest.mark.parametrize("kw, words", [
    (dict(duration_s=0.0), "duration_s must be a positive"),
    (dict(duration_s=np.nan), "duration_s must be a positive"),
    (dict(duration_s=0.01, eps=0.0), "eps must be a positive"),
    (dict(duration_s=0.01, eps=-1.0), "eps must be a positive"),
    (dict(duration_s=0.01, record_dt=0.0), "record_dt must be a positive"),
    (dict(duration_s=0.01, lam0=[np.zeros(2)] * 2), "lam0 must be k = 2 finite vectors"),
    (dict(duration_s=0.01, lam0=[np.zeros(3)]), "lam0 must be k = 2 finite vectors"),
])
def test_simulate_network_rejects_bad_input(transport, kw, words):
    with pytest.raises(ValueError) as err:
        simulate.simulate_network(transport, **kw)
    assert words in str(err.value)


@pytest.mark.parametrize("kw, words", [
    (dict(solver="pinv", period_s=0.0), "period_s must be a positive"),
    (dict(solver="pinv", period_s=-0.01), "period_s must be a positive"),
    (dict(solver="nope", period_s=0.01), "unknown solver 'nope'"),
    (dict(solver="pinv", period_s=0.01, preset="x"), "unknown preset 'x'"),
    (dict(solver="pinv", period_s=0.01, substeps=-1), "substeps must be a positive integer"),
    (dict(solver="dualnet", period_s=0.01, options=dict(eps=0.0)), "eps must be a positive"),
])
def test_simulate_sampled_rejects_bad_input(transport, kw, words):
    with pytest.raises(ValueError) as err:
        sampled.simulate_sampled(transport, duration_s=0.02, **kw)
    assert words in str(err.value)


def test_simulate_wants_a_scenario():
    with pytest.raises(ValueError, match="scenario must be a bench.scenarios.scenario.Scenario"):
        simulate.simulate_network("transport", duration_s=0.01)


# --- the CLI: exit 2, one line, no traceback -----------------------------------------------
def _bad_csv(tmp_path):
    folder = tmp_path / "badcsv"
    folder.mkdir()
    (folder / "results.csv").write_text("a,b\n1,2\n")
    return str(folder)


def _bad_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("ks = [1, \n")
    return str(path)


CLI_MISTAKES = [
    ["run", "--solvers", "nope", "--quick"],
    ["run", "--presets", "ultra", "--quick"],
    ["run", "--modes", "lukewarm", "--quick"],
    ["run", "--count", "0"],
    ["run", "--count", "x"],
    ["run", "--time-limit", "-1"],
    ["run", "--period-s", "nan"],
    ["run", "--k", "0"],
    ["run", "--scenario", "nope", "--solvers", "pinv"],
    ["run", "--config", "{toml}"],
    ["run", "--config", "{missing}"],
    ["check", "--solvers", "nope"],
    ["report", "{missing}"],
    ["report", "{badcsv}"],
    ["export", "--out", "{out}", "--scenario", "nope"],
    ["export", "--out", "{out}", "--scenario", "random", "--k", "0"],
    ["export", "--out", "{out}", "--set", "agreement", "--k", "2"],
    ["problems", "--scenario", "nope"],
    ["problems", "--count", "-1"],
    ["reproduce", "--solvers", "nope", "--out", "{out}"],
    ["reproduce", "--periods-ms", "0", "--out", "{out}"],
    ["no-such-command"],
]


@pytest.mark.parametrize("argv", CLI_MISTAKES, ids=lambda a: " ".join(a))
def test_cli_user_mistakes_exit_2_without_traceback(tmp_path, capsys, argv):
    fill = {"toml": _bad_toml(tmp_path), "missing": str(tmp_path / "missing"),
            "badcsv": _bad_csv(tmp_path), "out": str(tmp_path / "out")}
    args = [a.format(**fill) for a in argv]
    try:
        code = cli.main(args)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert lines and "error" in lines[-1]


# --- hard problems ------------------------------------------------------------------------
def _straight_jacobian() -> np.ndarray:
    """A 6-joint serial arm held straight: J has rank 2 (no speed along the arm, world x)."""
    return serial_arm(6).jacobian(np.zeros(6))


def hard_problems() -> dict[str, CoopQP]:
    rng = np.random.default_rng(5)
    J = rng.standard_normal((3, 6))
    Js = _straight_jacobian()
    redundant = np.vstack([J[:2], J[0] + J[1]])  # third equality row = sum of the first two
    d = np.array([1.0, -0.5, 0.2])
    vertex = np.where(J.T @ d > 0, HI, LO)  # the box point furthest along d: a single solution
    lo_eq, hi_eq = LO.copy(), HI.copy()
    lo_eq[[1, 4]] = hi_eq[[1, 4]] = 0.2  # joints 1 and 4 held at 0.2 rad/s
    return {
        "infeasible-fast": CoopQP((J, J), 100 * d, (LO, LO), (HI, HI)),
        "rank2-feasible": CoopQP((Js,), np.array([0.0, 0.05, -0.02]), (LO,), (HI,)),
        "rank2-infeasible": CoopQP((Js,), np.array([0.01, 0.05, 0.0]), (LO,), (HI,)),
        "redundant-rows": CoopQP((redundant,), redundant @ (0.3 * HI), (LO,), (HI,)),
        "single-point": CoopQP((J,), J @ vertex, (LO,), (HI,)),
        "lower-equals-upper": CoopQP((J, J), J @ np.full(6, 0.1), (lo_eq, lo_eq),
                                     (hi_eq, hi_eq)),
        "near-singular-puma": scenarios.singular_team().qp(scenarios.SINGULAR_Q, 0.0),
    }


#: (solver, problem) -> what the backend does wrong there; the benchmark must catch it
#: (success False, found_disagrees True), not fail the test.
KNOWN_LIES = {
    ("qpsolvers:daqp", "rank2-infeasible"): "DAQP 0.7 reports optimal for an infeasible QP",
}


@pytest.fixture(scope="module")
def hard_set() -> ProblemSet:
    items = []
    for name, qp in hard_problems().items():
        res = exact_solve(qp)
        assert res.status in ("optimal", "infeasible"), (name, res.extras)
        items.append(ProblemItem(name, qp, res.x, tuple(np.zeros(m) for m in qp.ms), 0.0,
                                 res.y, res.z_box))
    return ProblemSet("hard", 0.01, items)


def test_hard_problems_are_what_they_claim(hard_set):
    feasible = {it.name: it.feasible for it in hard_set}
    assert feasible == {"infeasible-fast": False, "rank2-feasible": True,
                        "rank2-infeasible": False, "redundant-rows": True,
                        "single-point": True, "lower-equals-upper": True,
                        "near-singular-puma": True}
    assert np.linalg.matrix_rank(hard_set[1].qp.jacobians[0]) == 2
    assert np.linalg.matrix_rank(hard_set[3].qp.jacobians[0]) == 2
    single = hard_set[4]
    assert np.all(np.isclose(single.solution, single.qp.lb) | np.isclose(single.solution,
                                                                         single.qp.ub))
    assert np.linalg.svd(hard_set[6].qp.jacobians[0], compute_uv=False)[-1] < 1e-2


def _every_problem() -> dict:
    """Every solver on every problem (no per-solver subset of a cell, where the grid has one)."""
    return {"subsets": {}} if "subsets" in plan.GridConfig.__dataclass_fields__ else {}


@pytest.fixture(scope="module")
def hard_run(hard_set, tmp_path_factory):
    out = tmp_path_factory.mktemp("hard")
    mp = pytest.MonkeyPatch()
    mp.setattr(sets, "build_set", lambda spec, cfg: hard_set)
    names = tuple(solvers.available())
    cfg = plan.GridConfig(scenarios=("transport",), solvers=names, presets=("mid",),
                          modes=("cold",), count=len(hard_set), repeats=1, target_time_s=0.0,
                          time_limit_s=30.0, **_every_problem())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runner.run(cfg, out)
    mp.undo()
    with open(out / store.CSV_NAME, newline="") as f:
        return out, names, list(csv.DictReader(f))


def test_every_solver_on_every_hard_problem_is_recorded(hard_run, hard_set):
    out, names, rows = hard_run
    assert {(r["solver"], r["problem"]) for r in rows} == {
        (n, it.name) for n in names for it in hard_set}
    assert all(r["status"] in STATUSES for r in rows)


def test_infeasible_problems_are_reported_not_solved(hard_run):
    _, _, rows = hard_run
    for r in rows:
        if r["feasible"] == "True":
            continue
        if (r["solver"], r["problem"]) in KNOWN_LIES:
            assert r["found"] == "True" and r["success"] == "False"
            assert r["found_disagrees"] == "True"
            continue
        assert r["found"] == "False", (r["solver"], r["problem"], r["status"])
        assert r["status"] != "optimal"
        # success on an infeasible QP is reporting it; an error or a limit is a failure
        assert (r["success"] == "True") == (r["status"] == "infeasible"), (r["solver"], r)


def test_a_claimed_answer_on_a_hard_problem_is_checked_from_x(hard_run, hard_set):
    _, _, rows = hard_run
    items = {it.name: it for it in hard_set}
    for r in rows:
        if r["found"] != "True" or r["feasible"] != "True":
            continue
        # success is recomputed from x: residuals within the preset, never the status alone
        ok = max(float(r[c]) for c in ("primal_residual", "dual_residual", "duality_gap"))
        assert (r["success"] == "True") == (ok <= 1e-6), (r["solver"], r["problem"])
        assert np.isfinite(float(r["x_error"])) or r["success"] == "False"
    assert items  # the set was not empty


def test_success_and_failure_tables_count_the_hard_problems(hard_run):
    out, names, rows = hard_run
    df = report.load_results(out / store.CSV_NAME)
    table = report.success_table(df, "mid")
    assert set(table.index) >= set(names) - {"null"}
    for name in names:
        for kind, feasible in (("feasible", "True"), ("infeasible", "False")):
            mine = [r for r in rows if r["solver"] == name and r["feasible"] == feasible]
            rate = 100.0 * sum(r["success"] == "True" for r in mine) / len(mine)
            assert table.loc[name, f"cold, {kind}"] == pytest.approx(rate)
    failures = report.failures_table(df)
    failed = sum(r["success"] == "False" for r in rows)
    assert int(failures["count"].sum()) == failed


def test_singular_scenario_is_in_the_default_grid_and_generates():
    assert "singular" in [s.label for s in plan.GridConfig().sets()]
    assert "singular" in [s.label for s in plan.quick_config().sets()]
    ps = generator.problem_set("singular", count=4, period_s=0.01)
    assert ps.summary()["sigma_min"] < 1e-2
    assert all(it.feasible for it in ps)
    m = metrics.evaluate(ps[0].qp, exact_solve(ps[0].qp), ps[0].solution, "high")
    assert m.primal_residual <= 1e-9


def test_exact_reference_along_the_singular_task():
    # near-singular (sigma_min ~ 9e-3) and feasible all along, past the 0.22 s where a plain
    # Newton iteration stalls
    ps = generator.problem_set("singular", count=40, period_s=0.01)
    assert len(ps) == 40 and all(it.feasible for it in ps if it.t <= 0.22)
    def quadprog_finds(qp) -> bool:  # on writable copies: quadprog refuses read-only arrays
        problem = qpsolvers.Problem(*(None if a is None else a.copy()
                                      for a in qp.stacked().unpack()))
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a failure to run is no verdict
            return qpsolvers.solve_problem(problem, solver="quadprog").found

    assert quadprog_finds(ps[0].qp)
    for it in ps:  # certified answers, and infeasible verdicts that quadprog confirms
        if it.feasible:
            m = metrics.evaluate(it.qp, exact_solve(it.qp), it.solution, "high")
            assert m.primal_residual <= 1e-9, it.name
        else:
            assert not quadprog_finds(it.qp), it.name
