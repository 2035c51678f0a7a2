"""A hostile user's inputs: no run loses finished rows, no bad value crashes a run, every
mistake is one line with exit 2, and no worker outlives its run."""

from __future__ import annotations

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_GRID, Exact, cli_call, exact_answer

import solvers
from bench.cli import main as cli
from bench.measure import isolate
from bench.problems import cache as set_cache
from bench.problems import generator
from bench.problems.sets import ProblemSet
from bench.run import config as plan
from bench.run import executor, runner, store
from bench.run import recipes as sets
from solvers.base import Result

ROOT = Path(__file__).resolve().parents[1]
REAL_BUILD = sets.build_set  # the cache tests build for real


pytestmark = pytest.mark.usefixtures("small_grid")


def one_line_error(code: int, err: str, bar: bool = False) -> str:
    """The one error line (after the progress bar's lines where the run had started)."""
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert code == 2, err
    assert "Traceback" not in err and (bar or len(lines) == 1), err
    assert "error" in lines[-1]
    return lines[-1]


def finished(out: Path, capsys) -> bytes:
    assert cli_call(["run", *TINY_GRID, "--out", str(out)], capsys)[0] == 0
    return (out / store.CSV_NAME).read_bytes()


def read_rows(out: Path) -> list[dict]:
    with open(out / store.CSV_NAME, newline="") as f:
        return list(csv.DictReader(f))


# --- a run never truncates rows -------------------------------------------------------------
@pytest.mark.parametrize("extra", [
    ["--m", "2"], ["--seed", "-1"], ["--solvers", ""], ["--scenario", ""], ["--k", ""],
    ["--modes", ""], ["--presets", ""], [],
], ids=lambda a: " ".join(a) or "same command")
def test_a_run_into_a_finished_folder_keeps_its_rows(tmp_path, capsys, extra):
    before = finished(tmp_path, capsys)
    code, err = cli_call(["run", *TINY_GRID, *extra, "--out", str(tmp_path)], capsys)
    one_line_error(code, err)
    assert (tmp_path / store.CSV_NAME).read_bytes() == before
    assert not (tmp_path / "results.csv.lock").exists()


@pytest.mark.parametrize("flag", ["--solvers", "--scenario", "--k", "--m", "--presets",
                                  "--modes"])
def test_empty_lists_are_one_line_errors(tmp_path, capsys, flag):
    line = one_line_error(*cli_call(["run", *TINY_GRID, flag, "", "--out", str(tmp_path)], capsys))
    assert "empty" in line and not (tmp_path / store.CSV_NAME).exists()


def test_force_replaces_and_keeps_the_old_rows_aside(tmp_path, capsys, monkeypatch):
    before = finished(tmp_path, capsys)

    def broken(spec, cfg):
        raise ValueError("each m must be an integer from 4 to 64, got 2.")

    monkeypatch.setattr(sets, "build_set", broken)
    one_line_error(*cli_call(["run", *TINY_GRID, "--force", "--out", str(tmp_path)], capsys),
                   bar=True)
    assert (tmp_path / "results.csv.bak").read_bytes() == before  # the old rows survive


def test_toml_period_overflow_is_refused_before_the_csv_is_touched(tmp_path, capsys):
    before = finished(tmp_path, capsys)
    toml = tmp_path / "grid.toml"
    toml.write_text("period_s = 1e308\n")
    code, err = cli_call(["run", *TINY_GRID, "--config", str(toml), "--out", str(tmp_path),
                          "--force"], capsys)
    assert "period_s" in one_line_error(code, err)
    assert (tmp_path / store.CSV_NAME).read_bytes() == before


# --- meta.json and resume -------------------------------------------------------------------
class InterruptsOn(Exact):
    """Ctrl-C (KeyboardInterrupt) when it meets the QP `target` while `armed`."""

    armed, target = True, None

    def solve(self, qp, warm=None):
        if InterruptsOn.armed and qp is InterruptsOn.target:
            raise KeyboardInterrupt
        return exact_answer(qp)


