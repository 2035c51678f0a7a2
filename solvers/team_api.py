"""The network (eq. 14) as a control loop calls it: one object per team shape; the buffers and
checks every thin team shares (`TeamBuffers`; the native peers' teams: `solvers.team_peers`).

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
of input); stacked arrays and other input (lists of numbers, integer arrays) are converted and
copied in Python first. A controller may also write into those buffers itself and call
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
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from numba import types
from numba.core.registry import CPUDispatcher

from solvers import _peer_calls as peer_calls
from solvers import _team_calls as calls
from solvers import _team_kernels as team
from solvers._dispatch import READ, compiled, given
from solvers._options import check_choice

__all__ = ["COLD_STARTS", "NetworkTeam", "STATUS_NAMES", "TeamBuffers", "TeamResult",
           "compiled"]

STATUS_NAMES = ("optimal", "infeasible", "max_iter", "time_limit")
#: How a cold solve starts: lambda = 0 (the paper's network from rest), or the least-norm dual.
COLD_STARTS = ("zero", "least-norm")


_F64 = np.dtype(np.float64)
_NONE = np.empty(0)


def _seq(value: Any) -> Any:
    return tuple(value) if type(value) is list else value


def _vector(value: Any) -> np.ndarray:
    """A part as a float64 vector for a compiled check (absent or not a vector: empty)."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 1:
        return value
    try:
        value = np.asarray(value if value is not None else (), dtype=float)
    except (TypeError, ValueError):
        return _NONE
    return value if value.ndim == 1 else _NONE


