"""Solves in a worker process, so a crash inside a C extension is a recorded failure.

`Isolated` sends each problem's timed solves (bench.measure.timing.timed_solve, warm priming
included) to one long-lived worker process over a pipe; the worker makes the solvers from the
registry and keeps warm mode's solver between problems, as in-process. A worker that dies
(SIGSEGV, SIGABRT in a backend) gives an "error" Timing and the next solve starts a fresh one;
one that runs past its deadline is killed and gives "time_limit". The worker is forked where
the platform allows (it then knows the solvers registered in the parent), spawned elsewhere; it
dies with its parent (SIGKILL included) and leaves SIGINT and SIGTERM to the parent.
"""

from __future__ import annotations

import ctypes
import faulthandler
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence

from bench.measure.timing import InProcess, Repeats, SolveSpec, Timing
from solvers.base import Result
from solvers.problem import CoopQP

__all__ = ["GRACE_S", "WARMUP_DEADLINE_S", "Isolated", "SolveSpec", "describe_exit"]

#: Extra seconds a call may take beyond its solves' time limits (making the solver, the pipe).
GRACE_S = 2.0
#: The warm-up solve (JIT compilation, caches) may take this long before the worker is killed.
WARMUP_DEADLINE_S = 60.0
#: Longest single wait for the worker, s (a wait beyond the OS's timeout range overflows).
MAX_WAIT_S = 1e6


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int) -> None:
    """Make this process end when `parent` does, SIGKILL included: the kernel's parent-death
    signal on Linux, else a thread polling getppid. Exits at once if the parent is gone.
    SIGINT is ignored (called from the main thread): Ctrl-C is the parent's to handle."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    else:
        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="parent-watch").start()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)


def _serve(conn, parent: int) -> None:
    """The worker's loop: receive (spec, new, qp, history, repeats, limit, memory), answer a
    Timing."""
    die_with_parent(parent)  # SIGINT ignored there too
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler, inherited by fork
    faulthandler.disable()  # a crash is reported as a row, not as a stack dump on stderr
    local = InProcess()
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        spec, new, qp, history, repeats, limit, memory = request
        timing = local.solve(spec, qp, history, repeats, limit, new, memory=memory)
        try:
            conn.send(timing)
        except Exception as exc:  # an unpicklable Result: say so instead of dying
            result = Result.failure("error", f"result not transferable: {exc}")
            conn.send(Timing(result, timing.runtime, timing.call_time, timing.prepare_time,
                             timing.solve_time, result.extras["reason"]))


def _context() -> mp.context.BaseContext:
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")


def describe_exit(exitcode: int | None) -> str:
    """'signal SIGABRT' for a process killed by a signal, 'exit code 3' otherwise."""
    if exitcode is None:
        return "no exit code"
    if exitcode < 0:
        try:
            return f"signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"signal {-exitcode}"
    return f"exit code {exitcode}"


def deadline(repeats: int | Repeats, per_call_s: float, memory: bool = True) -> float:
    """Longest a problem's solves may take: each timed call (with its priming) its limit, the
    calibration its wall cap and one more call, the peak-memory solve (`memory`) one more,
    plus GRACE_S."""
    rule = repeats if isinstance(repeats, Repeats) else Repeats.exactly(repeats)
    calls = rule.least + memory
    if rule.most <= rule.least:
        return calls * per_call_s + GRACE_S
    extra = min(rule.wall_s, (rule.most - rule.least) * per_call_s)
    return (calls + 1) * per_call_s + extra + GRACE_S


class Isolated:
    """A worker process that runs timed solves; restarted after it dies or is killed.

    `solve` has bench.measure.timing.InProcess's signature. Use as a context manager, or `close()`.
    """

    def __init__(self) -> None:
        self._ctx = _context()
        self._proc = None
        self._conn = None
        self._busy = False
        self.restarts = 0

    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_serve, args=(child, os.getpid()), daemon=True,
                                       name="dualnet-bench-worker")
        self._proc.start()
        child.close()
        self._conn = parent

    def _stop(self, kill: bool) -> int | None:
        proc, self._proc = self._proc, None
        if proc is None:
            return None
        if kill:
            proc.kill()
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        return proc.exitcode

    def solve(self, spec: SolveSpec, qp: CoopQP, history: Sequence[CoopQP] = (),
              repeats: int | Repeats = 1, time_limit_s: float = math.inf, new: bool = False,
              deadline_s: float | None = None, memory: bool = True) -> Timing:
        """One problem's timed solves in the worker; a dead or overrunning worker gives a
        failure. The default deadline is `deadline(repeats, per call, memory)`, a call being
        the timed solve and its priming solves."""
        if self._proc is None or not self._proc.is_alive():
            if self._proc is not None:
                self._stop(kill=False)
            self._start()
            new = True
        history = tuple(history or ())
        limit = deadline_s if deadline_s is not None else deadline(
            repeats, time_limit_s * (1 + len(history)), memory)
        limit = min(limit, MAX_WAIT_S)
        self._busy = True
        try:
            self._conn.send((spec, new, qp, history, repeats, time_limit_s, memory))
            ready = self._conn.poll(limit)
            if ready:
                timing = self._conn.recv()
                self._busy = False
                return timing
        except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
            ready = None  # the worker died mid-call
        self._busy = False
        if ready is False:  # alive but past the deadline: kill it, record the overrun
            self._stop(kill=True)
            self.restarts += 1
            reason = (f"killed after {limit:.3g} s in the worker, past the "
                      f"{time_limit_s:g} s limit per solve")
            return Timing.failed("time_limit", reason, limit)
        code = self._stop(kill=False)
        self.restarts += 1
        return Timing.failed("error", f"worker died: {describe_exit(code)}")

    def close(self) -> None:
        """Ask the worker to finish and wait for it (killed if it does not); a worker still
        inside a solve (the call was interrupted) is killed at once."""
        if self._busy:
            self._stop(kill=True)
            self._busy = False
            return
        if self._proc is not None and self._proc.is_alive() and self._conn is not None:
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        self._stop(kill=False)

    def __enter__(self) -> Isolated:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
