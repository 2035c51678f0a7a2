"""Accuracy metrics of one solve, the success rule, and shifted geometric means.

Everything here is computed from the returned x (and its duals, where the solver gives them),
never from the solver's status. The three optimality conditions of QP (5) use qpsolvers'
definitions (`qpsolvers.Solution.primal_residual`, `dual_residual`, `duality_gap`), computed
arm by arm from the QP's own read-only per-arm fields (never a stacked or cached form a solver
could have reached), whose KKT system is the paper's (6):

    x + A^T y + z_box = 0                      (6a, stationarity: dual residual)
    A x = b,  lb <= x <= ub                    (6b and the bounds: primal residual)
    complementarity of z_box with the bounds   (6c: duality gap)

Solvers that return no duals (or duals of the wrong size) get least-squares duals recovered
from x (`recover_duals`): the best multipliers x admits, so a correct x without duals is not
failed for a missing certificate, and a wrong x still shows a large dual residual. The column
`duals` says which ("solver" or "recovered").
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from solvers.base import Result, Tolerance, get_preset
from solvers.problem import CoopQP


@dataclass(frozen=True)
class Metrics:
    """Accuracy of one answer x of QP (5). inf where there is no usable x; NaN where a
    quantity is undefined (no reference solution for an infeasible problem)."""

    primal_residual: float
    dual_residual: float
    duality_gap: float
    optimality_gap: float
    x_error: float
    bound_violation: float
    duals: str  # "solver", "recovered" or "none" (no usable x)


NO_ANSWER = Metrics(math.inf, math.inf, math.inf, math.inf, math.inf, math.inf, "none")


def usable_x(qp: CoopQP, x: np.ndarray | None) -> np.ndarray | None:
    """x as a float vector if it has the right size and is finite, else None (garbage)."""
    if x is None:
        return None
    arr = np.asarray(x, dtype=float)
    if arr.shape != (qp.size,) or not np.all(np.isfinite(arr)):
        return None
    return arr


def _recover_module(J: np.ndarray, x: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Duals of one arm: min |x + J^T lam + mu|_2 with mu_j = 0 off the bounds, mu_j >= 0 at an
    upper bound, mu_j <= 0 at a lower one (signs of eq. 6c), solved by bounded least squares."""
    n, m = J.shape
    at_hi = x >= hi - tol
    at_lo = x <= lo + tol
    active = np.flatnonzero(at_hi | at_lo)
    # columns: lam (free), then one mu per active joint (unit column e_j)
    M = np.hstack([J.T, np.eye(m)[:, active]])
    low = np.concatenate([np.full(n, -np.inf),
                          np.where(at_hi[active] & ~at_lo[active], 0.0, -np.inf)])
    high = np.concatenate([np.full(n, np.inf),
                           np.where(at_lo[active] & ~at_hi[active], 0.0, np.inf)])
    sol = lsq_linear(M, -x, bounds=(low, high), method="bvls")
    mu = np.zeros(m)
    mu[active] = sol.x[n:]
    return sol.x[:n], mu


def recover_duals(qp: CoopQP, x: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares duals (y, z_box) for x, arm by arm (the problem separates, Remark 2).

    A joint within `tol` of a bound counts as active there and may carry a multiplier of the
    sign eq. (6c) allows; the others carry none. Returns stacked (lambda_i) and (mu_i).
    """
    lams, mus = [], []
    for J, xi, lo, hi in zip(qp.jacobians, qp.split(x), qp.lower, qp.upper, strict=True):
        lam, mu = _recover_module(J, xi, lo, hi, tol)
        lams.append(lam)
        mus.append(mu)
    return np.concatenate(lams), np.concatenate(mus)


def _solver_duals(qp: CoopQP, result: Result) -> tuple[np.ndarray, np.ndarray] | None:
    """The solver's own (y, z_box) when both are present, finite and of the right size."""
    if result.y is None or result.z_box is None:
        return None
    y = np.asarray(result.y, dtype=float)
    z = np.asarray(result.z_box, dtype=float)
    if y.shape != (qp.k * qp.n,) or z.shape != (qp.size,):
        return None
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(z))):
        return None
    return y, z


def point_duals(qp: CoopQP, result: Result, x: np.ndarray, tol: float
                ) -> tuple[np.ndarray, np.ndarray, str]:
    """(y, z_box, source): the solver's duals where usable, else recovered from x."""
    duals = _solver_duals(qp, result)
    if duals is not None:
        return duals[0], duals[1], "solver"
    return (*recover_duals(qp, x, tol), "recovered")


