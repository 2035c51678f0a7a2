"""DAQP (dual active set) through its own Python API: a `daqp.Model` per shape, then `update`.

QP (5) as DAQP takes it: minimise 1/2 x^T H x + f^T x s.t. blower <= [x; A x] <= bupper with
H = I, f = 0, A = blockdiag(J_i) and the first sum m_i rows simple bounds (eta_minus, eta_plus),
the last k n rows equalities (sense 5, bounds v_i). DAQP's multipliers lam (H x + f + [I; A]^T
lam = 0, lam > 0 at an upper bound) are our z_box = lam[:N] and y = lam[N:] (eq. 6a).

Warm start (option warm_mode) through the working set, which is all a dual active-set method
keeps: "previous" (default) resumes the Model's own last working set when the warm Result is
the answer it gave last (the same arrays, or equal ones in a copy), and otherwise starts from
the bounds that answer has active (the sign of its z_box: sense 1 upper, 3 lower);
"extrapolate" takes the active bounds of the extrapolated z_box 2 z_k - z_{k-1} (along random
teams' paths at 1 ms both took one DAQP iteration per period). A cold solve starts from the
equalities alone.
DAQP's exitflag is reported as it is: 1 optimal, -1 infeasible, -4 iteration limit, -7 time
limit, anything else (cycling, an overdetermined working set from a rank-deficient J_i) error.
"""

from __future__ import annotations

from typing import Any

import daqp
import numpy as np

from solvers import register
from solvers.base import (
    ABS,
    Outcome,
    Solver,
    WarmStart,
    check_choice,
    check_options,
    same_answer,
)
from solvers.problem import CoopQP

STATUS = {1: "optimal", 2: "optimal", -1: "infeasible", -4: "max_iter", -7: "time_limit"}
WARM_MODES = ("previous", "extrapolate")
_UPPER, _LOWER, _EQUALITY = 1, 3, 5  # DAQP's sense flags: active, active at lower, immutable


class _Workspace:
    """A DAQP Model for one shape with its writable input buffers (DAQP takes no read-only
    arrays), filled before the clock, and the answer it gave last."""

    def __init__(self, qp: CoopQP) -> None:
        N, kn = qp.size, qp.k * qp.n
        self.model: Any = None
        self.H, self.f = np.eye(N), np.zeros(N)
        self.A = np.zeros((kn, N))
        self.bu, self.bl = np.zeros(N + kn), np.zeros(N + kn)
        self.cold = np.zeros(N + kn, dtype=np.int32)
        self.cold[N:] = _EQUALITY
        self.warm = self.cold.copy()
        self.last: tuple[np.ndarray | None, np.ndarray | None] = (None, None)

    def load(self, qp: CoopQP) -> None:
        """Copy the QP into the buffers (untimed): the counterpart of reading a problem file."""
        N = qp.size
        np.copyto(self.A, qp.A_dense)
        self.bu[:N], self.bu[N:] = qp.ub, qp.b
        self.bl[:N], self.bl[N:] = qp.lb, qp.b

    def sense(self, z: np.ndarray | None) -> np.ndarray:
        """The starting working set: the equalities, plus the bounds that z has active."""
        if z is None:
            return self.cold
        N = z.size
        self.warm[:N] = np.where(z > 0, _UPPER, np.where(z < 0, _LOWER, 0))
        return self.warm


def _resumes(ws: _Workspace, result) -> bool:
    """Is the warm Result the answer the workspace's Model gave last? By identity first (the
    Result of this process's last solve keeps DAQP's own arrays: no comparison before the
    clock), else by value (a pickled copy)."""
    if ws.model is None or result is None:
        return False
    x, y = ws.last
    return (result.x is x and result.y is y) or same_answer(result, x, y)


class DAQPSolver(Solver):
    """DAQP with one Model per problem shape, updated in place."""

    name = "daqp"
    dense = True
    tolerance_names = {"primal_tol": ABS, "dual_tol": ABS}
    distributions = ("daqp",)

    @staticmethod
    def option_names() -> tuple[str, ...]:
        return tuple(daqp.Model().settings)

    def __init__(self, preset="mid", **options: Any) -> None:
        check_options(self.name, options, self.option_names() + ("warm_mode",))
        super().__init__(preset, **options)
        opts = dict(self.options)
        self.warm_mode = check_choice(self.name, "warm_mode", opts.pop("warm_mode", WARM_MODES[0]),
                                      WARM_MODES)
        self.settings = {**self.tolerance_options(self.tolerance), **opts}
        self._cache: dict[tuple, _Workspace] = {}

    def _time_limit_changed(self) -> None:
        """DAQP's own `time_limit` (seconds); Models made with the old settings go."""
        if self.time_limit_s is not None:
            self.settings["time_limit"] = self.time_limit_s
        self._cache.clear()

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        ws = self._cache.get(qp.shape)
        if ws is None:
            ws = self._cache[qp.shape] = _Workspace(qp)
        ws.load(qp)
        if self.warm_mode == "previous" and _resumes(ws, start.result):
            sense = None  # DAQP keeps its own last working set
        else:
            z = start.extrapolated()[2] if self.warm_mode == "extrapolate" else start.z_box
            sense = ws.sense(z)
        return ws, qp.size, sense

    def run(self, job: tuple) -> tuple:
        """Timed: the Model's set-up (first use) or data update, and its solve; nothing else
        (DAQP's own answer tuple goes to `convert` as it came)."""
        ws, N, sense = job
        model = ws.model
        if model is None:
            model = daqp.Model()
            model.settings = self.settings
            model.setup(ws.H, ws.f, ws.A, ws.bu, ws.bl, ws.cold if sense is None else sense)
            ws.model = model
        else:
            model.update(A=ws.A, bupper=ws.bu, blower=ws.bl, sense=sense)
        return ws, N, model.solve()

    def convert(self, out: tuple) -> Outcome:
        """Untimed: the answer read out (duals split into y and z_box), DAQP's exitflag in our
        status words (kept as extras["backend_status"])."""
        ws, N, (x, _, flag, info) = out
        lam = info["lam"]
        ws.last = (x, lam[N:])  # the very arrays the Result keeps: `_resumes` knows them
        return Outcome(STATUS.get(flag, "error"), x, ws.last[1], lam[:N], info["iterations"],
                       info["solve_time"], {"backend_status": flag})


register("daqp", DAQPSolver)
