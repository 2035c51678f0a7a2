"""A hostile user's cluster and signals: a scheduler that cannot serve, a malformed address,
too many workers, a second SIGTERM. Dask traffic goes only to 127.0.0.1, to servers each test
starts and stops itself; no test reads a clock."""

from __future__ import annotations

import contextlib
import http.server
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import TINY_GRID, cli_call
from test_hostile import one_line

from bench.run import executor

pytestmark = pytest.mark.usefixtures("small_grid")


# --- Dask: loopback servers this test starts and stops ------------------------------------
@contextlib.contextmanager
def closed_port() -> Iterator[str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    yield f"tcp://127.0.0.1:{port}"


@contextlib.contextmanager
def silent_server() -> Iterator[str]:
    """Accepts connections and never answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held: list[socket.socket] = []

    def accept() -> None:
        with contextlib.suppress(OSError):
            while True:
                held.append(server.accept()[0])

    threading.Thread(target=accept, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        server.close()
        for conn in held:
            conn.close()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass


@contextlib.contextmanager
def http_server() -> Iterator[str]:
    server = http.server.HTTPServer(("127.0.0.1", 0), _Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def scheduler(workers: int) -> Iterator[str]:
    """A Dask scheduler on 127.0.0.1 with `workers` in-process workers."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=workers, processes=False, threads_per_worker=1,
                           host="127.0.0.1", protocol="tcp", dashboard_address=None)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


SERVERS = {"a closed port": (closed_port, "no Dask scheduler answers"),
           "a server that never answers": (silent_server, "no Dask scheduler answers"),
           "an HTTP server": (http_server, "no Dask scheduler answers"),
           "a scheduler without workers": (lambda: scheduler(0), "has no worker after 1 s")}


@pytest.mark.parametrize("command", [["run", *TINY_GRID], ["reproduce", "--quick"]],
                         ids=["run", "reproduce"])
@pytest.mark.parametrize("server", list(SERVERS))
def test_a_scheduler_that_cannot_serve_is_one_line(tmp_path, capsys, server, command):
    start, words = SERVERS[server]
    out = tmp_path / "out"
    with start() as address:
        code, err = cli_call([*command, "--scheduler", address, "--connect-timeout-s", "1",
                          "--out", str(out)], capsys)
    assert words in one_line(code, err, command[0])
    assert not out.exists()


def test_a_scheduler_with_a_worker_is_accepted():
    """Near miss of the refusals above: a live scheduler with a worker answers."""
    with scheduler(1) as address:
        assert executor.scheduler_identity(address, 10.0)["workers"]


@pytest.mark.parametrize("address, words", [
    ("", "not HOST:PORT"), ("foo", "not HOST:PORT"), ("127.0.0.1:99999", "not HOST:PORT"),
    ("xyz://127.0.0.1:1", "protocol 'xyz'"),
])
def test_a_malformed_scheduler_address_is_refused_without_traffic(tmp_path, capsys, address,
                                                                  words, monkeypatch):
    monkeypatch.setattr(socket, "create_connection", None)  # any traffic would crash
    for command in (["run", *TINY_GRID], ["reproduce", "--quick"]):
        code, err = cli_call([*command, "--scheduler", address, "--out", str(tmp_path / "o")],
                         capsys)
        assert words in one_line(code, err, command[0])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", [["run", *TINY_GRID], ["reproduce", "--quick"]],
                         ids=["run", "reproduce"])
@pytest.mark.parametrize("given, expected", [([], executor.CONNECT_TIMEOUT_S),
                                             (["--connect-timeout-s", "7.5"], 7.5)])
def test_the_connect_timeout_reaches_the_client(tmp_path, capsys, monkeypatch, command, given,
                                                expected):
    """The option's value, not a clock: what the scheduler check is handed."""
    seen = []

    def refuse(address: str, timeout_s: float) -> dict:
        seen.append(timeout_s)
        raise ValueError("stopped by the test.")

    monkeypatch.setattr(executor, "scheduler_identity", refuse)
    code, err = cli_call([*command, "--scheduler", "tcp://127.0.0.1:1", *given, "--out",
                      str(tmp_path / "o")], capsys)
    assert "stopped by the test" in one_line(code, err, command[0])
    assert seen == [expected]


def test_workers_are_bounded_per_core(tmp_path, capsys):
    bound = executor.max_workers()
    assert executor.check_workers(bound) == bound  # near miss: the bound itself is allowed
    with pytest.raises(ValueError, match="per core"):
        executor.check_workers(bound + 1)
    for command in (["run", *TINY_GRID, "--workers"], ["reproduce", "--quick", "--workers"]):
        code, err = cli_call([*command, "100000", "--out", str(tmp_path / "o")], capsys)
        assert "per core" in one_line(code, err, command[0])
    assert not (tmp_path / "o").exists()


def test_reproduce_urdf_refuses_a_scheduler(tmp_path, capsys):
    code, err = cli_call(["reproduce", "--quick", "--urdf", "arm.urdf", "--frame", "tool",
                      "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")], capsys)
    assert "leave out --scheduler" in one_line(code, err, "reproduce")


# --- signals --------------------------------------------------------------------------------
TWO_TERMS = """
import os, signal, sys, time
from bench.run import executor
try:
    with executor.sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)
except KeyboardInterrupt:
    os.kill(os.getpid(), signal.SIGTERM)  # the second kill, during the clean-up
    time.sleep(0.5)
    sys.exit(130)
"""


def test_a_second_sigterm_does_not_cut_the_clean_up_short():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", TWO_TERMS], cwd=Path(__file__).parents[1],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 130, done.stderr  # not -15: the default action of SIGTERM
