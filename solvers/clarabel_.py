"""Clarabel (interior point) through its Python API, one solver object per problem shape.

QP (5) in Clarabel's conic form A x + s = b, s in K: the rows J_i x = v_i in the zero cone,
x <= eta_plus and -x <= -eta_minus in the nonnegative cone. Clarabel's duals
(P x + q + A^T z = 0) give our y = z_eq (the lambda_i, eq. 6a) and z_box = z_upper - z_lower
(the mu_i). Presolve is off so a new problem of the same shape is a data `update` of the
solver built for the first; an interior-point method takes no warm start.
"""

from __future__ import annotations

from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from solvers import register
from solvers.base import (
    ABS,
    REL,
    Outcome,
    Solver,
    WarmStart,
    check_options,
    settings_fields,
)
from solvers.problem import CoopQP

_S = clarabel.SolverStatus
STATUS = {
    _S.Solved: "optimal",
    _S.AlmostSolved: "max_iter",  # only the reduced tolerances were met before stalling
    _S.MaxIterations: "max_iter",
    _S.MaxTime: "time_limit",
    _S.PrimalInfeasible: "infeasible",
    _S.AlmostPrimalInfeasible: "infeasible",
    _S.DualInfeasible: "infeasible",
    _S.AlmostDualInfeasible: "infeasible",
}


class ClarabelSolver(Solver):
    """Clarabel with one solver object per shape, updated in place (presolve off)."""

    name = "clarabel"
    warm_starts = False
    tolerance_names = {"tol_feas": ABS, "tol_gap_abs": ABS, "tol_gap_rel": REL}
    distributions = ("clarabel",)

    @staticmethod
    def option_names() -> tuple[str, ...]:
        return settings_fields(clarabel.DefaultSettings())

    def __init__(self, preset="mid", **options: Any) -> None:
        check_options(self.name, options, self.option_names())
        super().__init__(preset, **options)
        self.settings = clarabel.DefaultSettings()
        values = {"verbose": False, "presolve_enable": False, "input_sparse_dropzeros": False,
                  **self.tolerance_options(self.tolerance), **self.options}
        for key, value in values.items():
            setattr(self.settings, key, value)
        self._cache: dict[tuple, Any] = {}

    def _time_limit_changed(self) -> None:
        """Clarabel's own `time_limit` (seconds); solver objects made with the old one go."""
        if self.time_limit_s is not None:
            self.settings.time_limit = self.time_limit_s
        self._cache.clear()

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """[blockdiag(J_i); I; -I], b = [v; eta_plus; -eta_minus], the shape's solver."""
        solver = self._cache.get(qp.shape)
        if solver is not None and not solver.is_data_update_allowed():
            solver = None
        return qp, qp.csc((1.0, -1.0)), _rhs(qp), solver, (qp.k * qp.n, qp.size)

    def run(self, job: tuple) -> tuple:
        qp, A, b, solver, rows = job
        if solver is None:
            cones = [clarabel.ZeroConeT(qp.k * qp.n), clarabel.NonnegativeConeT(2 * qp.size)]
            solver = clarabel.DefaultSolver(sp.identity(qp.size, format="csc"),
                                            np.zeros(qp.size), A, b, cones, self.settings)
            self._cache[qp.shape] = solver
        else:
            solver.update(A=A.data, b=b)
        return solver.solve(), rows  # the read-out of sol.x, sol.z is convert's, untimed

    def convert(self, out: tuple) -> Outcome:
        """Clarabel's solution read out (its x and z are lists made on access), its status in
        ours; z split into y = z_eq and z_box = z_upper - z_lower."""
        sol, (kn, N) = out
        z = np.asarray(sol.z, dtype=float)
        return Outcome(STATUS.get(sol.status, "error"), np.asarray(sol.x, dtype=float),
                       z[:kn], z[kn:kn + N] - z[kn + N:], sol.iterations, sol.solve_time,
                       {"backend_status": str(sol.status)})


def _rhs(qp: CoopQP) -> np.ndarray:
    """[v_1..v_k; eta_plus; -eta_minus], computed once per QP."""
    return qp.cached("clarabel_rhs", lambda q: np.concatenate([q.b, q.ub, -q.lb]))


register("clarabel", ClarabelSolver)
