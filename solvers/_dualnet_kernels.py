"""Compiled (numba) loops of one module of the recurrent network (eq. 14).

Each kernel integrates, in network time tau = t / eps,

    d(lambda)/d(tau) = J g(-J^T lambda) - v_d          (eq. 14a)

in place on `lam`, writes the output theta_dot = g(-J^T lambda) (eq. 14b) into `theta` and
returns (iterations, status code, alpha); alpha <= 0 asks for `default_step`. A module stops as
converged when |r|_inf <= tol and |lambda^T r| <= gap_tol, r = J theta - v_d (the rule and
its derivation from the duality gap are in `solvers.dualnet`). Plain loops,
fastmath off, so the results match the numpy reference in `solvers.dualnet` to rounding.
Every check of the Farkas certificate of infeasibility costs about one step, so it runs
every `CERT_EVERY` steps only.

Warm start along a trajectory: `extrapolate` turns the previous period's state lambda_k and the
one before, lambda_{k-1}, into the start 2 lambda_k - lambda_{k-1} (the linear predictor of the
moving optimum: start error O(T_s^2) instead of O(T_s) on smooth parts of the path), guarded by
one extra field evaluation: the plain start lambda_k is kept unless the predicted one has the
smaller residual |r|_inf. `euler_extrapolated` is the guard and the Euler run in one call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

OPTIMAL, INFEASIBLE, MAX_ITER = 0, 1, 2
CERT_EVERY = 32
#: alpha = 2 / (L + max(mu, MU_FLOOR * L)): the optimal fixed Euler step for the linear part,
#: kept below 2/L (stable) when J J^T is singular or nearly so.
MU_FLOOR = 0.05
RK4_STEP = 2.5  # alpha * L for RK4; its stability interval on the negative axis ends at 2.785


@njit(cache=True, inline="always")
def _gram(J, a, b):
    """(J J^T)[a, b] by hand: numba's J @ J.T goes through BLAS, slow at this size."""
    acc = 0.0
    for j in range(J.shape[1]):
        acc += J[a, j] * J[b, j]
    return acc


@njit(cache=True)
def _eig_extremes(J):
    """(largest, smallest) eigenvalue of J J^T: closed form for n = 3 (Smith 1961), in
    registers (no array: the real-time path allocates nothing per call); eigvalsh otherwise."""
    n = J.shape[0]
    if n != 3:
        G = np.empty((n, n))
        for a in range(n):
            for b in range(a, n):
                G[a, b] = G[b, a] = _gram(J, a, b)
        w = np.linalg.eigvalsh(G)
        return w[-1], max(w[0], 0.0)
    g00, g11, g22 = _gram(J, 0, 0), _gram(J, 1, 1), _gram(J, 2, 2)
    g01, g02, g12 = _gram(J, 0, 1), _gram(J, 0, 2), _gram(J, 1, 2)
    p1 = g01 ** 2 + g02 ** 2 + g12 ** 2
    q = (g00 + g11 + g22) / 3.0
    p2 = (g00 - q) ** 2 + (g11 - q) ** 2 + (g22 - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q, q
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (g00 - q) / p, (g11 - q) / p, (g22 - q) / p
    b01, b02, b12 = g01 / p, g02 / p, g12 / p
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) \
        + b02 * (b01 * b12 - b11 * b02)
    r = min(max(det / 2.0, -1.0), 1.0)
    phi = math.acos(r) / 3.0
    hi = q + 2.0 * p * math.cos(phi)
    lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return hi, max(lo, 0.0)


@njit(cache=True)
def default_step(J, rk4):
    """alpha = h/eps from the spectrum of J J^T (|J|_2^2 = its largest eigenvalue)."""
    big, small = _eig_extremes(J)
    if big <= 0.0:
        return 1.0  # J = 0: any step; the certificate or the residual decides
    if rk4:
        return RK4_STEP / big
    return 2.0 / (big + max(small, MU_FLOOR * big))


#: The least-norm cold start is taken only where J J^T is at least this well conditioned (its
#: smallest over its largest eigenvalue); near a singular J its lambda would be huge.
LEAST_NORM_COND = 1e-8


