"""Where jobs run: one after another in this process (`Local`), or on a Dask cluster (`Dask`).

A job (bench.run.config.Job: one problem set, solver, preset and mode) becomes its rows through
`run_job`, which needs only the job and a solve backend, so `Dask` ships each job to a worker
process (`dask.distributed`: an embedded LocalCluster of single-threaded workers, or an
existing cluster's scheduler) and gathers its rows as jobs complete.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterable, Iterator
from typing import Any, Protocol

from bench.measure.isolate import WARMUP_DEADLINE_S, Isolated, deadline, die_with_parent
from bench.measure.timing import InProcess, Repeats, SolveSpec, Timing
from bench.run.config import Job
from bench.run.store import make_row

#: The one line a run on workers gives where the `dask` extra is not installed.
DASK_MISSING = ("worker processes need Dask: install the extra with "
                "`pip install 'dualnet-bench[dask]'`, or run in this process.")
#: Seconds a scheduler given by address has to answer, and then to show at least one
#: worker, before the run is refused (the --connect-timeout-s option).
CONNECT_TIMEOUT_S = 10.0
#: Most worker processes a cluster on this machine may start: this many per core (more
#: only queue for the cores and multiply the memory of the loaded solvers).
WORKERS_PER_CORE = 4
#: The protocols a scheduler address may name (distributed.comm's backends).
PROTOCOLS = ("tcp", "tls", "inproc", "ws", "wss", "ucx")

Row = dict[str, Any]


class Solves(Protocol):
    """A solve backend: bench.measure.timing.InProcess, or bench.measure.isolate.Isolated
    (a worker)."""

    def solve(self, spec: SolveSpec, qp, history=(), repeats: int | Repeats = 1,
              time_limit_s: float = ..., new: bool = False,
              deadline_s: float | None = None, memory: bool = True) -> Timing: ...

    def close(self) -> None: ...


class Executor(Protocol):
    """Runs jobs: `map` yields each job's rows (an iterable per job, in the jobs' order for the
    local executor, in completion order for a distributed one)."""

    def map(self, jobs: Iterable[Job]) -> Iterator[Iterable[Row]]: ...

    def close(self) -> None: ...


def run_job(job: Job, solves: Solves, hung: set[str] | None = None) -> Iterator[Row]:
    """The rows of one job, after one untimed warm-up solve (JIT compilation, caches; no
    peak-memory solve) whose time decides the repeats: a solve slower than `long_solve_s` is
    timed once per problem.
    A warm-up past its deadline skips the job: one time_limit row per problem, with the reason.
    `hung` (kept by the executor) names the solvers whose warm-up overran before: theirs gets
    the deadline of one call instead of WARMUP_DEADLINE_S."""
    todo = [item for item in job.pset if item.name not in job.skip]
    if not todo:
        return
    spec = SolveSpec(job.solver, job.preset, dict(job.options), job.mode,
                     job.time_limit_s)  # the solver stops itself where it can
    limit = max(WARMUP_DEADLINE_S, 10 * job.time_limit_s)
    if hung is not None and job.solver in hung:
        limit = deadline(1, job.time_limit_s, memory=False)
    warmup = solves.solve(spec, job.pset[0].qp, (), 1, job.time_limit_s, new=True,
                          deadline_s=limit, memory=False)
    if warmup.call_time and warmup.call_time[0] >= limit:
        if hung is not None:
            hung.add(job.solver)
        reason = f"skipped: the warm-up solve ran past its {limit:.3g} s deadline"
        for item in todo:
            yield make_row(item.name, job.spec.scenario, item, job.solver, job.preset,
                           job.mode, Timing.failed("time_limit", reason))
        return
    slow = bool(warmup.call_time) and warmup.call_time[0] > job.long_solve_s
    repeats = Repeats.exactly(1) if slow else job.repeats
    new = True  # a fresh instance after the warm-up
    for item in todo:
        history = item.history if job.mode == "warm" else ()
        timing = solves.solve(spec, item.qp, history, repeats, job.time_limit_s, new=new)
        new = False
        yield make_row(item.name, job.spec.scenario, item, job.solver, job.preset, job.mode,
                       timing)


class Local:
    """Jobs one after another in this process; their solves in this process, or with
    `isolate` in a worker process (a crash is an "error" row, an overrun kills the worker).
    Rows stream out as they are made, so an interrupted job keeps its finished rows."""

    def __init__(self, isolate: bool = False) -> None:
        self.isolate = isolate
        self._solves: Solves = Isolated() if isolate else InProcess()
        self._hung: set[str] = set()

    def map(self, jobs: Iterable[Job]) -> Iterator[Iterable[Row]]:
        for job in jobs:
            yield run_job(job, self._solves, self._hung)

    def close(self) -> None:
        self._solves.close()


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt in the main thread while the block runs, so a
    terminated run ends as an interrupted one (rows kept, workers stopped, lock released)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    got: list[int] = []

    def interrupt(signum: int, frame: object) -> None:
        # the first one ends the run; later ones (a second kill 50 ms on) must not cut the
        # clean-up short with the default action (exit 143 instead of 130)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        got.append(signum)
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        if not got:  # once terminated, the process ends as interrupted: SIGTERM stays ignored
            signal.signal(signal.SIGTERM, old)


def make_executor(isolate: bool = False, workers: int | None = None,
                  scheduler: str | None = None,
                  timeout_s: float = CONNECT_TIMEOUT_S) -> Executor:
    """The executor a run asks for: in this process when neither `workers` nor `scheduler`
    is given (or workers = 0), else `Dask` (`timeout_s`: for the scheduler and its workers)."""
    if scheduler is None and not workers:
        return Local(isolate)
    return Dask(workers or 1, scheduler, isolate, timeout_s)


# --- Dask ------------------------------------------------------------------------------------
def max_workers() -> int:
    """The most worker processes on this machine: WORKERS_PER_CORE per core."""
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


def check_workers(workers: int) -> int:
    """`workers` if it is a positive count within `max_workers()`, else one ValueError."""
    if isinstance(workers, bool) or not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be a positive number of processes, got {workers!r}.")
    if workers > max_workers():
        raise ValueError(f"{workers} worker processes is over {WORKERS_PER_CORE} per core of "
                         f"this machine's {os.cpu_count() or 1} (at most {max_workers()}).")
    return workers


def check_address(address: str) -> str:
    """A scheduler address of the form [PROTOCOL://]HOST:PORT (no traffic), else ValueError."""
    import re

    text = address.strip() if isinstance(address, str) else ""
    proto, _, rest = text.rpartition("://")
    if proto and proto not in PROTOCOLS:
        raise ValueError(f"scheduler address {address!r} names the protocol {proto!r}; use one "
                         f"of {', '.join(PROTOCOLS)}, e.g. tcp://127.0.0.1:8786.")
    found = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})", rest)
    if proto != "inproc" and not (found and 1 <= int(found.group(2)) <= 65535):
        raise ValueError(f"scheduler address {address!r} is not HOST:PORT (e.g. "
                         "tcp://127.0.0.1:8786, as `dask scheduler` prints it).")
    return text if proto else f"tcp://{text}"


