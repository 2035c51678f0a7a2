"""The interface every solver implements: a `Solver` made once, a `Result` per solve.

Sign convention of the duals (qpsolvers' `Solution`, and the paper's KKT system (6)):

    x + A^T y + z_box = 0,     i.e.  theta_dot_i = -J_i^T lambda_i - mu_i      (eq. 6a)

so y stacks the lambda_i (k n,) and z_box the mu_i (sum m_i,), z_box > 0 at an upper bound.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np

from solvers._options import (
    ABS,
    PRESETS,
    REL,
    Tolerance,
    check_choice,
    check_options,
    distribution_version,
    get_preset,
    preset_options,
    settings_fields,
)
from solvers.problem import CoopQP

__all__ = ["ABS", "COLD", "PRESETS", "REL", "STATUSES", "Outcome", "Result", "Solver",
           "Tolerance", "WarmStart", "check_choice", "check_options", "clock_status",
           "distribution_version", "get_preset", "preset_options", "same_answer",
           "settings_fields"]

#: Statuses a Result may carry.
STATUSES = ("optimal", "infeasible", "max_iter", "time_limit", "error")
_F64 = np.dtype(np.float64)


@dataclass(slots=True)
class Result:
    """What one solve returns. Metrics are recomputed from `x`, never trusted from `status`.

    Times, in seconds: `runtime` is the wall time of the timed region (`Solver.solve`: the
    backend's own calls only; reading x, y, z out of the backend's memory is untimed, in
    `Solver.convert`); `solve_time` what the backend itself
    reports for its solve (NaN where it reports nothing); `prepare_time` the untimed putting of
    the QP into the backend's input. `previous` holds (x, y, z_box) of the warm-start answer
    this solve began from, so the next solve knows the two last answers (`WarmStart`).
    x is finite and of the QP's size whenever it is not None (the keep rule of
    `Solver.finish`); y and z_box have the right sizes but may hold NaN: `bench.measure.metrics`
    and `WarmStart` check them before use.
    """

    x: np.ndarray | None
    found: bool
    status: str
    y: np.ndarray | None = None
    z_box: np.ndarray | None = None
    iterations: int = 0
    runtime: float = math.nan
    solve_time: float = math.nan
    prepare_time: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)
    previous: tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None] | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} is not one of {STATUSES}.")

    @classmethod
    def failure(cls, status: str, reason: str, **kw: Any) -> Result:
        """A failed solve with its reason in extras["reason"]."""
        extras = kw.pop("extras", {})
        extras.setdefault("reason", reason)
        return cls(x=None, found=False, status=status, extras=extras, **kw)


class Outcome(NamedTuple):
    """What a backend's timed `run` hands back: our status and the raw answer, read out."""

    status: str
    x: np.ndarray | None
    y: np.ndarray | None = None
    z_box: np.ndarray | None = None
    iterations: int = 0
    solve_time: float = math.nan
    extras: dict[str, Any] | None = None


def _fit(value: Any, size: int) -> np.ndarray | None:
    """`value` as a float vector of `size` finite entries, else None.

    Finiteness of a short vector by the sum of its entries as Python floats (inf and NaN
    propagate, no floating-point warning): a fraction of np.isfinite's cost on the network's
    microsecond path; a vector whose finite entries sum past 1.8e308 counts as unfit.
    """
    if value is None:
        return None
    if type(value) is not np.ndarray or value.dtype is not _F64:  # identity: the fast test
        try:
            value = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return None
    if value.shape != (size,):
        return None
    finite = math.isfinite(sum(value.tolist())) if size <= 256 else \
        bool(np.isfinite(value).all())
    return value if finite else None


def _sized(value: Any, size: int) -> np.ndarray | None:
    """`value` as a float vector of `size` entries (finite or not), else None."""
    if type(value) is np.ndarray and (value.dtype is _F64 or value.dtype == _F64):
        return value if value.shape == (size,) else None
    return _fit(value, size)


