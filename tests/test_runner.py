"""The run on tiny hand-made problem sets: the CSV schema, warm priming, calibrated repeats,
resume, interruption, faults, the grid, set building and its cache, the check command."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from conftest import Interrupts, MinNorm, Sleeps, same, tiny_qp, tiny_set, unbounded

import solvers
from bench.cli import main as cli
from bench.measure import memory
from bench.measure.timing import Repeats, timed_solve
from bench.problems import cache as set_cache
from bench.run import config as plan
from bench.run import recipes as sets
from bench.run import runner, store
from bench.run.config import GridConfig, SetSpec
from bench.scenarios import registry as scenarios

#: The schema every results CSV has, in this order (report and store agree on it).
SCHEMA = (
    "problem", "solver", "preset", "runtime", "found", "primal_residual", "dual_residual",
    "duality_gap", "scenario", "k", "m", "n", "mode", "call_time", "prepare_time", "solve_time",
    "runtime_p95", "repeats", "iterations", "time_eps", "latency", "peak_memory",
    "optimality_gap", "x_error", "bound_violation", "status", "success", "found_disagrees",
    "feasible", "margin", "kappa_free", "duals", "host", "cpu", "reason",
)

REAL_BUILD_SET = sets.build_set  # the fixture below replaces it


@pytest.fixture(autouse=True)
def fakes(monkeypatch, doubles):
    monkeypatch.setattr(sets, "build_set", lambda spec, cfg: tiny_set(spec.label, cfg.count))
    # the tiny sets are 3-joint teams no builder makes: the registry's team check is the
    # builder's, replaced with it
    monkeypatch.setattr(scenarios, "check_team", lambda name, k=None, m=None: None)
    yield


def cfg(**kw) -> GridConfig:
    """A tiny grid, repeats not calibrated (target_time_s = 0: exactly `repeats` calls; no
    warm-up counts as a long solve, however busy the machine: a preempted 10 ms would make it
    one call)."""
    base = dict(scenarios=("random",), ks=(1,), ms=(3,), solvers=("t-minnorm", "null"),
                presets=("mid",), modes=("cold", "warm"), count=3, repeats=2, target_time_s=0.0,
                long_solve_s=plan.MAX_TIME_S)
    return GridConfig(**{**base, **kw})


def rows(out) -> list[dict]:
    with open(out / store.CSV_NAME, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_run_writes_the_schema_in_order(tmp_path):
    summary = runner.run(cfg(), tmp_path)
    with open(summary.csv, newline="") as f:
        assert tuple(next(csv.reader(f))) == SCHEMA == store.COLUMNS
    assert store.KEY == ("problem", "solver", "preset", "mode")
    got = rows(tmp_path)
    assert len(got) == 2 * 2 * 3 == summary.rows  # solvers x modes x problems
    mine = [r for r in got if r["solver"] == "t-minnorm"]
    assert all(r["success"] == "True" and r["status"] == "optimal" for r in mine)
    assert all(float(r["x_error"]) < 1e-12 and r["duals"] == "solver" for r in mine)
    assert {r["time_eps"] for r in mine} == {"2.0"} and {r["solve_time"] for r in mine} == {"1e-06"}
    assert all(r["k"] == "1" and r["m"] == "3" and r["n"] == "2" and r["preset"] == "mid"
               and r["repeats"] == "2" and r["host"] and r["cpu"] for r in got)
    # the timed region is part of the whole call, the preparation outside it
    assert all(0 < float(r["runtime"]) < float(r["call_time"]) for r in mine)
    assert all(float(r["runtime"]) <= float(r["runtime_p95"]) for r in mine)
    # bytes of the extra untimed solve: a number >= 0, NaN only where /proc cannot reset it
    peaks = [float(r["peak_memory"]) for r in got]
    measurable = not math.isnan(memory.peak_memory(lambda: None))
    assert all(p >= 0 if measurable else math.isnan(p) for p in peaks)
    null = [r for r in got if r["solver"] == "null"]
    assert all(r["found"] == "False" and r["success"] == "False" for r in null)
    meta = json.loads(summary.meta.read_text())
    assert meta["machine"]["cpu"] and meta["machine"]["python"]
    assert meta["harness_overhead"]["median_s"] > 0 and "t-minnorm" in meta["solvers"]
    assert meta["timing"]["repeats"] == {"least": 2, "target_s": 0.0, "most": 1000,
                                         "wall_s": 0.25}


def test_warm_mode_primes_with_the_two_earlier_qps(tmp_path):
    runner.run(cfg(solvers=("t-minnorm",), modes=("warm",), repeats=2), tmp_path)
    pset = tiny_set("random-k1-m3", 3)
    calls = MinNorm.calls[1:]  # the first call is the warm-up (no peak-memory solve)
    # per item: its timed calls (each primed afresh), then one untimed peak-memory solve
    item0, item1, item2 = calls[:3], calls[3:8], calls[8:]
    assert all(same(c[1], pset[0].qp) and c[2] is None for c in item0)  # no history: cold
    for prime, timed in zip(item1[:-1:2], item1[1:-1:2], strict=True):  # one earlier QP
        assert same(prime[1], pset[0].qp) and prime[2] is None
        assert same(timed[1], pset[1].qp) and np.array_equal(timed[2].x, unbounded(pset[0].qp)[0])
    assert len(item2) == 2 * 3 + 1
    for first, second, timed in zip(item2[:-1:3], item2[1:-1:3], item2[2:-1:3], strict=True):
        assert same(first[1], pset[0].qp) and first[2] is None  # t - 2 T_s from nothing
        assert same(second[1], pset[1].qp) and np.array_equal(second[2].x, unbounded(pset[0].qp)[0])
        assert same(timed[1], pset[2].qp) and np.array_equal(timed[2].x, unbounded(pset[1].qp)[0])
        assert np.array_equal(timed[2].previous[0], unbounded(pset[0].qp)[0])  # the one before
        assert timed[0] is first[0]  # one instance
    for item, it in zip((item0, item1, item2), pset, strict=True):  # the peak solve: last,
        *_, timed, peak = item  # the item's QP from the last timed call's start, not re-primed
        assert same(peak[1], it.qp) and peak[2] is timed[2] and peak[0] is timed[0]
    assert len({c[0] for c in calls}) == 1  # one instance for the whole set
    assert {r["repeats"] for r in rows(tmp_path)} == {"2"}  # the peak solve is not counted
    MinNorm.calls = []
    runner.run(cfg(solvers=("t-minnorm",), modes=("cold",), repeats=1), tmp_path, force=True)
    assert all(c[2] is None for c in MinNorm.calls)
    timed, peaks = MinNorm.calls[1::2], MinNorm.calls[2::2]
    assert all(same(c[1], it.qp) for c, it in zip(timed, pset, strict=True))
    assert all(p[0] is t[0] and same(p[1], t[1]) for t, p in zip(timed, peaks, strict=True))
    assert len({c[0] for c in timed}) == len(timed)  # a fresh solver each timed call


def test_planned_solves_count_the_calls_priming_included(tmp_path):
    config = cfg(solvers=("t-minnorm",), repeats=2)
    runner.run(config, tmp_path)
    # cold: warm-up + 3 x (2 timed + 1 peak-memory solve); warm: warm-up + 2 x (1 + 2 + 3)
    # + 3 peak-memory solves: items 0, 1 have a short history, the warm-ups no peak solve
    assert len(MinNorm.calls) == 10 + 16
    assert len(MinNorm.calls) == config.planned_solves() - 3 * 2


def test_repeats_are_calibrated_to_the_target_time():
    qp = tiny_qp()
    fast = timed_solve(MinNorm(), qp, (), Repeats(2, 2e-3, 5000, 10.0))
    assert sum(fast.runtime) >= 2e-3 and fast.repeats > 2  # microsecond solves: many calls
    assert sum(fast.runtime[:-1]) < 2e-3  # and no call more than needed
    capped = timed_solve(MinNorm(), qp, (), Repeats(2, 10.0, 40, 10.0))
    assert capped.repeats == 40
    walled = timed_solve(MinNorm(), qp, (), Repeats(2, 10.0, 10**6, 0.02))
    assert 2 <= walled.repeats < 10**6  # the wall cap ends it (how soon depends on the load)
    assert timed_solve(MinNorm(), qp, (), Repeats(3, 0.0, 1000, 10.0)).repeats == 3
    Sleeps.seconds = 0.002
    slow = timed_solve(Sleeps(), qp, (), Repeats(2, 1e-3, 1000, 10.0))
    assert slow.repeats == 2  # the fewest calls already exceed the target
    # a double without the template's clock: its runtime is the call's wall time
    assert slow.runtime == slow.call_time and all(math.isnan(t) for t in slow.solve_time)


def test_slow_solvers_are_timed_once_and_fast_ones_calibrated(tmp_path):
    Sleeps.seconds = 0.02
    runner.run(cfg(solvers=("t-sleeps", "t-minnorm"), modes=("cold",), repeats=2,
                   target_time_s=1e-3, long_solve_s=0.01), tmp_path)
    got = {r["solver"]: r for r in rows(tmp_path)}
    assert got["t-sleeps"]["repeats"] == "1"
    assert int(got["t-minnorm"]["repeats"]) > 2


def test_resume_skips_finished_rows(tmp_path):
    runner.run(cfg(), tmp_path)
    path = tmp_path / store.CSV_NAME
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-2]))  # lose the last two rows (both null, warm)
    MinNorm.calls = []
    summary = runner.run(cfg(), tmp_path, resume=True)
    assert summary.rows == 2 and summary.skipped == len(lines) - 3
    assert MinNorm.calls == []  # every t-minnorm row was done: not solved again
    before = list(csv.DictReader(lines))
    assert [[r[c] for c in store.KEY] for r in rows(tmp_path)] == [
        [r[c] for c in store.KEY] for r in before]


def test_interrupted_run_keeps_finished_rows_then_resume_completes(tmp_path):
    Interrupts.after = 1 + 2 * 3 + 1  # warm-up, two problems x (2 timed + peak), then Ctrl-C
    with pytest.raises(KeyboardInterrupt):
        runner.run(cfg(solvers=("t-ctrlc",), modes=("cold",)), tmp_path)
    kept = rows(tmp_path)
    assert [r["problem"] for r in kept] == ["random-k1-m3-0000", "random-k1-m3-0001"]
    Interrupts.after = 10**9
    runner.run(cfg(solvers=("t-ctrlc",), modes=("cold",)), tmp_path, resume=True)
    assert len(rows(tmp_path)) == 3


def test_faults_become_rows_with_reasons(tmp_path):
    Sleeps.seconds = 0.05
    runner.run(cfg(solvers=("t-raises", "t-size", "t-sleeps"), modes=("cold",), repeats=3,
                   time_limit_s=0.01), tmp_path)
    got = {r["solver"]: r for r in rows(tmp_path)}
    assert got["t-raises"]["status"] == "error"
    assert "backend exploded" in got["t-raises"]["reason"]
    assert got["t-size"]["success"] == "False" and "wrong size" in got["t-size"]["reason"]
    assert got["t-size"]["found_disagrees"] == "True"
    assert got["t-sleeps"]["status"] == "time_limit" and got["t-sleeps"]["found"] == "False"
    assert float(got["t-sleeps"]["runtime"]) >= 0.05 and got["t-sleeps"]["repeats"] == "1"


def test_infeasible_item_succeeds_only_when_reported_infeasible(tmp_path, monkeypatch):
    monkeypatch.setattr(sets, "build_set",
                        lambda spec, c: tiny_set(spec.label, c.count, infeasible_last=True))
    runner.run(cfg(solvers=("t-minnorm", "t-raises"), modes=("cold",)), tmp_path)
    last = {r["solver"]: r for r in rows(tmp_path) if r["feasible"] == "False"}
    assert last["t-minnorm"]["found"] == "False" and last["t-minnorm"]["status"] == "infeasible"
    assert last["t-minnorm"]["success"] == "True"
    assert last["t-raises"]["success"] == "False"  # an error is no verdict of infeasibility


def test_resume_refuses_a_cut_line_or_another_header(tmp_path):
    runner.run(cfg(), tmp_path)
    path = tmp_path / store.CSV_NAME
    path.write_text(path.read_text()[:-5])
    with pytest.raises(ValueError, match="partial line"):
        runner.run(cfg(), tmp_path, resume=True)
    path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="header"):
        runner.run(cfg(), tmp_path, resume=True)


def test_default_grid_and_sweeps():
    labels = [s.label for s in GridConfig().sets() if not s.infeasible]
    fixed = [n for n in scenarios.names(in_grid=True) if not scenarios.entry(n).any_team]
    assert labels[:2] == ["transport", "tracking"]
    assert {"singular", "pandas_tray"} <= set(fixed)  # the hard and the real-robot cells
    assert [name for name in labels if not name.startswith("random")] == fixed  # once each
    assert len(labels) == len(fixed) + 7 + 7 - 1  # (k=2, m=6) is in both sweeps once
    assert "random-k64-m6" in labels and "random-k2-m30" in labels
    only_k = GridConfig(scenarios=("random",), ks=(1, 4)).sets()
    assert [s.label for s in only_k] == ["random-k1-m6", "random-k4-m6"]
    mixed = GridConfig(scenarios=("random",), ks=(3,), ms=((4, 6, 7),)).sets()
    assert mixed[0].label == "random-k3-m4_6_7"  # the problem names' m token
    assert "null" not in GridConfig().solver_names()
    assert "singular" in [s.label for s in plan.quick_config().sets()]


def test_toml_config_and_bad_values(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text('scenarios = ["random"]\nks = [2]\nms = [6, [4, 6]]\nsolvers = ["t-exact"]\n')
    loaded = plan.load_config(path)
    assert loaded.ks == (2,) and loaded.ms == (6, (4, 6)) and loaded.solvers == ("t-exact",)
    path.write_text("colour = 1\n")
    with pytest.raises(ValueError, match="unknown key"):
        plan.load_config(path)
    with pytest.raises(ValueError, match="mode"):
        GridConfig(modes=("hot",))
    with pytest.raises(ValueError, match="unknown solver"):
        GridConfig(solvers=("nope",)).solver_names()
    path.write_text('ks = "x"\n')  # refused when loaded, not when the set is built
    with pytest.raises(ValueError, match="ks must list positive arm counts"):
        plan.load_config(path)
    with pytest.raises(ValueError, match="ms must list positive joint counts"):
        GridConfig(ms=(6, (4, 0)))
    for key, value in (("max_repeats", 0), ("target_time_s", -1.0), ("max_repeat_wall_s", 0.0),
                       ("long_solve_s", math.nan), ("repeats", True)):
        with pytest.raises(ValueError, match=key):
            GridConfig(**{key: value})
    with pytest.raises(ValueError, match="unknown scenario 'orbit'; choose one of transport"):
        GridConfig(scenarios=("orbit",))


def test_cli_run_and_user_errors(tmp_path, capsys):
    code = cli.main(["run", "--scenario", "random", "--k", "1", "--m", "3", "--solvers",
                     "t-exact", "--presets", "low", "--modes", "cold", "--count", "2",
                     "--repeats", "1", "--out", str(tmp_path)])
    assert code == 0 and len(rows(tmp_path)) == 2
    assert cli.main(["run", "--solvers", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown solver" in capsys.readouterr().err


def test_check_agreement_passes_and_flags_disagreement(monkeypatch, capsys):
    import bench.problems.agreement

    monkeypatch.setattr(bench.problems.agreement, "load",
                        lambda: tiny_set("agree", 3, k=2, infeasible_last=True))
    assert cli.main(["check", "--solvers", "t-exact"]) == 0
    assert cli.main(["check", "--solvers", "t-exact,null"]) == 1
    out = capsys.readouterr().out
    assert "DISAGREE null on agree-0000" in out
    assert cli.main(["check", "--solvers", ","]) == 2  # checking nothing is no pass
    assert "names no solver" in capsys.readouterr().err


def test_recipes_follow_the_registry():
    default = sets.recipe(SetSpec("transport"), GridConfig())
    assert default.bounds == "benchmark" and default.period_s == 0.05 and default.budget == 0.5
    paper = sets.recipe(SetSpec("transport"), GridConfig(paper_bounds=True))
    assert paper.bounds == "paper" and paper.period_s == 0.01 and paper.budget is None
    singular = sets.recipe(SetSpec("singular"), GridConfig())
    assert singular.bounds == "paper" and singular.span_s == 0.2 and singular.budget == 0.5
    assert sets.span_count("singular") == 21 and sets.span_count("transport") is None
    with pytest.raises(ValueError, match="singular set spans at most"):
        set_cache.generate(sets.recipe(SetSpec("singular"), GridConfig(count=40)))
    with pytest.raises(ValueError, match="period_s"):
        GridConfig(period_s=-1.0)


def test_build_set_caches_by_parameters(tmp_path, monkeypatch):
    monkeypatch.setenv("DUALNET_BENCH_CACHE", str(tmp_path))
    built = []

    def generate(recipe):
        built.append(recipe)
        return tiny_set(f"{recipe.scenario}-{recipe.count}", recipe.count)

    monkeypatch.setattr(set_cache, "generate", generate)
    spec = SetSpec("random", 2, 6)
    first = REAL_BUILD_SET(spec, GridConfig(count=2))
    again = REAL_BUILD_SET(spec, GridConfig(count=2))
    assert len(built) == 1 and [it.name for it in again] == [it.name for it in first]
    np.testing.assert_array_equal(again[1].solution, first[1].solution)
    assert [len(it.history) for it in again] == [0, 1]  # the history is stored with the set
    REAL_BUILD_SET(spec, GridConfig(count=3))  # other parameters: another file
    REAL_BUILD_SET(spec, GridConfig(count=2, cache=False))
    assert len(built) == 3 and len(list(tmp_path.glob("*.npz"))) == 2
    next(tmp_path.glob("*.npz")).write_bytes(b"damaged")
    REAL_BUILD_SET(spec, GridConfig(count=2))
    REAL_BUILD_SET(spec, GridConfig(count=3))
    assert len(built) == 4  # the damaged file was rebuilt, the other one reused


def test_default_sets_have_active_bounds_that_pinv_misses():
    """The default transport set (eta tightened) has an active bound; pinv, which ignores the
    bounds, is then unsuccessful there; the singular set is near-singular."""
    from bench.measure import metrics

    pset = REAL_BUILD_SET(SetSpec("transport"), GridConfig(count=3, cache=False))
    active = [it for it in pset if it.feasible and it.active().any()]
    assert active and len({it.name for it in pset}) == 3
    assert all(len(it.history) == 2 for it in pset[1:])  # spread over a lap: full histories
    pinv = solvers.make("pinv", "mid")
    for it in active:
        result = pinv.solve(it.qp)
        m = metrics.evaluate(it.qp, result, it.solution, "mid")
        assert not metrics.is_success(result.found, m, "mid", True)
    singular = REAL_BUILD_SET(SetSpec("singular"), GridConfig(count=3, cache=False))
    s = singular.summary()
    assert s["sigma_min"] < 1e-2 and s["infeasible"] == 0 and s["t_range_s"] == (0.0, 0.2)


def test_cli_run_flags_for_bounds_and_cache():
    parse = cli.build_parser().parse_args
    plain = cli._run_config(parse(["run", "--paper-bounds", "--no-cache"]))
    assert plain.paper_bounds is True and plain.cache is False
    default = cli._run_config(parse(["run"]))
    assert default.paper_bounds is False and default.cache is True and default.period_s is None
    assert parse(["run", "--m", "6,4_6_7,4-5"]).m == [6, (4, 6, 7), (4, 5)]



def test_a_job_travels_alone_and_gives_the_same_rows(tmp_path):
    """The executor seam: a pickled job run by run_job alone (as on another machine) gives the
    rows the run wrote."""
    import pickle

    from bench.measure.timing import InProcess
    from bench.run.executor import run_job

    config = cfg(solvers=("t-minnorm",), modes=("warm",))
    runner.run(config, tmp_path)
    spec = config.sets()[0]
    job = next(plan.jobs(config, [(spec, tiny_set(spec.label, 3))], ["t-minnorm"], set()))
    alone = list(run_job(pickle.loads(pickle.dumps(job)), InProcess()))
    keep = ("problem", "solver", "preset", "mode", "found", "status", "iterations", "repeats")
    assert [{k: str(r[k]) for k in keep} for r in alone] == [
        {k: r[k] for k in keep} for r in rows(tmp_path)]
    done = {(alone[0]["problem"], "t-minnorm", "mid", "warm")}
    skipping = next(plan.jobs(config, [(spec, tiny_set(spec.label, 3))], ["t-minnorm"], done))
    assert [r["problem"] for r in run_job(skipping, InProcess())] == [
        r["problem"] for r in alone[1:]]
