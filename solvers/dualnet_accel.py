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

This file also holds the template of the family (`FamilyNet`): the team of `solvers.dualnet`
(one compiled call, one module per arm, no communication between modules) on the kernels of
`solvers._family_kernels`.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from numba.core.registry import CPUDispatcher

from solvers import _family_kernels as fk
from solvers import _team_kernels as team
from solvers import register
from solvers.base import Solver, Tolerance, WarmStart, check_choice, check_options
from solvers.dualnet import DEFAULT_MAX_ITER, DualNet, _entry, factory
from solvers.problem import CoopQP

__all__ = ["DualNetAccel", "FamilyNet", "number_option"]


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


class _FamilySpace:
    """The per-shape workspace of `fk.family_team` (the slices `DualNet.convert` reads)."""

    __slots__ = ("B", "W", "y", "x", "z", "prev", "end", "its", "codes", "times", "teps",
                 "call", "params")

    def __init__(self, qp: CoopQP, solver: FamilyNet) -> None:
        self.B, self.W, at = fk.family_workspace(qp.ms, qp.n)
        y, x, z, its, codes, times, teps, end, prev, _, stop = at
        k, kn = qp.k, qp.k * qp.n
        self.y, self.x, self.z = slice(y, x), slice(x, z), slice(z, its)
        self.prev, self.end = slice(prev, prev + kn), end
        self.its, self.codes = slice(its, its + k), slice(codes, codes + k)
        self.times, self.teps = slice(times, times + k), slice(teps, teps + k)
        B = self.B
        B[team.TOL], B[team.GAP_TOL] = solver.tol, solver.tol / k
        B[team.STEP] = solver.step or 0.0
        B[team.MAX_ITER_SLOT] = solver.max_iter
        B[team.MEASURE] = float(solver.latency)
        B[stop:stop + fk.NPAR] = 0.0
        B[stop + fk.METHOD] = solver.method
        for slot, value in solver.params().items():
            B[stop + slot] = value
        self.limit(solver.time_limit_s)
        self.call = _entry(solver.kernel, qp, self)

    def limit(self, seconds: float | None) -> None:
        self.B[team.LIMIT] = seconds or 0.0


class FamilyNet(DualNet):
    """The family's template: `DualNet`'s team call, read-out and extras on `fk.family_team`.

    Common options: eps (network time to seconds, default 1e-3), max_iter (per module, default
    as dualnet), tol (overrides the preset's eps_abs), warm_mode, latency, and the method's own
    (`_parse`). A subclass sets name, method and its options.
    """

    kernel: ClassVar[CPUDispatcher] = fk.family_team
    method: ClassVar[int] = fk.ACCEL
    _COMMON: ClassVar[tuple[str, ...]] = ("eps", "max_iter", "tol", "warm_mode", "latency")
    _OWN: ClassVar[tuple[str, ...]] = ()
    _OPTIONS: ClassVar[tuple[str, ...]] = ()
    #: dual methods start from lambda (and may extrapolate it); primal-dual ones from x, y, z
    dual: ClassVar[bool] = True

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        Solver.__init__(self, preset, **options)
        check_options(self.name, options, self._COMMON + self._OWN)
        opts = dict(options)
        self.eps = number_option(self.name, opts, "eps", 1e-3)
        self.tol = number_option(self.name, opts, "tol", self.tolerance.eps_abs)
        self.budget_time_eps = None
        modes = self._WARM_MODES if self.dual else ("previous",)
        self.warm_mode = check_choice(f"{self.name} option", "warm_mode",
                                      opts.pop("warm_mode", modes[0]), modes)
        max_iter = opts.pop("max_iter", DEFAULT_MAX_ITER)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ValueError(f"{self.name} option max_iter must be a positive integer, got "
                             f"{max_iter!r}.")
        self.max_iter = int(max_iter)
        self.latency = opts.pop("latency", True)
        if not isinstance(self.latency, bool):
            raise ValueError(f"{self.name} option latency must be True or False, got "
                             f"{self.latency!r}.")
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

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """The shape's workspace with the start written in: lambda (and lambda_{k-1} to
        extrapolate) for a dual method; x, lambda and mu for a primal-dual one (cold: 0)."""
        t = qp.team
        key = (t.J.shape, t.ms.data.tobytes())
        space = self._spaces.get(key)
        if space is None:
            space = self._spaces[key] = _FamilySpace(qp, self)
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
        return space, t.J, t.lower, t.upper, t.targets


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
