"""The network (eq. 14) with one Python call per module: the numpy reference and the ODE.

Both follow `solvers.dualnet` (stopping rule, guarded warm start, statuses, extras); each
module's wall time is the perf_counter interval around its Python call, and a time limit is
checked between chunks of steps (numpy) or by a terminal event (ODE). Neither is meant for
real-time loops (`realtime` False).
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np
from scipy.integrate import solve_ivp

from solvers import _dualnet_kernels as kernels
from solvers import register
from solvers._dualnet_numpy import (
    _box_multipliers,
    _certifies_infeasible,
    default_step,
    euler_numpy,
    extrapolate_numpy,
    least_norm_numpy,
    module_field,
)
from solvers.base import Outcome, Solver, Tolerance, WarmStart
from solvers.dualnet import STATUS_NAMES, DualNet, ModuleRun, _positive, factory
from solvers.extras import module_extras
from solvers.problem import CoopQP


class DualNetNumpy(DualNet):
    """Forward Euler in numpy, module by module: the readable reference of the team kernel."""

    name: ClassVar[str] = "dualnet-numpy"
    slow_subset: ClassVar[int | None] = 2
    realtime: ClassVar[bool] = False
    _CHUNK: ClassVar[int] = kernels.CERT_EVERY * 32  # ~10 ms of numpy steps
    convert = Solver.convert  # run returns the Outcome itself
    solve = Solver.solve  # the template's path through this class's own prepare and run

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        lam = np.zeros(qp.k * qp.n) if start.y is None else start.y.copy()
        prev = None if start.y is None or start.y_prev is None or \
            self.warm_mode != "extrapolate" else start.y_prev.copy()
        return qp, lam, prev, start.y is None and self.cold_start == "least-norm"

    def run(self, job: tuple) -> Outcome:
        qp, lam, prev, least_norm = job
        deadline = None if self.time_limit_s is None else time.perf_counter() + self.time_limit_s
        gap_tol, n = self.tol / qp.k, qp.n
        runs, times = [], []
        for i, (J, v, lo, hi) in enumerate(zip(qp.jacobians, qp.targets, qp.lower, qp.upper,
                                               strict=True)):
            part = slice(i * n, (i + 1) * n)
            t = time.perf_counter()
            if least_norm:
                least_norm_numpy(J, v, lam[part])
            if prev is not None:
                extrapolate_numpy(J, v, lo, hi, lam[part], prev[part])
            runs.append(self._run_module(J, v, lo, hi, lam[part], gap_tol, deadline))
            times.append(time.perf_counter() - t)
        return self._outcome(qp, runs, np.array(times))

    def _run_module(self, J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    lam: np.ndarray, gap_tol: float, deadline: float | None) -> ModuleRun:
        """Integrate one module in place on lam; the budget caps the number of steps, the
        deadline (perf_counter seconds, None: none) the wall time, checked between chunks."""
        alpha = self.step or default_step(J, self.integrator)
        max_iter = self.max_iter
        if self.budget_time_eps is not None:
            max_iter = min(max_iter, max(1, int(self.budget_time_eps / alpha)))
        theta = np.empty(J.shape[1])
        chunk = max_iter if deadline is None else self._CHUNK
        done = 0
        while True:  # chunks end on a multiple of CERT_EVERY: the trajectory of one call
            its, code, alpha = euler_numpy(J, v, lo, hi, lam, theta, self.tol, gap_tol, alpha,
                                           min(chunk, max_iter - done))
            done += its
            if code != kernels.MAX_ITER or done >= max_iter:
                return ModuleRun(theta, lam, STATUS_NAMES[code], done, done * alpha)
            if time.perf_counter() > deadline:
                return ModuleRun(theta, lam, "time_limit", done, done * alpha)

    def _outcome(self, qp: CoopQP, runs: list[ModuleRun], times: np.ndarray) -> Outcome:
        codes = np.array([STATUS_NAMES.index(r.status) for r in runs])
        teps = np.array([r.time_eps for r in runs])
        extras = module_extras(np.array([r.iterations for r in runs]), codes, times, teps,
                               float(np.max(teps)), float(np.max(times)), self.eps)
        statuses = set(extras["module_status"])
        status = next(s for s in ("infeasible", "time_limit", "max_iter", "optimal")
                      if s in statuses)
        x = np.concatenate([r.theta for r in runs])
        mu = np.concatenate([_box_multipliers(J, lo, hi, r.lam) for r, J, lo, hi in
                             zip(runs, qp.jacobians, qp.lower, qp.upper, strict=True)])
        return Outcome(status, x, np.concatenate([r.lam for r in runs]), mu,
                       int(max(r.iterations for r in runs)), float(np.sum(times)), extras)


class DualNetODE(DualNetNumpy):
    """The continuous-time network: solve_ivp with a stiff method, stopped by an event.

    Extra options: method ("LSODA" default, "BDF" or "Radau"), rtol (1e-10), and
    budget_time_eps (default 1e5 units of eps). Events stop at |F|_inf = tol/2 with
    |lambda^T F| <= tol/(2k) (converged: half the Euler rule's margins, since the event fires on
    an interpolant) and where the Farkas certificate holds (infeasible).
    iterations = right-hand-side evaluations.
    """

    name: ClassVar[str] = "dualnet-ode"
    slow_subset: ClassVar[int | None] = 2
    _OPTIONS: ClassVar[tuple[str, ...]] = DualNet._OPTIONS + ("method", "rtol")
    _METHODS: ClassVar[tuple[str, ...]] = ("LSODA", "BDF", "Radau")

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        method = options.pop("method", "LSODA")
        rtol = options.pop("rtol", 1e-10)
        super().__init__(preset, **options)
        if method not in self._METHODS:
            raise ValueError(f"dualnet-ode method {method!r} is not stiff-capable here; "
                             f"choose one of {', '.join(self._METHODS)}.")
        self.method = method
        self.rtol = _positive({"rtol": rtol}, "rtol", None)
        if self.budget_time_eps is None:
            self.budget_time_eps = 1e5

    def _run_module(self, J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    lam: np.ndarray, gap_tol: float, deadline: float | None) -> ModuleRun:
        def rhs(_tau: float, y: np.ndarray) -> np.ndarray:
            return module_field(J, v, lo, hi, y)[1]

        def jac(_tau: float, y: np.ndarray) -> np.ndarray:
            free = (-(J.T @ y) > lo) & (-(J.T @ y) < hi)  # g' = 1 on free joints, else 0
            return -(J[:, free] @ J[:, free].T)

        def converged(_tau: float, y: np.ndarray) -> float:
            F = rhs(0.0, y)  # both margins must be met: <= 0 once the larger one is
            return max(float(np.max(np.abs(F))) - 0.5 * self.tol,
                       (abs(float(y @ F)) - 0.5 * gap_tol) * self.tol / gap_tol)

        def infeasible(_tau: float, y: np.ndarray) -> float:
            return 1.0 if _certifies_infeasible(J, v, lo, hi, rhs(0.0, y)) else -1.0

        overdue: list[float] = []  # the tau at which the clock was first seen past the deadline

        def timeout(tau: float, _y: np.ndarray) -> float:
            # -1 until the deadline passes, then tau - tau_seen: it crosses 0 at the step's
            # end, so solve_ivp's root search stops there (a jump would have no root)
            if not overdue and deadline is not None and time.perf_counter() > deadline:
                overdue.append(tau)
            return tau - overdue[0] if overdue else -1.0

        converged.terminal = infeasible.terminal = timeout.terminal = True
        atol = 1e-3 * self.tol / max(float(np.linalg.norm(J, 2)) ** 2, 1e-12)
        if converged(0.0, lam) <= 0:  # events need a crossing: check the start by hand
            return self._end(J, v, lo, hi, lam, "optimal", 0, 0.0, gap_tol)
        if infeasible(0.0, lam) > 0:
            return self._end(J, v, lo, hi, lam, "infeasible", 0, 0.0, gap_tol)
        kw = {"jac": jac} if self.method != "LSODA" else {}
        sol = solve_ivp(rhs, (0.0, self.budget_time_eps), lam, method=self.method,
                        events=(converged, infeasible, timeout), rtol=self.rtol, atol=atol, **kw)
        if sol.status == 1 and sol.t_events[1].size:
            status, tau, end = "infeasible", float(sol.t_events[1][0]), sol.y_events[1][0]
        elif sol.status == 1 and sol.t_events[2].size:
            status, tau, end = "time_limit", float(sol.t_events[2][0]), sol.y_events[2][0]
        elif sol.status == 1:
            status, tau, end = "optimal", float(sol.t_events[0][0]), sol.y_events[0][0]
        else:
            status, tau, end = "max_iter", float(sol.t[-1]), sol.y[:, -1]
        lam[:] = end
        return self._end(J, v, lo, hi, lam, status, int(sol.nfev), tau, gap_tol)

    def _end(self, J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
             lam: np.ndarray, status: str, nfev: int, tau: float, gap_tol: float) -> ModuleRun:
        theta, r = module_field(J, v, lo, hi, lam)
        if status == "optimal" and (np.max(np.abs(r)) > self.tol or abs(lam @ r) > gap_tol):
            status = "max_iter"  # the event fired on an interpolant that the state misses
        return ModuleRun(theta, lam, status, nfev, tau)


for _cls in (DualNetNumpy, DualNetODE):
    register(_cls.name, factory(_cls))
