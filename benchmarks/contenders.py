"""The contenders of benchmarks/speed.py: each a way of solving one sequence of QPs.

`load` (untimed) puts a QP and the warm start from the contender's own two last answers into
its input, `call` is the timed call, `keep` reads the answer. Raw calls use each library as a
controller writing its own loop would (the fastest honest use); the network's rows are its
compiled kernel alone, its thin controller API (`solvers.team_api`) and its full path.
"""

from __future__ import annotations

import functools

import clarabel
import daqp
import numba
import numpy as np
import osqp
import scipy.sparse as sp
from proxsuite import proxqp

import solvers
from solvers import _team_kernels as team_kernels
from solvers.base import WarmStart
from solvers.problem import CoopQP
from solvers.team_api import NetworkTeam
from solvers.team_peers import ClarabelTeam, DaqpTeam, OsqpTeam, ProxqpTeam

TOL = 1e-9
PRESETS = {1e-9: "high", 1e-6: "mid", 1e-3: "low"}


def preset_of(tol: float) -> str:
    return PRESETS[tol]


def predict(now: np.ndarray | None, before: np.ndarray | None) -> np.ndarray | None:
    """2 a_k - a_{k-1} where both answers exist, else a_k (None: none yet)."""
    return now if now is None or before is None else 2.0 * now - before


class Contender:
    """One way of solving: `load` (untimed) puts a QP and the warm start from the contender's
    own two last answers into its input, `call` is the timed call, `keep` reads the answer."""

    raw = False

    def __init__(self, name: str, tol: float = TOL) -> None:
        self.name, self.failed, self.tol = name, 0, tol
        self.reset()

    def reset(self) -> None:
        """Forget the answers (a new pass over the QPs starts cold)."""
        self.last: tuple = (None, None, None)  # x, y, z of the last answer
        self.before: tuple = (None, None, None)

    def remember(self, ok: bool, x, y, z) -> None:
        self.failed += not ok
        self.before, self.last = self.last, (x, y, z)

    def start(self, warm: bool) -> tuple:
        """The extrapolated (x, y, z) start, or Nones (cold)."""
        if not warm:
            return None, None, None
        return tuple(predict(a, b) for a, b in zip(self.last, self.before, strict=True))


class Kernel(Contender):
    """The network's compiled team call on its prepared workspace (`DualNet.run`'s call)."""

    def __init__(self, name: str, threads: int | None = None, tol: float = TOL) -> None:
        super().__init__(name, tol)
        self.net = solvers.make("dualnet" if threads is None else "dualnet-parallel",
                                preset_of(tol), **({} if threads is None else
                                                   {"threads": threads}))
        self.latencies: list[float] = []

    def load(self, qp: CoopQP, warm: bool) -> None:
        y, y_prev = (self.last[1], self.before[1]) if warm else (None, None)
        start = WarmStart(y=y, y_prev=y_prev)
        team, self.entry, key, _, _ = self.net.prepare(qp, start)
        if team is None:  # a new shape: its workspace, untimed here
            team = self.net._teams[key] = self.net._new_team(qp)
            self.net._write_start(team, start)
        self.team, self.args = team, (qp.team.data, team.address)

    def call(self) -> None:
        self.entry(*self.args)

    def keep(self) -> None:
        B = self.team.B
        self.latencies.append(float(B[team_kernels.LATENCY]))
        self.remember(B[team_kernels.STATUS] == 0, None, self.team.lam.copy(), None)


@numba.njit(parallel=True)
def side_by_side(J, lo, hi, V, Bs, Ws):
    """The serial team kernel on each workspace Bs[c], Ws[c], one copy per thread."""
    for c in numba.prange(Bs.shape[0]):
        team_kernels.team(J, lo, hi, V, Bs[c], Ws[c])


