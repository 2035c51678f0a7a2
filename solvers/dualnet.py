"""The recurrent dual network of Li et al. 2012, one module per arm (eqs. 8-14).

Module i keeps its own state lambda_i (n,) and sees only J_i, its bounds and its task v_i:

    eps * d(lambda_i)/dt = J_i g(-J_i^T lambda_i) - v_i        (state, eq. 14a; v_i = v_d)
    theta_dot_i          = g(-J_i^T lambda_i)                  (output, eq. 14b)
    mu_i                 = -g(-J_i^T lambda_i) - J_i^T lambda_i (box multipliers, eq. 9)

with g the clip to [eta_minus, eta_plus] (eq. 8). In network time tau = t / eps the state
equation is d(lambda)/d(tau) = F(lambda). Registered integrators:

- ``dualnet``: forward Euler, the discrete-time network lambda += alpha F(lambda) with
  alpha = h / eps: the whole team in one compiled call, modules one after another (one thread);
- ``dualnet-parallel``: the same call with the modules spread over the cores (option threads);
- ``dualnet-rk4``: classical RK4 on the same field, compiled;
- ``dualnet-numpy``: the Euler loop in numpy, one Python call per module: the readable reference;
- ``dualnet-ode``: the continuous-time network (the paper's analog circuit) by
  ``scipy.integrate.solve_ivp`` with a stiff method, stopped by an event.

Stopping rule. With y = lambda and z_box = mu from eq. (9) the dual residual of the team,
x + A^T y + z_box, is exactly 0, and the duality gap (qpsolvers' definition,
|x^T x + b^T y + lb^T min(z, 0) + ub^T max(z, 0)|) reduces, since mu_j != 0 only where
theta_dot_j sits at the bound that the sign of mu_j names, to

    |sum_i (theta_dot_i^T (theta_dot_i + mu_i) + v_i^T lambda_i)|
        = |sum_i lambda_i^T (v_i - J_i theta_dot_i)|       (theta_dot_i + mu_i = -J_i^T lambda_i).

So a module i stops as converged only when both

    |r_i|_inf <= tol   and   |lambda_i^T r_i| <= tol / k,     r_i = J_i theta_dot_i - v_i,

r_i being the right side of eq. (14a): then the primal residual, the dual residual and the
duality gap of the team are all <= tol, the preset's test (k, the team size, is a design
constant every module knows, so the rule stays decentralised). A module also stops when a
Farkas certificate proves its v_i unreachable inside the bounds (status "infeasible": lambda
would grow without bound), or when its budget of network time runs out (status "max_iter").

Warm start (option warm_mode). Each period's run starts from an initial state; only that
state changes, the network is eq. (14) throughout. "previous" starts from the last period's
lambda_k (WarmStart.y): the QP moves by O(T_s) per period, so the start error is O(T_s).
"extrapolate" (the default) starts each module from the linear prediction 2 lambda_k -
lambda_{k-1} of the moving optimum (WarmStart.y_prev is lambda_{k-1}; start error O(T_s^2) on
smooth parts of the path), guarded inside the module's run by one extra field evaluation: a
module keeps lambda_k when the prediction's residual |J_i theta_dot_i - v_i|_inf is not smaller
(at a corner of the path, where v_d jumps). A cold start is lambda = 0.

Latency (extras["latency"], extras["module_times"]; option latency, default True). Measured,
not modelled: inside the compiled team call each module's wall time is read from
CLOCK_MONOTONIC (clock_gettime, ~20 ns a read; `solvers._team_kernels`), from just before its
first step to just after its outputs are written, on the thread that runs it; the latency is
the slowest module's time, what one processor per arm would take. latency=False leaves the
clock out (latency NaN). The numpy and ODE networks time each module's Python call with
perf_counter.

Time limit (`Solver.time_limit_s`, wall seconds for the whole team solve). Each module looks at
the clock between chunks of steps (a multiple of CERT_EVERY: same steps, same certificate
checks, so the same trajectory as one unchunked run) and stops with status "time_limit"
once the deadline (the start of the team call plus the limit) has passed, keeping its last
state (the team's x is its output). The ODE network stops by a terminal event.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np
from numba.core.registry import CPUDispatcher

from solvers import _dualnet_kernels as kernels
from solvers import _team_calls as calls
from solvers import _team_kernels as team
from solvers import register
from solvers._dualnet_numpy import (
    default_step,
    euler_numpy,
    extrapolate_numpy,
    least_norm_numpy,
    module_field,
)
from solvers._team_kernels import STATUS_NAMES
from solvers.base import (
    Outcome,
    Result,
    Solver,
    Tolerance,
    WarmStart,
    check_choice,
    check_options,
)
from solvers.extras import LazyExtras, network_extras
from solvers.problem import CoopQP, g
from solvers.team_api import COLD_STARTS, NetworkTeam, compiled

__all__ = ["DualNet", "DualNetParallel", "DualNetRK4", "ModuleRun", "default_step",
           "euler_numpy", "extrapolate_numpy", "g", "least_norm_numpy", "module_field",
           "solve_arrays"]

#: Status of each kernel code, and of the team's code.
DEFAULT_MAX_ITER = 200_000

@dataclass
class ModuleRun:
    """One module's answer: output, state, status, steps and network time (units of eps)."""

    theta: np.ndarray
    lam: np.ndarray
    status: str
    iterations: int
    time_eps: float


