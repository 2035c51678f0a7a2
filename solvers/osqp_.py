"""OSQP through its native API: set up once per shape, then `update` and warm start.

QP (5) in OSQP's form l <= A x <= u with A = [blockdiag(J_i); I], l = [v_1..v_k; eta_minus],
u = [v_1..v_k; eta_plus]. OSQP's duals (P x + q + A^T y = 0) split into our y (the lambda_i,
eq. 6a) and z_box (the mu_i). A has a fixed pattern per shape (`CoopQP.csc`), so a new problem
of the same shape is an `update(Ax=...)` of the workspace set up for the first.

Warm start (option warm_mode): "extrapolate" (default) starts x and y at 2 a_k - a_{k-1} from
the last two answers, "previous" at the last answer a_k; a cold solve starts from zero. Along
random teams' paths at 1 ms (k = 1 and 8, preset high) extrapolating halved OSQP's iterations
(25 against 50 per period; 34 against 44 us at k = 1).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from solvers import register
from solvers.base import (
    ABS,
    REL,
    Outcome,
    Solver,
    WarmStart,
    check_choice,
    check_options,
    settings_fields,
)
from solvers.problem import CoopQP

_STATUS = {
    "OSQP_SOLVED": "optimal",
    "OSQP_SOLVED_INACCURATE": "max_iter",
    "OSQP_PRIMAL_INFEASIBLE": "infeasible",
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": "infeasible",
    "OSQP_DUAL_INFEASIBLE": "infeasible",
    "OSQP_DUAL_INFEASIBLE_INACCURATE": "infeasible",
    "OSQP_MAX_ITER_REACHED": "max_iter",
    "OSQP_TIME_LIMIT_REACHED": "time_limit",
}
#: OSQP's integer status -> ours, looked up without building an enum in the timed region.
STATUS_BY_VALUE = {int(s.value): _STATUS.get(s.name, "error") for s in osqp.SolverStatus}
WARM_MODES = ("extrapolate", "previous")


class OSQPSolver(Solver):
    """OSQP (ADMM), one workspace per problem shape, reused across solves."""

    name = "osqp"
    tolerance_names = {"eps_abs": ABS, "eps_rel": REL}
    distributions = ("osqp",)

    @staticmethod
    def option_names() -> tuple[str, ...]:
        """setup(**settings): OSQPSettings' fields plus the names OSQP translates."""
        return settings_fields(osqp.OSQP().ext.OSQPSettings()) + (
            "solver_type", "cg_preconditioner", "polish", "warm_start")

    def __init__(self, preset="mid", **options: Any) -> None:
        check_options(self.name, options, self.option_names() + ("warm_mode",))
        super().__init__(preset, **options)
        opts = dict(self.options)
        self.warm_mode = check_choice(self.name, "warm_mode", opts.pop("warm_mode", WARM_MODES[0]),
                                      WARM_MODES)
        # polishing refines the ADMM iterate on the detected active set: high accuracy at
        # little cost on these small QPs; max_iter raised so `high` is reachable at all.
        self.settings = {"verbose": False, "polishing": True, "max_iter": 100_000,
                         **self.tolerance_options(self.tolerance), **opts}
        self._cache: dict[tuple, osqp.OSQP] = {}

    def _time_limit_changed(self) -> None:
        """OSQP's own `time_limit` (seconds; set-up included); workspaces are remade."""
        if self.time_limit_s is not None:
            self.settings["time_limit"] = self.time_limit_s
        self._cache.clear()

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """[blockdiag(J_i); I] with its bounds, the shape's workspace (None: set up in `run`)
        and the warm start (`warm_mode`)."""
        A = qp.csc((1.0,))
        lo, hi = _bounds(qp)
        x0, y0, z0 = start.extrapolated() if self.warm_mode == "extrapolate" else (
            start.x, start.y, start.z_box)
        # cold means cold: without a warm Result start from zero, not OSQP's last iterate
        x0 = np.zeros(qp.size) if x0 is None else x0
        y0 = np.zeros(A.shape[0]) if y0 is None or z0 is None else np.concatenate([y0, z0])
        return qp, A, lo, hi, self._cache.get(qp.shape), x0, y0, qp.k * qp.n

    def run(self, job: tuple) -> tuple:
        qp, A, lo, hi, solver, x0, y0, kn = job
        if solver is None:
            solver = osqp.OSQP()
            # a copy: OSQP keeps the matrix it was set up with and rebinds its `.data` to each
            # update's values, which would change the QP's own cached form
            solver.setup(sp.identity(qp.size, format="csc"), np.zeros(qp.size), A.copy(), lo,
                         hi, **self.settings)
            self._cache[qp.shape] = solver
        else:
            solver.update(Ax=A.data, l=lo, u=hi)
        solver.warm_start(x=x0, y=y0)
        return solver.solve(raise_error=False), kn

    def convert(self, out: tuple) -> Outcome:
        """OSQP's status in ours; its y split into our y (the equality rows) and z_box."""
        res, kn = out
        info = res.info
        return Outcome(STATUS_BY_VALUE.get(info.status_val, "error"), res.x, res.y[:kn], res.y[kn:],
                       info.iter, info.solve_time, {"backend_status": info.status})


def _bounds(qp: CoopQP) -> tuple[np.ndarray, np.ndarray]:
    """l = [b; eta_minus], u = [b; eta_plus], computed once per QP."""
    return qp.cached("osqp_bounds", lambda q: (np.concatenate([q.b, q.lb]),
                                               np.concatenate([q.b, q.ub])))


register("osqp", OSQPSolver)