class SideBySide(Kernel):
    """`copies` runs of the serial team kernel at once, one per numba thread, each on its own
    copy of the workspace from the same start: the same work as the serial kernel's, copies
    times over. copies x serial / this is what the machine itself gives threads running
    independent serial kernels (an idle core per copy: `copies`), the ceiling of any parallel
    speed-up of the team kernel there."""

    def __init__(self, name: str, copies: int, tol: float = TOL) -> None:
        super().__init__(name, tol=tol)
        self.copies = copies

    def load(self, qp: CoopQP, warm: bool) -> None:
        super().load(qp, warm)
        B, W = self.team.B, self.team.W
        self.Bs, self.Ws = np.repeat(B[None], self.copies, 0), np.repeat(W[None], self.copies, 0)
        t = qp.team
        self.args = (t.J, t.lower, t.upper, t.targets, self.Bs, self.Ws)
        numba.set_num_threads(self.copies)

    def call(self) -> None:
        side_by_side(*self.args)

    def keep(self) -> None:
        self.team.B[:] = self.Bs[0]  # copy 0's answer: the warm start of the next period
        super().keep()


class Thin(Contender):
    """The whole call through the thin controller API (`solvers.team_api`): J_i, v, bounds
    copied in from the QP's own per-arm arrays, checked, solved, from the team's own warm
    history (`buffers`: the data already written into the team's buffers, untimed, as the raw
    calls get their input, and the cheapest call on them, `NetworkTeam.step`)."""

    raw = True

    def __init__(self, name: str, make, buffers: bool = False, tol: float = TOL) -> None:
        self.make, self.buffers, self.team = make, buffers, None
        super().__init__(name, tol)

    def reset(self) -> None:
        super().reset()
        if self.team is not None:
            self.team.reset()

    def load(self, qp: CoopQP, warm: bool) -> None:
        if self.team is None:
            self.team = self.make(qp.ms, qp.n, tol=self.tol)
        if not warm:
            self.team.reset()
        self.args = (list(qp.jacobians), qp.targets, list(qp.lower), list(qp.upper))
        if self.buffers:
            self.team.copy_in(*self.args)
            self.args = ()

    def call(self) -> None:
        if self.buffers:  # the cheapest whole call on buffers (`NetworkTeam.step`)
            self.team.step()
        else:
            self.team.solve(*self.args)

    def keep(self) -> None:
        self.failed += self.team.status != "optimal"


@numba.njit(cache=True)
def _no_op(Js, v, los, his, B, W):
    """numba's dispatch on a whole call's arguments, and nothing else."""
    return 0


class GivenCall(Thin):
    """The network's whole call without the Python around it (a diagnostic): its compiled
    call (`NetworkTeam.given_call`) straight on the caller's per-arm tuples and its workspace;
    `dispatch`: a compiled no-op on the same arguments instead (numba's dispatch alone)."""

    def __init__(self, name: str, dispatch: bool = False, tol: float = TOL) -> None:
        super().__init__(name, NetworkTeam, tol=tol)
        self.dispatch = dispatch

    def load(self, qp: CoopQP, warm: bool) -> None:
        super().load(qp, warm)
        J, v, lo, hi = self.args
        self.args = (tuple(J), v, tuple(lo), tuple(hi), self.team.B, self.team.W)
        self.fn = _no_op if self.dispatch else self.team.given_call

    def call(self) -> None:
        self.fn(*self.args)

    def keep(self) -> None:
        if not self.dispatch:
            super().keep()


class CodeWarmed(Thin):
    """The network's call on buffers right after an untimed `step()` of another team of the
    same shape (a diagnostic): its code back in the caches, its own data not."""

    def __init__(self, name: str, tol: float = TOL) -> None:
        super().__init__(name, NetworkTeam, buffers=True, tol=tol)
        self.other: NetworkTeam | None = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        super().load(qp, warm)
        if self.other is None:
            self.other = NetworkTeam(qp.ms, qp.n, tol=self.tol)
            self.other.copy_in(list(qp.jacobians), qp.targets, list(qp.lower), list(qp.upper))
        self.other.step()