def solve_arrays(J: np.ndarray, v_d: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 lam0: np.ndarray | None = None, tol: float = 1e-9, step: float | None = None,
                 max_iter: int = DEFAULT_MAX_ITER, integrator: str = "euler",
                 arms: int = 1) -> ModuleRun:
    """Run one module of the compiled network from lam0 (zeros: cold) without a Result.

    `arms` is the team size k: the module stops when |r|_inf <= tol and |lambda^T r| <=
    tol / k (see the module docstring). For the tightest loops call `kernels.euler(J, v, lo,
    hi, lam, theta, tol, gap_tol, alpha, max_iter)` directly: in place on C-contiguous float64
    arrays, it returns (iterations, status code, alpha).
    """
    kernel = {"euler": kernels.euler, "rk4": kernels.rk4, "numpy": euler_numpy}[integrator]
    J = np.ascontiguousarray(J, dtype=float)
    lam = np.zeros(J.shape[0]) if lam0 is None else np.array(lam0, dtype=float)
    theta = np.empty(J.shape[1])
    its, code, alpha = kernel(J, np.ascontiguousarray(v_d, dtype=float), lower, upper, lam,
                              theta, float(tol), float(tol) / arms,
                              0.0 if step is None else float(step), int(max_iter))
    return ModuleRun(theta, lam, STATUS_NAMES[code], its, its * alpha)


