"""What a problem is: how far it is from infeasible, and how well conditioned its free block is.

QP (5) separates by arm. For arm i with box [lo_i, hi_i], the least box scale

    a_i = min { c >= 0 : J_i x = v_i, c lo_i <= x <= c hi_i for some x }

is one LP (exact to HiGHS's tolerance); the QP is feasible at scale c iff c >= max_i a_i. The
feasibility margin of the QP at its own box (c = 1) is

    margin = 1 - max_i a_i,

the relative shrink of every box that leaves it infeasible: 0.01 means the box can shrink by
1%; a negative margin means the QP is infeasible (-inf: no scale helps, v_i leaves the range
of J_i). The network's convergence (eq. 14) on the piece of the dual it ends on is governed by
the free-joint block J_F J_F^T of each arm at x* (F: the joints strictly inside their bounds,
eq. 10's D): kappa_free is the largest condition number over the arms, (s_max / s_min)^2 of
J_F from its singular values (inf when J_F has fewer columns than rows or loses rank).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from solvers.problem import CoopQP

#: A joint counts as at its bound when within this (rad/s) of it (bench.problems.generator).
ACTIVE_TOL = 1e-9


def feasible_scale(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The least c with J x = v, c lo <= x <= c hi for some x (one arm, eq. 5); inf if none."""
    n, m = J.shape
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    eye = np.eye(m)
    a_ub = np.block([[eye, -hi[:, None]], [-eye, lo[:, None]]])  # x - c hi <= 0, c lo - x <= 0
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2 * m), A_eq=np.hstack([J, np.zeros((n, 1))]),
                  b_eq=v, bounds=[(None, None)] * m + [(0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else np.inf


def least_scale(qp: CoopQP) -> float:
    """max_i a_i: the least box scale at which every arm's task is feasible."""
    return max(feasible_scale(J, v, lo, hi) for J, v, lo, hi in
               zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))


def feasibility_margin(qp: CoopQP) -> float:
    """1 - max_i a_i (see the module docstring): > 0 feasible, < 0 infeasible."""
    return 1.0 - least_scale(qp)


def free_kappa(J: np.ndarray, free: np.ndarray) -> float:
    """(s_max / s_min)^2 of J[:, free]: the condition number of J_F J_F^T (inf if singular)."""
    n = J.shape[0]
    if int(np.sum(free)) < n:
        return np.inf
    s = np.linalg.svd(J[:, free], compute_uv=False)
    return float((s[0] / s[n - 1]) ** 2) if s[n - 1] > 0 else np.inf


def kappa_free(qp: CoopQP, x: np.ndarray | None) -> float:
    """The largest kappa(J_F J_F^T) over the arms at the exact answer x (NaN without one)."""
    if x is None:
        return np.nan
    at_bound = (x <= qp.lb + ACTIVE_TOL) | (x >= qp.ub - ACTIVE_TOL)
    return max(free_kappa(J, ~at_bound[s]) for J, s in zip(qp.jacobians, qp.slices, strict=True))
