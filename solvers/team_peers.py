"""DAQP, OSQP, ProxQP and Clarabel on QP (5) as a control loop calls them, one object per team
shape: the thin API of `solvers.team_api` (`NetworkTeam`) for the native peers, on the same
buffers and checks (`solvers.team_buffers`), so that a controller's whole call is like for
like across them.

    from solvers.team_peers import DaqpTeam, OsqpTeam

    team = OsqpTeam(ms=(6, 6), n=3, tol=1e-6)     # once per team shape
    x = team.solve(J, v, lower, upper)           # every period (J, v, bounds as in team_api)
    team.status, team.iterations, team.solve_time

`DaqpTeam` keeps one `daqp.Model` on the team's buffers and resumes its own working set (its
docstring). The others set their library up at the first solve, on the team's fixed layout,
with the settings its `solvers` wrapper makes for tolerance `tol` (`solvers.osqp_`,
`solvers.proxsuite_`, `solvers.clarabel_`: the same options, the same time limit). Every period
one compiled call copies J, v and the bounds in, checks them (bad input: one ValueError
sentence, before the library is called) and writes them into the library's own arrays; then the
library's update and solve:

- `OsqpTeam`: l <= [blockdiag J_i; I] x <= u; `update(Ax, l, u)`, warm from the prediction
  2 a_k - a_{k-1} of its own last two answers (x and y, the wrapper's default warm mode);
- `ProxqpTeam`: dense ProxQP with box constraints; `update` of what changed (A, b, boxes),
  warm from the same prediction (x, y);
- `ClarabelTeam`: [blockdiag J_i; I; -I] x + s = [v; upper; -lower], s in {0} x R+;
  `update(A, b)`; an interior-point method takes no warm start.

`reset()` forgets the history (the next solve starts cold, as after an infeasible answer).
x is the library's answer of this period.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import clarabel
import daqp
import numpy as np
import osqp
import scipy.sparse as sp
from proxsuite import proxqp

from solvers import _peer_calls as peer_calls
from solvers import make
from solvers.base import Tolerance, clock_status
from solvers.clarabel_ import STATUS as CLARABEL_STATUS
from solvers.daqp_ import STATUS as DAQP_STATUS
from solvers.osqp_ import STATUS_BY_VALUE as OSQP_STATUS
from solvers.problem import csc_pattern
from solvers.proxsuite_ import STATUS as PROXQP_STATUS
from solvers.team_buffers import TeamBuffers

__all__ = ["ClarabelTeam", "DaqpTeam", "OsqpTeam", "ProxqpTeam"]


def _calls(*dispatchers: Any) -> tuple[staticmethod, ...]:
    """A team class's compiled calls as class attributes: read from an instance, a numba
    dispatcher would otherwise bind as a method (it is a descriptor)."""
    return tuple(staticmethod(d) for d in dispatchers)


class _PeerTeam(TeamBuffers):
    """What the peers share: the wrapper's settings, the history of answers a warm start is
    predicted from, and the period's outcome."""

    solver_name = ""

    def __init__(self, ms: Sequence[int], n: int, tol: float, time_limit_s: float | None,
                 options: dict[str, Any]) -> None:
        super().__init__(ms, n)
        self.wrapper = make(self.solver_name, Tolerance("thin", float(tol)),
                            time_limit_s=time_limit_s, **options)
        self.N, self.kn = sum(self.ms), self.k * self.n
        self.x: np.ndarray | None = None
        self.status, self.iterations = "error", 0
        self.solve_time = self.runtime = math.nan  # the library's own; update + solve, wall
        self._history: list[tuple[np.ndarray, np.ndarray]] = []  # (x, y): before, last

    def matrix(self) -> sp.csc_matrix:
        """A sparse peer's A with this period's values (a copy of the store's Ax) on
        `CoopQP.csc`'s pattern."""
        indices, indptr, shape = csc_pattern(self.n, self.ms, (1.0, -1.0) if self.negated
                                             else (1.0,))
        return sp.csc_matrix((self.Ax.copy(), np.array(indices), np.array(indptr)),
                             shape=shape)

    def reset(self) -> None:
        """Forget the history: the next solve starts cold."""
        self._history = []

    def start(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(x, y) to start from: 2 a_k - a_{k-1}, a_k after one answer, None when cold."""
        if not self._history:
            return None, None
        x1, y1 = self._history[-1]
        if len(self._history) == 1:
            return x1, y1
        x0, y0 = self._history[0]
        return 2.0 * x1 - x0, 2.0 * y1 - y0

    def answered(self, status: str, x: np.ndarray, y: np.ndarray, iterations: int,
                 solve_time: float, seconds: float) -> np.ndarray:
        """Keep the period's outcome (time_limit: an unfinished solve past the limit)."""
        self.status = clock_status(status, seconds, self.wrapper.time_limit_s)
        self.x, self.iterations, self.solve_time = x, int(iterations), float(solve_time)
        self.runtime = seconds
        if status == "infeasible":
            self._history = []
        else:
            self._history = [*self._history[-1:], (x, y)]
        return x


class OsqpTeam(_PeerTeam):
    """OSQP on one workspace per team: `update(Ax, l, u)` + warm start + solve each period.

    tol: the preset's eps_abs (eps_rel 0); time_limit_s: OSQP's own; options: OSQP's settings
    (the wrapper's, `solvers.osqp_`)."""

    solver_name = "osqp"
    given_call, own_call = _calls(peer_calls.sparse_given, peer_calls.sparse_own)
    parts = "sparse"

    def __init__(self, ms: Sequence[int], n: int = 3, tol: float = 1e-6,
                 time_limit_s: float | None = None, **options: Any) -> None:
        super().__init__(ms, n, tol, time_limit_s, options)
        self.Ax, self.rhs = self._library_parts()  # and `_rest`
        self.l, self.u = self.rhs[:self.kn + self.N], self.rhs[self.kn + self.N:]
        self.solver: osqp.OSQP | None = None

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        self.load(J, v, lower, upper)
        x0, y0 = self.start()  # before the clock, as the wrapper's `prepare` makes it
        if x0 is None:  # cold means cold: zero, not OSQP's last iterate
            x0, y0 = np.zeros(self.N), np.zeros(self.kn + self.N)
        t0 = time.perf_counter()
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(sp.identity(self.N, format="csc"), np.zeros(self.N),
                              self.matrix(), self.l, self.u, **self.wrapper.settings)
        else:
            self.solver.update(Ax=self.Ax, l=self.l, u=self.u)
        self.solver.warm_start(x=x0, y=y0)
        res = self.solver.solve(raise_error=False)
        info = res.info
        return self.answered(OSQP_STATUS.get(info.status_val, "error"), res.x, res.y,
                             info.iter, info.solve_time, time.perf_counter() - t0)


class ProxqpTeam(_PeerTeam):
    """Dense ProxQP with box constraints: `init` at the first solve, then `update` of what
    changed + solve, warm from the predicted (x, y) (cold: ProxQP's equality-constrained
    guess).

    tol: eps_abs and the duality gap's (relative 0); time_limit_s: checked after the solve
    (ProxQP has no time limit); options: ProxQP's settings (the wrapper's)."""

    solver_name = "proxsuite"
    given_call, own_call = _calls(peer_calls.dense_given, peer_calls.dense_own)
    parts = "dense"

    def __init__(self, ms: Sequence[int], n: int = 3, tol: float = 1e-6,
                 time_limit_s: float | None = None, **options: Any) -> None:
        super().__init__(ms, n, tol, time_limit_s, options)
        self.A, self.bu, self.bl = self._library_parts()  # and `_rest`
        self.qp: Any = None

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        code = self.load(J, v, lower, upper)
        N, guess = self.N, proxqp.InitialGuess
        x0, y0 = self.start()  # before the clock, as the wrapper's `prepare` makes it
        t0 = time.perf_counter()
        s = self.qp
        if s is None:
            s = self.qp = proxqp.dense.QP(N, self.kn, 0, True)
            for key, value in self.wrapper.settings.items():
                setattr(s.settings, key, value)
            s.init(np.eye(N), np.zeros(N), self.A, self.bu[N:], None, None, None, self.bl[:N],
                   self.bu[:N])
        elif code:  # dense_blocks' bits: 1 A changed, 2 a bound or v did
            bounds = code & 2
            s.update(A=self.A if code & 1 else None, b=self.bu[N:] if bounds else None,
                     l_box=self.bl[:N] if bounds else None,
                     u_box=self.bu[:N] if bounds else None)
        if x0 is None:
            s.settings.initial_guess = guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            s.solve()
        else:
            s.settings.initial_guess = guess.WARM_START
            s.solve(x0, y0, None)  # ProxQP 0.8 takes only inequality-row duals here: None
        r = s.results
        return self.answered(PROXQP_STATUS.get(r.info.status, "error"), np.array(r.x),
                             np.array(r.y), r.info.iter, r.info.solve_time * 1e-6,
                             time.perf_counter() - t0)


class ClarabelTeam(_PeerTeam):
    """Clarabel (interior point, presolve off) on one solver per team: `update(A, b)` + solve.

    tol: tol_feas and tol_gap_abs (relative 0); time_limit_s: Clarabel's own; options:
    Clarabel's settings (the wrapper's)."""

    solver_name = "clarabel"
    given_call, own_call = _calls(peer_calls.sparse_given, peer_calls.sparse_own)
    parts, negated = "sparse", True

    def __init__(self, ms: Sequence[int], n: int = 3, tol: float = 1e-6,
                 time_limit_s: float | None = None, **options: Any) -> None:
        super().__init__(ms, n, tol, time_limit_s, options)
        self.Ax, self.rhs = self._library_parts()  # and `_rest`
        self.solver: Any = None

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        self.load(J, v, lower, upper)
        t0 = time.perf_counter()
        if self.solver is None or not self.solver.is_data_update_allowed():
            cones = [clarabel.ZeroConeT(self.kn), clarabel.NonnegativeConeT(2 * self.N)]
            self.solver = clarabel.DefaultSolver(sp.identity(self.N, format="csc"),
                                                 np.zeros(self.N), self.matrix(), self.rhs, cones,
                                                 self.wrapper.settings)
        else:
            self.solver.update(A=self.Ax, b=self.rhs)
        sol = self.solver.solve()
        z = np.asarray(sol.z, dtype=float)
        return self.answered(CLARABEL_STATUS.get(sol.status, "error"),
                             np.asarray(sol.x, dtype=float), z, sol.iterations, sol.solve_time,
                             time.perf_counter() - t0)


class DaqpTeam(TeamBuffers):
    """DAQP on the same QP (5) through one `daqp.Model` on preallocated buffers: H = I, f = 0,
    A = blockdiag(J_i), the simple bounds, then the equalities (sense 5). The Model reads these
    buffers in place: each solve writes the changed entries only (J_i's block of A, the
    bounds), hands DAQP only the parts that changed (`Model.update` takes whole arrays: A when
    some J_i changed, the bounds when some bound or v_i did) and resumes from the Model's own
    last working set.

    settings: DAQP's own (default primal_tol = dual_tol = tol).
    """

    given_call, own_call = _calls(peer_calls.dense_given, peer_calls.dense_own)
    parts = "dense"

    def __init__(self, ms: Sequence[int], n: int = 3, tol: float = 1e-6,
                 **settings: Any) -> None:
        super().__init__(ms, n)
        N, kn = sum(self.ms), self.k * self.n
        self.N = N
        self.H, self.f = np.eye(N), np.zeros(N)
        self.sense = np.zeros(N + kn, dtype=np.int32)
        self.sense[N:] = 5
        self.model = daqp.Model()
        self.model.settings = {"primal_tol": tol, "dual_tol": tol, **settings}
        self.A, self.bu, self.bl = self._library_parts()  # and `_rest`
        self._set, self._cold = False, True
        self.x, self.lam, self.mu = np.zeros(N), np.zeros(kn), np.zeros(N)
        self.flag, self.iterations = 0, 0

    def reset(self) -> None:
        """Forget the working set: the next solve starts from the equalities alone."""
        self._cold = True

    def solve(self, J: Any = None, v: Any = None, lower: Any = None,
              upper: Any = None) -> np.ndarray:
        """x of QP (5) for this period's data (None: the buffers as they are)."""
        code = self.load(J, v, lower, upper)
        if not self._set:
            flag, _ = self.model.setup(self.H, self.f, self.A, self.bu, self.bl, self.sense)
            if flag < 0:  # e.g. -6: an overdetermined start (fixed joints); no answer
                self.flag, self.iterations = flag, 0
                self.x = np.full(self.N, np.nan)
                return self.x
            self._set = True
        elif code or self._cold:  # DAQP reads our A and bounds: only what changed
            bounds = self.bu if code & 2 else None
            self.model.update(A=self.A if code & 1 else None, bupper=bounds,
                              blower=None if bounds is None else self.bl,
                              sense=self.sense if self._cold else None)
        x, _, self.flag, info = self.model.solve()
        lam, N = info["lam"], self.N
        self.x, self.lam, self.mu, self.iterations = x, lam[N:], lam[:N], info["iterations"]
        self._cold = self.flag == -1
        return x

    @property
    def status(self) -> str:
        return DAQP_STATUS.get(self.flag, "error")