def interrupted(out: Path, capsys, small_set, extra=()) -> list[str]:
    solvers.register("t-stop", InterruptsOn)
    InterruptsOn.armed, InterruptsOn.target = True, small_set[2].qp
    argv = ["run", *TINY_GRID, "--solvers", "t-stop", *extra, "--out", str(out)]
    assert cli_call(argv, capsys)[0] == 130
    InterruptsOn.armed = False
    return argv


def test_meta_is_written_when_the_run_starts_and_resume_checks_it(tmp_path, capsys, small_set):
    argv = interrupted(tmp_path, capsys, small_set)
    meta = json.loads((tmp_path / store.META_NAME).read_text())
    assert meta["status"] == "running" and len(meta["run_id"]) == 32
    assert meta["config"]["count"] == 3
    for other in (["--seed", "5"], ["--period-s", "0.07"], ["--time-limit-s", "9"]):
        line = one_line_error(*cli_call(argv + other + ["--resume"], capsys))
        assert "cannot resume" in line and other[0][2:].replace("-", "_") in line
    assert cli_call(argv + ["--resume"], capsys)[0] == 0
    done = json.loads((tmp_path / store.META_NAME).read_text())
    assert done["run_id"] == meta["run_id"] and done["status"] == "finished"
    assert done["resumes"] == 1 and len(read_rows(tmp_path)) == 3
    solvers.unregister("t-stop")


def test_a_forced_run_of_another_count_resumes_against_its_own_meta(tmp_path, capsys,
                                                                      small_set):
    finished(tmp_path, capsys)  # a finished count-3 run
    argv = interrupted(tmp_path, capsys, small_set, ["--count", "2", "--force"])
    argv.remove("--force")
    assert cli_call(argv + ["--resume"], capsys)[0] == 0
    solvers.unregister("t-stop")


@pytest.mark.parametrize("meta, words", [
    (None, "no meta.json beside it"),
    ("[1, 2]", "not a run's meta JSON"),
    ("{not json", "not valid JSON"),
    ('{"config": 3}', "not a run's meta JSON"),
])
def test_resume_refuses_a_csv_without_its_meta(tmp_path, capsys, meta, words):
    before = finished(tmp_path, capsys)
    path = tmp_path / store.META_NAME
    path.unlink() if meta is None else path.write_text(meta)
    argv = ["run", *TINY_GRID, "--resume", "--out", str(tmp_path)]
    line = one_line_error(*cli_call(argv, capsys))
    assert words in line
    assert (tmp_path / store.CSV_NAME).read_bytes() == before
    assert not (tmp_path / "results.csv.lock").exists()


def _edit_cell(text: str, column: str, value: str, line: int = 1) -> str:
    rows = list(csv.reader(text.splitlines()))
    rows[line][list(store.COLUMNS).index(column)] = value
    return "".join(store.csv_line(r).decode() for r in rows)


@pytest.mark.parametrize("damage, words", [
    (lambda t: t + t.splitlines(keepends=True)[1], "twice"),
    (lambda t: _edit_cell(t, "runtime", "fast"), "column runtime holds 'fast', not a number"),
    (lambda t: _edit_cell(t, "iterations", "many"), "column iterations holds 'many'"),
    (lambda t: _edit_cell(t, "solver", ""), "column solver holds '', an empty cell"),
    (lambda t: _edit_cell(t, "problem", " "), "column problem holds ' ', an empty cell"),
    (lambda t: _edit_cell(t, "found", "maybe"), "not True or False"),
    (lambda t: _edit_cell(t, "status", "awesome"), "not one of"),
    (lambda t: _edit_cell(t, "solver", "osqp"), "a row of another run"),
    (lambda t: _edit_cell(t, "m", "7"), "a row of another run"),
    (lambda t: t + '"unterminated,quote\n', "not a well-formed CSV"),
    (lambda t: t[:-1] + '"\n', "not a well-formed CSV"),
])
def test_resume_parses_the_csv_strictly(tmp_path, capsys, damage, words):
    finished(tmp_path, capsys)
    path = tmp_path / store.CSV_NAME
    path.write_text(damage(path.read_text()))
    before = path.read_bytes()
    argv = ["run", *TINY_GRID, "--resume", "--out", str(tmp_path)]
    line = one_line_error(*cli_call(argv, capsys))
    assert words in line and str(path) in line
    assert path.read_bytes() == before