def scheduler_identity(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> dict:
    """The scheduler's identity (its type and workers) once it shows a worker, the whole
    exchange bounded by `timeout_s`: a closed port, a server that never answers or speaks
    another protocol, or a scheduler without workers is one ValueError, not a hang."""
    import asyncio

    from distributed.core import rpc

    address = check_address(address)
    if not (isinstance(timeout_s, int | float) and 0 < timeout_s <= 3600):
        raise ValueError(f"the connect timeout must be from 0 to 3600 s, got {timeout_s!r}.")
    seen: list[dict] = []

    async def ask() -> dict:
        remote = rpc(address, timeout=timeout_s)
        try:
            while True:
                seen.append(await remote.identity())
                if not isinstance(seen[-1], dict) or seen[-1].get("workers"):
                    return seen[-1]
                await asyncio.sleep(0.1)
        finally:
            await remote.close_rpc()

    try:
        identity = asyncio.run(asyncio.wait_for(ask(), timeout_s))
    except (OSError, TimeoutError, EOFError) as exc:
        if seen and isinstance(exc, TimeoutError):
            raise ValueError(f"the Dask scheduler at {address} has no worker after "
                             f"{timeout_s:g} s; start one (`dask worker {address}`) or give "
                             "a longer --connect-timeout-s.") from None
        raise ValueError(f"no Dask scheduler answers at {address} within {timeout_s:g} s "
                         f"({type(exc).__name__}); start one (`dask scheduler`), give a "
                         "longer --connect-timeout-s, or leave out --scheduler.") from None
    except Exception as exc:  # a server of another kind: its reply is not a Dask message
        raise ValueError(f"the server at {address} is not a Dask scheduler "
                         f"({type(exc).__name__}).") from None
    if not isinstance(identity, dict) or identity.get("type") != "Scheduler":
        raise ValueError(f"the server at {address} is not a Dask scheduler.")
    return identity


#: Per worker process: the solve backend its jobs share (an Isolated worker is kept warm).
_WORKER_SOLVES: dict[bool, Solves] = {}


def _remote_rows(job: Job, isolate: bool) -> list[Row]:
    """A job's rows, on a Dask worker; BLAS pools at one thread as in a local run."""
    from threadpoolctl import threadpool_limits

    solves = _WORKER_SOLVES.get(isolate)
    if solves is None:
        solves = _WORKER_SOLVES[isolate] = Isolated() if isolate else InProcess()
    with threadpool_limits(1):
        return list(run_job(job, solves))


def died_rows(job: Job, why: str) -> list[Row]:
    """The rows of a job whose worker died: an "error" row per problem, the reason given."""
    timing = Timing.failed("error", f"Dask worker died: {why}")
    return [make_row(item.name, job.spec.scenario, item, job.solver, job.preset, job.mode,
                     timing) for item in job.pset if item.name not in job.skip]


class Dask:
    """Jobs on dask.distributed: an embedded LocalCluster of `workers` single-threaded worker
    processes (processes=True, threads_per_worker=1), or the cluster whose scheduler is at
    `address`. Each job carries its problem set; at most two jobs per worker are in flight,
    so sets are built as the run goes. A job whose worker dies gives "error" rows
    (the nanny restarts the worker; the embedded cluster does not retry the job elsewhere);
    `isolate`: each worker solves in its own child process as `Local(isolate=True)` does.
    The embedded cluster's workers die with this process.
    """

    def __init__(self, workers: int = 1, address: str | None = None,
                 isolate: bool = False, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise ValueError(DASK_MISSING) from None

        if address is None:
            check_workers(workers)
        else:
            address = check_address(address)
            scheduler_identity(address, timeout_s)
        self.isolate, self.cluster = isolate, None
        # a worker may start the isolating child process; a crash is not retried elsewhere
        self._config = dask.config.set({"distributed.worker.daemon": False,
                                        "distributed.scheduler.allowed-failures": 0})
        quiet = logging.getLogger("distributed")
        level, quiet.level = quiet.level, logging.CRITICAL
        try:
            if address is not None:
                self.client = Client(address, timeout=timeout_s, set_as_default=False)
                self._wait_for_workers(address, timeout_s)
            else:
                # no dashboard; the scheduler's own HTTP server on a free port (its default,
                # 8787, is taken by a second run on the machine: a warning)
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, dashboard_address=None,
                                            worker_dashboard_address=None,
                                            scheduler_kwargs={"dashboard_address": ":0"},
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster, set_as_default=False)
                self.client.register_plugin(_die_with_run_plugin()(os.getpid()),
                                            name="die-with-run")
        except TimeoutError as exc:
            self._config.__exit__(None, None, None)
            if str(exc).startswith("the Dask scheduler"):
                raise ValueError(str(exc)) from None
            raise ValueError(f"no Dask scheduler answers at {address} within {timeout_s:g} s "
                             f"({type(exc).__name__}); start one (`dask scheduler`) or leave "
                             "out --scheduler for a cluster on this machine.") from None
        except OSError as exc:
            self._config.__exit__(None, None, None)
            raise ValueError(f"no Dask scheduler answers at {address} within {timeout_s:g} s "
                             f"({type(exc).__name__}); start one (`dask scheduler`) or leave "
                             "out --scheduler for a cluster on this machine.") from None
        finally:
            quiet.level = level

    def _wait_for_workers(self, address: str, timeout_s: float) -> None:
        """Refuse a cluster that shows no worker within `timeout_s` (it would wait forever)."""
        try:
            self.client.wait_for_workers(1, timeout=timeout_s)
        except (TimeoutError, OSError):
            self.client.close()
            raise TimeoutError(f"the Dask scheduler at {address} has no worker after "
                               f"{timeout_s:g} s; start one (`dask worker {address}`) or give "
                               "a longer --connect-timeout-s.") from None

    def imap_unordered(self, fn: Any, items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """(item, fn(item)) for every item, computed on the cluster, as each finishes."""
        from distributed import as_completed

        futures = {self.client.submit(fn, item, pure=False): item for item in items}
        if futures:
            for future in as_completed(list(futures), loop=self.client.loop):
                yield futures[future], future.result()

    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info(n_workers=-1).get("workers", {})))

    def map(self, jobs: Iterable[Job]) -> Iterator[Iterable[Row]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        todo, window = iter(jobs), 2 * self.workers()
        submitted: dict[Any, Job] = {}
        running: list[Any] = []  # the as_completed iterator, once the first jobs are in

        def submit() -> bool:
            job = next(todo, None)
            if job is None:
                return False
            # the set travels inside the task (not scattered to one worker), so a job
            # outlives the death of the worker that ran the one before
            future = self.client.submit(_remote_rows, job, self.isolate, pure=False)
            submitted[future] = job
            if running:
                running[0].add(future)
            return True

        while len(submitted) < window and submit():
            pass
        if not submitted:
            return
        running.append(as_completed(list(submitted), loop=self.client.loop))
        for future in running[0]:
            job = submitted.pop(future)
            try:
                rows = future.result()
            except KilledWorker as exc:
                rows = died_rows(job, str(exc).splitlines()[0])
            submit()
            yield rows

    def close(self) -> None:
        if self._config is None:
            return
        try:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        finally:
            self._config.__exit__(None, None, None)
            self._config = None


def _die_with_run_plugin() -> type:
    """The worker plugin class (made here: importing distributed costs a local run 0.5 s)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class DieWithRun(WorkerPlugin):
        """Runs `die_with_parent` in every worker of the embedded cluster, restarts too."""

        def __init__(self, parent: int) -> None:
            self.parent = parent

        def setup(self, worker) -> None:
            die_with_parent(self.parent)

    return DieWithRun
