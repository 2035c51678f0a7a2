"""The network (eq. 14) as a control loop calls it: one object per team shape (the buffers and
checks every thin team shares: `solvers.team_buffers`; the native peers' teams:
`solvers.team_peers`).

    from solvers.team_api import NetworkTeam

    net = NetworkTeam(ms=(6, 6), n=3, tol=1e-6)     # once per team shape (k = 2 arms here)
    x = net.solve(J, v, lower, upper)               # every period: one compiled call
    net.step(); net.x                               # or: on data written into its buffers
    net.lam, net.status, net.iterations             # lambda_i stacked, status word, steps
    res = net.result()                              # lazy: one copy now, the rest on access

- J: k arrays J_i (n, m_i), or one (k, n, m) array when every arm has m joints;
- v: (n,) for all arms (the paper's v_d) or (k, n), row i arm i's task;
- lower, upper: k arrays (m_i,), or (k, m) arrays.

`solve` is one compiled call (`solvers._team_calls`): it copies them into the object's own
buffers (`J`, `v`, `lower`, `upper`, padded to m_max = max m_i: a padded joint has J = 0 and
bounds [0, 0]; views of one float64 array with the rest of the call's data, the network's
workspace B or a peer's `store`, so that its call unboxes two arrays), checks them, sets the
start state, runs the team and returns x (sum m_i,), a view of the object's buffer that the
next solve overwrites. Per-arm float64 arrays (any layout, in a list or tuple) go straight into
the compiled call (numba's dispatch on their exact types, compiled once per team size and kind
of input, for teams of at most 64 arms: `solvers._dispatch.MAX_ARMS`); stacked arrays,
larger teams and other input (lists of numbers, integer arrays) are converted and copied in
Python first. A controller may also write into those buffers itself and call
`solve()` with no arguments, or `step()` (the same call, returning the status code with the
answer left in `x`; from the second call on the compiled call itself, no Python in between):
`arm_J[i]`, `arm_lower[i]`, `arm_upper[i]` are arm i's unpadded views (write a Jacobian
straight into one with numpy's `out=`), `v` its task rows; that is the cheapest whole call (no
caller's array crosses into the compiled call).
Bad input (a wrong shape, NaN or inf, lower > upper) is one ValueError sentence, raised before
the solver runs: the history is left as it was (a wrong shape copies nothing; data with NaN
stays in the buffers until the next one is copied in).

Warm start from the object's own history: `NetworkTeam` starts each module from the guarded
prediction 2 lambda_k - lambda_{k-1} once two periods are behind it (from lambda_k after one;
`solvers._dualnet_kernels.extrapolate`; the peers: `solvers.team_peers`). `reset()` forgets
the history: the next solve is cold (lambda = 0). After an infeasible answer the next solve is
cold too.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from numba import types

from solvers import _team_calls as calls
from solvers import _team_kernels as team
from solvers._dispatch import READ, compiled
from solvers._options import check_choice
from solvers._team_kernels import STATUS_NAMES
from solvers.team_buffers import TeamBuffers

__all__ = ["COLD_STARTS", "NetworkTeam", "STATUS_NAMES", "TeamResult", "compiled"]

#: How a cold solve starts: lambda = 0 (the paper's network from rest), or the least-norm dual.
COLD_STARTS = ("zero", "least-norm")


_F64 = np.dtype(np.float64)
_NONE = np.empty(0)


def _vector(value: Any) -> np.ndarray:
    """A part as a float64 vector for a compiled check (absent or not a vector: empty)."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 1:
        return value
    try:
        value = np.asarray(value if value is not None else (), dtype=float)
    except (TypeError, ValueError):
        return _NONE
    return value if value.ndim == 1 else _NONE