@njit(cache=True)
def least_norm_start(J, v, lam):
    """Cold start lam = -(J J^T)^{-1} v_d: the dual of the least-norm output theta_dot = J^+ v_d,
    so the network's fixed point itself whenever no bound is active at the optimum (the start
    that DAQP and ProxQP take cold: the QP with its equalities alone). Where J J^T is singular
    or nearly (`LEAST_NORM_COND`) lam is left as it is. True when the start was taken."""
    n = J.shape[0]
    big, small = _eig_extremes(J)
    if not small > LEAST_NORM_COND * big:
        return False
    if n != 3:
        G = np.empty((n, n))
        for a in range(n):
            for b in range(a, n):
                G[a, b] = G[b, a] = _gram(J, a, b)
        lam[:] = -np.linalg.solve(G, np.ascontiguousarray(v))
        return True
    g00, g11, g22 = _gram(J, 0, 0), _gram(J, 1, 1), _gram(J, 2, 2)
    g01, g02, g12 = _gram(J, 0, 1), _gram(J, 0, 2), _gram(J, 1, 2)
    c00, c01, c02 = g11 * g22 - g12 * g12, g02 * g12 - g01 * g22, g01 * g12 - g02 * g11
    c11, c12, c22 = g00 * g22 - g02 * g02, g01 * g02 - g00 * g12, g00 * g11 - g01 * g01
    det = g00 * c00 + g01 * c01 + g02 * c02  # the adjugate of the symmetric Gram matrix
    lam[0] = -(c00 * v[0] + c01 * v[1] + c02 * v[2]) / det
    lam[1] = -(c01 * v[0] + c11 * v[1] + c12 * v[2]) / det
    lam[2] = -(c02 * v[0] + c12 * v[1] + c22 * v[2]) / det
    return True


@njit(cache=True, inline="always")
def _joint3(J, lo, hi, j, l0, l1, l2, theta):
    """theta_j = g_j(-J[:, j]^T lambda) for n = 3; returns it."""
    t = min(max(-(J[0, j] * l0 + J[1, j] * l1 + J[2, j] * l2), lo[j]), hi[j])
    theta[j] = t
    return t


@njit(cache=True)
def _field3_scalar(J, v, lo, hi, l0, l1, l2, theta):
    """`field` for n = 3 on a state in registers, one pass over the joints.

    One running sum per row, in joint order (the order differs from numpy's only by
    rounding): this plain loop is ~4x faster than the same sums split over even and odd
    joints (two partial sums per row, stride 2 and a tail), which numba's LLVM does not
    turn into tight code (measured at m = 7: 21 against 84 ns a call).
    """
    m = J.shape[1]
    a = b = c = 0.0
    for j in range(m):
        t = _joint3(J, lo, hi, j, l0, l1, l2, theta)
        a += J[0, j] * t
        b += J[1, j] * t
        c += J[2, j] * t
    return a - v[0], b - v[1], c - v[2]


@njit(cache=True)
def _euler3(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter):
    """`euler` for n = 3 with the state in registers (the common case: position control)."""
    l0, l1, l2 = lam[0], lam[1], lam[2]
    r0, r1, r2 = _field3_scalar(J, v, lo, hi, l0, l1, l2, theta)
    return _euler3_from(J, v, lo, hi, lam, theta, l0, l1, l2, r0, r1, r2, tol, gap_tol, alpha,
                        max_iter)


@njit(cache=True)
def _euler3_from(J, v, lo, hi, lam, theta, l0, l1, l2, r0, r1, r2, tol, gap_tol, alpha,
                 max_iter):
    """The loop of `_euler3` from the state (l0, l1, l2) whose residual r and output theta
    are already computed; writes the final state into lam."""
    it, code = 0, MAX_ITER
    while True:
        if max(abs(r0), abs(r1), abs(r2)) <= tol and \
                abs(l0 * r0 + l1 * r1 + l2 * r2) <= gap_tol:
            code = OPTIMAL
            break
        if it % CERT_EVERY == CERT_EVERY - 1 and _certifies3(J, v, lo, hi, r0, r1, r2):
            code = INFEASIBLE
            break
        if it >= max_iter:
            break
        l0 += alpha * r0
        l1 += alpha * r1
        l2 += alpha * r2
        it += 1
        r0, r1, r2 = _field3_scalar(J, v, lo, hi, l0, l1, l2, theta)
    lam[0], lam[1], lam[2] = l0, l1, l2
    return it, code, alpha