def test_the_strict_parser_accepts_what_the_runner_writes(tmp_path, capsys):
    finished(tmp_path, capsys)  # near miss of the family above: an untouched file resumes
    assert cli_call(["run", *TINY_GRID, "--resume", "--out", str(tmp_path)], capsys)[0] == 0
    assert len(read_rows(tmp_path)) == 3


# --- garbage in a Result --------------------------------------------------------------------
def _garbage(field: str, value):
    class Garbage(Exact):
        name = f"t-bad-{field}"

        def solve(self, qp, warm=None):
            result = exact_answer(qp)
            setattr(result, field, value)  # after construction: no check of its own ran
            return result

    return Garbage


class Exits(Exact):
    name = "t-exit"

    def solve(self, qp, warm=None):
        raise SystemExit(3)


GARBAGE = [("iterations", "many"), ("iterations", None), ("iterations", -1),
           ("iterations", True), ("z_box", "zz"), ("y", ["a"]), ("x", "xx"),
           ("x", np.zeros((2, 2))), ("status", "awesome"), ("found", "yes"),
           ("extras", None)]


def test_bad_result_fields_and_system_exit_are_error_rows_and_the_run_goes_on(tmp_path):
    names = []
    for field, value in GARBAGE:
        name = f"t-bad-{field}-{len(names)}"
        solvers.register(name, _garbage(field, value))
        names.append(name)
    solvers.register("t-exit", Exits)
    config = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,),
                             solvers=(*names, "t-exit", "t-exact"), presets=("mid",),
                             modes=("cold", "warm"), count=3, repeats=1, target_time_s=0.0)
    runner.run(config, tmp_path)
    got: dict[str, list[dict]] = {}
    for r in read_rows(tmp_path):
        got.setdefault(r["solver"], []).append(r)
    for name, (field, _) in zip(names, GARBAGE, strict=True):
        assert len(got[name]) == 6, name
        assert all(r["status"] == "error" and field in r["reason"] for r in got[name]), name
    assert all(r["status"] == "error" and "SystemExit" in r["reason"] for r in got["t-exit"])
    assert all(r["success"] == "True" for r in got["t-exact"])  # the run went on
    for name in (*names, "t-exit"):
        solvers.unregister(name)


def test_an_honest_result_passes_the_field_check():
    from bench.measure.timing import checked

    qp = generator.problem_set("random", k=1, m=4, count=1, period_s=0.01)[0].qp
    honest = exact_answer(qp)
    assert checked(honest) is honest
    honest.iterations = np.int64(4)  # numpy counts are counts
    assert checked(honest) is honest
    assert checked(Result.failure("error", "x")).status == "error"


# --- numbers out of range, wrong kinds, OSError ---------------------------------------------
def _toml(tmp_path: Path, text: str) -> str:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("extra, words", [
    (["--k", "99999999999999999999"], "ks must list positive arm counts"),
    (["--k", "1000000"], "ks must list positive arm counts"),
    (["--count", "1000000000"], "count must be an integer"),
    (["--period-s", "1e-300"], "periods"),
    (["--period-s", "1e-5"], "periods"),
    (["--time-limit-s", "5e5", "--isolate"], "time_limit_s"),
    (["--repeats", "100000000"], "repeats"),
    (["--seed", "-1"], "seed"),
    (["--seed", str(2**64)], "seed"),
    (["--config", "{toml}time_limit_s = \"1\"\n"], "time_limit_s"),
    (["--config", "{toml}ks = 3\n"], "ks must list"),
    (["--config", "{toml}solver_options = 5\n"], "solver_options"),
    (["--config", "{toml}presets = \"mid\"\n"], "presets must list"),
    (["--config", "{toml}cache = \"no\"\n"], "cache must be true or false"),
    (["--config", "{toml}paper_bounds = 1\n"], "paper_bounds must be true or false"),
    (["--config", "{toml}seed = 1.5\n"], "seed"),
    (["--config", "{toml}scenarios = []\n"], "scenarios is empty"),
])
def test_out_of_range_numbers_and_wrong_kinds_are_one_line(tmp_path, capsys, extra, words):
    args = [_toml(tmp_path, a[len("{toml}"):]) if a.startswith("{toml}") else a for a in extra]
    argv = ["run", *TINY_GRID, *args, "--out", str(tmp_path / "o")]
    line = one_line_error(*cli_call(argv, capsys))
    assert words in line
    assert not (tmp_path / "o" / store.CSV_NAME).exists()


