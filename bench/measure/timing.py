"""The measurement protocol of one problem: warm priming, calibrated repeats, gc off, the clock.

Per timed call it records the solver's timed region (`Result.runtime`: the backend's own calls,
solvers.base.Solver.solve; the read-out is untimed), the wall time of the whole `solve()` call,
the untimed preparation and the backend's own reported time. A Result whose runtime is not a
positive number within its call's wall time, or whose `found` contradicts its status, becomes
an "error" Result with the reason: never a ranked time.
"""

from __future__ import annotations

import functools
import gc
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import solvers
from bench.measure.memory import peak_memory
from solvers.base import STATUSES, Result, Solver
from solvers.null import NullSolver
from solvers.problem import CoopQP


@dataclass(frozen=True)
class Repeats:
    """Timed calls per problem, calibrated as timeit's autorange: at least `least`, then more
    until their measured runtimes add up to `target_s`, at most `most` calls or `wall_s`
    seconds of wall time (priming included) once `least` are done."""

    least: int = 3
    target_s: float = 1e-3
    most: int = 1000
    wall_s: float = 0.25

    @classmethod
    def exactly(cls, n: int) -> Repeats:
        """`n` timed calls, no calibration."""
        return cls(n, 0.0, n, math.inf)

    def done(self, calls: int, measured_s: float, wall_s: float) -> bool:
        if calls >= self.most:
            return True
        return calls >= self.least and (measured_s >= self.target_s or wall_s >= self.wall_s)


@dataclass
class Timing:
    """The last Result of a problem's timed calls and the times of every call, s."""

    result: Result
    runtime: list[float]
    call_time: list[float]
    prepare_time: list[float]
    solve_time: list[float]
    reason: str = ""
    #: bytes the resident set rose by during one extra untimed solve (bench.measure.memory;
    #: NaN: none)
    peak_memory: float = math.nan
    host: str = field(default_factory=platform.node)
    cpu: str = field(default_factory=lambda: cpu_model())

    @property
    def repeats(self) -> int:
        return len(self.runtime)

    @classmethod
    def failed(cls, status: str, reason: str, wall: float = math.nan) -> Timing:
        """No timed call came back (the solver could not be made, the worker died)."""
        return cls(Result.failure(status, reason), [wall], [wall], [0.0], [math.nan], reason)


@functools.cache
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def timed_solve(solver: Solver | Callable[[], Solver], qp: CoopQP,
                history: Sequence[CoopQP] | None = (), repeats: int | Repeats = 1,
                time_limit_s: float = math.inf, memory: bool = True) -> Timing:
    """Time `solver` on `qp`. `solver` may be a factory, called before each call outside the
    clock (cold mode: a fresh solver each time). Before each timed call, the same instance
    solves `history` untimed (warm mode: the QPs at t - 2 T_s and t - T_s, the first from
    nothing, the next warm from it) and the timed call starts warm from the last of them.

    With `memory`, one more solve after the timed calls, off the clock and not counted, from
    the last timed call's start on its instance, gives `peak_memory` (bench.measure.memory); the
    timed calls have all been made by then, each primed afresh.

    A solver that raises gives a failure Result with the reason; one that runs past the limit
    stops the repeats (and has no peak-memory solve) and its Result is marked time_limit.
    Everything a solve needs is in the arguments, so this can run in a worker process.
    """
    rule = repeats if isinstance(repeats, Repeats) else Repeats.exactly(repeats)
    runtime: list[float] = []
    call: list[float] = []
    prepare: list[float] = []
    solve: list[float] = []
    result = Result.failure("error", "no solve ran")
    peak = math.nan  # no extra solve after a call past the limit
    warm_up(solver, qp)
    t_start = time.perf_counter()
    while True:
        instance = solver if isinstance(solver, Solver) else solver()
        warm = prime(instance, history or ())
        result, elapsed = _timed_call(instance, qp, warm)
        region = _seconds(result.runtime)
        runtime.append(region if math.isfinite(region) else elapsed)  # doubles without a clock
        call.append(elapsed)
        prepare.append(_seconds(result.prepare_time))
        solve.append(_seconds(result.solve_time))
        if elapsed > time_limit_s:
            reason = f"ran past the {time_limit_s:g} s limit"  # no timing: reasons group
            result = replace(result, found=False, status="time_limit",
                             extras={**result.extras, "reason": reason})
            break
        if rule.done(len(runtime), sum(runtime), time.perf_counter() - t_start):
            if memory:
                peak = _peak(instance, qp, warm)
            break
    reason = str(result.extras.get("reason", "")) if not result.found else ""
    return Timing(result, runtime, call, prepare, solve, reason, peak)