@njit(cache=True)
def field(J, v, lo, hi, lam, theta, r):
    """theta = g(-J^T lam) (eqs. 8, 14b), r = J theta - v (eq. 14a); returns |r|_inf."""
    n, m = J.shape
    if n == 3:
        r[0], r[1], r[2] = _field3_scalar(J, v, lo, hi, lam[0], lam[1], lam[2], theta)
        return max(abs(r[0]), abs(r[1]), abs(r[2]))
    for j in range(m):
        s = 0.0
        for i in range(n):
            s -= J[i, j] * lam[i]
        theta[j] = min(max(s, lo[j]), hi[j])
    worst = 0.0
    for i in range(n):
        s = -v[i]
        for j in range(m):
            s += J[i, j] * theta[j]
        r[i] = s
        worst = max(worst, abs(s))
    return worst


@njit(cache=True)
def certifies_infeasible(J, v, lo, hi, r):
    """Farkas: min over the box of r^T J theta > r^T v proves J theta = v has no solution."""
    n, m = J.shape
    low, scale = 0.0, 0.0
    for j in range(m):
        c = 0.0
        for i in range(n):
            c += J[i, j] * r[i]
        low += min(c * lo[j], c * hi[j])
        scale += abs(c) * max(abs(lo[j]), abs(hi[j]))
    rv = 0.0
    for i in range(n):
        rv += r[i] * v[i]
    scale += abs(rv)
    return low - rv > 1e-10 * scale + 1e-300


@njit(cache=True)
def _certifies3(J, v, lo, hi, r0, r1, r2):
    """`certifies_infeasible` for n = 3 on a residual in registers."""
    low, scale = 0.0, 0.0
    for j in range(J.shape[1]):
        c = J[0, j] * r0 + J[1, j] * r1 + J[2, j] * r2
        low += min(c * lo[j], c * hi[j])
        scale += abs(c) * max(abs(lo[j]), abs(hi[j]))
    rv = r0 * v[0] + r1 * v[1] + r2 * v[2]
    scale += abs(rv)
    return low - rv > 1e-10 * scale + 1e-300


@njit(cache=True)
def _gap(lam, r):
    """lambda^T r, summed in order (as numpy's pairwise sum does for n < 8)."""
    acc = 0.0
    for i in range(lam.shape[0]):
        acc += lam[i] * r[i]
    return acc


@njit(cache=True)
def _stop(J, v, lo, hi, worst, r, lam, it, tol, gap_tol, max_iter):
    """The status to stop with after step `it` (residual |r|_inf = worst), or -1: go on."""
    if worst <= tol and abs(_gap(lam, r)) <= gap_tol:
        return OPTIMAL
    if it % CERT_EVERY == CERT_EVERY - 1 and certifies_infeasible(J, v, lo, hi, r):
        return INFEASIBLE
    if it >= max_iter:
        return MAX_ITER
    return -1


@njit(cache=True)
def euler(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter):
    """Forward Euler, the discrete-time network: lam += alpha (J g(-J^T lam) - v)."""
    n = J.shape[0]
    if alpha <= 0.0:
        alpha = default_step(J, False)
    if n == 3:
        return _euler3(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter)
    r = np.empty(n)
    it = 0
    while True:
        code = _stop(J, v, lo, hi, field(J, v, lo, hi, lam, theta, r), r, lam, it, tol,
                     gap_tol, max_iter)
        if code >= 0:
            return it, code, alpha
        for i in range(n):
            lam[i] += alpha * r[i]
        it += 1


@njit(cache=True)
def rk4(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter):
    """Classical RK4 on d(lam)/d(tau) = J g(-J^T lam) - v with step alpha = h/eps."""
    n = J.shape[0]
    k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    tmp = np.empty(n)
    if alpha <= 0.0:
        alpha = default_step(J, True)
    it = 0
    while True:
        code = _stop(J, v, lo, hi, field(J, v, lo, hi, lam, theta, k1), k1, lam, it, tol,
                     gap_tol, max_iter)
        if code >= 0:
            return it, code, alpha
        for i in range(n):
            tmp[i] = lam[i] + 0.5 * alpha * k1[i]
        field(J, v, lo, hi, tmp, theta, k2)
        for i in range(n):
            tmp[i] = lam[i] + 0.5 * alpha * k2[i]
        field(J, v, lo, hi, tmp, theta, k3)
        for i in range(n):
            tmp[i] = lam[i] + alpha * k3[i]
        field(J, v, lo, hi, tmp, theta, k4)
        for i in range(n):
            lam[i] += alpha / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        it += 1


