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


# --- agreement with the exact solution -----------------------------------------------------
def _free_sigma(J: np.ndarray, free: np.ndarray) -> float:
    """Smallest of the n singular values of J's free columns (0 when they span less than R^n)."""
    if free.sum() < J.shape[0]:
        return 0.0
    s = np.linalg.svd(J[:, free], compute_uv=False)
    return float(s[-1]) if s[-1] > s[0] * max(J.shape) * np.finfo(float).eps else 0.0


def x_tolerance(qp: CoopQP, x_star: np.ndarray, tol: float,
                x: np.ndarray | None = None) -> float:
    """How far from the exact x* an answer whose three residuals (eq. 6) are <= tol may lie.

    Per arm, such an x is the exact solution of QP (5) with v_d moved by r_p (|r_p|_inf <= tol)
    and a linear term r_d added to the cost (|r_d|_inf <= tol). With the active set of x* held,
    the solution moves by J_F^+ r_p in v_d (F: the free joints) and by at most |r_d|_2 in the
    linear term (a projection is 1-Lipschitz), so

        base_i = tol (sqrt(m_i) + sqrt(n) / sigma_n(J_F)).

    Joints within that distance of a bound may change state, so F excludes them (a smaller F
    only lowers sigma_n: the bound stays valid). A rounding floor N eps_mach max(1, |x*|_inf)
    / sigma_n is added for the reference itself.

    Residuals alone do not bound complementarity: an answer may keep a joint j a distance d_j
    from a bound with a multiplier z_j of that bound's sign. Substituting eq. (6a) into
    qpsolvers' gap gives sum_j |z_j| d_j = gap + r_p.y - r_d.x, so an answer passing at tol has
    sum_j |z_j| d_j <= G = tol (1 + |y*|_1 + |x*|_1). Each such multiplier either joins the
    linear term (x moves by at most |z_S|_2 <= G / min_S d_j, a projection being 1-Lipschitz)
    or is read as the bound moved by d_j (x moves by at most c_j d_j, c_j = 1 + |J e_j|_2 /
    sigma); the slack is the best split of the joints by a threshold on d_j, each joint on
    its worse side. Where x* presses a bound with a firm multiplier zeta_j (recovered by the
    harness, `recover_duals` at x*, never the solver's), a passing answer's z_j is within
    c_j E of it (E: the arm's x error), which caps that d_j at G / (|zeta_j| - c_j E); E is
    the least fixed point of the bound, found by iterating down from the bound without
    multipliers. A degenerate bound (zero multiplier, x* on it) honestly allows ~sqrt(tol).
    d_j is read from `x`; without it, from x* (the bound for an answer on x*'s active set).
    The network (eq. 14) stops at |J_i theta_dot_i - v_d|_inf <= tol with r_d = 0: covered.
    """
    y_star, zeta = _reference_duals(qp, x_star, tol)
    budget = tol * (1.0 + float(np.sum(np.abs(y_star))) + float(np.sum(np.abs(x_star))))
    worst = 0.0
    xs_arm = qp.split(x) if x is not None else [None] * qp.k
    for J, xs, lo, hi, xi, zi in zip(qp.jacobians, qp.split(x_star), qp.lower, qp.upper,
                                     xs_arm, qp.split(zeta), strict=True):
        n, m = J.shape
        sigma = _arm_sigma(J, xs, lo, hi, tol)
        if sigma == 0:  # J_i itself is rank-deficient: no finite bound holds
            return math.inf
        rounding = qp.size * np.finfo(float).eps * max(1.0, float(np.max(np.abs(xs))))
        base = float(tol * np.sqrt(m) + (tol * np.sqrt(n) + rounding) / sigma)
        worst = max(worst, _arm_bound(J, xs, zi, xi, lo, hi, sigma, base, budget, tol))
    return worst


_REFERENCE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _reference_duals(qp: CoopQP, x_star: np.ndarray, tol: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """`recover_duals` at the reference x*, computed once per (QP data, x*, tol): every
    solver judged on one item shares them (they depend on the item alone)."""
    key = (tol, x_star.tobytes(), qp.v_d.tobytes(), *(J.tobytes() for J in qp.jacobians),
           *(b.tobytes() for b in qp.lower), *(b.tobytes() for b in qp.upper))
    if key not in _REFERENCE:
        if len(_REFERENCE) >= 128:
            _REFERENCE.clear()
        _REFERENCE[key] = recover_duals(qp, x_star, tol)
    return _REFERENCE[key]


def _arm_bound(J: np.ndarray, xs: np.ndarray, zeta: np.ndarray, x: np.ndarray | None,
               lo: np.ndarray, hi: np.ndarray, sigma: float, base: float, budget: float,
               tol: float) -> float:
    """base + the complementarity slack of one arm (x_tolerance)."""
    point = xs if x is None else x
    d = np.stack([point - lo, hi - point]).clip(min=0.0)  # (lower side, upper side) x joints
    c = 1.0 + np.linalg.norm(J, axis=0) / sigma
    held = (xs >= hi - tol) | (xs <= lo + tol)
    side = (zeta > 0).astype(int)  # the bound a nonzero zeta names (6c: > 0 at the upper)
    z = np.abs(zeta)
    error = base + _split_slack(d, c, budget)
    for _ in range(50):  # monotone: each pass is a valid bound, and no larger than the last
        firm = held & (z - c * error > 0)
        if not np.any(firm):
            return error
        capped = d.copy()
        cols = np.flatnonzero(firm)
        capped[side[cols], cols] = np.minimum(d[side[cols], cols],
                                              budget / (z[cols] - c[cols] * error))
        capped[1 - side[cols], cols] = 0.0  # z_j has zeta_j's sign: the other side is out
        nxt = base + _split_slack(capped, c, budget)
        if nxt >= error * (1 - 1e-12):
            return min(nxt, error)
        error = nxt
    return error


def _split_slack(d: np.ndarray, c: np.ndarray, budget: float) -> float:
    """min over thresholds t of G / t + sum_j c_j max{d_j,side < t}: multipliers on sides at
    distance >= t join the linear term, the others move their bound (x_tolerance). Every
    threshold at once, as one (thresholds, sides, joints) array."""
    best = float(np.sum(c * d.max(axis=0)))  # t = inf: every multiplier moves its bound
    ts = np.unique(d[d > 0])
    if ts.size:
        below = np.where(d[None] < ts[:, None, None], d[None], 0.0).max(axis=1)
        best = min(best, float(np.min(budget / ts + below @ c)))
    return best


def _arm_sigma(J: np.ndarray, xs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               tol: float) -> float:
    """sigma_n of the columns of J free at x* and not within reach of a bound; the whole
    arm's where that free set is degenerate; 0 where J itself is rank-deficient."""
    n, m = J.shape
    gap = np.minimum(xs - lo, hi - xs)
    sigma = _free_sigma(J, gap > 0)
    if sigma > 0:
        reach = tol * (np.sqrt(m) + np.sqrt(n) / sigma)
        narrow = _free_sigma(J, gap > reach)
        sigma = narrow if narrow > 0 else sigma
    if sigma == 0:  # degenerate free set: fall back on the whole arm's conditioning
        sigma = _free_sigma(J, np.ones(m, dtype=bool))
    return sigma