#: Solver classes whose code this process has run once (compiled kernels loaded).
_WARMED: set[type] = set()


def warm_up(solver: Solver | Callable[[], Solver], qp: CoopQP) -> None:
    """One untimed solve of `qp`, on a fresh instance, the first time this process meets a
    solver class with a compiled kernel (`kernel`: the network family): its numba cache load
    then lands before the repeat calibration's wall clock starts, not in the first call (which
    would leave it one repeat where a peer gets a hundred)."""
    try:
        instance = solver() if not isinstance(solver, Solver) else None
        cls = type(solver) if instance is None else type(instance)
        if cls in _WARMED or getattr(cls, "kernel", None) is None:
            return
        _WARMED.add(cls)
        probe = instance or cls(solver.tolerance, **solver.options)
        probe.solve(qp, None)
    except Exception:  # the timed calls record the fault
        return


def _peak(instance: Solver, qp: CoopQP, warm: Result | None) -> float:
    """Peak memory of one more solve of `qp` from the last timed call's start, off the clock."""
    def again() -> object:
        try:
            return instance.solve(qp, warm)
        except Exception:  # the timed calls already recorded the fault
            return None

    return peak_memory(again)


def _timed_call(instance: Solver, qp: CoopQP, warm: Result | None) -> tuple[Result, float]:
    gc.disable()
    try:
        t0 = time.perf_counter()
        try:
            result = instance.solve(qp, warm)
            if not isinstance(result, Result):
                raise TypeError(f"solve returned a {type(result).__name__}, not a Result")
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # a fault (SystemExit included) is a row, not a dead run
            result = Result.failure("error", f"{type(exc).__name__}: {exc}")
        elapsed = time.perf_counter() - t0
    finally:
        gc.enable()
    return timed_checked(checked(result), elapsed, own_clock(instance)), elapsed


def own_clock(instance: Solver) -> bool:
    """Whether `instance` times itself by the template (`Solver.solve`): then its Result must
    carry a runtime. A `solve` of its own (a test double) may have no clock; it is then timed
    by its whole call."""
    return type(instance).solve is Solver.solve


def timed_checked(result: Result, elapsed: float, clocked: bool = True) -> Result:
    """`result` if its runtime is a positive number no larger than the call's wall time
    `elapsed` (a timed region inside the call cannot outlast it), else an "error" Result
    with the reason. A failure Result, and (unless `clocked`) a NaN runtime, pass as they are:
    nothing of theirs is ranked, or the call's wall time stands in for the clock."""
    runtime = _seconds(result.runtime)
    if math.isnan(runtime) and (not clocked or (result.x is None and not result.found)):
        return result
    if not (math.isfinite(runtime) and 0.0 < runtime <= elapsed):
        return Result.failure("error", f"the solver reported runtime {result.runtime!r:.40}, "
                              f"not a time in (0, {elapsed:.3g} s] (its call's wall time)")
    return result


def checked(result: Result) -> Result:
    """`result` if every field has its kind (found a bool, status one of STATUSES, iterations
    a count, x/y/z_box numeric or None, extras a dict), else an "error" Result naming the
    field: a solver's garbage is its own failed row, never a crash of the run."""
    problem = _bad_field(result)
    if problem is None:
        return result
    return Result.failure("error", f"the solver returned {problem}")


def _bad_field(result: Result) -> str | None:
    if not isinstance(result.found, bool | np.bool_):
        return f"found = {result.found!r:.40}, not a bool"
    if not (isinstance(result.status, str) and result.status in STATUSES):
        return f"status {result.status!r:.40}, not one of {', '.join(STATUSES)}"
    if bool(result.found) != (result.status == "optimal"):
        return f"found = {bool(result.found)} with status {result.status!r}"
    it = result.iterations
    if isinstance(it, bool) or not isinstance(it, int | np.integer) or it < 0:
        return f"iterations = {it!r:.40}, not a count"
    for name in ("x", "y", "z_box"):
        value = getattr(result, name)
        if value is None:
            continue
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return f"{name} = {value!r:.40}, not numbers"
        if arr.ndim != 1:
            return f"{name} of shape {arr.shape}, not a vector"
    if not isinstance(result.extras, dict):
        return f"extras = {result.extras!r:.40}, not a dict"
    return None