class Path_(Contender):
    """The full path: `solvers.make(name, "high").solve(qp, warm)`."""

    def __init__(self, name: str, solver: str, tol: float = TOL) -> None:
        super().__init__(name, tol)
        self.solver = solvers.make(solver, preset_of(tol))

    def reset(self) -> None:
        super().reset()
        self.result = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.warm = qp, self.result if warm else None

    def call(self) -> None:
        self.out = self.solver.solve(self.qp, self.warm)

    def keep(self) -> None:
        self.result = self.out
        self.failed += not self.out.found


class RawDAQP(Contender):
    """One `daqp.Model` per shape on preallocated writable buffers: update(A, bounds) +
    solve. Warm: the Model resumes its own last working set (sense None, DAQP's fastest warm
    use); cold: each solve from the equalities alone."""

    raw = True

    def __init__(self, tol: float = TOL) -> None:
        super().__init__("daqp.Model raw", tol)
        self.model = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        N, kn = qp.size, qp.k * qp.n
        if self.model is None:
            self.H, self.f, self.A = np.eye(N), np.zeros(N), np.zeros((kn, N))
            self.bu, self.bl = np.zeros(N + kn), np.zeros(N + kn)
            self.cold = np.zeros(N + kn, dtype=np.int32)
            self.cold[N:] = 5  # equalities
        np.copyto(self.A, qp.A_dense)
        self.bu[:N], self.bu[N:] = qp.ub, qp.b
        self.bl[:N], self.bl[N:] = qp.lb, qp.b
        self.sense = None if warm and self.last[0] is not None else self.cold
        self.N = N

    def call(self) -> None:
        if self.model is None:
            self.model = daqp.Model()
            self.model.settings = {"primal_tol": self.tol, "dual_tol": self.tol}
            self.model.setup(self.H, self.f, self.A, self.bu, self.bl, self.cold)
        else:
            self.model.update(A=self.A, bupper=self.bu, blower=self.bl, sense=self.sense)
        self.out = self.model.solve()

    def keep(self) -> None:
        x, _, flag, info = self.out
        self.remember(flag in (1, 2), x, None, None)


class RawOSQP(Contender):
    """One OSQP workspace: update(Ax, l, u) + warm_start(x, y) + solve."""

    raw = True

    def __init__(self, tol: float = TOL) -> None:
        super().__init__("osqp raw", tol)
        self.solver = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.A = qp.csc((1.0,))
        self.l, self.u = np.concatenate([qp.b, qp.lb]), np.concatenate([qp.b, qp.ub])
        x, y, z = self.start(warm)
        self.x0 = np.zeros(qp.size) if x is None else x
        self.y0 = np.zeros(self.A.shape[0]) if y is None else np.concatenate([y, z])
        self.qp = qp

    def call(self) -> None:
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(sp.identity(self.qp.size, format="csc"), np.zeros(self.qp.size),
                              self.A, self.l, self.u, verbose=False, polishing=True,
                              max_iter=100_000, eps_abs=self.tol, eps_rel=0.0)
        else:
            self.solver.update(Ax=self.A.data, l=self.l, u=self.u)
        self.solver.warm_start(x=self.x0, y=self.y0)
        self.out = self.solver.solve(raise_error=False)

    def keep(self) -> None:
        res, kn = self.out, self.qp.k * self.qp.n
        self.remember(res.info.status_val == 1, np.array(res.x), np.array(res.y[:kn]),
                      np.array(res.y[kn:]))