def kkt_residuals(qp: CoopQP, x: np.ndarray, y: np.ndarray, z_box: np.ndarray
                  ) -> tuple[float, float, float]:
    """(primal residual, dual residual, duality gap) of (x, y, z_box) by qpsolvers' formulas
    (`qpsolvers.Solution`) with P = I, q = 0, A = blockdiag(J_i), computed arm by arm:

        primal = max(0, max_i |J_i x_i - v_i|_inf, max(lb - x), max(x - ub))    (6b)
        dual   = max_i |x_i + J_i^T lambda_i + mu_i|_inf                         (6a)
        gap    = |sum_i x_i.x_i + v_i.lambda_i + lb_i.min(mu_i, 0) + ub_i.max(mu_i, 0)|  (6c)

    Only the per-arm J_i, v_i and bounds are read (the dataclass's own read-only fields, never
    a stacked form): no matrix of the team's size is built, so k = 1024, m = 30 costs O(k n m).
    """
    x, y, z = (np.asarray(a, dtype=float) for a in (x, y, z_box))
    n = qp.n
    primal = dual = gap = 0.0
    for i, (J, v, lo, hi, cols) in enumerate(zip(qp.jacobians, qp.targets, qp.lower,
                                                 qp.upper, qp.slices, strict=True)):
        xi, zi, yi = x[cols], z[cols], y[i * n:(i + 1) * n]
        primal = max(primal, float(np.max(np.abs(J @ xi - v))), float(np.max(lo - xi)),
                     float(np.max(xi - hi)))
        dual = max(dual, float(np.max(np.abs(xi + J.T @ yi + zi))))
        gap += float(xi @ xi + v @ yi + lo @ np.minimum(zi, 0.0) + hi @ np.maximum(zi, 0.0))
    return primal, dual, abs(gap)


def evaluate(qp: CoopQP, result: Result, reference: np.ndarray | None,
             preset: str | Tolerance) -> Metrics:
    """All metrics of `result` on `qp` against the exact solution `reference` (None when the
    problem is infeasible: optimality gap and x error are then NaN).

    Optimality gap = (f(x) - f*) / max(1, |f*|) with f of eq. (5), signed (an infeasible x
    can undercut f*); x error = |x - x*|_inf.
    """
    tol = get_preset(preset).eps_abs
    x = usable_x(qp, result.x)
    if x is None:
        return NO_ANSWER
    y, z_box, source = point_duals(qp, result, x, tol)
    primal, dual, gap = kkt_residuals(qp, x, y, z_box)
    if reference is None:
        opt_gap = x_err = math.nan
    else:
        f_star = qp.objective(reference)
        opt_gap = (qp.objective(x) - f_star) / max(1.0, abs(f_star))
        x_err = float(np.max(np.abs(x - reference)))
    return Metrics(primal, dual, gap, float(opt_gap), x_err, bound_violation(qp, x), source)


def bound_violation(qp: CoopQP, x: np.ndarray) -> float:
    """Largest violation of eta_minus_i <= theta_dot_i <= eta_plus_i (0 inside), read from the
    per-arm bounds themselves."""
    worst = 0.0
    for lo, hi, cols in zip(qp.lower, qp.upper, qp.slices, strict=True):
        worst = max(worst, float(np.max(lo - x[cols])), float(np.max(x[cols] - hi)))
    return worst


def success_rule(found, status, primal, dual, gap, bound, feasible, eps):
    """The success rule, once: scalars give a bool, arrays (or pandas columns) a mask, so a
    single row (`is_success`) and a whole CSV (`bench.analysis.results`) are judged by the
    same code.

    A feasible problem: `found`, status "optimal", and the primal residual, dual residual,
    duality gap (eq. 6) and bound violation all <= eps. An infeasible one: status
    "infeasible" and nothing found. NaN (a missing value) is never within eps.
    """
    found = np.asarray(found, dtype=bool)
    status = np.asarray(status, dtype=object)
    within = np.ones(found.shape, dtype=bool)
    for value in (primal, dual, gap, bound):
        within &= np.asarray(value, dtype=float) <= eps
    solved = found & (status == "optimal") & within
    certified = ~found & (status == "infeasible")
    ok = np.where(np.asarray(feasible, dtype=bool), solved, certified)
    return bool(ok) if ok.ndim == 0 else ok


def _within(metrics: Metrics, tol: float) -> bool:
    """The three residuals of eq. (6) and the bound violation all <= tol."""
    return bool(metrics.primal_residual <= tol and metrics.dual_residual <= tol
                and metrics.duality_gap <= tol and metrics.bound_violation <= tol)


def max_kkt(metrics: Metrics) -> float:
    """The largest of the primal residual, dual residual and duality gap (eq. 6)."""
    return float(max(metrics.primal_residual, metrics.dual_residual, metrics.duality_gap))