def test_a_huge_team_is_refused_with_an_estimate_before_any_work(monkeypatch):
    config = plan.GridConfig(scenarios=("random",), ks=(16_384,), ms=(64,), count=1000)
    monkeypatch.setattr(sets, "_memory_bytes", lambda: 16e9)
    with pytest.raises(ValueError, match=r"would need about [0-9.e+]+ GB to build"):
        sets.check_size(config.sets()[0], config)
    small = plan.GridConfig(scenarios=("random",), ks=(64,), ms=(6,), count=3)
    sets.check_size(small.sets()[0], small)  # near miss: an ordinary team passes


def test_a_real_robot_team_sweep_is_sized_by_its_arms(monkeypatch):
    # the arms fix m (no m in the spec): sized as 7-joint arms, refused only when too large
    config = plan.GridConfig(scenarios=("real_random",), ks=(2, 4))
    assert [s.m for s in config.sets()] == [None, None]
    for spec in config.sets():
        sets.check_size(spec, config)
    monkeypatch.setattr(sets, "_memory_bytes", lambda: 1e5)
    with pytest.raises(ValueError, match=r"2 arms x 7 joints"):
        sets.check_size(config.sets()[0], config)


def test_a_tiny_period_is_refused_not_simulated():
    slow = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,), period_s=1e-5)
    with pytest.raises(ValueError, match="would simulate 2.36e\\+06 periods"):
        sets.check_size(slow.sets()[0], slow)
    fine = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,), period_s=1e-3)
    sets.check_size(fine.sets()[0], fine)  # near miss: 23562 periods pass


def _out_targets(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "afile").write_text("x")
    return {"file": str(tmp_path / "afile"), "under a file": str(tmp_path / "afile" / "x"),
            "/dev/full": "/dev/full", "/proc": "/proc/dualnet-bench-out",
            "300 characters": str(tmp_path / ("a" * 300))}


@pytest.mark.parametrize("target", ["file", "under a file", "/dev/full", "/proc",
                                    "300 characters"])
@pytest.mark.parametrize("command", ["run", "export", "reproduce"])
def test_an_unusable_out_folder_is_one_line(tmp_path, capsys, monkeypatch, target, command):
    out = _out_targets(tmp_path)[target]
    argv = {"run": ["run", *TINY_GRID, "--out", out],
            "export": ["export", "--set", "agreement", "--out", out],
            "reproduce": ["reproduce", "--quick", "--jobs", "1", "--out", out]}[command]
    called = []
    if command == "reproduce":
        from bench.paper import reproduce

        monkeypatch.setattr(reproduce, "reproduce", lambda *a, **kw: called.append(a))
    one_line_error(*cli_call(argv, capsys))
    assert not called  # refused before any closed-loop run
    assert not os.path.lexists(out + ".lock")


@pytest.mark.parametrize("path, words", [
    ("/dev/full", "must end in .npz"),
    ("{tmp}/afile/set.npz", "Not a directory"),
    ("{tmp}/" + "b" * 300 + ".npz", "File name too long"),
])
def test_problems_save_says_where_or_refuses(tmp_path, capsys, monkeypatch, small_set, path,
                                             words):
    (tmp_path / "afile").write_text("x")
    monkeypatch.setattr(cli, "_problem_sets", lambda args: [small_set])
    line = one_line_error(*cli_call(["problems", "--scenario", "random", "--save",
                                 path.format(tmp=tmp_path)], capsys))
    assert words in line
    assert not Path("/dev/full.npz").exists()


