"""The readable numpy twins of the network's compiled module kernels
(`solvers._dualnet_kernels`): one module of eq. (14) in plain numpy, the same arithmetic and
stopping rule (see `solvers.dualnet`), used by the numpy and ODE networks and by the tests
that hold the compiled kernels to them.
"""

from __future__ import annotations

import numpy as np

from solvers import _dualnet_kernels as kernels
from solvers.problem import g


def module_field(J: np.ndarray, v_d: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta_dot, F): output g(-J^T lambda) (eq. 14b) and the state's rate J theta_dot - v_d."""
    theta = g(-(J.T @ lam), lower, upper)
    return theta, J @ theta - v_d


def default_step(J: np.ndarray, integrator: str = "euler") -> float:
    """alpha = h/eps from the spectrum of J J^T, whose top eigenvalue is |J|_2^2.

    Euler: 2 / (L + max(mu, 0.05 L)) with L, mu the extreme eigenvalues: the optimal fixed step
    of the linear part, always < 2/L (stable, also when bounds freeze joints). RK4: 2.5 / L.
    """
    return float(kernels.default_step(np.ascontiguousarray(J, dtype=float), integrator == "rk4"))


def _certifies_infeasible(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          r: np.ndarray) -> bool:
    """Farkas: min over the box of r^T J theta > r^T v_d proves J theta = v_d unreachable."""
    c = J.T @ r
    low = float(np.sum(np.minimum(c * lo, c * hi)))
    rv = float(r @ v)
    scale = float(np.sum(np.abs(c) * np.maximum(np.abs(lo), np.abs(hi)))) + abs(rv)
    return low - rv > 1e-10 * scale + 1e-300


def _box_multipliers(J: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     lam: np.ndarray) -> np.ndarray:
    """mu = -g(-J^T lambda) - J^T lambda (eq. 9), as s - g(s): exactly 0 on free joints."""
    s = -(J.T @ lam)
    return s - g(s, lo, hi)


def extrapolate_numpy(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      lam: np.ndarray, lam_prev: np.ndarray) -> bool:
    """Readable twin of `kernels.extrapolate`: lam <- 2 lam - lam_prev unless that start has
    the larger residual |r|_inf (the guard); lam_prev <- the entry lam. True: prediction taken."""
    guess = 2.0 * lam - lam_prev
    taken = np.max(np.abs(module_field(J, v, lo, hi, guess)[1])) < \
        np.max(np.abs(module_field(J, v, lo, hi, lam)[1]))
    lam_prev[:] = lam
    if taken:
        lam[:] = guess
    return bool(taken)


def least_norm_numpy(J: np.ndarray, v: np.ndarray, lam: np.ndarray) -> bool:
    """Readable twin of `kernels.least_norm_start`: lam <- -(J J^T)^{-1} v_d, the dual of the
    least-norm output J^+ v_d, unless J J^T is (nearly) singular. True: the start was taken."""
    G = J @ J.T
    w = np.linalg.eigvalsh(G)
    if not max(w[0], 0.0) > kernels.LEAST_NORM_COND * w[-1]:
        return False
    lam[:] = -np.linalg.solve(G, v)
    return True


def euler_numpy(J: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: np.ndarray,
                theta: np.ndarray, tol: float, gap_tol: float, alpha: float,
                max_iter: int) -> tuple[int, int, float]:
    """Readable twin of `kernels.euler` (same signature and stopping rule, in place on lam)."""
    if alpha <= 0.0:
        alpha = default_step(J, "euler")
    it = 0
    while True:
        theta[:], r = module_field(J, v, lo, hi, lam)
        if np.max(np.abs(r)) <= tol and abs(float(np.sum(lam * r))) <= gap_tol:
            return it, kernels.OPTIMAL, alpha
        if it % kernels.CERT_EVERY == kernels.CERT_EVERY - 1 and \
                _certifies_infeasible(J, v, lo, hi, r):
            return it, kernels.INFEASIBLE, alpha
        if it >= max_iter:
            return it, kernels.MAX_ITER, alpha
        lam += alpha * r  # the discrete-time network: lambda(t + h) = lambda + (h/eps) F
        it += 1
