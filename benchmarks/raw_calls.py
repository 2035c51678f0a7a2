"""The raw backend calls `benchmarks/overhead.py` sets beside each wrapper, written out as an
expert would: matrices prepared before the clock (`load`, untimed), one workspace reused,
only the update + solve timed (`call`); warm resumes from the backend's own last answer.

Each is the fastest honest use of its library found: DAQP through one `daqp.Model` with the
box rows as simple bounds (not one-shot `daqp.solve`), OSQP and Clarabel updating `.data` of a
fixed pattern, ProxQP updating a dense workspace, the qpsolvers paths one
`qpsolvers.solve_problem` on the wrapper's own Problem with `initvals` only for the backends
that use it (the others warn, which costs time).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from solvers.problem import CoopQP


class Raw:
    """One backend workspace: `load(qp)` untimed, then `call(data, warm)` timed (update + solve;
    warm resumes from the backend's own last answer)."""

    def load(self, qp: CoopQP) -> Any:
        raise NotImplementedError

    def call(self, data: Any, warm: bool) -> None:
        raise NotImplementedError

    def keep(self) -> None:
        """Untimed, after the priming solve of a warm pair (default: nothing to keep)."""

    def ready(self, warm: bool) -> None:
        """Untimed, right before each call: a start state the backend takes outside its
        update + solve (default: none)."""

    def read(self) -> None:
        """Untimed, after every call: read the answer as the wrapper reads its own (default:
        nothing; see `RawQpsolvers.read`)."""


class Holding(Raw):
    """A raw call that keeps its answer object in `last`: the one before is held until the
    next `ready`, so that freeing it happens before the clock (the wrapper frees its answers
    after it, in convert and beyond)."""

    last: Any = None

    def ready(self, warm: bool) -> None:
        self.held = self.last


class RawOSQP(Holding):
    def __init__(self, solver, qp: CoopQP) -> None:
        import osqp

        self.s = osqp.OSQP()
        _, lo, hi = self.load(qp)
        self.s.setup(sp.identity(qp.size, format="csc"), np.zeros(qp.size), qp.csc((1.0,)).copy(),
                     lo, hi, **solver.settings)  # a copy: OSQP rebinds its matrix's .data
        self.x0, self.y0 = np.zeros(qp.size), np.zeros(qp.k * qp.n + qp.size)
        self.last = None

    def load(self, qp):
        return (qp.csc((1.0,)).data, np.concatenate([qp.b, qp.lb]), np.concatenate([qp.b, qp.ub]))

    def call(self, data, warm):
        A, lo, hi = data
        self.s.update(Ax=A, l=lo, u=hi)
        if warm:
            self.s.warm_start(x=self.last.x, y=self.last.y)
        else:
            self.s.warm_start(x=self.x0, y=self.y0)
        self.last = self.s.solve(raise_error=False)


class RawProxQP(Raw):
    """Warm as the wrapper's warm_mode: "previous" resumes ProxQP's own state, "extrapolate"
    (with one answer known: that answer) passes the last x and y (copied before the clock)."""

    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        self.guess = proxqp.InitialGuess
        self.resume = solver.warm_mode == "previous"
        self.s = self._make(qp, solver.settings)

    @staticmethod
    def _make(qp: CoopQP, settings: dict):
        from proxsuite import proxqp

        s = proxqp.dense.QP(qp.size, qp.k * qp.n, 0, True)
        for key, value in settings.items():
            setattr(s.settings, key, value)
        s.init(np.eye(qp.size), np.zeros(qp.size), qp.A_dense, qp.b, None, None, None, qp.lb,
               qp.ub)
        return s

    def load(self, qp):
        return qp.A_dense, qp.b, qp.lb, qp.ub

    def keep(self) -> None:
        """Untimed, after the priming solve: the start vectors for an "extrapolate" warm call."""
        self.x0, self.y0 = np.array(self.s.results.x), np.array(self.s.results.y)

    def call(self, data, warm):
        A, b, lo, hi = data
        s = self.s
        s.update(A=A, b=b, l_box=lo, u_box=hi)
        if not warm:
            s.settings.initial_guess = self.guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            s.solve()
        elif self.resume:
            s.settings.initial_guess = self.guess.WARM_START_WITH_PREVIOUS_RESULT
            s.solve()
        else:
            s.settings.initial_guess = self.guess.WARM_START
            s.solve(self.x0, self.y0, None)


class RawProxQPModules(RawProxQP):
    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        self.guess = proxqp.InitialGuess
        self.resume = solver.warm_mode == "previous"
        settings = solver._module_settings(qp.k)
        self.s = [self._make(sub, settings) for sub in qp.modules()]

    def load(self, qp):
        return list(zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))

    def keep(self) -> None:
        self.x0 = [(np.array(s.results.x), np.array(s.results.y)) for s in self.s]

    def call(self, data, warm):
        g = self.guess
        if not warm:
            for s, (J, v, lo, hi) in zip(self.s, data, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.EQUALITY_CONSTRAINED_INITIAL_GUESS
                s.solve()
        elif self.resume:
            for s, (J, v, lo, hi) in zip(self.s, data, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.WARM_START_WITH_PREVIOUS_RESULT
                s.solve()
        else:
            for s, (J, v, lo, hi), (x0, y0) in zip(self.s, data, self.x0, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.WARM_START
                s.solve(x0, y0, None)


class RawClarabel(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import clarabel

        cones = [clarabel.ZeroConeT(qp.k * qp.n), clarabel.NonnegativeConeT(2 * qp.size)]
        self.s = clarabel.DefaultSolver(sp.identity(qp.size, format="csc"), np.zeros(qp.size),
                                        qp.csc((1.0, -1.0)), self.load(qp)[1], cones,
                                        solver.settings)

    def load(self, qp):
        return qp.csc((1.0, -1.0)).data, np.concatenate([qp.b, qp.ub, -qp.lb])

    def call(self, data, warm):
        self.s.update(A=data[0], b=data[1])
        self.s.solve()


class RawDAQP(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import daqp

        N, kn = qp.size, qp.k * qp.n
        self.sense = np.zeros(N + kn, dtype=np.int32)
        self.sense[N:] = 5
        self.m = daqp.Model()
        self.m.settings = solver.settings
        self.m.setup(np.eye(N), np.zeros(N), *self.load(qp), self.sense)

    def load(self, qp):  # DAQP takes writable arrays only
        return (np.array(qp.A_dense), np.concatenate([qp.ub, qp.b]),
                np.concatenate([qp.lb, qp.b]))

    def call(self, data, warm):
        A, bu, bl = data
        if warm:  # DAQP keeps its last working set
            self.m.update(A=A, bupper=bu, blower=bl)
        else:
            self.m.update(A=A, bupper=bu, blower=bl, sense=self.sense)
        self.m.solve()


class RawCVXPY(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import cvxpy as cp

        N = qp.size
        self.backend, self.settings = solver.backend, solver.settings
        self.x = cp.Variable(N)
        self.J, self.b = cp.Parameter((qp.n, N)), cp.Parameter(qp.k * qp.n)
        self.lo, self.hi = cp.Parameter(N), cp.Parameter(N)
        rows = cp.hstack([self.J[:, s] @ self.x[s] for s in qp.slices])
        self.prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(self.x)),
                               [rows == self.b, self.x <= self.hi, self.x >= self.lo])
        self.call(self.load(qp), False)  # compile

    def load(self, qp):
        return np.hstack(qp.jacobians), qp.b, qp.lb, qp.ub

    def call(self, data, warm):
        self.J.value, self.b.value, self.lo.value, self.hi.value = data
        self.prob.solve(solver=self.backend, warm_start=True, **self.settings)


class RawDualNet(Raw):
    """The compiled team kernel on the wrapper's workspace (cold: lambda 0; warm: its own)."""
    def __init__(self, solver, qp: CoopQP) -> None:
        from solvers import _team_kernels as team
        from solvers.dualnet import _entry

        solver.solve(qp)  # makes the shape's workspace
        self.net = solver._teams[qp.team.shape]
        self.kernel, self.predict, self.cold = _entry(solver.kernel, qp), team.PREDICT, team.COLD

    def load(self, qp):
        return qp.team.data, self.net.address

    def ready(self, warm):
        """Untimed, as the wrapper's `prepare` does: a cold start's lambda = 0 written in."""
        if not warm:
            self.net.lam[:] = 0.0
            self.net.B[self.predict] = 0.0
            self.net.B[self.cold] = 1.0

    def call(self, data, warm):
        self.kernel(*data)


class RawBatch(Raw):
    """solve_in_parallel on the wrapper's batch of per-arm ProxQPs. Warm, as the wrapper: each
    module's start (x, y, z: the last answer, copied before the clock) written into its
    results, where ProxQP's WARM_START reads it."""
    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        from solvers import proxsuite_batch as pb

        self.pb, self.solve_all, self.threads = pb, proxqp.dense.solve_in_parallel, solver.threads
        self.batch = solver._batch(qp)

    def load(self, qp):
        return list(zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))

    def keep(self) -> None:
        self.start = [(np.array(q.results.x), np.array(q.results.y), np.array(q.results.z))
                      for q in self.batch.qps]

    def call(self, data, warm):
        self.pb._load(self.batch, data, warm)
        if warm:
            for q, (x, y, z) in zip(self.batch.qps, self.start, strict=True):
                r = q.results
                r.x[:], r.y[:], r.z[:] = x, y, z
        self.solve_all(qps=self.batch.batch, num_threads=self.threads)


class RawQpsolvers(Holding):
    """qpsolvers.solve_problem on the wrapper's prepared Problem; warm: the last x.

    Here the wrapper's timed region is this very call, so the two sides differ only in the
    untimed work around it; `read` makes that the same: each answer is read out with the
    wrapper's own `convert`, inside the warnings recorder its `prepare` enters. Without it the
    untimed read-out, on the wrapper's side alone, slows its next call at k = 1 warm by 5-10%
    (qpsolvers:piqp, timed/raw 1.05-1.11 in repeated runs; 1.00-1.01 with the raw side reading
    alike): the read-out's after-effect on the caches, not work inside the clock.
    """
    def __init__(self, solver, qp: CoopQP) -> None:
        import qpsolvers

        self.solver, self.solve = solver, qpsolvers.solve_problem
        self.last = None

    def read(self) -> None:
        recorder = warnings.catch_warnings(record=True)
        caught = recorder.__enter__()
        warnings.simplefilter("always")
        self.solver.convert((self.last, recorder, caught))

    def load(self, qp):
        return self.solver.problem(qp)

    def call(self, data, warm):
        x0 = self.last.x if warm and self.solver.warm_starts and self.last is not None else None
        self.last = self.solve(data, solver=self.solver.backend, initvals=x0,
                               **self.solver.settings)


QPSOLVERS_PATHS = ("qpsolvers:osqp", "qpsolvers:proxqp", "qpsolvers:clarabel", "qpsolvers:daqp",
                   "qpsolvers:piqp", "qpsolvers:quadprog", "qpsolvers:highs", "qpsolvers:scs")
#: Each wrapper's raw call (benchmarks/overhead.py covers them all).
RAW: dict[str, Callable[..., Raw]] = {
    "osqp": RawOSQP, "proxsuite": RawProxQP, "proxsuite-modules": RawProxQPModules,
    "proxsuite-batch": RawBatch, "clarabel": RawClarabel, "daqp": RawDAQP, "cvxpy": RawCVXPY,
    "dualnet": RawDualNet, **{name: RawQpsolvers for name in QPSOLVERS_PATHS},
}