@pytest.mark.parametrize("argv, words", [
    (["reproduce", "--solvers", ""], "--solvers names nothing"),
    (["reproduce", "--periods-ms", "1e9"], "period from 0.1 to 1000 ms"),
    (["reproduce", "--periods-ms", "1e-6"], "period from 0.1 to 1000 ms"),
])
def test_reproduce_mistakes_are_one_line(tmp_path, capsys, argv, words):
    code, err = cli_call([*argv, "--out", str(tmp_path)], capsys)
    assert code == 2 and words in err and "Traceback" not in err


# --- disk full, symlinks --------------------------------------------------------------------
def test_a_full_disk_leaves_whole_rows_a_free_lock_and_a_resumable_file(tmp_path, capsys,
                                                                         monkeypatch):
    real, calls = os.write, {"n": 0}

    def filling(fd, data):
        if not os.readlink(f"/proc/self/fd/{fd}").endswith(store.CSV_NAME):
            return real(fd, data)
        calls["n"] += 1
        if calls["n"] == 3:  # header, first row, then half of the second and ENOSPC
            real(fd, bytes(data[:len(data) // 2]))
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(store.os, "write", filling)
    line = one_line_error(*cli_call(["run", *TINY_GRID, "--out", str(tmp_path)], capsys), bar=True)
    assert "No space left on device" in line and "--resume" in line
    text = (tmp_path / store.CSV_NAME).read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 2  # header and one whole row
    assert not (tmp_path / "results.csv.lock").exists()
    monkeypatch.setattr(store.os, "write", real)
    assert cli_call(["run", *TINY_GRID, "--resume", "--out", str(tmp_path)], capsys)[0] == 0
    assert len(read_rows(tmp_path)) == 3


def test_a_symlinked_results_file_is_refused_and_its_target_untouched(tmp_path, capsys):
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / store.CSV_NAME).symlink_to(target)
    for extra in ([], ["--force"], ["--resume"]):
        line = one_line_error(*cli_call(["run", *TINY_GRID, *extra, "--out", str(out)], capsys))
        assert "symlink" in line
    assert target.read_text() == "keep me\n"
    (out / store.CSV_NAME).unlink()
    (out / "results.csv.lock").symlink_to(target)
    assert "symlink" in one_line_error(*cli_call(["run", *TINY_GRID, "--out", str(out)], capsys))
    assert target.read_text() == "keep me\n"


# --- the lock under contention --------------------------------------------------------------
class NoLock:
    """The near-miss mutant: a 'lock' that lets everyone in."""

    def __init__(self, csv_path: Path) -> None:
        pass

    def release(self) -> None:
        pass


def _hold(take, csv_path: Path, marker: Path, start, tried) -> None:
    """Child: take the lock once all six are ready (`start`, a barrier); exit 7 if another
    holder is inside at the same time. A holder stays inside until every child has tried
    (`tried` counts them), so holders overlap whatever the machine's load: no clock decides."""
    start.wait(60)
    try:
        lock = take(csv_path)
    except ValueError:
        with tried.get_lock():
            tried.value += 1
        os._exit(0)
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        with tried.get_lock():
            tried.value += 1
        os._exit(7)
    with tried.get_lock():
        tried.value += 1
    for _ in range(60_000):  # until the others have tried (bounded: a lost child ends it)
        if tried.value >= 6:
            break
        time.sleep(0.001)
    os.close(fd)
    os.unlink(marker)
    lock.release()
    os._exit(0)


def contend(tmp_path: Path, take, trials: int, stale: bool) -> list[int]:
    """Exit codes of 6 forked processes taking the lock together, over `trials`."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    codes = []
    for trial in range(trials):
        csv_path = tmp_path / f"t{trial}" / store.CSV_NAME
        csv_path.parent.mkdir()
        if stale:  # the lock file of a killed run
            dead = subprocess.Popen(["true"])
            dead.wait()
            Path(str(csv_path) + ".lock").write_text(f"{os.uname().nodename} {dead.pid}\n")
        start, tried = ctx.Barrier(6), ctx.Value("i", 0)
        procs = [ctx.Process(target=_hold, args=(take, csv_path, csv_path.parent / "held",
                                                 start, tried)) for _ in range(6)]
        for proc in procs:
            proc.start()
        for proc in procs:
            proc.join(120)
        codes += [proc.exitcode for proc in procs]
    return codes


@pytest.mark.parametrize("stale", [False, True])
def test_six_processes_never_hold_the_lock_together(tmp_path, stale):
    codes = contend(tmp_path, store.ResultsLock, trials=20, stale=stale)
    assert set(codes) == {0}  # no 7: never two holders


def test_the_contention_check_catches_a_lock_that_does_not_exclude(tmp_path):
    codes = contend(tmp_path, NoLock, trials=1, stale=False)
    assert 7 in codes


def test_a_second_lock_in_the_same_process_is_refused(tmp_path):
    held = store.ResultsLock(tmp_path / store.CSV_NAME)
    with pytest.raises(ValueError, match=f"another run \\(PID {os.getpid()}"):
        store.ResultsLock(tmp_path / store.CSV_NAME)
    held.release()
    store.ResultsLock(tmp_path / store.CSV_NAME).release()  # free again once released


# --- processes die with their run -----------------------------------------------------------
RUNNER = """
import sys, time
sys.path.insert(0, {tests!r})
import solvers
from conftest import Exact, exact_answer, same
from bench.cli import main as cli
from bench.problems import generator
from bench.run import recipes as sets

class Hangs(Exact):
    name = "t-hang"
    def solve(self, qp, warm=None):
        if same(qp, SET[1].qp):  # by value: the worker gets a copy
            print("HUNG", flush=True)
            time.sleep(600)
        return exact_answer(qp)

SET = generator.problem_set("random", k=1, m=4, count=3, period_s=0.01)
sets.build_set = lambda spec, cfg: SET
solvers.register("t-hang", Hangs)
sys.exit(cli.main(sys.argv[1:]))
"""


def _alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie waiting for its reaper counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(p) for p in text.split()]


def _start_run(tmp_path: Path, extra: list[str]) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "run.py"
    script.write_text(RUNNER.format(tests=str(ROOT / "tests")))
    out = tmp_path / "out"
    argv = ["run", *TINY_GRID, "--solvers", "t-hang", "--time-limit-s", "600", "--out", str(out),
            *extra]
    proc = subprocess.Popen([sys.executable, str(script), *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.time() + 60
    line = ""
    while "HUNG" not in line and time.time() < deadline:
        line = proc.stdout.readline()
    assert "HUNG" in line, proc.stderr.read() if proc.poll() is not None else "no HUNG"
    return proc, out


def _gone_within(pids: list[int], seconds: float) -> bool:
    end = time.time() + seconds
    while time.time() < end:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("isolated", [False, True])
def test_sigterm_ends_a_run_as_ctrl_c_does(tmp_path, isolated):
    proc, out = _start_run(tmp_path, ["--isolate"] if isolated else [])
    workers = _children(proc.pid)
    assert bool(workers) == isolated
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 130, err
    assert "1 finished rows kept" in err and "--resume" in err
    assert not (out / "results.csv.lock").exists()
    assert len(read_rows(out)) == 1
    assert _gone_within(workers, 5.0)


def test_sigkill_of_the_parent_takes_the_isolate_worker_with_it(tmp_path):
    proc, _ = _start_run(tmp_path, ["--isolate"])
    workers = _children(proc.pid)
    assert workers and all(_alive(p) for p in workers)
    proc.kill()
    proc.wait()
    try:
        assert _gone_within(workers, 5.0), "orphaned worker"
    finally:
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_huge_deadline_waits_without_overflow():
    qp = generator.problem_set("random", k=1, m=4, count=1, period_s=0.01)[0].qp
    with isolate.Isolated() as worker:
        timing = worker.solve(isolate.SolveSpec("t-exact", "mid"), qp, (), 1000, 5e5)
    assert timing.result.found


# --- a hung warm-up -------------------------------------------------------------------------
def test_a_hung_warm_up_skips_its_job_and_later_ones_wait_one_call(tmp_path, monkeypatch):
    monkeypatch.setattr(executor, "WARMUP_DEADLINE_S", 0.5)
    monkeypatch.setattr(isolate, "GRACE_S", 0.3)

    class HangsLong(Exact):
        def solve(self, qp, warm=None):
            time.sleep(60)

    solvers.register("t-hang-all", HangsLong)
    config = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,), solvers=("t-hang-all",),
                             presets=("mid",), modes=("cold", "warm"), count=3, repeats=1,
                             target_time_s=0.0, time_limit_s=0.05)
    t0 = time.perf_counter()
    runner.run(config, tmp_path, isolate=True)
    wall = time.perf_counter() - t0
    got = read_rows(tmp_path)
    assert len(got) == 6 and all(r["status"] == "time_limit" for r in got)
    reasons = [r["reason"] for r in got]
    assert reasons[:3] == ["skipped: the warm-up solve ran past its 0.5 s deadline"] * 3
    assert reasons[3:] == ["skipped: the warm-up solve ran past its 0.35 s deadline"] * 3
    print(f"hung solver, 2 jobs of 3 problems: {wall:.1f} s")
    solvers.unregister("t-hang-all")


# --- cached sets ----------------------------------------------------------------------------
@pytest.fixture
def cache(tmp_path, monkeypatch):
    """bench.problems.cache with a fresh cache folder, recipes' real build_set."""
    monkeypatch.setenv("DUALNET_BENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(sets, "build_set", REAL_BUILD)
    return set_cache


def _cached(real) -> tuple[plan.GridConfig, plan.SetSpec, Path]:
    config = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,), count=3)
    spec = config.sets()[0]
    sets.build_set(spec, config)
    path = real.cache_path(sets.recipe(spec, config))
    assert path.is_file() and real.digest_path(path).is_file()
    return config, spec, path


def _never_rebuilt(real, monkeypatch):
    def refuse(params):
        raise AssertionError("rebuilt")

    monkeypatch.setattr(real, "generate", refuse)


def test_a_verified_cache_is_used(cache, monkeypatch):
    config, spec, _ = _cached(cache)
    _never_rebuilt(cache, monkeypatch)
    assert len(sets.build_set(spec, config)) == 3  # near miss of the refusals below


def _edit_solution(path: Path, digest: bool) -> None:
    pset = ProblemSet.load(path)
    items = [it.__class__(**{**it.__dict__, "solution": it.solution + 0.01}) if it.feasible
             else it for it in pset]
    ProblemSet(pset.scenario, pset.period_s, items, pset.meta).save(path)
    if digest:  # the edit comes with a matching checksum: the KKT re-check still sees it
        set_cache.digest_path(path).write_text(set_cache.sha256(path))


@pytest.mark.parametrize("damage", ["edited", "edited with checksum", "no checksum",
                                    "zip bomb", "memory error"])
def test_a_damaged_cache_is_rebuilt(cache, monkeypatch, damage):
    config, spec, path = _cached(cache)
    fresh = cache.generate(sets.recipe(spec, config))
    if damage.startswith("edited"):
        _edit_solution(path, digest=damage.endswith("checksum"))
    elif damage == "no checksum":
        cache.digest_path(path).unlink()
    elif damage == "zip bomb":
        _zip_bomb(path)
        cache.digest_path(path).write_text(cache.sha256(path))
        with pytest.raises(ValueError, match="declares over"):
            cache.load_cached(path, sets.recipe(spec, config))
    else:
        def no_memory(p):
            raise MemoryError

        monkeypatch.setattr(ProblemSet, "load", no_memory)
    got = sets.build_set(spec, config)
    for a, b in zip(got, fresh, strict=True):
        assert np.array_equal(a.solution, b.solution) if b.feasible else a.solution is None


def _zip_bomb(path: Path) -> None:
    """An .npz whose one array declares 16 GiB (2**31 doubles) in a few bytes."""
    import zipfile

    header = {"descr": "<f8", "fortran_order": False, "shape": (2**31,)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("x.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, header)
            f.write(b"\0" * 1024)
