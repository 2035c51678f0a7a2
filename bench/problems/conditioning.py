"""Conditioning sets: one shipped robot's QPs (5) at configurations of chosen conditioning.

The network (eq. 14) converges on the dual piece it ends on at a rate set by the free-joint
block J_F J_F^T (eq. 10's D): a set per robot sweeps it. Two families of items, each at
configurations whose smallest singular value sigma_n runs over SIGMAS (the grasp twist, n = 6):

- "free": sigma_n(J) on the target, no bound active: x* = J^+ J x0 for a random x0, the box
  +-1.25 max|x*|, so kappa(J_F J_F^T) = kappa(J J^T);
- "bound<j+1>" (arms of m > n joints): sigma_n(J_F) on the target, J_F = J without joint j
  (BOUND_JOINT, the elbow of the shipped 7-joint arms), that joint held at its bound with a
  multiplier half its unclipped value: lambda = -(J_F J_F^T)^-1 J_F x0, x_F = -J_F^T lambda
  (eq. 10), u_j = -J_j^T lambda, the bound b = u_j / 2 so mu_j = u_j - b > 0 (eq. 9).

A target configuration lies on the straight joint-space segment between the best- and the
worst-conditioned configuration found within the joint limits (L-BFGS-B on log sigma_n from
the nominal pose), found by bisection on log sigma_n; targets beyond what the arm reaches are
left out (the twist Jacobian's sigma_n stays under about 0.3 on these arms: its position rows
are in metres). The exact answer is the constructed KKT point, re-certified by the exact
reference (solvers.exact) where it converges.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from bench.names import m_label
from bench.problems.sets import ProblemItem, ProblemSet
from bench.world.robots import Arm
from bench.world.urdf import load_robot
from solvers.exact import solve_modules
from solvers.problem import CoopQP

#: Targets of sigma_n(J) (or of J_F): half decades from 1e-4 to 1.
SIGMAS = tuple(float(s) for s in np.logspace(-4, 0, 9))
#: Task dimension: the grasp twist.
N = 6
#: The joint held at its bound in the "bound" family (0-based: the fourth, the elbow).
BOUND_JOINT = 3
#: Spread of the random joint speeds x0 the tasks are drawn from, rad/s.
X0_SCALE = 0.3
#: The box of the free joints: this times their largest |x*|.
BOX_SLACK = 1.25
#: Bisection steps on the segment (2^-60 of its length: sigma_n on target to rounding).
BISECT_STEPS = 60


def sigma_n(arm: Arm, q: np.ndarray, drop: int | None = None) -> float:
    """The n-th singular value of the twist Jacobian at q (without column `drop`)."""
    J = arm.task_jacobian(q, N)
    if drop is not None:
        J = np.delete(J, drop, axis=1)
    if J.shape[1] < N:
        return 0.0
    return float(np.linalg.svd(J, compute_uv=False)[N - 1])


def _extreme(arm: Arm, drop: int | None, sign: float) -> np.ndarray:
    """The configuration within the joint limits that minimises sign * log sigma_n."""
    def cost(q: np.ndarray) -> float:
        return sign * float(np.log(max(sigma_n(arm, q, drop), 1e-300)))

    bounds = list(zip(arm.lower_limits, arm.upper_limits, strict=True))
    start = np.clip(arm.nominal, arm.lower_limits, arm.upper_limits)
    return np.asarray(minimize(cost, start, method="L-BFGS-B", bounds=bounds).x)


def _bisect(arm: Arm, good: np.ndarray, bad: np.ndarray, target: float,
            drop: int | None) -> np.ndarray:
    """A configuration on the segment good -> bad with sigma_n on `target` (bisection)."""
    lo, hi = 0.0, 1.0  # sigma(lo) >= target > sigma(hi)
    for _ in range(BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if sigma_n(arm, good + mid * (bad - good), drop) >= target:
            lo = mid
        else:
            hi = mid
    return good + lo * (bad - good)


def configurations(arm: Arm, drop: int | None) -> list[np.ndarray]:
    """One configuration per target of SIGMAS the arm reaches (sigma_n of J, or of J_F)."""
    good, bad = _extreme(arm, drop, -1.0), _extreme(arm, drop, 1.0)
    top, bottom = sigma_n(arm, good, drop), sigma_n(arm, bad, drop)
    return [_bisect(arm, good, bad, s, drop) for s in SIGMAS if bottom < s <= top]


def free_item(J: np.ndarray, rng: np.random.Generator) -> tuple[CoopQP, np.ndarray, ...]:
    """(qp, x, lambda, mu) of a "free" item: x* = J^+ J x0, no bound active."""
    x0 = X0_SCALE * rng.standard_normal(J.shape[1])
    x = np.linalg.pinv(J) @ (J @ x0)
    lam = -np.linalg.solve(J @ J.T, J @ x)
    eta = BOX_SLACK * float(np.max(np.abs(x)))
    return CoopQP((J,), J @ x, (np.full(x.size, -eta),), (np.full(x.size, eta),)), x, lam, \
        np.zeros(x.size)


def bound_item(J: np.ndarray, j: int, rng: np.random.Generator) -> tuple:
    """(qp, x, lambda, mu) of a "bound" item: joint j at its bound with mu_j = u_j / 2."""
    free = np.arange(J.shape[1]) != j
    JF, x0 = J[:, free], X0_SCALE * rng.standard_normal(J.shape[1] - 1)
    lam = -np.linalg.lstsq(JF @ JF.T, JF @ x0, rcond=None)[0]
    x = -J.T @ lam
    u = float(x[j])
    x[j] = 0.5 * u
    mu = np.zeros(x.size)
    mu[j] = u - x[j]  # eq. 9: mu = -x - J^T lambda
    eta = BOX_SLACK * float(max(np.max(np.abs(x[free])), abs(x[j])))
    lo, hi = np.full(x.size, -eta), np.full(x.size, eta)
    (hi if u > 0 else lo)[j] = x[j]
    return CoopQP((J,), J @ x, (lo,), (hi,)), x, lam, mu


def _certified(qp: CoopQP, x: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> tuple:
    """The exact reference's answer from the constructed one, where it certifies it."""
    sol = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper, lam[None, :])[0]
    return (sol.theta_dot, sol.lam, sol.mu) if sol.feasible else (x, lam, mu)


def conditioning_set(robot: str, count: int = 2, seed: int = 0) -> ProblemSet:
    """The conditioning set of a shipped robot: `count` random tasks per configuration of
    each family (see the module docstring), one arm (k = 1) each, no warm history."""
    arm, rng = load_robot(robot), np.random.default_rng(seed)
    families = [("free", None)] + ([(f"bound{BOUND_JOINT + 1}", BOUND_JOINT)]
                                   if arm.m > N else [])
    items: list[ProblemItem] = []
    for tag, drop in families:
        for q in configurations(arm, drop):
            J = arm.task_jacobian(q, N)
            for _ in range(count):
                qp, x, lam, mu = free_item(J, rng) if drop is None else bound_item(J, drop, rng)
                x, lam, mu = _certified(qp, x, lam, mu)
                name = f"conditioning-k1-m{m_label(arm.m)}-n{N}-{robot}-{tag}-{len(items):04d}"
                items.append(ProblemItem(name, qp, x, (q.copy(),), 0.0, lam, mu))
    meta = {"robot": robot, "count": count, "seed": seed, "sigmas": list(SIGMAS),
            "bound_joint": BOUND_JOINT, "ms": [arm.m]}
    return ProblemSet("conditioning", 0.0, items, meta)
