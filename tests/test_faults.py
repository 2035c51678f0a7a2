"""Faults during a run: a solver that raises, returns garbage, overruns, aborts the process, or
is interrupted by Ctrl-C; damaged results files; two runs on one folder."""

from __future__ import annotations

import csv
import os
import subprocess

import pytest
from conftest import Exact, exact_answer

import solvers
from bench.analysis import report
from bench.cli import main as cli
from bench.measure import isolate
from bench.run import recipes as sets
from bench.run import runner, store
from bench.run.config import GridConfig

pytestmark = pytest.mark.usefixtures("small_grid")


class InterruptsOn(Exact):
    """Raises KeyboardInterrupt (as Ctrl-C would) when it meets `qp` while `armed`."""

    armed = True

    def __init__(self, qp, preset="mid", **options):
        super().__init__(preset, **options)
        self._qp = qp

    def solve(self, qp, warm=None):
        if InterruptsOn.armed and qp is self._qp:
            raise KeyboardInterrupt
        return exact_answer(qp)


def cfg(names, **kw) -> GridConfig:
    base = dict(scenarios=("random",), ks=(1,), ms=(4,), solvers=tuple(names),
                presets=("mid",), modes=("cold", "warm"), count=3, repeats=1,
                target_time_s=0.0, time_limit_s=5.0)
    return GridConfig(**{**base, **kw})


def rows(out) -> list[dict]:
    with open(out / store.CSV_NAME, newline="") as f:
        return list(csv.DictReader(f))


def by_solver(out) -> dict[str, list[dict]]:
    out_rows: dict[str, list[dict]] = {}
    for r in rows(out):
        out_rows.setdefault(r["solver"], []).append(r)
    return out_rows


def test_raise_garbage_and_broken_constructor_become_rows(tmp_path):
    names = ["t-exact", "t-raises", "t-nan", "t-size", "t-none", "t-ctor"]
    runner.run(cfg(names), tmp_path)
    got = by_solver(tmp_path)
    assert set(got) == set(names)
    assert all(len(rs) == 6 for rs in got.values())  # 3 problems x 2 modes, none lost
    assert all(r["success"] == "True" for r in got["t-exact"])
    expect = {"t-raises": "RuntimeError: backend exploded",
              "t-nan": "NaN/inf", "t-size": "wrong size",
              "t-none": "not a Result", "t-ctor": "cannot construct"}
    for name, text in expect.items():
        for r in got[name]:
            assert r["success"] == "False", name
            assert text in r["reason"], (name, r["reason"])
    assert all(r["status"] == "error" for r in got["t-raises"] + got["t-ctor"])


def test_overrun_is_time_limit_in_process(tmp_path):
    runner.run(cfg(["t-sleeps"], time_limit_s=0.1, modes=("cold",)), tmp_path)
    got = rows(tmp_path)
    assert len(got) == 3
    assert all(r["status"] == "time_limit" and "limit" in r["reason"] for r in got)
    assert all(r["success"] == "False" for r in got)


def test_isolate_abort_is_a_recorded_failure_and_the_run_goes_on(tmp_path):
    runner.run(cfg(["t-abort", "t-exact"]), tmp_path, isolate=True)
    got = by_solver(tmp_path)
    assert len(got["t-abort"]) == 6 and len(got["t-exact"]) == 6
    for r in got["t-abort"]:
        assert r["status"] == "error"
        assert r["reason"] == "worker died: signal SIGABRT"
    assert all(r["success"] == "True" for r in got["t-exact"])  # a fresh worker took over


def test_isolate_time_limit_kills_the_worker(tmp_path):
    config = cfg(["t-sleeps"], time_limit_s=0.05, modes=("cold",), count=1)
    with isolate.Isolated() as worker:
        spec = isolate.SolveSpec("t-sleeps", "mid", {}, "cold")
        qp = sets.build_set(None, config)[0].qp
        timing = worker.solve(spec, qp, None, 1, 0.05, deadline_s=0.1)
        # killed at its deadline, not waited for (the reason names it; no clock is read here)
        assert timing.result.status == "time_limit" and "killed after 0.1 s" in timing.reason
        assert worker.restarts == 1
        good = worker.solve(isolate.SolveSpec("t-exact", "mid"), qp, None, 1, 5.0)
        assert good.result.found  # the restarted worker answers


def test_isolated_rows_match_in_process_rows(tmp_path):
    names = ["t-exact", "t-raises", "osqp"]  # osqp: deterministic and stateful
    runner.run(cfg(names), tmp_path / "a")
    runner.run(cfg(names), tmp_path / "b", isolate=True)
    keep = ("problem", "solver", "mode", "found", "status", "success", "reason", "x_error",
            "iterations")
    a = [{k: r[k] for k in keep} for r in rows(tmp_path / "a")]
    b = [{k: r[k] for k in keep} for r in rows(tmp_path / "b")]
    assert a == b


def test_warm_rows_resume_the_primed_state_in_process_and_isolated(tmp_path):
    for out, isolated in (("a", False), ("b", True)):
        runner.run(cfg(["t-remembers"], modes=("warm",), repeats=2), tmp_path / out,
                   isolate=isolated)
    keep = ("problem", "found", "status", "success", "iterations", "x_error")
    a = [{k: r[k] for k in keep} for r in rows(tmp_path / "a")]
    b = [{k: r[k] for k in keep} for r in rows(tmp_path / "b")]
    assert a == b
    # t = 0 has no previous QP (from nothing); later items resume the primed solve's own state
    assert [r["iterations"] for r in a] == ["3", "1", "1"]