class NetworkTeam(TeamBuffers):
    """The whole team of the network (eq. 14) in one compiled call per period, on its own
    workspace (`solvers._team_kernels`: B, W); see the module docstring for the calls.

    Options: tol (each module stops when |J_i theta_dot_i - v_i|_inf <= tol and
    |lambda_i^T r_i| <= tol / k, `solvers.dualnet`), max_iter (per module), budget_time_eps
    (network time per module, units of eps), step (alpha = h / eps; None: from |J_i|_2),
    rk4 (RK4 instead of Euler), latency (measure each module's wall time), time_limit_s,
    threads (None: the serial kernel; an integer: the prange kernel on that many threads),
    cold_start (a cold solve's start: "zero", lambda = 0, or "least-norm", each module from
    -(J_i J_i^T)^{-1} v_i, `solvers._dualnet_kernels.least_norm_start`).
    """

    def __init__(self, ms: Sequence[int], n: int = 3, tol: float = 1e-6,
                 max_iter: int = 200_000, budget_time_eps: float | None = None,
                 step: float | None = None, rk4: bool = False, latency: bool = False,
                 time_limit_s: float | None = None, threads: int | None = None,
                 check: bool = True, cold_start: str = "zero") -> None:
        super().__init__(ms, n)  # its buffers in the workspace (`_buffers`)
        check_choice("NetworkTeam", "cold_start", cold_start, COLD_STARTS)
        y, x, z, its, codes, times, teps, self.end, prev, _, _ = self.at
        self._lam, self._x, self._mu = self.B[y:x], self.B[x:z], self.B[z:its]
        self._prev = self.B[prev:prev + self.k * self.n]
        #: The answer block (header, lambda, x, mu, per-module counters): one copy of it keeps
        #: a period's answer (`result`, `solvers.dualnet`).
        self.answer = self.B[:self.end]
        self.threads = threads
        B = self.B
        B[team.TOL], B[team.GAP_TOL] = tol, tol / self.k
        B[team.STEP], B[team.MAX_ITER_SLOT] = step or 0.0, max_iter
        B[team.BUDGET], B[team.RK4] = budget_time_eps or 0.0, float(rk4)
        B[team.MEASURE] = float(latency)
        B[team.LEAST_NORM] = float(cold_start == "least-norm")
        B[team.CHECKS] = float(check)
        self.limit(time_limit_s)
        self.kernel = team.team if threads is None else team.team_parallel
        self.own_call = calls.solve_own if threads is None else calls.solve_own_parallel
        self.given_call = calls.solve_given if threads is None else calls.solve_given_parallel
        self._rest = (B, self.W)  # the compiled calls' workspace: every buffer is in B
        #: B's address: the workspace of a call on it (`solvers._team_calls.workspace_at`),
        #: whose caller keeps this team alive.
        self.address = B.ctypes.data

    def __reduce__(self) -> tuple:
        """A copy (pickle, copy.deepcopy) is a new team of this shape holding a copy of this
        workspace (the options, the history, the buffers: all in B), its views and addresses
        its own memory's."""
        return _copied_team, (type(self), self.ms, self.n, self.threads, self.B.copy())

    def _buffers(self, width: int) -> tuple[np.ndarray, ...]:
        """The workspace (B holding the input buffers, W) and J, v, lower, upper as views of
        B: a thin call unboxes two arrays (`solvers._team_calls.buffers`)."""
        self.width = width
        self.B, self.W, self.at = team.workspace(self.ms, self.n, inputs=True)
        return self._views(self.B, team.inputs_at(self.k, self.n, sum(self.ms), width))

    def _call(self, *args: np.ndarray) -> None:
        """The team kernel alone on (J, lower, upper, v, B, W) (its compiled entry)."""
        self._call = compiled(self.kernel, args)  # once: then the entry itself
        self._call(*args)

    def limit(self, seconds: float | None) -> None:
        """The time limit of each solve (None: none)."""
        self.B[team.LIMIT] = seconds or 0.0

    @property
    def periods(self) -> int:
        """Solves since the last cold start (the history the start state is made from)."""
        return int(self.B[team.PERIODS])

    def reset(self) -> None:
        """Forget the history: the next solve starts cold (lambda = 0)."""
        self.B[team.PERIODS] = 0.0

    def start_from(self, y: Any, y_prev: Any, predict: bool) -> None:
        """The start state of the kernel alone (`solvers.dualnet`): lambda = y, and with
        `predict` lambda_{k-1} = y_prev, each only where finite with k n entries (else cold,
        or no prediction); checked and written in one compiled call."""
        sig = (numba.typeof(self.B), READ[1], READ[1], types.boolean, types.int64,
               types.int64, types.int64)  # any layout of y, y_prev
        if sig not in calls.write_start.overloads:
            calls.write_start.compile(sig)
        start = calls.write_start.overloads[sig].entry_point  # once: then the entry
        B, slots = self.B, (self.at[0], self.at[8], self.k * self.n)

        def start_from(y: Any, y_prev: Any, predict: bool) -> None:  # holds no team: no cycle
            start(B, _vector(y), _vector(y_prev), predict, *slots)

        self.start_from = start_from
        start_from(y, y_prev, predict)

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        if J is None:
            self.step()
            return self._x
        if self.threads is not None:
            numba.set_num_threads(self.threads)
        elif self.quick:  # `given_call` compiled: from now on `_quick_solve`
            self.solve = self._quick_solve()
        self.load(J, v, lower, upper)
        return self._x

    def _quick_solve(self) -> Any:
        """A serial team's `solve` once its call on a caller's arrays is compiled: `load`'s
        closure (`TeamBuffers._quick`) and `step`, returning x, with no method call between."""
        load, x, net = self.load, self._x, weakref.proxy(self)  # no cycle: see `_quick`

        def solve(J: Any = None, v: Any = None, lower: Any = None,
                  upper: Any = None) -> np.ndarray:
            if J is None:
                net.step()
            else:
                load(J, v, lower, upper)
            return x

        return solve

    def step(self) -> int:
        """`solve()` on the buffers as they are, its answer left in them (`x`, `lam`): the
        status code (`STATUS_NAMES[code]`; 0 optimal); bad data in the buffers raises the same
        ValueError sentence. The cheapest whole call, for a controller that writes J, v and
        the bounds into the buffers itself: from the second call on, a serial team's `step`
        is the compiled call itself (`solvers._team_calls.step_own`), no Python in between
        (one Python call costs ~1 us with the caches a controller's other work leaves), on the
        address of B's and W's (`step_at`: an integer argument, no array to unbox)."""
        if self.threads is None:
            address = self.address
            step = functools.partial(compiled(calls.step_at, (address,)), address)
            step.keeps = self.B  # the memory at that address (B's and W's)
        else:
            args = (self.B, self.W)
            step = functools.partial(_threaded, self.threads,
                                     compiled(calls.step_own_parallel, args), args)
        self.step = step  # once: then the compiled call (holding no team: no cycle)
        return step()

    @property
    def x(self) -> np.ndarray:
        """theta_dot stacked (sum m_i,): the last answer (a view of the workspace)."""
        return self._x

    @property
    def lam(self) -> np.ndarray:
        """The lambda_i stacked (k n,): the state the modules ended in (a view)."""
        return self._lam

    @property
    def previous(self) -> np.ndarray:
        """lambda_{k-1}, the state the prediction 2 lambda_k - lambda_{k-1} starts from."""
        return self._prev

    @property
    def status(self) -> str:
        return STATUS_NAMES[int(self.B[team.STATUS])]

    @property
    def iterations(self) -> int:
        """The most steps any module took."""
        return int(self.B[team.ITERATIONS])

    def result(self) -> TeamResult:
        """This period's answer, kept (one copy of the answer block; the rest on access)."""
        return TeamResult(self.answer.copy(), self.at, self.k)


