"""CVXPY: QP (5) as a Parameter-based (DPP) problem compiled once per shape and re-solved.

One Variable x (sum m_i); Parameters Jcat = [J_1 .. J_k] (n x sum m_i), b = [v_1; ..; v_k] and
the bounds, with arm i's equality Jcat[:, cols_i] @ x[cols_i] == v_i; so a new problem of the
same shape only sets four parameter values. Compiling (canonicalisation) is a real cost for
CVXPY's users: it happens in the first solve of a shape. The backend is an option (`backend`,
default CLARABEL). Duals are read from the three constraints and are already in the sign of
eq. (6a): x + J^T lambda + mu = 0.

`Problem.solve(warm_start=True)` makes CVXPY reuse its backend object (Clarabel: a data update)
and, for OSQP and ProxQP, start from that backend's own last iterate; a cold solve passes
warm_start=False to those two, and a warm one also sets x to the extrapolated start.

Other options go to `Problem.solve` as the backend's settings: for CLARABEL, OSQP and PROXQP
they are checked at construction against what CVXPY's interface to that backend takes; for any
other backend they pass through unchecked and a bad one comes back as an "error" Result.
"""

from __future__ import annotations

from typing import Any

import cvxpy as cp
import numpy as np

from solvers import register
from solvers.base import (
    ABS,
    REL,
    Outcome,
    Solver,
    WarmStart,
    check_options,
    preset_options,
)
from solvers.problem import CoopQP

_STATUS = {
    cp.OPTIMAL: "optimal",
    cp.OPTIMAL_INACCURATE: "max_iter",
    cp.USER_LIMIT: "max_iter",
    cp.INFEASIBLE: "infeasible",
    cp.INFEASIBLE_INACCURATE: "infeasible",
    cp.UNBOUNDED: "infeasible",
    cp.UNBOUNDED_INACCURATE: "infeasible",
}
#: Backends whose CVXPY interface passes on a `time_limit` setting (seconds).
_TIME_LIMIT_BACKENDS = ("CLARABEL", "OSQP")
#: The preset in each backend's names, as CVXPY passes them on (its ProxQP interface takes
#: only eps_abs and eps_rel).
_TOLERANCE = {
    "CLARABEL": {"tol_feas": ABS, "tol_gap_abs": ABS, "tol_gap_rel": REL},
    "OSQP": {"eps_abs": ABS, "eps_rel": REL},
    "PROXQP": {"eps_abs": ABS, "eps_rel": REL},
    "SCS": {"eps_abs": ABS, "eps_rel": REL},
    "PIQP": {"eps_abs": ABS, "eps_rel": REL},
}
#: Backends for which CVXPY's warm_start means "start from the backend's own last iterate".
_ITERATE_WARM = ("OSQP", "PROXQP")
#: Every setting CVXPY's ProxQP interface reads (cvxpy/reductions/solvers/qp_solvers/proxqp_qpif).
_PROXQP_ACCEPTED = ("eps_abs", "eps_rel", "backend", "max_iter", "rho", "mu_eq", "mu_in")


def _accepted(backend: str) -> tuple[str, ...] | None:
    """Option names CVXPY passes on to `backend` (None: not listed, passed through)."""
    if backend == "PROXQP":
        names: tuple[str, ...] = _PROXQP_ACCEPTED
    elif backend == "OSQP":
        from solvers.osqp_ import OSQPSolver

        names = OSQPSolver.option_names()
    elif backend == "CLARABEL":
        from solvers.clarabel_ import ClarabelSolver

        names = ClarabelSolver.option_names() + ("use_quad_obj",)
    else:
        return None
    return ("verbose", *names)  # verbose: Problem.solve's own


class _Compiled:
    """The parametrised problem for one shape (n, m_1..m_k)."""

    def __init__(self, qp: CoopQP) -> None:
        N = qp.size
        self.x = cp.Variable(N)
        self.J = cp.Parameter((qp.n, N))
        self.b = cp.Parameter(qp.k * qp.n)
        self.lo, self.hi = cp.Parameter(N), cp.Parameter(N)
        rows = cp.hstack([self.J[:, s] @ self.x[s] for s in qp.slices])
        self.eq, self.up, self.down = rows == self.b, self.x <= self.hi, self.x >= self.lo
        self.problem = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(self.x)),
                                  [self.eq, self.up, self.down])
        self.compiled = False


class CVXPYSolver(Solver):
    """CVXPY over a chosen backend; the compiled problem is cached per shape."""

    name = "cvxpy"
    realtime = False
    warm_starts = False  # CLARABEL, the default backend, takes no start
    slow_subset = 4
    distributions = ("cvxpy",)

    def __init__(self, preset="mid", backend: str = "CLARABEL", **options: Any) -> None:
        super().__init__(preset, **options)
        self.backend = backend.upper()
        if self.backend not in cp.installed_solvers():
            raise ValueError(f"CVXPY backend {backend!r} is not installed; installed: "
                             f"{', '.join(cp.installed_solvers())}.")
        check_options(f"cvxpy {self.backend}", options, _accepted(self.backend))
        self.warm_starts = self.backend in _ITERATE_WARM  # type: ignore[misc]
        self.settings = {**preset_options(_TOLERANCE.get(self.backend, {}), self.tolerance),
                         **self.options}
        self._cache: dict[tuple, _Compiled] = {}

    def versions(self) -> dict[str, str]:
        return {**super().versions(), "cvxpy_backend": self.backend}

    def _time_limit_changed(self) -> None:
        """The backend's own limit where CVXPY passes one on (CLARABEL, OSQP: `time_limit`);
        CVXPY's ProxQP interface has none, so there the harness notices an overrun."""
        if self.time_limit_s is not None and self.backend in _TIME_LIMIT_BACKENDS:
            self.settings["time_limit"] = self.time_limit_s

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        compiled = self._cache.get(qp.shape)
        if compiled is None:
            compiled = self._cache[qp.shape] = _Compiled(qp)
        x0 = start.extrapolated()[0] if self.warm_starts else None
        reuse = self.backend not in _ITERATE_WARM or x0 is not None
        return compiled, _hcat(qp), qp.b, qp.lb, qp.ub, x0, reuse

    def run(self, job: tuple) -> tuple:
        c, J, b, lo, hi, x0, reuse = job
        c.J.value, c.b.value, c.lo.value, c.hi.value = J, b, lo, hi
        if x0 is not None:
            c.x.value = x0
        prob = c.problem
        prob.solve(solver=self.backend, warm_start=reuse and c.compiled, **self.settings)
        c.compiled = True
        return c, prob  # its values stay until the next solve: read out in convert

    def convert(self, out: tuple) -> Outcome:
        """The variable's value and the constraints' duals read out (untimed), in our
        convention: y = the equality duals, z_box = upper minus lower bound duals."""
        c, prob = out
        x = c.x.value
        y = z = None
        if x is not None:
            y, z = c.eq.dual_value, c.up.dual_value - c.down.dual_value
        stats = prob.solver_stats
        return Outcome(_STATUS.get(prob.status, "error"), x, y, z, stats.num_iters or 0,
                       stats.solve_time, {"backend_status": prob.status,
                                          "compilation_time": prob.compilation_time})


def _hcat(qp: CoopQP) -> np.ndarray:
    """[J_1 .. J_k] (n x sum m_i), computed once per QP."""
    return qp.cached("cvxpy_hcat", lambda q: np.hstack(q.jacobians))


register("cvxpy", CVXPYSolver)