def _positive(options: dict[str, Any], key: str, default: float | None) -> float | None:
    value = options.pop(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not \
            (math.isfinite(value) and value > 0):
        raise ValueError(f"dualnet option {key} must be a positive finite number, got {value!r}.")
    return float(value)


def _entry(kernel: CPUDispatcher, qp: CoopQP):
    """The compiled team call for the types of `CoopQP.team`'s packed data and a workspace
    (the same for every QP: looked up once per kernel, by id: hashing a dispatcher costs ~1
    us)."""
    entry = _ENTRIES.get(id(kernel))
    if entry is None:
        entry = _ENTRIES[id(kernel)] = compiled(kernel, (qp.team.data, 0))  # 0: an address
    return entry


_ENTRIES: dict[int, Any] = {}  # id of a module-level kernel -> its compiled entry


class DualNet(Solver):
    """The network of eq. (14) as a Solver: forward Euler, the team in one compiled call.

    Options: eps (scaling factor, default 1e-3; converts network time to seconds), step
    (alpha = h/eps; default from |J_i|_2, see `default_step`), max_iter (per module),
    budget_time_eps (network-time budget per module, in units of eps; the tighter of it and
    max_iter applies),
    tol (overrides the preset's eps_abs: each module stops when |J_i theta_dot_i - v_i|_inf
    <= tol and |lambda_i^T (J_i theta_dot_i - v_i)| <= tol / k, see the module docstring),
    warm_mode ("extrapolate", the default: start from the guarded prediction 2 lambda_k -
    lambda_{k-1}; "previous": from lambda_k), latency (True: measure each module's wall time),
    cold_start ("zero", the default: a cold solve from lambda = 0, the network from rest;
    "least-norm": each module from -(J_i J_i^T)^{-1} v_i, the dual of the least-norm answer,
    which is the optimum when no bound is active: the start DAQP and ProxQP take cold).

    Set-up is timed as the peers' is: the first solve of a team shape builds its workspace
    (`solvers.team_api.NetworkTeam`: buffers, header, ~10 us) inside `run`, as DAQP builds its
    Model and OSQP its workspace there, so in cold mode (a fresh solver per timed call) both
    sides pay their construction. Compilation is not timed on either side: numba's compiled
    kernel is looked up in `prepare` (compiled there on a process's first use, or loaded from
    numba's cache), as a peer's compiled library is loaded when it is imported.
    """

    name: ClassVar[str] = "dualnet"
    integrator: ClassVar[str] = "euler"
    distributions: ClassVar[tuple[str, ...]] = ("numba", "numpy")
    kernel: ClassVar[CPUDispatcher] = calls.solve_packed
    _OPTIONS: ClassVar[tuple[str, ...]] = ("eps", "step", "max_iter", "budget_time_eps", "tol",
                                           "warm_mode", "latency", "cold_start")
    _WARM_MODES: ClassVar[tuple[str, ...]] = ("extrapolate", "previous")

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        super().__init__(preset, **options)
        check_options(self.name, options, self._OPTIONS)
        opts = dict(options)
        self.eps = _positive(opts, "eps", 1e-3)
        self.step = _positive(opts, "step", None)
        self.budget_time_eps = _positive(opts, "budget_time_eps", None)
        self.tol = _positive(opts, "tol", self.tolerance.eps_abs)
        self.warm_mode = check_choice("dualnet option", "warm_mode",
                                      opts.pop("warm_mode", "extrapolate"), self._WARM_MODES)
        max_iter = opts.pop("max_iter", DEFAULT_MAX_ITER)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ValueError(
                f"dualnet option max_iter must be a positive integer, got {max_iter!r}.")
        self.max_iter = int(max_iter)
        self.latency = opts.pop("latency", True)
        if not isinstance(self.latency, bool):
            raise ValueError(f"dualnet option latency must be True or False, got "
                             f"{self.latency!r}.")
        self.cold_start = check_choice("dualnet option", "cold_start",
                                       opts.pop("cold_start", "zero"), COLD_STARTS)
        self._extrapolate = self.warm_mode == "extrapolate"
        self._call = None  # the compiled team kernel's entry (`_entry`), on first use
        self._teams: dict[tuple, NetworkTeam] = {}
        # The last Result of `solve`'s short path and its team, while the team's workspace
        # still holds that Result's start for the next period (see `solve`).
        self._resume: tuple[Result, NetworkTeam] | None = None

    def _time_limit_changed(self) -> None:
        for net in getattr(self, "_teams", {}).values():
            net.limit(self.time_limit_s)

    def _new_team(self, qp: CoopQP) -> NetworkTeam:
        """The workspace of a new team shape (`solvers.team_api.NetworkTeam`)."""
        return NetworkTeam(qp.ms, qp.n, tol=self.tol, max_iter=self.max_iter,
                           budget_time_eps=self.budget_time_eps, step=self.step,
                           rk4=self.integrator == "rk4", latency=self.latency,
                           time_limit_s=self.time_limit_s, cold_start=self.cold_start)

    # --- the protocol ------------------------------------------------------------------------
    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """The shape's workspace (None: not made yet, `run` makes it) with the start state
        written in: lambda_k (cold: 0) and, to extrapolate, lambda_{k-1}; the compiled kernel;
        the team's padded arrays (`CoopQP.team`)."""
        key = qp.team.shape
        net = self._teams.get(key)
        if net is not None:
            self._write_start(net, start)
        return net, _entry(type(self).kernel, qp), key, qp, start

    def _write_start(self, net: NetworkTeam, start: WarmStart) -> None:
        """lambda_k (cold: 0) and, to extrapolate, lambda_{k-1} into the workspace, checked as
        `WarmStart` checks them (finite, k n entries), in one compiled call."""
        y, y_prev = start.given()[1::3]
        self._resume = None
        net.start_from(y, y_prev, self._extrapolate)

    def run(self, job: tuple) -> NetworkTeam:
        """Timed: the workspace's set-up on a new shape (as a peer's construction is timed),
        then one compiled call for the whole team; its answer stays in the workspace."""
        net, call, key, qp, start = job
        if net is None:
            net = self._teams[key] = self._new_team(qp)
            self._write_start(net, start)
        self._resume = None
        call(qp.team.data, net.address)
        return net

    def convert(self, net: NetworkTeam) -> Outcome:
        """Untimed, right after `run` (no call in between): one copy of the answer block; x,
        y, z_box and the modules' extras as views of it. time_eps and latency: the slowest
        module's (network time, measured wall time)."""
        out, head = self._read(net)
        return Outcome(STATUS_NAMES[int(head[team.STATUS])], *self._parts(net, out, head))

    def _read(self, net: NetworkTeam) -> tuple[np.ndarray, list[float]]:
        """One copy of the answer block, and its header as Python floats."""
        out = net.answer.copy()
        return out, out[:team.HEAD].tolist()

    def _parts(self, net: NetworkTeam, out: np.ndarray, head: list[float]) -> tuple:
        """(x, y, z_box, iterations, solve_time, extras) of an answer block `out`."""
        y, x, z, its = net.at[:4]
        extras = LazyExtras(network_extras, out, net.at, net.k, self.eps)
        return (out[x:z], out[y:x], out[z:its], int(head[team.ITERATIONS]),
                head[team.SOLVE_TIME], extras)

    def solve(self, qp: CoopQP, warm: Result | None = None) -> Result:
        """`Solver.solve`'s protocol on a short path once the team's shape has its workspace
        (the call a controller's loop makes: the template's own cost was 5-9x the kernel's at
        k <= 2): untimed, the start state written from `warm` (its y and the y before, checked
        in the compiled call as `WarmStart` checks them), unless `warm` is this path's own
        last Result and the workspace still holds that start (by identity, as DAQP resumes its
        own last answer); timed, the one compiled team call; untimed, one
        copy of the answer block. A first shape, a failure, an answer that is not "optimal"
        with a finite x: the template's own path, whose rules decide them."""
        t0 = time.perf_counter()
        try:
            t = qp.team
            net = self._teams.get(t.shape)
            if net is None:
                return super().solve(qp, warm)
            last = self._resume
            if last is None or last[0] is not warm or last[1] is not net:
                before = None if warm is None else warm.previous
                net.start_from(None if warm is None else warm.y,
                               None if before is None else before[1], self._extrapolate)
            call = self._call or _entry(type(self).kernel, qp)
            self._call = call
        except Exception:
            return super().solve(qp, warm)  # names the failure as a Result
        self._resume = None
        t1 = time.perf_counter()
        try:
            code = call(t.data, net.address)
        except Exception as exc:  # a backend failure is a result, never a crash of the run
            return Result.failure("error", f"{type(exc).__name__}: {exc}",
                                  runtime=time.perf_counter() - t1, prepare_time=t1 - t0)
        t2 = time.perf_counter()
        out = net.answer.copy()
        if code != kernels.OPTIMAL:
            head = out[:team.HEAD].tolist()
            outcome = Outcome(STATUS_NAMES[int(head[team.STATUS])], *self._parts(net, out, head))
            return self.finish(qp, outcome, t2 - t1, t1 - t0, WarmStart.of(warm, qp))
        at = net.at
        y, x, z, its = at[:4]  # as `_parts` reads them
        res = Result(out[x:z], True, "optimal", out[y:x], out[z:its],
                     int(out.item(team.ITERATIONS)), t2 - t1, out.item(team.SOLVE_TIME), t1 - t0,
                     LazyExtras(network_extras, out, at, net.k, self.eps),
                     None if warm is None else (warm.x, warm.y, warm.z_box))
        # The workspace already holds the start the next period would write from this answer
        # (resumable): lambda_k, the state the kernel left, and, to extrapolate, lambda_{k-1},
        # which the guarded prediction keeps in B. Not after a cold start (the kernel would
        # start cold again) nor, to extrapolate, after a solve without the prediction (the slot
        # of lambda_{k-1} was not written).
        if out.item(team.COLD) == 0.0 and (out.item(team.PREDICT) != 0.0 or
                                           not self._extrapolate):
            self._resume = res, net
        return res

    def finish(self, qp: CoopQP, out: Outcome, runtime: float, prepare_time: float,
               start: WarmStart) -> Result:
        """The template's Result, with the arms that certified infeasibility named."""
        res = super().finish(qp, out, runtime, prepare_time, start)
        if res.status == "infeasible":
            bad = [i for i, s in enumerate(res.extras["module_status"]) if s == "infeasible"]
            res.extras.setdefault("reason", f"v_d is out of reach of arm(s) {bad} within their "
                                  "bounds (Farkas certificate)")
        return res


class DualNetParallel(DualNet):
    """`DualNet` with the team's modules on numba's threads (prange) in the one compiled call.

    Option threads (default: all cores numba sees, `numba.config.NUMBA_NUM_THREADS`). The
    results are those of "dualnet" exactly (the same arithmetic per module). numba's OpenMP
    layer (preferred here) cannot start threads in a process forked from one that already ran
    a parallel region: run it in-process or in spawned workers.
    """

    name: ClassVar[str] = "dualnet-parallel"
    slow_subset: ClassVar[int | None] = 5
    kernel: ClassVar[CPUDispatcher] = calls.solve_packed_parallel
    _OPTIONS: ClassVar[tuple[str, ...]] = DualNet._OPTIONS + ("threads",)

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        threads = options.pop("threads", numba.config.NUMBA_NUM_THREADS)
        most = numba.config.NUMBA_NUM_THREADS
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or \
                not 1 <= threads <= most:
            raise ValueError(f"dualnet-parallel option threads must be an integer from 1 to "
                             f"{most} (the cores numba sees), got {threads!r}.")
        super().__init__(preset, **options)
        self.threads = int(threads)

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        numba.set_num_threads(self.threads)  # per calling thread: set before every call
        return super().prepare(qp, start)

    def solve(self, qp: CoopQP, warm: Result | None = None) -> Result:
        numba.set_num_threads(self.threads)
        return super().solve(qp, warm)


class DualNetRK4(DualNet):
    """Classical RK4 on the network's state equation (14a), compiled."""

    name: ClassVar[str] = "dualnet-rk4"
    slow_subset: ClassVar[int | None] = 5
    integrator: ClassVar[str] = "rk4"


def factory(cls: type[DualNet]):
    """The registry's factory for a DualNet class (`solvers.make(name, preset, **options)`)."""
    def make(preset: str | Tolerance = "mid", **options: Any) -> DualNet:
        return cls(preset, **options)
    make.solver_class = cls  # solvers.info reads the traits
    return make


for _cls in (DualNet, DualNetParallel, DualNetRK4):
    register(_cls.name, factory(_cls))