def _threaded(threads: int, call: Any, args: tuple) -> int:
    numba.set_num_threads(threads)
    return call(*args)


def _copied_team(cls: type[NetworkTeam], ms: tuple[int, ...], n: int, threads: int | None,
                 B: np.ndarray) -> NetworkTeam:
    """`NetworkTeam.__reduce__`'s copy: a new team with workspace B."""
    team = cls(ms, n, threads=threads)
    team.B[:] = B
    return team


class TeamResult:
    """One period's answer of a `NetworkTeam`, read from its copy of the answer block."""

    __slots__ = ("block", "at", "k")

    def __init__(self, block: np.ndarray, at: tuple, k: int) -> None:
        self.block, self.at, self.k = block, at, k

    def _part(self, a: int, b: int) -> np.ndarray:
        return self.block[self.at[a]:self.at[b]]

    x = property(lambda self: self._part(1, 2), doc="theta_dot stacked (eq. 14b)")
    lam = property(lambda self: self._part(0, 1), doc="lambda_i stacked (eq. 14a)")
    mu = property(lambda self: self._part(2, 3), doc="box multipliers (eq. 9)")
    status = property(lambda self: STATUS_NAMES[int(self.block[team.STATUS])])
    iterations = property(lambda self: int(self.block[team.ITERATIONS]))
    latency = property(lambda self: float(self.block[team.LATENCY]),
                       doc="the slowest module's measured wall time (NaN: not measured)")
    module_iterations = property(lambda self: self._part(3, 4).astype(np.int64))
    module_status = property(lambda self: [STATUS_NAMES[int(c)] for c in self._part(4, 5)])
    module_times = property(lambda self: self._part(5, 6))
