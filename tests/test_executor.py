"""The Dask executor: rows equal an in-process run's, a dead worker's job is error rows, an
unreachable scheduler is one line, the workers die with a killed run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Aborts, tiny_set

from bench.run import config as plan
from bench.run.config import GridConfig
from bench.run.executor import Dask, Local, make_executor

ROOT = Path(__file__).resolve().parents[1]
#: Columns that hold times or the machine: everything else must match between executors.
MEASURED = {"runtime", "call_time", "prepare_time", "solve_time", "runtime_p95", "latency",
            "time_eps", "repeats", "peak_memory", "host", "cpu"}


def _cfg(names: tuple[str, ...]) -> GridConfig:
    return GridConfig(scenarios=("random",), ks=(1,), ms=(4,), solvers=names,
                      presets=("mid",), modes=("cold", "warm"), count=3, repeats=2,
                      target_time_s=0.0)


def _rows(executor, cfg: GridConfig) -> list[dict]:
    spec = cfg.sets()[0]
    pset = tiny_set(spec.label, cfg.count)
    try:
        return [r for rows in executor.map(plan.jobs(cfg, [(spec, pset)], list(cfg.solvers),
                                                     set())) for r in rows]
    finally:
        executor.close()


def _key(row: dict) -> tuple:
    return row["problem"], row["solver"], row["preset"], row["mode"]


def _plain(rows: list[dict]) -> list[dict]:
    return sorted(({c: str(v) for c, v in r.items() if c not in MEASURED} for r in rows),
                  key=_key)


def test_two_dask_workers_give_the_rows_of_an_in_process_run():
    cfg = _cfg(("pinv", "osqp", "clarabel"))
    remote = _rows(Dask(2), cfg)
    local = _rows(Local(), cfg)
    assert len(remote) == len(local) == 3 * 3 * 2
    assert _plain(remote) == _plain(local)
    assert all(r["host"] and r["cpu"] for r in remote)  # the worker's machine on every row


def test_the_comparison_sees_a_different_row():
    """Near miss of the test above: one changed field makes the rows differ."""
    cfg = _cfg(("pinv",))
    local = _rows(Local(), cfg)
    other = [dict(r) for r in local]
    other[0]["status"] = "max_iter"
    assert _plain(other) != _plain(local)


def test_make_executor_runs_in_process_unless_a_cluster_is_asked_for():
    assert isinstance(make_executor(), Local) and isinstance(make_executor(workers=0), Local)
    with pytest.raises(ValueError, match="workers must be a positive"):
        Dask(0)


def _register_abort_everywhere(client) -> None:
    """The crashing double on every worker, restarted ones too (a worker plugin)."""
    import cloudpickle
    import conftest
    from distributed.diagnostics.plugin import WorkerPlugin

    cloudpickle.register_pickle_by_value(conftest)

    class Doubles(WorkerPlugin):
        def setup(self, worker) -> None:
            import solvers

            solvers.register(Aborts.name, Aborts)

    client.register_plugin(Doubles(), name="doubles")


def test_a_worker_that_dies_gives_error_rows_and_the_run_goes_on(doubles):
    cfg = _cfg(("t-abort", "pinv"))
    executor = Dask(1)
    _register_abort_everywhere(executor.client)
    rows = _rows(executor, cfg)
    crashed = [r for r in rows if r["solver"] == "t-abort"]
    assert len(crashed) == 6 and all(r["status"] == "error" for r in crashed)
    assert all(r["reason"].startswith("Dask worker died") for r in crashed)
    fine = [r for r in rows if r["solver"] == "pinv"]
    assert len(fine) == 6 and all(r["status"] == "optimal" for r in fine)  # restarted worker


def test_two_local_clusters_at_once_take_no_fixed_port():
    """Two runs on one machine: the second scheduler's HTTP server finds a free port without
    a warning (the default, 8787, is the first one's)."""
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        first, second = Dask(1), Dask(1)
        first.close()
        second.close()
    assert not [w for w in seen if "already in use" in str(w.message)]


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    """A closed loopback port (bound by this test, then closed): one line, exit 2, no file;
    how long the refusal takes is the connect timeout's business, not asserted here."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "bench.cli.main", "run", "--quick", "--scheduler",
           f"tcp://127.0.0.1:{port}", "--connect-timeout-s", "2", "--out", str(tmp_path / "out")]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"no Dask scheduler answers at tcp://127.0.0.1:{port}" in lines[0]
    assert not (tmp_path / "out").exists()


def test_workers_and_scheduler_together_are_refused(capsys):
    from bench.cli import main as cli

    assert cli.main(["run", "--quick", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "give one of the two" in capsys.readouterr().err


CLUSTER_SCRIPT = """
import os, re, sys, time
from pathlib import Path
import bench.run.executor as ex


def hog(started):
    Path(started, str(os.getpid())).touch()  # then the GIL is held: Dask's watch cannot run
    return re.match("(x+x+)+y", "x" * 32)


if __name__ == "__main__":
    if sys.argv[1] == "bare":  # the near miss: workers without PR_SET_PDEATHSIG
        from distributed.diagnostics.plugin import WorkerPlugin

        class Nothing(WorkerPlugin):
            def __init__(self, parent):
                pass

        ex._die_with_run_plugin = lambda: Nothing
    cluster = ex.Dask(2)
    pids = cluster.client.run(os.getpid)
    # a backend call that holds the GIL for minutes (Dask's own parent watch cannot run)
    busy = [cluster.client.submit(hog, sys.argv[2], pure=False) for _ in pids]
    while len(os.listdir(sys.argv[2])) < len(pids):  # both inside the call, not queued
        time.sleep(0.05)
    time.sleep(0.2)
    print(" ".join(str(p) for p in pids.values()), flush=True)
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead: only its parent has not reaped it yet
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("guarded", [True, False])
def test_no_worker_outlives_a_sigkilled_run(tmp_path, guarded):
    """Workers busy in a GIL-holding call die with a SIGKILLed run; without the worker plugin
    (the near miss) they outlive it, which shows the check can tell."""
    script = tmp_path / "cluster.py"
    script.write_text(CLUSTER_SCRIPT)
    started = tmp_path / "started"
    started.mkdir()
    proc = subprocess.Popen([sys.executable, str(script), "guarded" if guarded else "bare",
                             str(started)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    try:
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 5
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [p for p in pids if _alive(p)]
        assert (not left) if guarded else left
    finally:
        for pid in pids:  # the near miss's orphans (started by this test)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
