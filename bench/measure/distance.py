"""How far from the exact solution x* an answer that passes the residual test may lie.

`x_tolerance` turns the three residual bounds of eq. (6) into a bound on |x - x*|_inf, arm by
arm, from the conditioning of the free columns of J_i and the complementarity slack; the
agreement check (`bench.analysis.check`) holds every solver's x to it.
"""

from __future__ import annotations

import math

import numpy as np

from bench.measure.metrics import recover_duals
from solvers.problem import CoopQP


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