@njit(cache=True)
def extrapolate(J, v, lo, hi, lam, lam_prev, theta):
    """Warm start: lam <- 2 lam - lam_prev if its |r|_inf is smaller, lam_prev <- old lam.

    In place; theta is scratch. Returns True when the predicted start was taken.
    """
    n = J.shape[0]
    r = np.empty(n)
    plain = field(J, v, lo, hi, lam, theta, r)
    guess = np.empty(n)
    for i in range(n):
        guess[i] = 2.0 * lam[i] - lam_prev[i]
    taken = field(J, v, lo, hi, guess, theta, r) < plain
    for i in range(n):
        lam_prev[i] = lam[i]
        if taken:
            lam[i] = guess[i]
    return taken


@njit(cache=True)
def euler_extrapolated(J, v, lo, hi, lam, lam_prev, theta, tol, gap_tol, alpha, max_iter):
    """`extrapolate` then `euler` in one call (the real-time fast path): same arguments as
    `euler` plus lam_prev, the state of the period before, which becomes lam's entry value."""
    if J.shape[0] == 3:
        return _euler3_extrapolated(J, v, lo, hi, lam, lam_prev, theta, tol, gap_tol, alpha,
                                    max_iter)
    extrapolate(J, v, lo, hi, lam, lam_prev, theta)
    return euler(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter)


@njit(cache=True)
def _euler3_extrapolated(J, v, lo, hi, lam, lam_prev, theta, tol, gap_tol, alpha, max_iter):
    """`euler_extrapolated` for n = 3 in registers; the taken start's residual, computed by the
    guard, is the loop's first (one field evaluation less than guard + `_euler3`)."""
    if alpha <= 0.0:
        alpha = default_step(J, False)
    l0, l1, l2 = lam[0], lam[1], lam[2]
    lam_prev[0], g0 = l0, 2.0 * l0 - lam_prev[0]
    lam_prev[1], g1 = l1, 2.0 * l1 - lam_prev[1]
    lam_prev[2], g2 = l2, 2.0 * l2 - lam_prev[2]
    r0, r1, r2 = _field3_scalar(J, v, lo, hi, l0, l1, l2, theta)
    s0, s1, s2 = _field3_scalar(J, v, lo, hi, g0, g1, g2, theta)  # theta: the prediction's
    if max(abs(s0), abs(s1), abs(s2)) < max(abs(r0), abs(r1), abs(r2)):
        return _euler3_from(J, v, lo, hi, lam, theta, g0, g1, g2, s0, s1, s2, tol, gap_tol,
                            alpha, max_iter)
    return _euler3(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter)  # the plain start


@njit(cache=True)
def euler_packed(P, S, tol, gap_tol, max_iter, predict):
    """`euler_extrapolated` (predict True) or `euler` on two packed buffers, for real-time loops.

    numba's dispatch costs ~45 ns per array argument, more than an Euler step at n = 3, so a
    controller that keeps its period's data in two preallocated buffers saves ~0.2 us a call:
    P (n + 3, m): rows 0..n-1 J, row n the lower bounds, row n+1 the upper bounds, row n+2
    v_d in its first n entries (m >= n); S (2n + m,): lambda, lambda_{k-1}, theta_dot, in place
    (predict False leaves lambda_{k-1} alone).
    Same arithmetic as the unpacked kernels, so the same results. Returns (iterations, code).
    """
    n, m = P.shape[0] - 3, P.shape[1]
    J, lo, hi, v = P[:n], P[n], P[n + 1], P[n + 2, :n]
    lam, prev, theta = S[:n], S[n:2 * n], S[2 * n:2 * n + m]
    if predict:
        its, code, _ = euler_extrapolated(J, v, lo, hi, lam, prev, theta, tol, gap_tol, 0.0,
                                          max_iter)
    else:
        its, code, _ = euler(J, v, lo, hi, lam, theta, tol, gap_tol, 0.0, max_iter)
    return its, code