def is_success(found: bool, metrics: Metrics, preset: str | Tolerance,
               feasible: bool = True, status: str | None = None) -> bool:
    """`success_rule` for one solve: found with status "optimal" and every residual of eq. (6)
    and the bound violation <= the preset's eps_abs; on an infeasible problem status
    "infeasible", nothing found. `status` is required there; on a feasible problem None
    takes the status `found` implies (the harness always passes the real one: a found answer
    with status "max_iter" is not a success).
    """
    if status is None and not feasible:
        raise ValueError("is_success on an infeasible problem needs the solver's status "
                         "(one of solvers.base.STATUSES).")
    if status is None:
        status = "optimal" if found else "error"
    m = metrics
    return success_rule(found, status, m.primal_residual, m.dual_residual, m.duality_gap,
                        m.bound_violation, feasible, get_preset(preset).eps_abs)


def found_disagrees(found: bool, metrics: Metrics, preset: str | Tolerance,
                    feasible: bool = True, status: str | None = None) -> bool:
    """True where the solver's own `found` contradicts the check of its returned point or its
    own status: it claims a solution that fails the residual test, or with a status other
    than "optimal", or gives up on a point that passes it (on an infeasible problem: it
    claims a solution at all)."""
    if not feasible:
        return bool(found)
    if found and status is not None and status != "optimal":
        return True
    return bool(found) != _within(metrics, get_preset(preset).eps_abs)


# --- aggregates -----------------------------------------------------------------------------
#: qpbenchmark's shift (s): on solves of ~1e-4 s it turns the mean into an arithmetic one,
#: which failures charged at the time limit dominate.
QPBENCHMARK_SHIFT_S = 10.0
#: A shift at the scale of the work here (s): a few microseconds to a millisecond per solve.
WORK_SHIFT_S = 1e-5


def shifted_geometric_mean(values: Iterable[float], shift: float = QPBENCHMARK_SHIFT_S) -> float:
    """exp(mean(log(v + shift))) - shift (qpbenchmark's aggregate); inf if any value is inf."""
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return math.nan
    if np.any(np.isnan(v)):
        raise ValueError("shifted_geometric_mean got NaN; replace missing values first.")
    if np.any(v + shift <= 0):
        raise ValueError(f"every value must exceed -shift = {-shift} for a shifted mean.")
    if np.any(np.isinf(v)):
        return math.inf
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def charged_runtimes(runtimes: Iterable[float], success: Iterable[bool],
                     time_limit: float) -> np.ndarray:
    """Runtimes with every unsuccessful (or unmeasured) solve charged at the time limit."""
    t = np.asarray(list(runtimes), dtype=float)
    ok = np.asarray(list(success), dtype=bool)
    if t.shape != ok.shape:
        raise ValueError("runtimes and success flags must have the same length.")
    if not (math.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit}.")
    return np.where(ok & np.isfinite(t), t, float(time_limit))


def runtime_sgm(runtimes: Iterable[float], success: Iterable[bool], time_limit: float,
                shift: float = QPBENCHMARK_SHIFT_S) -> float:
    """Shifted geometric mean of runtimes, every unsuccessful solve charged at the time limit."""
    return shifted_geometric_mean(charged_runtimes(runtimes, success, time_limit), shift)


def bootstrap_interval(values: Iterable[float], statistic=np.median, level: float = 0.95,
                       resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over `values` (seeded: reproducible).

    (NaN, NaN) for no values; a single value gives (v, v). `statistic` takes an array and an
    `axis` keyword (np.median, np.mean, or a shifted mean through `sgm_statistic`).
    """
    v = np.asarray(list(values), dtype=float)
    if not 0 < level < 1:
        raise ValueError(f"level must lie in (0, 1), got {level}.")
    if v.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    draws = v[rng.integers(0, v.size, size=(resamples, v.size))]
    stats = np.asarray(statistic(draws, axis=1), dtype=float)
    tail = 100 * (1 - level) / 2
    return float(np.percentile(stats, tail)), float(np.percentile(stats, 100 - tail))


def sgm_statistic(shift: float):
    """The shifted geometric mean as a bootstrap statistic (vectorised along `axis`)."""
    def stat(values: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.exp(np.mean(np.log(values + shift), axis=axis)) - shift

    return stat


def residual_gm(residuals: Iterable[float], tol: float, cap: float = 1e3) -> float:
    """Geometric mean of residuals floored at the tolerance `tol` (any value below tol is as
    good as tol, and a shift of 10 would swamp 1e-9). Missing or infinite residuals (no
    answer) count as `cap`, so a solver that fails is not averaged out of the table."""
    r = np.asarray(list(residuals), dtype=float)
    r = np.where(np.isfinite(r), r, cap)
    return shifted_geometric_mean(np.clip(r, tol, cap), shift=0.0)