def test_describe_exit():
    assert isolate.describe_exit(-6) == "signal SIGABRT"
    assert isolate.describe_exit(-11) == "signal SIGSEGV"
    assert isolate.describe_exit(3) == "exit code 3"


@pytest.mark.parametrize("isolated", [False, True])
def test_ctrl_c_keeps_rows_prints_resume_then_resume_completes(tmp_path, capsys, isolated):
    argv = ["run", "--scenario", "random", "--k", "1", "--m", "4", "--solvers", "t-ctrlc",
            "--presets", "mid", "--modes", "cold", "--count", "3", "--repeats", "1",
            "--target-time-s", "0", "--out", str(tmp_path)] + (["--isolate"] if isolated else [])
    third = sets.build_set(None, None)[2].qp
    if not isolated:  # Ctrl-C as the third problem is solved (however many solves precede it)
        solvers.register("t-ctrlc", lambda preset="mid", **kw: InterruptsOn(third, preset))
    if isolated:  # in the worker Ctrl-C is ignored; the parent's KeyboardInterrupt is the test
        solvers.register("t-ctrlc", Exact)
        real = isolate.Isolated.solve
        calls = {"n": 0}

        def interrupting(self, *a, **kw):
            calls["n"] += 1
            if calls["n"] == 4:
                raise KeyboardInterrupt
            return real(self, *a, **kw)

        isolate.Isolated.solve = interrupting
    try:
        assert cli.main(argv) == 130
    finally:
        if isolated:
            isolate.Isolated.solve = real
    err = capsys.readouterr().err
    assert "--resume" in err and "finished rows kept" in err
    kept = rows(tmp_path)
    assert len(kept) == 2  # warm-up + 2 solves done before the interrupt on the 3rd problem
    assert not (tmp_path / "results.csv.lock").exists()  # the lock is released
    InterruptsOn.armed = False
    assert cli.main(argv + ["--resume"]) == 0
    assert [r["problem"] for r in rows(tmp_path)] == [it.name for it in sets.build_set(
        None, None)]


def _write_run(tmp_path):
    runner.run(cfg(["t-exact"], modes=("cold",)), tmp_path)
    return tmp_path / store.CSV_NAME


@pytest.mark.parametrize("damage, message", [
    (lambda text: text[:-7], "partial line"),
    (lambda text: "problem,solver\n" + text.split("\n", 1)[1], "header"),
    (lambda text: text + "junk,row\n", "malformed rows"),
    (lambda text: text.replace(",cold,", ",cold,extra,", 1), "malformed rows"),
])
def test_resume_detects_a_damaged_csv(tmp_path, capsys, damage, message):
    path = _write_run(tmp_path)
    path.write_text(damage(path.read_text()))
    before = path.read_text()
    code = cli.main(["run", "--scenario", "random", "--k", "1", "--m", "4", "--solvers",
                     "t-exact", "--presets", "mid", "--modes", "cold", "--count", "3",
                     "--repeats", "1", "--target-time-s", "0", "--time-limit-s", "5",
                     "--out", str(tmp_path), "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert path.read_text() == before  # nothing merged into it


def test_a_second_run_on_the_same_results_is_refused(tmp_path, capsys):
    held = store.ResultsLock(tmp_path / store.CSV_NAME)  # a live run's lock
    lock = tmp_path / "results.csv.lock"
    try:
        with pytest.raises(ValueError, match="another run"):
            runner.run(cfg(["t-exact"]), tmp_path)
        code = cli.main(["run", "--scenario", "random", "--k", "1", "--m", "4", "--solvers",
                         "t-exact", "--count", "3", "--out", str(tmp_path)])
        assert code == 2 and f"another run (PID {os.getpid()}" in capsys.readouterr().err
        assert lock.exists() and not (tmp_path / store.CSV_NAME).exists()
    finally:
        held.release()
    assert not lock.exists()


def test_a_stale_lock_is_taken_over_and_released(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock = tmp_path / "results.csv.lock"
    lock.write_text(f"{os.uname().nodename} {dead.pid}\n")
    runner.run(cfg(["t-exact"], modes=("cold",)), tmp_path)
    assert len(rows(tmp_path)) == 3 and not lock.exists()
    lock.write_text("garbage")
    runner.run(cfg(["t-exact"], modes=("cold",)), tmp_path, force=True)
    assert not lock.exists()


def test_failures_are_counted_per_solver_and_reason_in_the_report(tmp_path):
    runner.run(cfg(["t-exact", "t-raises", "t-nan"], modes=("cold",)), tmp_path)
    df = report.load_results(tmp_path / store.CSV_NAME)
    table = report.failures_table(df).reset_index()
    counts = {(r.solver, r.status): r["count"] for _, r in table.iterrows()}
    assert counts == {("t-nan", "optimal"): 3, ("t-raises", "error"): 3}
    text = report.write_report(tmp_path).read_text()
    assert "## Failures" in text and "backend exploded" in text