class WarmStart:
    """The history every solver gets in warm mode: the last period's answer (x, y, z_box) and
    the one before (x_prev, y_prev, z_prev), each None where absent or unfit for the QP.

    `result` is the warm Result itself, for a backend that recognises its own last answer.
    Each solver uses what its API allows: `extrapolated()` is the linear prediction
    2 a_k - a_{k-1} of the moving optimum where both answers exist. Made by `of`, each part is
    checked against the QP's sizes (finite, right shape) when a backend first reads it, so a
    solver pays only for the parts it uses.
    """

    __slots__ = ("result", "_raw", "_sizes", "_fitted")
    _UNSET: ClassVar[object] = object()

    def __init__(self, x: np.ndarray | None = None, y: np.ndarray | None = None,
                 z_box: np.ndarray | None = None, x_prev: np.ndarray | None = None,
                 y_prev: np.ndarray | None = None, z_prev: np.ndarray | None = None,
                 result: Result | None = None, sizes: tuple[int, ...] | None = None) -> None:
        self.result = result
        self._raw = (x, y, z_box, x_prev, y_prev, z_prev)
        self._sizes = sizes  # None: the parts are used as given
        self._fitted = [self._UNSET] * 6

    @classmethod
    def of(cls, warm: Result | None, qp: CoopQP) -> WarmStart:
        """The history in `warm` (None: a cold start), checked against `qp`'s sizes."""
        if warm is None:
            return COLD
        N, kn = qp.size, qp.k * qp.n
        before = warm.previous or (None, None, None)
        return cls(warm.x, warm.y, warm.z_box, *before, result=warm,
                   sizes=(N, kn, N, N, kn, N))

    def _part(self, i: int) -> np.ndarray | None:
        value = self._fitted[i]
        if value is self._UNSET:
            raw = self._raw[i]
            value = raw if self._sizes is None else _fit(raw, self._sizes[i])
            self._fitted[i] = value
        return value

    x = property(lambda self: self._part(0), doc="x of the last answer")
    y = property(lambda self: self._part(1), doc="y (the lambda_i) of the last answer")
    z_box = property(lambda self: self._part(2), doc="z_box (the mu_i) of the last answer")
    x_prev = property(lambda self: self._part(3), doc="x of the answer before")
    y_prev = property(lambda self: self._part(4), doc="y of the answer before")
    z_prev = property(lambda self: self._part(5), doc="z_box of the answer before")

    def given(self) -> tuple:
        """The parts as given, unchecked: (x, y, z_box, x_prev, y_prev, z_prev), for a backend
        that checks the ones it uses itself, as the properties do (finite, the QP's size)."""
        return self._raw

    @property
    def cold(self) -> bool:
        return self.x is None and self.y is None

    def extrapolated(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """(x, y, z_box) predicted as 2 a_k - a_{k-1} where both exist, else a_k."""
        def predict(now: np.ndarray | None, before: np.ndarray | None) -> np.ndarray | None:
            return now if now is None or before is None else 2.0 * now - before

        return (predict(self.x, self.x_prev), predict(self.y, self.y_prev),
                predict(self.z_box, self.z_prev))


COLD = WarmStart()


class Solver(ABC):
    """A solver is made once and solves many problems; set-up work is reused between solves.

    The timing protocol lives here, once (`solve`): an untimed `prepare` puts the QP into the
    backend's own input (the counterpart of reading a problem file in qpbenchmark), then the
    timed `run` makes only the backend's own calls (set-up or data update, solve); `convert`
    (untimed, right after) reads x, y, z out and brings them to our convention. Guarding, the
    keep rule (a finite x of the right size), the clock status and the failure Results are
    done here for every backend.

    A backend sets `name`, translates the preset into its options in `__init__`, and
    implements `prepare` and `run`. Options given by hand override the preset's.
    """

    name: ClassVar[str] = "?"
    #: Whether the solver uses a warm start at all (the report marks those that cannot).
    warm_starts: ClassVar[bool] = True
    #: Whether a closed loop at T_s = 1 ms over the paper's whole tasks is affordable.
    realtime: ClassVar[bool] = True
    #: Whether it factors the whole stacked KKT system (one dense matrix for all k arms): the
    #: scale grid caps its k by the memory and flops of that matrix.
    dense: ClassVar[bool] = False
    #: Problems per grid cell for a slow solver (None: every problem of the cell).
    slow_subset: ClassVar[int | None] = None
    #: Whether it is the exact reference the others are checked against (not timed in a grid).
    reference: ClassVar[bool] = False
    #: Whether an infeasible QP gets the status "infeasible" (a certificate), not only found
    #: False.
    certifies_infeasible: ClassVar[bool] = True
    #: The preset as the backend's own options: option name -> ABS, REL or a fixed value.
    tolerance_names: ClassVar[Mapping[str, Any]] = {}
    #: Distributions whose versions are stored with the results (`versions`).
    distributions: ClassVar[tuple[str, ...]] = ()
    _time_limit_s: float | None = None

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        self.tolerance = get_preset(preset)
        self.options: dict[str, Any] = dict(options)

    @property
    def time_limit_s(self) -> float | None:
        """Wall seconds one `solve` may take (None: no limit), set by `solvers.make`.

        A solve stopped by it returns status "time_limit", found False, with its last x where
        the backend has one. Backends with a native limit get it as their own option; the
        network checks the clock between chunks of steps (`solvers.dualnet`).
        """
        return self._time_limit_s

    @time_limit_s.setter
    def time_limit_s(self, seconds: float | None) -> None:
        if seconds is not None and (isinstance(seconds, bool) or not isinstance(
                seconds, (int, float)) or not (math.isfinite(seconds) and 0 < seconds <= 1e6)):
            raise ValueError(f"time_limit_s must be a number of seconds in (0, 1e6] or None, "
                             f"got {seconds!r}.")
        self._time_limit_s = None if seconds is None else float(seconds)
        self._time_limit_changed()

    def _time_limit_changed(self) -> None:
        """Hook for backends that bake the limit into cached workspaces (default: nothing)."""
        return None

    # --- the protocol ------------------------------------------------------------------------
    def solve(self, qp: CoopQP, warm: Result | None = None) -> Result:
        """Solve one CoopQP, optionally warm-started from the previous period's Result."""
        t0 = time.perf_counter()
        try:
            start = WarmStart.of(warm, qp)
            job = self.prepare(qp, start)
        except Exception as exc:  # a backend failure is a result, never a crash of the run
            return Result.failure("error", f"{type(exc).__name__}: {exc}",
                                  prepare_time=time.perf_counter() - t0)
        t1 = time.perf_counter()
        try:
            out = self.run(job)
        except Exception as exc:
            t2 = time.perf_counter()
            return Result.failure("error", f"{type(exc).__name__}: {exc}", runtime=t2 - t1,
                                  prepare_time=t1 - t0)
        t2 = time.perf_counter()
        try:
            out = self.convert(out)
        except Exception as exc:
            return Result.failure("error", f"{type(exc).__name__}: {exc}", runtime=t2 - t1,
                                  prepare_time=t1 - t0)
        return self.finish(qp, out, t2 - t1, t1 - t0, start)

    def prepare(self, qp: CoopQP, start: WarmStart) -> Any:
        """Untimed: the QP in the backend's own input, and the warm start it will use.

        Reading cached read-only forms of `qp` (`CoopQP.A_csc`, `b`, `team`, ...) and looking
        up a workspace allocated for the shape belong here; anything that hands the problem's
        values to the backend (set-up, factorisation, data update) belongs in `run`.
        """
        return qp, start

    @abstractmethod
    def run(self, job: Any) -> Any:
        """Timed: the backend's own calls on `job` (from `prepare`), nothing else: the
        backend's answer as `convert` takes it (an Outcome where the call returns one)."""

    def finish(self, qp: CoopQP, out: Outcome, runtime: float, prepare_time: float,
               start: WarmStart) -> Result:
        """Untimed: the Result of an Outcome, by the rules every backend shares.

        An unfinished iterate ("max_iter", "time_limit") is kept for the metrics, an
        infeasibility certificate or an error is not; x, y and z_box are kept only when finite
        and of the right size (a bad x makes the Result an "error").
        """
        status = out.status if out.status in STATUSES else "error"
        limit = self._time_limit_s
        if status == "max_iter":
            status = clock_status(status, runtime, limit)
        extras = dict(out.extras or {})
        x = y = z = None
        if status in ("optimal", "max_iter", "time_limit") and out.x is not None:
            size = qp.size
            x = _fit(out.x, size)
            if x is None:
                extras.setdefault("reason", "the backend returned an x of the wrong size or "
                                  "with NaN/inf entries")
                status = "error"
            else:  # duals of the right size pass as given: metrics and warm starts check them
                y, z = _sized(out.y, qp.k * qp.n), _sized(out.z_box, size)
        if status != out.status and out.status not in STATUSES:
            extras.setdefault("reason", f"unknown backend status {out.status!r}")
        if status == "time_limit":
            extras.setdefault("reason", f"stopped at the {limit:g} s time limit")
        try:
            iterations = int(out.iterations)
        except (TypeError, ValueError):
            iterations = 0
        try:
            solve_time = float(out.solve_time)
        except (TypeError, ValueError):
            solve_time = math.nan
        warm = start.result  # what the next solve's WarmStart knows as the answer before
        return Result(x=x, found=status == "optimal" and x is not None, status=status, y=y,
                      z_box=z, iterations=iterations, runtime=runtime, solve_time=solve_time,
                      prepare_time=prepare_time, extras=extras,
                      previous=None if warm is None else (warm.x, warm.y, warm.z_box))

    @classmethod
    def tolerance_options(cls, tol: Tolerance) -> dict[str, Any]:
        """The preset `tol` in the backend's own option names (`tolerance_names`)."""
        return preset_options(cls.tolerance_names, tol)

    def convert(self, out: Any) -> Outcome:
        """Untimed, right after `run`: its answer as an Outcome in our convention (status
        names, the split of the duals, a team from its modules); by default `run` returns one.

        Where the backend hands its answer back as its own memory that stays valid until its
        next call (ProxQP's Results, OSQP's result object), `run` returns that handle and the
        copies are taken here: no backend call comes in between, and a controller using the
        backend directly would read that memory in place, without copying."""
        return out

    def versions(self) -> dict[str, str]:
        """Distribution -> version for each of `distributions`, stored with the results."""
        return {dist: distribution_version(dist) for dist in self.distributions}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(preset={self.tolerance.name!r})"


def clock_status(status: str, seconds: float, limit: float | None) -> str:
    """"time_limit" for an unfinished solve ("max_iter") that used up its time limit: OSQP
    reports "solved inaccurate" and CVXPY "user_limit" when the clock stops them."""
    if status == "max_iter" and limit is not None and seconds >= limit:
        return "time_limit"
    return status


def same_answer(result: Result | None, x: np.ndarray | None, y: np.ndarray | None) -> bool:
    """Is `result` (by value: a pickled copy counts) the answer (x, y) a workspace gave last?"""
    if result is None or result.x is None or x is None:
        return False
    if (result.y is None) != (y is None):
        return False
    return bool(np.array_equal(result.x, x) and (y is None or np.array_equal(result.y, y)))