class TeamBuffers:
    """A team shape's input buffers (padded) and the copy of J, v, bounds into them."""

    #: The compiled calls `load` makes: on a caller's per-arm arrays (`given_call`, through
    #: `solvers._dispatch.given`) and on the buffers' own data (`own_call`); each team sets its
    #: own.
    given_call: CPUDispatcher | None = None
    own_call: CPUDispatcher | None = None
    #: The library's data after the input buffers in `store`: None (none), "dense" (A, bu,
    #: bl: `solvers._peer_calls.dense_at`) or "sparse" (Ax, rhs: `sparse_at`; `negated`:
    #: Clarabel's layout).
    parts: str | None = None
    negated = False

    def __init__(self, ms: Sequence[int], n: int) -> None:
        self.ms, self.n, self.k = tuple(int(m) for m in ms), int(n), len(ms)
        if self.k < 1 or self.n < 1 or min(self.ms) < self.n:
            raise ValueError(f"a team needs k >= 1 arms with m_i >= n >= 1 joints, got "
                             f"ms = {self.ms}, n = {self.n}.")
        self.uniform = len(set(self.ms)) == 1
        self.J, self.v, self.lower, self.upper = self._buffers(max(self.ms))
        self._vshape = (self.n,)
        self._Jv = [self.J[i, :, :m] for i, m in enumerate(self.ms)]
        self._lov = [self.lower[i, :m] for i, m in enumerate(self.ms)]
        self._hiv = [self.upper[i, :m] for i, m in enumerate(self.ms)]

    def _buffers(self, width: int) -> tuple[np.ndarray, ...]:
        """J (k, n, m_max), v (k, n), lower and upper (k, m_max): views of one float64 array
        `store` that also holds the library's own arrays after them (`parts`), so that a
        compiled call on all of them unboxes one array (numba's dispatch unboxes each array
        argument: ~0.1-0.5 us apiece); and the team's layout W."""
        self.width = width
        self.W = team.workspace(self.ms, self.n)[1]
        offsets = team.arms_at(0, self.k, self.n, width)
        self._parts_at = self._library_at(offsets[-1])
        self.store = np.zeros(self._parts_at[-1])
        return self._views(self.store, offsets)

    def _views(self, S: np.ndarray, offsets: tuple) -> tuple[np.ndarray, ...]:
        """J, v, lower, upper as views of S at `offsets` (`arms_at`)."""
        j, lo, hi, v, end = offsets
        k, n, width = self.k, self.n, self.width
        return (S[j:lo].reshape(k, n, width), S[v:end].reshape(k, n),
                S[lo:hi].reshape(k, width), S[hi:v].reshape(k, width))

    def _library_at(self, end: int) -> tuple[int, ...]:
        """Offsets of the library's data (`parts`) after the input buffers ending at `end`,
        its end last: `dense_at`'s, `sparse_at`'s, or (end,) for none."""
        kn, N = self.k * self.n, sum(self.ms)
        if self.parts == "dense":
            return peer_calls.dense_at(end, kn, N)
        if self.parts == "sparse":
            return peer_calls.sparse_at(end, kn, N, self.n, self.negated)
        return (end,)

    def _library_parts(self) -> tuple[np.ndarray, ...]:
        """The library's data in the store, after the input buffers: A (k n, N), bu, bl
        (dense), or Ax, rhs (sparse); and the compiled calls' arguments on the store."""
        S, at = self.store, self._parts_at
        if self.parts == "dense":
            self._rest = (S, self.W, self.n, self.width)
            a, bu, bl, stop = at
            return S[a:bu].reshape(self.k * self.n, sum(self.ms)), S[bu:bl], S[bl:stop]
        self._rest = (S, self.W, self.n, self.width, self.negated)
        ax, rhs, stop = at
        return S[ax:rhs], S[rhs:stop]

    arm_J = property(lambda self: tuple(self._Jv), doc="arm i's J_i (n, m_i): a buffer view")
    arm_lower = property(lambda self: tuple(self._lov), doc="arm i's lower bounds: a view")
    arm_upper = property(lambda self: tuple(self._hiv), doc="arm i's upper bounds: a view")

    def copy_in(self, J: Any, v: Any, lower: Any, upper: Any) -> None:
        """J, v, bounds into the buffers; every shape is checked (a ValueError sentence)
        before anything is copied."""
        if type(v) is not np.ndarray:
            v = np.asarray(v, dtype=float)
        if v.shape != self._vshape and v.shape != self.v.shape:
            raise ValueError(f"v must have shape ({self.n},) or ({self.k}, {self.n}), got "
                             f"{v.shape}.")
        pairs = [(self.v, v)]
        self._arms(pairs, self.J, self._Jv, J, "J")
        self._arms(pairs, self.lower, self._lov, lower, "lower")
        self._arms(pairs, self.upper, self._hiv, upper, "upper")
        for dst, src in pairs:
            np.copyto(dst, src)

    def _arms(self, pairs: list, whole: np.ndarray, views: list, value: Any,
              what: str) -> None:
        """(destination, source) pairs for `value`: arm i's array into views[i] (its unpadded
        part of `whole`), or one stacked array of whole's shape when every arm has the same
        m."""
        if type(value) is np.ndarray and value.ndim == whole.ndim:
            if value.shape != whole.shape or not self.uniform:
                raise ValueError(f"{what} as one array must have shape {whole.shape} (a team "
                                 f"of equal arms), got {value.shape}.")
            pairs.append((whole, value))
            return
        if len(value) != self.k:
            raise ValueError(f"{what} has {len(value)} entries but the team has k = {self.k} "
                             "arms.")
        for i, dst in enumerate(views):
            part = value[i]
            if type(part) is not np.ndarray:
                part = np.asarray(part, dtype=float)
            if part.shape != dst.shape:
                raise ValueError(f"{what}[{i}] must have shape {dst.shape}, got "
                                 f"{part.shape}.")
            pairs.append((dst, part))

    def load(self, J: Any, v: Any, lower: Any, upper: Any) -> int:
        """The period's data (J None: the buffers as they are) checked and written on by one
        compiled call: `given_call` on the caller's per-arm arrays, else `own_call` on the
        buffers, both on `self._rest`; bad input raises its ValueError sentence. The call's
        code (>= 0). Once `given_call` is compiled for this team, `load` is `_quick`'s
        closure."""
        code = None
        if J is not None:
            J, lower, upper = _seq(J), _seq(lower), _seq(upper)
            code = self.given(J, v, lower, upper)
            if code is None:  # stacked, or not float64 arrays: copied in Python
                self.copy_in(J, v, lower, upper)
        if code is None:
            code = self._own(*self._rest)
        if code < 0:
            self.fault(code, J, v, lower, upper)
        return code

    def _own(self, *args: Any) -> int:
        self._own = compiled(self.own_call, args)  # once: then the entry itself
        return self._own(*args)

    def given(self, J: Any, v: Any, lower: Any, upper: Any) -> int | None:
        """`given_call(J, v, lower, upper, *self._rest)` on per-arm tuples
        (`solvers._dispatch.given`); None where they are not float64 arrays (the caller
        copies them in Python)."""
        code = given(self.given_call, self.k, J, v, lower, upper, self._rest)
        if code is not None and "load" not in self.__dict__:
            self.load = self._quick()
        return code

    def _quick(self) -> Any:
        """`load` once `given_call` is compiled for this team (numba's dispatch closed to the
        kinds of input compiled): that call straight on the caller's arrays, the general
        `load` for the rest (no arrays, or arrays of a kind not compiled). A closure: with
        `NetworkTeam._quick_solve`, the method calls and attribute reads it saves were ~0.4 us
        of the 5.1 team's whole call (3.6 us, warm caches)."""
        call, rest, fault = self.given_call, self._rest, self.fault
        general = type(self).load.__get__(self)

        def load(J: Any, v: Any, lower: Any, upper: Any) -> int:
            if J is None:
                return general(J, v, lower, upper)
            if type(J) is list:  # `_seq` written out: three calls fewer
                J = tuple(J)
            if type(lower) is list:
                lower = tuple(lower)
            if type(upper) is list:
                upper = tuple(upper)
            try:
                code = call(J, v, lower, upper, *rest)
            except (TypeError, ValueError):  # numba: not a compiled kind of input
                return general(J, v, lower, upper)
            if code < 0:
                fault(code, J, v, lower, upper)
            return code

        return load

    def fault(self, code: int, J: Any, v: Any, lower: Any, upper: Any) -> None:
        """Raise the ValueError sentence of a compiled call's fault code (8 i + kind, negated):
        a shape that does not fit is named by `copy_in`'s own check."""
        i, kind = divmod(-code, 8)
        if kind == calls.SHAPE:
            self.copy_in(J, v, lower, upper)  # raises: it names the part
            raise ValueError("the team's input does not fit its shape; the team was not "
                             "solved.")
        head, tail = calls.fault_words(kind)
        raise ValueError(f"{head}{i}{tail}; the team was not solved.")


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
        self._start = calls.write_start.overloads[sig].entry_point  # once: then the entry
        self._slots = (self.at[0], self.at[8], self.k * self.n)
        self.start_from = self._start_from
        self._start_from(y, y_prev, predict)

    def _start_from(self, y: Any, y_prev: Any, predict: bool) -> None:
        self._start(self.B, _vector(y), _vector(y_prev), predict, *self._slots)

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        if J is None:
            self.step()
            return self._x
        if self.threads is not None:
            numba.set_num_threads(self.threads)
        elif "load" in self.__dict__:  # `given_call` compiled: from now on `_quick_solve`
            self.solve = self._quick_solve()
        self.load(J, v, lower, upper)
        return self._x

    def _quick_solve(self) -> Any:
        """A serial team's `solve` once its call on a caller's arrays is compiled: `load`'s
        closure (`TeamBuffers._quick`) and `step`, returning x, with no method call between."""
        load, x, net = self.load, self._x, self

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
            step = functools.partial(self._threaded, compiled(calls.step_own_parallel, args),
                                     args)
        self.step = step  # once: then the compiled call
        return step()

    def _threaded(self, call: Any, args: tuple) -> int:
        numba.set_num_threads(self.threads)
        return call(*args)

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