class RawProxQP(Contender):
    """One dense ProxQP: update + solve, from its own last state (resume) or from the
    extrapolated x, y (ProxQP 0.8 takes no box duals as a start)."""

    raw = True

    def __init__(self, resume: bool, tol: float = TOL) -> None:
        super().__init__(f"proxsuite raw ({'resume' if resume else 'extrapolated'})", tol)
        self.resume, self.solver = resume, None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.x0, self.y0 = qp, *self.start(warm)[:2]
        self.warm = warm and self.x0 is not None

    def call(self) -> None:
        qp, G = self.qp, proxqp.InitialGuess
        s = self.solver
        if s is None:
            s = self.solver = proxqp.dense.QP(qp.size, qp.k * qp.n, 0, True)
            for key, value in {"verbose": False, "eps_abs": self.tol, "eps_rel": 0.0,
                               "check_duality_gap": True, "eps_duality_gap_abs": self.tol,
                               "eps_duality_gap_rel": 0.0, "max_iter": 1000}.items():
                setattr(s.settings, key, value)
            s.init(np.eye(qp.size), np.zeros(qp.size), qp.A_dense, qp.b, None, None, None,
                   qp.lb, qp.ub)
        else:
            s.update(A=qp.A_dense, b=qp.b, l_box=qp.lb, u_box=qp.ub)
        if not self.warm:
            s.settings.initial_guess = G.EQUALITY_CONSTRAINED_INITIAL_GUESS
            s.solve()
        elif self.resume:
            s.settings.initial_guess = G.WARM_START_WITH_PREVIOUS_RESULT
            s.solve()
        else:
            s.settings.initial_guess = G.WARM_START
            s.solve(self.x0, self.y0, None)

    def keep(self) -> None:
        r = self.solver.results
        self.remember(r.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED, np.array(r.x),
                      np.array(r.y), np.array(r.z))


class RawClarabel(Contender):
    """One Clarabel solver (presolve off): update(A, b) + solve; no warm start (IPM)."""

    raw = True

    def __init__(self, tol: float = TOL) -> None:
        super().__init__("clarabel raw", tol)
        self.solver = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.A = qp, qp.csc((1.0, -1.0))
        self.b = np.concatenate([qp.b, qp.ub, -qp.lb])

    def call(self) -> None:
        qp = self.qp
        if self.solver is None:
            settings = clarabel.DefaultSettings()
            for key, value in {"verbose": False, "presolve_enable": False,
                               "input_sparse_dropzeros": False, "tol_feas": self.tol,
                               "tol_gap_abs": self.tol, "tol_gap_rel": 0.0}.items():
                setattr(settings, key, value)
            cones = [clarabel.ZeroConeT(qp.k * qp.n), clarabel.NonnegativeConeT(2 * qp.size)]
            self.solver = clarabel.DefaultSolver(sp.identity(qp.size, format="csc"),
                                                 np.zeros(qp.size), self.A, self.b, cones,
                                                 settings)
        else:
            self.solver.update(A=self.A.data, b=self.b)
        self.out = self.solver.solve()

    def keep(self) -> None:
        self.remember(self.out.status == clarabel.SolverStatus.Solved, np.array(self.out.x),
                      None, None)


RAW = {"daqp": RawDAQP, "osqp": RawOSQP, "proxsuite resume": lambda: RawProxQP(True),
       "proxsuite extrapolated": lambda: RawProxQP(False), "clarabel": RawClarabel}


#: The name of the network's thin whole call started cold from the least-norm dual.
LEAST_NORM = "dualnet thin (whole, least-norm)"


def thin(tol: float = TOL, cold: bool = False) -> list[Contender]:
    """The thin API's whole calls (the network's, DAQP's, OSQP's, ProxQP's, Clarabel's) and the
    network's on buffers;
    `cold`: also the network's whole call with cold_start="least-norm"."""
    out = [Thin("dualnet thin (whole call)", NetworkTeam, tol=tol),
           Thin("dualnet thin (on buffers)", NetworkTeam, buffers=True, tol=tol),
           Thin("daqp thin (whole call)", DaqpTeam, tol=tol)]
    out += [Thin(f"{name} thin (whole call)", cls, tol=tol) for name, cls in
            (("osqp", OsqpTeam), ("proxsuite", ProxqpTeam), ("clarabel", ClarabelTeam))]
    if cold:
        out.append(Thin(LEAST_NORM, functools.partial(NetworkTeam, cold_start="least-norm"),
                        tol=tol))
    return out
