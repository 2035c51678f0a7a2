"""The exact reference: QP (5) solved per module through its dual, KKT-certified.

For one arm (J: n x m, bounds lo <= hi) the dual of (5) is, up to sign, the convex
piecewise-quadratic function of lambda in R^n

    phi(lambda) = sum_j psi_j(s_j) + lambda^T v_d,    s = -J^T lambda,
    psi_j(s)    = max_{lo_j <= x <= hi_j} (s x - x^2 / 2) = s g_j(s) - g_j(s)^2 / 2,

whose gradient is v_d - J g(-J^T lambda), so its minimisers are the roots of eq. (12),
J g(-J^T lambda) = v_d, with g the clip of eq. (8). We find that root by semismooth Newton:
the generalised Hessian is J D J^T, D the indicator of the joints g leaves free, regularised
by |F| min(1, |F|) (a Levenberg-Marquardt term decreasing to zero: it keeps rank-deficient
pieces solvable, and unlike a term of |F| it does not swamp a near-singular J D J^T, whose
eigenvalues are sigma_min^2 ~ 1e-5 on a stretched-out arm), with an Armijo line search on
phi. Then theta_dot = g(-J^T lambda) (eq. 10) and mu = -theta_dot - J^T lambda (eq. 9),
which satisfy stationarity (6a), the bounds and the complementarity (6c) by construction;
only the equality (6b) is left to certify.

The constraints are linear, so a feasible (5) always has multipliers: Newton diverges
only when phi is unbounded below, i.e. the QP is infeasible. Then lambda drifts along a Farkas
direction d with sigma_box(J^T d) < d^T v_d, which proves it; where no certificate shows up in
time an LP (HiGHS) decides, and a feasible verdict there is reported as a numerical failure
("unconverged"), never as an answer.

Last resort, when Newton stalls on a feasible QP (an ill-conditioned piece): a primal
active-set method (Nocedal & Wright, Alg. 16.3) on the small QP of that arm, started from the
LP's feasible point, whose equality-constrained subproblems are solved by least squares (min
norm, so a rank-deficient J_F is fine); its answer is certified like Newton's, KKT to KKT_TOL.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog

from solvers import register
from solvers.base import Outcome, Result, Solver, Tolerance, WarmStart, check_options
from solvers.problem import CoopQP

#: Certified scaled KKT residual: |J x - v_d|_inf / (1 + |v_d|_inf + |J|_inf |x|_inf).
KKT_TOL = 1e-10
_NEWTON_TOL = 1e-13  # stop Newton well inside KKT_TOL: the last steps are nearly free
_ARMIJO = 1e-4


@dataclass(frozen=True)
class ModuleSolution:
    """The exact answer for one arm (one network module).

    theta_dot, lam, mu are None unless `feasible`; `status` is "optimal", "infeasible" or
    "unconverged" (the LP says feasible but Newton did not certify: a numerical failure, e.g.
    a problem feasible by less than the certificate's margin).
    `certificate` holds a Farkas direction d (sigma_box(J^T d) < d^T v_d) when one was found.
    """

    theta_dot: np.ndarray | None
    lam: np.ndarray | None
    mu: np.ndarray | None
    feasible: bool
    iterations: int
    kkt: float
    status: str = "optimal"
    certificate: np.ndarray | None = None


def _phi(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: np.ndarray) -> float:
    """The convex dual function of one module (negated dual of (5))."""
    s = -(J.T @ lam)
    x = np.minimum(np.maximum(s, lo), hi)
    return float(s @ x - 0.5 * (x @ x) + lam @ v)


def _residual(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              lam: np.ndarray) -> float:
    """|J g(-J^T lambda) - v_d|_inf, the residual of eq. (12)."""
    return float(np.max(np.abs(J @ np.minimum(np.maximum(-(J.T @ lam), lo), hi) - v)))


def kkt_residual(J: np.ndarray, v: np.ndarray, x: np.ndarray) -> float:
    """Scaled primal residual of (6b); (6a) and (6c) hold by construction of eqs. (9)-(10)."""
    scale = 1.0 + np.max(np.abs(v)) + np.max(np.abs(J)) * np.max(np.abs(x), initial=0.0)
    return float(np.max(np.abs(J @ x - v)) / scale)


def farkas_margin(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  d: np.ndarray) -> float:
    """d^T v - sigma_box(J^T d) for unit d: > 0 proves {J x = v, lo <= x <= hi} empty."""
    nrm = np.linalg.norm(d)
    if not np.isfinite(nrm) or nrm == 0:
        return -np.inf
    d = d / nrm
    c = J.T @ d
    return float(d @ v - np.sum(np.maximum(c * lo, c * hi)))


def _lp_feasible(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 ) -> tuple[float, np.ndarray]:
    """min |J x - v|_1 over the box (HiGHS) and its minimiser: 0 when (5) is feasible."""
    n, m = J.shape
    # variables [x (m), r+ (n), r- (n)]: J x - r+ + r- = v, r >= 0
    c = np.concatenate([np.zeros(m), np.ones(2 * n)])
    A_eq = np.hstack([J, -np.eye(n), np.eye(n)])
    bounds = [(a, b) for a, b in zip(lo, hi, strict=True)] + [(0, None)] * (2 * n)
    res = linprog(c, A_eq=A_eq, b_eq=v, bounds=bounds, method="highs")
    if res.status != 0:  # HiGHS failing on a 3-row LP is a bug worth surfacing
        raise RuntimeError(f"LP feasibility check failed: {res.message}")
    return float(res.fun), np.clip(res.x[:m], lo, hi)


def _newton(J, v, lo, hi, lam, max_iter):
    """Semismooth Newton on phi; returns (lam, x, residual, iterations, converged)."""
    n = J.shape[0]
    eye = np.eye(n)
    tol = _NEWTON_TOL * (1.0 + np.max(np.abs(v)))
    certain = KKT_TOL * (1.0 + np.max(np.abs(v)))  # a Farkas margin well above rounding
    phi = _phi(J, v, lo, hi, lam)
    for it in range(max_iter + 1):
        s = -(J.T @ lam)
        x = np.minimum(np.maximum(s, lo), hi)
        F = J @ x - v  # = -grad phi, the residual of (12)
        res = float(np.max(np.abs(F)))
        if res <= tol:
            return lam, x, res, it, True
        if it == max_iter:
            break
        if it >= 3 and farkas_margin(J, v, lo, hi, -lam) > certain:
            return lam, x, res, it, False  # lambda has drifted along a Farkas direction
        Jf = J[:, (s > lo) & (s < hi)]
        nF = float(np.linalg.norm(F))
        JJ = Jf @ Jf.T
        M = JJ + (nF * min(1.0, nF) + 1e-13 * (1.0 + np.trace(JJ))) * eye
        step = np.linalg.solve(M, F)
        trial = lam + step
        if _residual(J, v, lo, hi, trial) <= 0.5 * res:
            # local phase: phi's decrease (~|F|^2) is below its rounding, |F| is the judge
            lam, phi = trial, _phi(J, v, lo, hi, trial)
            continue
        slope = -float(F @ step)  # directional derivative of phi, < 0
        slack = 4e-16 * abs(phi)
        t = 1.0
        for _ in range(60):
            trial = lam + t * step
            phi_t = _phi(J, v, lo, hi, trial)
            if phi_t <= phi + _ARMIJO * t * slope + slack:
                break
            t *= 0.5
        else:
            break  # no decrease left: the piece is flat to rounding
        lam, phi = trial, phi_t
    return lam, x, res, it, False


def _eqp(J, v, lo, hi, fixed, at_hi):
    """Minimiser of |x|^2/2 s.t. J x = v, x_W at its bounds (W = fixed), and its lambda."""
    x = np.where(at_hi, hi, lo) * fixed
    free = ~fixed
    Jf = J[:, free]
    x[free] = np.linalg.lstsq(Jf, v - J[:, fixed] @ x[fixed], rcond=None)[0]
    # x_F = -J_F^T lambda (6a on the free joints): x_F is in the range of J_F^T (min norm)
    lam = np.linalg.lstsq(-Jf.T, x[free], rcond=None)[0] if free.any() else np.zeros(len(v))
    return x, lam


def _active_set(J, v, lo, hi, x0, max_iter):
    """Primal active-set method from a feasible x0; (x, lambda, iterations) once the KKT
    conditions (6) hold to KKT_TOL, None otherwise (cycling or an inconsistent start)."""
    span = np.maximum(hi - lo, 1.0)
    tight = 1e-12 * span
    x = x0.copy()
    at_hi = x >= hi - tight
    fixed = at_hi | (x <= lo + tight)
    for it in range(max_iter):
        target, lam = _eqp(J, v, lo, hi, fixed, at_hi)
        p = target - x
        if np.max(np.abs(p), initial=0.0) <= 1e-14 * (1.0 + np.max(np.abs(x))):
            mu = -target - J.T @ lam  # eq. (9); sign: >= 0 at an upper bound, <= 0 at a lower
            wrong = np.where(fixed & (lo < hi), np.where(at_hi, -mu, mu), -np.inf)
            if np.max(wrong, initial=-np.inf) <= KKT_TOL * (1.0 + np.max(np.abs(mu))):
                ok = (kkt_residual(J, v, target) <= KKT_TOL and np.all(target >= lo - tight)
                      and np.all(target <= hi + tight))
                return (np.clip(target, lo, hi), lam, it) if ok else None
            j = int(np.argmax(wrong))  # the most wrongly signed bound leaves the working set
            fixed[j] = at_hi[j] = False
            continue
        # longest step toward the subproblem's minimiser that keeps every free joint in bounds
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(p > 0, (hi - x) / p, np.where(p < 0, (lo - x) / p, np.inf))
        room[fixed] = np.inf
        j = int(np.argmin(room))
        if room[j] >= 1.0:
            x = target
            continue
        x = x + max(room[j], 0.0) * p
        fixed[j], at_hi[j] = True, p[j] > 0
        x[j] = hi[j] if at_hi[j] else lo[j]
    return None


def solve_module(J: np.ndarray, v_d: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 lam0: np.ndarray | None = None, max_iter: int = 500) -> ModuleSolution:
    """One arm's QP (5) exactly, through the root of eq. (12).

    Args:
        J: Jacobian (n x m); v_d: (n,); lower, upper: (m,) joint-speed bounds.
        lam0: a starting lambda (n,), e.g. the previous sample's; zeros when None.
        max_iter: Newton iterations before the infeasibility/degeneracy checks.
    """
    J = np.asarray(J, dtype=float)
    v = np.asarray(v_d, dtype=float)
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    lam = np.zeros(J.shape[0]) if lam0 is None else np.array(lam0, dtype=float)
    lam, x, _, iters, converged = _newton(J, v, lo, hi, lam, max_iter)
    kkt = kkt_residual(J, v, x)
    if converged or kkt <= KKT_TOL:
        mu = -x - J.T @ lam  # eq. (9)
        return ModuleSolution(x, lam, mu, True, iters, kkt)
    # Not converged: the dual drifts along a Farkas direction when the QP is infeasible.
    for d in (-lam, -(J @ x - v)):
        if farkas_margin(J, v, lo, hi, d) > KKT_TOL * (1.0 + np.max(np.abs(v))):
            return ModuleSolution(None, None, None, False, iters, kkt, "infeasible",
                                  d / np.linalg.norm(d))
    gap, x0 = _lp_feasible(J, v, lo, hi)
    if gap > KKT_TOL * (1.0 + np.max(np.abs(v))):
        return ModuleSolution(None, None, None, False, iters, kkt, "infeasible")
    found = _active_set(J, v, lo, hi, x0, 20 * J.shape[1] + 50)
    if found is not None:
        x, lam, more = found
        return ModuleSolution(x, lam, -x - J.T @ lam, True, iters + more, kkt_residual(J, v, x))
    return ModuleSolution(None, None, None, False, iters, kkt, "unconverged")


def _stacked_margin(J, v, lo, hi, d) -> np.ndarray:
    """`farkas_margin` of each module of a stack (J: (k, n, m), d: (k, n))."""
    nrm = np.linalg.norm(d, axis=1)
    ok = np.isfinite(nrm) & (nrm > 0)
    d = d / np.where(ok, nrm, 1.0)[:, None]
    c = np.einsum("knm,kn->km", J, d)
    margin = np.einsum("kn,kn->k", d, v) - np.sum(np.maximum(c * lo, c * hi), axis=1)
    return np.where(ok, margin, -np.inf)


def _stacked_newton(J, v, lo, hi, lam, max_iter):
    """`_newton`'s full steps for a stack of same-shape modules at once: (lam, x, iters, ok),
    ok marking the modules certified by full steps alone. A module whose step would need the
    line search, whose Farkas check fires or that runs out of iterations leaves the stack."""
    count, n, _ = J.shape
    scale = 1.0 + np.max(np.abs(v), axis=1)
    tol, certain = _NEWTON_TOL * scale, KKT_TOL * scale
    lam, x = lam.copy(), np.zeros(J.shape[::2])
    iters, ok = np.zeros(count, dtype=int), np.zeros(count, dtype=bool)
    live = np.arange(count)
    for it in range(max_iter + 1):
        Jl, vl, lol, hil = J[live], v[live], lo[live], hi[live]
        s = -np.einsum("knm,kn->km", Jl, lam[live])
        xl = np.minimum(np.maximum(s, lol), hil)
        F = np.einsum("knm,km->kn", Jl, xl) - vl
        res = np.max(np.abs(F), axis=1)
        done = res <= tol[live]
        x[live[done]], iters[live[done]], ok[live[done]] = xl[done], it, True
        go = ~done
        if it == max_iter or not go.any():
            break
        if it >= 3:
            go &= _stacked_margin(Jl, vl, lol, hil, -lam[live]) <= certain[live]
        Jl, vl, lol, hil, s, F, res = (a[go] for a in (Jl, vl, lol, hil, s, F, res))
        live = live[go]
        free = ((s > lol) & (s < hil)).astype(float)
        JJ = np.einsum("knm,km,kpm->knp", Jl, free, Jl)
        nF = np.linalg.norm(F, axis=1)
        reg = nF * np.minimum(1.0, nF) + 1e-13 * (1.0 + np.trace(JJ, axis1=1, axis2=2))
        trial = lam[live] + np.linalg.solve(JJ + reg[:, None, None] * np.eye(n),
                                            F[..., None])[..., 0]
        xt = np.minimum(np.maximum(-np.einsum("knm,kn->km", Jl, trial), lol), hil)
        full = np.max(np.abs(np.einsum("knm,km->kn", Jl, xt) - vl), axis=1) <= 0.5 * res
        lam[live[full]] = trial[full]
        live = live[full]
        if not live.size:
            break
    return lam, x, iters, ok


def solve_modules(jacobians, targets, lower, upper, lam0: np.ndarray | None = None,
                  max_iter: int = 500) -> list[ModuleSolution]:
    """`solve_module` for every arm of a team (Remark 2), fast for large k: the arms of one
    shape take their full Newton steps together as stacked arrays, and an arm that needs more
    (a line search, an infeasibility certificate, the LP) is solved alone by `solve_module`
    from its own start, so every answer is certified as `solve_module` certifies it.

    Args:
        jacobians: k arrays J_i (n, m_i); targets: (k, n) task velocities v_i; lower, upper:
            k arrays (m_i,); lam0: starting lambdas (k, n), zeros when None.
    """
    k = len(jacobians)
    V = np.asarray(targets, dtype=float).reshape(k, -1)
    L0 = np.zeros(V.shape) if lam0 is None else np.asarray(lam0, dtype=float).reshape(V.shape)
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, J in enumerate(jacobians):
        groups.setdefault(np.shape(J), []).append(i)
    out: list[ModuleSolution | None] = [None] * k
    for idx in groups.values():
        J = np.array([jacobians[i] for i in idx], dtype=float)
        lo = np.array([lower[i] for i in idx], dtype=float)
        hi = np.array([upper[i] for i in idx], dtype=float)
        v = V[idx]
        lam, x, iters, ok = _stacked_newton(J, v, lo, hi, L0[idx], max_iter)
        mu = -x - np.einsum("knm,kn->km", J, lam)  # eq. (9)
        scale = 1.0 + np.max(np.abs(v), axis=1) + np.max(np.abs(J), axis=(1, 2)) * \
            np.max(np.abs(x), axis=1, initial=0.0)
        kkt = np.max(np.abs(np.einsum("knm,km->kn", J, x) - v), axis=1) / scale
        for j, i in enumerate(idx):
            out[i] = (ModuleSolution(x[j], lam[j], mu[j], True, int(iters[j]), float(kkt[j]))
                      if ok[j] else solve_module(J[j], v[j], lo[j], hi[j], L0[i], max_iter))
    return out


def exact_solve(qp: CoopQP, warm_y: np.ndarray | None = None, max_iter: int = 500) -> Result:
    """QP (5) solved module by module (Remark 2), through `ExactSolver`; `warm_y` a starting
    stacked lambda (k n,). See `ExactSolver.run` for the statuses and extras."""
    warm = None if warm_y is None else Result(None, False, "error", y=np.asarray(warm_y))
    return ExactSolver(max_iter=max_iter).solve(qp, warm)


class ExactSolver(Solver):
    """The reference every accuracy figure is measured against; the preset is not used
    (it always certifies KKT to KKT_TOL). Options: max_iter (Newton, per module).

    Warm: each module's Newton starts from the extrapolated lambda_i of the last two answers."""

    name = "exact"
    reference = True
    distributions = ("scipy", "numpy")

    def __init__(self, preset: str | Tolerance = "mid", **options: Any) -> None:
        check_options(self.name, options, ("max_iter",))
        super().__init__(preset, **options)
        self.max_iter = int(self.options.get("max_iter", 500))

    def prepare(self, qp: CoopQP, start: WarmStart) -> list[tuple]:
        """Per arm: J_i, v_i, the bounds and the starting lambda_i (None: zeros)."""
        y0 = start.extrapolated()[1]
        n = qp.n
        return [(J, v, lo, hi, None if y0 is None else y0[i * n:(i + 1) * n])
                for i, (J, v, lo, hi) in enumerate(zip(qp.jacobians, qp.targets, qp.lower,
                                                       qp.upper, strict=True))]

    def run(self, job: list[tuple]) -> Outcome:
        """x, y = stacked lambda, z_box = stacked mu. "infeasible" when any arm's QP is;
        "max_iter" when an arm is feasible by the LP but Newton did not certify it.
        extras: "kkt" (worst scaled residual), "module_status"."""
        sols = [solve_module(J, v, lo, hi, lam0, self.max_iter) for J, v, lo, hi, lam0 in job]
        iterations = sum(s.iterations for s in sols)
        extras = {"kkt": max(s.kkt for s in sols), "module_status": [s.status for s in sols]}
        if all(s.feasible for s in sols):
            return Outcome("optimal", np.concatenate([s.theta_dot for s in sols]),
                           np.concatenate([s.lam for s in sols]),
                           np.concatenate([s.mu for s in sols]), iterations, extras=extras)
        bad = [i for i, s in enumerate(sols) if not s.feasible]
        if any(sols[i].status == "infeasible" for i in bad):
            reason = f"arm(s) {bad}: J_i theta_dot_i = v_i has no solution inside the bounds"
            return Outcome("infeasible", None, iterations=iterations,
                           extras={**extras, "reason": reason})
        reason = f"arm(s) {bad}: Newton on eq. (12) did not reach the KKT tolerance"
        return Outcome("max_iter", None, iterations=iterations,
                       extras={**extras, "reason": reason})


register("exact", ExactSolver)