def _seconds(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def prime(instance: Solver, history: Sequence[CoopQP]) -> Result | None:
    """The untimed solves of the earlier QPs, oldest first and from nothing, each next one warm
    from the one before; a failure is a failure Result (whose missing x makes the next solve
    start from nothing), never an exception. None without history."""
    warm = None
    for qp in history:
        try:
            warm = instance.solve(qp, warm)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            warm = Result.failure("error", f"priming solve: {type(exc).__name__}: {exc}")
        warm = checked(warm) if isinstance(warm, Result) else Result.failure(
            "error", "priming solve returned no Result")
    return warm


@dataclass(frozen=True)
class SolveSpec:
    """Which solver to make: registry name, preset, options; `mode` "warm" keeps one instance
    across the calls of a job, "cold" makes a fresh one for every timed call; `time_limit_s`
    is handed to the solver (`solvers.make`), which stops itself at it."""

    name: str
    preset: str
    options: dict[str, Any] = field(default_factory=dict)
    mode: str = "cold"
    time_limit_s: float | None = None


class InProcess:
    """Timed solves in this process, keeping warm mode's solver between problems: no
    protection from a crash, an overrun noticed when the solve returns."""

    def __init__(self) -> None:
        self._instance, self._key = None, None

    def solve(self, spec: SolveSpec, qp: CoopQP, history: Sequence[CoopQP] = (),
              repeats: int | Repeats = 1, time_limit_s: float = math.inf, new: bool = False,
              deadline_s: float | None = None, memory: bool = True) -> Timing:
        """`timed_solve` of the solver `spec` names; `new` makes a fresh warm instance."""
        def factory() -> Solver:
            return solvers.make(spec.name, spec.preset, time_limit_s=spec.time_limit_s,
                                **spec.options)

        try:
            if spec.mode == "warm":
                if new or self._instance is None or self._key != spec:
                    self._instance, self._key = factory(), spec
                solver = self._instance
            else:
                solver = factory
            return timed_solve(solver, qp, history, repeats, time_limit_s, memory)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # the solver could not be made: a row, the run goes on
            return Timing.failed("error", f"{type(exc).__name__}: {exc}")

    def close(self) -> None:
        self._instance = None


def harness_overhead(qps: Sequence[CoopQP], repeats: int = 20) -> dict[str, float]:
    """Median and p95 call time of the null solver: the floor under every call_time."""
    walls: list[float] = []
    for qp in qps:
        walls += timed_solve(NullSolver(), qp, (), repeats).call_time
    return {"median_s": float(np.median(walls)), "p95_s": float(np.percentile(walls, 95))}


#: Work outside the clock: a solver's median untimed part of a call may exceed its median timed
#: region by this factor, or a floor, not both: the untimed CPU time of the calling thread
#: (work: a solve moved into `prepare`) 1 ms, the untimed wall time (waiting: a sleep in
#: `convert`) 25 ms. CPU time, not wall time, for work: a busy machine's preemption stalls
#: the wall clock by milliseconds per call, inside or outside the clock alike.
UNTIMED_RATIO, UNTIMED_FLOOR_S, UNTIMED_WALL_FLOOR_S = 10.0, 1e-3, 25e-3


def outside_the_clock(runtime: float, cpu: float, wall: float) -> str:
    """Why a solver's (median) untimed part of a call, `cpu` seconds of the calling thread's
    CPU time and `wall` seconds of wall time, is work or waiting moved out of its `runtime`
    timed region; "" when it is within max(UNTIMED_RATIO x runtime, each floor)."""
    allowed = UNTIMED_RATIO * runtime
    if cpu <= max(allowed, UNTIMED_FLOOR_S) and wall <= max(allowed, UNTIMED_WALL_FLOOR_S):
        return ""
    return (f"median untimed part of a call {cpu:.3g} s of CPU, {wall:.3g} s of wall time, "
            f"against a timed region of {runtime:.3g} s (allowed max({UNTIMED_RATIO:g}x, "
            f"{UNTIMED_FLOOR_S:g} s of CPU, {UNTIMED_WALL_FLOOR_S:g} s of wall time)): work "
            "outside the clock")
