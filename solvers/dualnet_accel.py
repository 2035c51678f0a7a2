"""A second-order dual network with matrix gain: Nesterov momentum on the dual of eq. (12).
Not eq. (14).

Module i keeps lambda_i and an extrapolated point y_i, and sees only J_i, its bounds, v_i and
its gain K_i = (J_i J_i^T)^-1 (a constant of the arm's pose, n x n):

    r_i            = J_i g(-J_i^T y_i) - v_i                 (the field of eq. 14a at y_i)
    lambda_i^+     = y_i + K_i r_i                           (gain step, step 1)
    y_i^+          = lambda_i^+ + beta_t (lambda_i^+ - lambda_i)
    beta_t         = (t - 1) / t^+,  t^+ = (1 + sqrt(1 + 4 t^2)) / 2   (or a fixed momentum)

with the gradient restart of O'Donoghue and Candes (t = 1, no momentum, when
r_i^T (lambda_i^+ - lambda_i) < 0). Since J_F J_F^T <= J J^T for every set F of free joints,
step 1 in the metric of K_i is the 1 / L step of the dual ascent; option gain="jacobi" uses
K_i = diag(J_i J_i^T)^-1 / rho (rho a Gershgorin bound: no matrix inversion, for hardware that
cannot invert one). The output is eq. (14b) at y_i: theta_dot_i = g(-J_i^T y_i), mu_i from
eq. (9). Stopping rule, cap, time limit and the Farkas test (tried on r_i and on K_i r_i) are
those of `solvers.dualnet`; the warm start too (option warm_mode).

This file also holds the template of the family (`FamilyNet`): the team as `solvers.dualnet`
runs it (one compiled call, one module per arm, no communication between modules) on the
kernels of `solvers._family_kernels`.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numba
import numpy as np
from numba.core.registry import CPUDispatcher

from solvers import _family_kernels as fk
from solvers import _family_team as ft
from solvers import _team_kernels as team
from solvers import register
from solvers.base import (
    Outcome,
    Result,
    Solver,
    Tolerance,
    WarmStart,
    check_choice,
    check_options,
)
from solvers.dualnet import DEFAULT_MAX_ITER, STATUS_NAMES
from solvers.problem import CoopQP

__all__ = ["DualNetAccel", "FamilyNet", "factory", "number_option"]


def number_option(owner: str, options: dict[str, Any], key: str, default: float | None,
                  low: float = 0.0, high: float = math.inf, closed_high: bool = False
                  ) -> float | None:
    """options[key] (popped) as a float in (low, high) (or (low, high]), or one ValueError."""
    value = options.pop(key, default)
    if value is None:
        return None
    top = "]" if closed_high else ")"
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating)) and \
        math.isfinite(value) and low < value and (value <= high if closed_high else value < high)
    if not ok:
        raise ValueError(f"{owner} option {key} must be a number in ({low:g}, {high:g}{top}, "
                         f"got {value!r}.")
    return float(value)


def _compiled(kernel: CPUDispatcher, args: tuple) -> Any:
    """The compiled function of `kernel` for the types of `args` (compiled here if new):
    calling it skips numba's per-call type dispatch. The types are those of every team
    (C-contiguous float64 arrays, an int64 W), so it is looked up once per kernel."""
    entry = _ENTRIES.get(kernel)
    if entry is None:
        sig = tuple(numba.typeof(a) for a in args)
        if sig not in kernel.overloads:
            kernel.compile(sig)
        entry = _ENTRIES[kernel] = kernel.overloads[sig].entry_point
    return entry


_ENTRIES: dict[CPUDispatcher, Any] = {}


class _FamilySpace:
    """The per-shape workspace of `ft.family_team`, its slices and its compiled call."""

    __slots__ = ("B", "W", "k", "y", "x", "z", "prev", "end", "its", "codes", "times", "teps",
                 "call")

    def __init__(self, qp: CoopQP, solver: FamilyNet) -> None:
        self.B, self.W, at = ft.family_workspace(qp.ms, qp.n)
        y, x, z, its, codes, times, teps, end, prev, _, stop = at
        k, kn = qp.k, qp.k * qp.n
        self.k = k
        self.y, self.x, self.z = slice(y, x), slice(x, z), slice(z, its)
        self.prev, self.end = slice(prev, prev + kn), end
        self.its, self.codes = slice(its, its + k), slice(codes, codes + k)
        self.times, self.teps = slice(times, times + k), slice(teps, teps + k)
        B = self.B
        B[team.TOL], B[team.GAP_TOL] = solver.tol, solver.tol / k
        B[team.STEP] = solver.step or 0.0
        B[team.MAX_ITER_SLOT] = solver.max_iter
        B[team.MEASURE] = float(solver.latency)
        B[stop + fk.METHOD] = solver.method
        for slot, value in solver.params().items():
            B[stop + slot] = value
        self.limit(solver.time_limit_s)
        t = qp.team
        self.call = _compiled(type(solver).kernel, (t.J, t.lower, t.upper, t.targets, B, self.W))

    def limit(self, seconds: float | None) -> None:
        self.B[team.LIMIT] = seconds or 0.0


class FamilyNet(Solver):
    """The family's template: one compiled call for the team (`ft.family_team`), one module
    per arm, the answer read out of the workspace as `solvers.dualnet` does.

    Common options: eps (network time to seconds, default 1e-3), max_iter (per module, default
    as dualnet), tol (overrides the preset's eps_abs), warm_mode ("extrapolate" or "previous"
    for a dual method, "previous" for a primal-dual one), latency (True: measure each module's
    wall time), and the method's own (`_parse`). A subclass sets name, method and `_OWN`.
    """

    kernel: ClassVar[CPUDispatcher] = ft.family_team
    method: ClassVar[int] = fk.ACCEL
    distributions: ClassVar[tuple[str, ...]] = ("numba", "numpy")
    _COMMON: ClassVar[tuple[str, ...]] = ("eps", "max_iter", "tol", "warm_mode", "latency")
    _OWN: ClassVar[tuple[str, ...]] = ()
    #: dual methods start from lambda (and may extrapolate it); primal-dual ones from x, y, z
    dual: ClassVar[bool] = True

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        super().__init__(preset, **options)
        check_options(self.name, options, self._COMMON + self._OWN)
        opts = dict(options)
        self.eps = number_option(self.name, opts, "eps", 1e-3)
        self.tol = number_option(self.name, opts, "tol", self.tolerance.eps_abs)
        modes = ("extrapolate", "previous") if self.dual else ("previous",)
        self.warm_mode = check_choice(f"{self.name} option", "warm_mode",
                                      opts.pop("warm_mode", modes[0]), modes)
        max_iter = opts.pop("max_iter", DEFAULT_MAX_ITER)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ValueError(f"{self.name} option max_iter must be a positive integer, got "
                             f"{max_iter!r}.")
        self.max_iter = int(max_iter)
        self.latency = self._flag(opts, "latency", True)
        self.step: float | None = None
        self._parse(opts)
        self._spaces: dict[tuple, _FamilySpace] = {}

    def _parse(self, opts: dict[str, Any]) -> None:
        """The method's own options (default: none)."""
        return None

    def params(self) -> dict[int, float]:
        """The method's parameter slots (`fk.JACOBI` ..) for the kernel."""
        return {}

    def _flag(self, opts: dict[str, Any], key: str, default: bool) -> bool:
        value = opts.pop(key, default)
        if not isinstance(value, bool):
            raise ValueError(f"{self.name} option {key} must be True or False, got {value!r}.")
        return value

    def _time_limit_changed(self) -> None:
        for space in getattr(self, "_spaces", {}).values():
            space.limit(self.time_limit_s)

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """The shape's workspace (None: made, timed, in `run`) and the start to write in."""
        t = qp.team
        key = t.shape
        space = self._spaces.get(key)
        if space is not None:
            self._write_start(space, start)
        return space, key, qp, start

    def _write_start(self, space: _FamilySpace, start: WarmStart) -> None:
        """lambda (and lambda_{k-1} to extrapolate) for a dual method; x, lambda and mu for a
        primal-dual one (cold: 0)."""
        B = space.B
        B[space.y] = 0.0 if start.y is None else start.y
        B[team.PREDICT] = 0.0
        if self.dual:
            if start.y is not None and start.y_prev is not None and \
                    self.warm_mode == "extrapolate":
                B[space.prev] = start.y_prev
                B[team.PREDICT] = 1.0
        else:
            B[space.x] = 0.0 if start.x is None else start.x
            B[space.z] = 0.0 if start.z_box is None else start.z_box

    def run(self, job: tuple) -> _FamilySpace:
        """Timed: the workspace's set-up on a new shape, then one compiled call for the team."""
        space, key, qp, start = job
        if space is None:
            space = self._spaces[key] = _FamilySpace(qp, self)
            self._write_start(space, start)
        t = qp.team
        space.call(t.J, t.lower, t.upper, t.targets, space.B, space.W)
        return space

    def convert(self, space: _FamilySpace) -> Outcome:
        """Untimed: one copy of the answer block; x, y, z_box as views; the modules' extras."""
        out = space.B[:space.end].copy()
        head = out[:team.HEAD].tolist()
        status = int(head[team.STATUS])
        codes = out[space.codes].astype(np.int64).tolist()
        time_eps = head[team.TIME_EPS]
        extras = {"time_eps": time_eps, "time_s": time_eps * self.eps,
                  "module_times": out[space.times], "latency": head[team.LATENCY],
                  "module_iterations": out[space.its].astype(np.int64),
                  "module_time_eps": out[space.teps],
                  "module_status": [STATUS_NAMES[c] for c in codes]}
        return Outcome(STATUS_NAMES[status], out[space.x], out[space.y], out[space.z],
                       int(head[team.ITERATIONS]), head[team.SOLVE_TIME], extras)

    def finish(self, qp: CoopQP, out: Outcome, runtime: float, prepare_time: float,
               start: WarmStart) -> Result:
        """The template's Result, with the arms that certified infeasibility named."""
        res = super().finish(qp, out, runtime, prepare_time, start)
        if res.status == "infeasible":
            bad = [i for i, s in enumerate(res.extras["module_status"]) if s == "infeasible"]
            res.extras.setdefault("reason", f"v_d is out of reach of arm(s) {bad} within their "
                                  "bounds (Farkas certificate)")
        return res


def factory(cls: type[FamilyNet]):
    """The registry's factory for a family class (`solvers.make(name, preset, **options)`)."""
    def make(preset: str | Tolerance = "mid", **options: Any) -> FamilyNet:
        return cls(preset, **options)
    make.solver_class = cls  # solvers.info reads the traits
    return make


class DualNetAccel(FamilyNet):
    """Second-order dual network with matrix gain, not eq. 14 (see the module docstring).

    Options: step (scale of the gain, in (0, 1], default 1), gain ("matrix": (J_i J_i^T)^-1,
    or "jacobi"), momentum (None: Nesterov's schedule; or a fixed beta in [0, 1)), restart
    (True: gradient restart), and the common ones of `FamilyNet`.
    """

    name: ClassVar[str] = "dualnet-accel"
    method: ClassVar[int] = fk.ACCEL
    _OWN: ClassVar[tuple[str, ...]] = ("step", "gain", "momentum", "restart")

    def _parse(self, opts: dict[str, Any]) -> None:
        self.step = number_option(self.name, opts, "step", 1.0, high=1.0, closed_high=True)
        self.gain = check_choice(f"{self.name} option", "gain", opts.pop("gain", "matrix"),
                                 ("matrix", "jacobi"))
        momentum = opts.pop("momentum", None)
        if momentum is not None and (isinstance(momentum, bool) or not isinstance(
                momentum, (int, float, np.floating)) or not 0.0 <= momentum < 1.0):
            raise ValueError(f"{self.name} option momentum must be None or a number in "
                             f"[0, 1), got {momentum!r}.")
        self.momentum = momentum
        self.restart = self._flag(opts, "restart", True)

    def params(self) -> dict[int, float]:
        return {fk.JACOBI: float(self.gain == "jacobi"),
                fk.MOMENTUM: -1.0 if self.momentum is None else self.momentum,
                fk.RESTART: float(self.restart)}


register(DualNetAccel.name, factory(DualNetAccel))
