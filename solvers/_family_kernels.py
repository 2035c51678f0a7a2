"""Compiled (numba) modules of the network family beside eq. (14): one arm's loop each.

Every method runs one module on its arm's own J_i, bounds and v_i (Remark 2); the team call is
`solvers._family_team`, its parameters `P` (`NPAR` slots) after the team workspace. Each
method(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts) works in place
and returns (iterations, code, network time in units of eps): `accel` (Nesterov momentum on
the dual of eq. 12, gradient restart, gain (J J^T)^-1 or its Jacobi form, step 1), `newton`
(semismooth Newton on that dual, Armijo line search), `lvi` (Zhang's LVI-based primal-dual
network on y = [x; u], u = -lambda, full or simplified), `sdnn` (Liu and Wang's simplified
dual network on u = -mu). Each stops on the preset's test of its module (`_kkt`; for a dual
output x = g(-J^T lambda) it is the rule of `solvers.dualnet`), on a Farkas certificate
(tried on lambda and on a residual or step direction), on its cap, or, under a time limit,
at the first look at the clock (every CHUNK steps) past the deadline.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from solvers._dualnet_kernels import certifies_infeasible, field
from solvers._team_kernels import (
    CERT_EVERY,
    CHUNK,
    INFEASIBLE,
    MAX_ITER,
    OPTIMAL,
    TIME_LIMIT,
    now,
)

ACCEL, NEWTON, LVI, SDNN = range(4)
#: parameter slots after the team workspace's end
METHOD, JACOBI, MOMENTUM, RESTART, RELAX, SIMPLE = range(6)
NPAR = 8
_ARMIJO = 1e-4
SIMPLE_STEP = 0.95  #: the simplified LVI network's default h gamma, times 1 / max(|J|_2^2, 1)


@njit(cache=True)
def gram(J, shift):
    """J J^T + shift I (n x n) and the trace of J J^T."""
    n, m = J.shape
    G = np.empty((n, n))
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for j in range(m):
                acc += J[a, j] * J[b, j]
            G[a, b] = acc
            G[b, a] = acc
    tr = 0.0
    for a in range(n):
        tr += G[a, a]
        G[a, a] += shift
    return G, tr


@njit(cache=True)
def chol_solve(G, b, out):
    """out = G^-1 b for a symmetric positive definite G (Cholesky, in a local copy)."""
    n = G.shape[0]
    L = np.zeros((n, n))
    for a in range(n):
        for c in range(a + 1):
            s = G[a, c]
            for e in range(c):
                s -= L[a, e] * L[c, e]
            if a == c:
                L[a, a] = math.sqrt(max(s, 1e-300))
            else:
                L[a, c] = s / L[c, c]
    for a in range(n):
        s = b[a]
        for e in range(a):
            s -= L[a, e] * out[e]
        out[a] = s / L[a, a]
    for a in range(n - 1, -1, -1):
        s = out[a]
        for e in range(a + 1, n):
            s -= L[e, a] * out[e]
        out[a] = s / L[a, a]


@njit(cache=True)
def gain(J, jacobi):
    """The gain K: (J J^T)^-1 (regularised by 1e-12 of its trace), or the Jacobi form
    D^-1 / rho with D = diag(J J^T) and rho >= lambda_max(D^-1/2 J J^T D^-1/2) by Gershgorin
    (no inversion of a matrix); either way K^-1 >= J_F J_F^T, so step 1 is stable."""
    n = J.shape[0]
    G = regular_gram(J)
    K = np.zeros((n, n))
    if jacobi:
        rho = 0.0
        for a in range(n):
            row = 0.0
            for b in range(n):
                row += abs(G[a, b]) / math.sqrt(G[a, a] * G[b, b])
            rho = max(rho, row)
        for a in range(n):
            K[a, a] = 1.0 / (rho * G[a, a])
        return K
    e, col = np.zeros(n), np.empty(n)
    for a in range(n):
        e[:] = 0.0
        e[a] = 1.0
        chol_solve(G, e, col)
        K[:, a] = col
    return K


@njit(cache=True)
def regular_gram(J):
    """J J^T + (1e-12 tr(J J^T) + 1e-300) I: positive definite, also for a singular J."""
    G, tr = gram(J, 0.0)
    for a in range(J.shape[0]):
        G[a, a] += 1e-12 * tr + 1e-300
    return G


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def _late(it, deadline, ts):
    """Past the deadline, looked at every CHUNK steps only."""
    return deadline < math.inf and it % CHUNK == CHUNK - 1 and now(ts) > deadline


@njit(cache=True)
def _farkas(J, v, lo, hi, lam, d, it, every):
    """A Farkas certificate on lam or on d (both tried), every `every` steps."""
    if it % every != every - 1:
        return False
    return certifies_infeasible(J, v, lo, hi, d) or certifies_infeasible(J, v, lo, hi, lam)


@njit(cache=True)
def accel(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts):
    """Nesterov's momentum on the dual, gain K (`gain`), restart when r^T (lam+ - lam) < 0."""
    n = J.shape[0]
    K = gain(J, P[JACOBI] != 0.0)
    beta_fixed, restart = P[MOMENTUM], P[RESTART] != 0.0
    y, z, r, d = lam.copy(), lam.copy(), np.empty(n), np.empty(n)
    t, it, code = 1.0, 0, MAX_ITER
    while True:
        worst = field(J, v, lo, hi, y, x, r)
        if worst <= tol and abs(_dot(y, r)) <= gap_tol:
            code = OPTIMAL
            break
        for a in range(n):
            d[a] = step * _dot(K[a], r)
        code = INFEASIBLE if _farkas(J, v, lo, hi, r, d, it, CERT_EVERY) else \
            _cap(it, max_iter, deadline, ts)
        if code >= 0:
            break
        turn = 0.0
        for a in range(n):
            turn += r[a] * (y[a] + d[a] - z[a])
        if restart and turn < 0.0:
            t = 1.0
            for a in range(n):
                z[a] = y[a] + d[a]
                y[a] = z[a]
        else:
            t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            b = beta_fixed if beta_fixed >= 0.0 else (t - 1.0) / t_next
            for a in range(n):
                new = y[a] + d[a]
                y[a] = new + b * (new - z[a])
                z[a] = new
            t = t_next
        it += 1
    lam[:] = y
    return it, code, it * step


@njit(cache=True)
def _dual_value(J, v, lo, hi, lam, x, r):
    """q(lam) = min over the box of 1/2 |x|^2 + lam^T (J x - v) (the dual of eq. 5), with
    x = g(-J^T lam) and r = J x - v written; returns (q, |r|_inf)."""
    worst = field(J, v, lo, hi, lam, x, r)
    return 0.5 * _dot(x, x) + _dot(lam, r), worst


@njit(cache=True)
def newton(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts):
    """Semismooth Newton: (J_F J_F^T + delta I) d = r on the free joints F, delta =
    |r| min(1, |r|) (+1e-14 of the trace), Armijo backtracking on q."""
    n, m = J.shape
    r, d, trial, r_trial = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    x_trial = np.empty(m)
    q, worst = _dual_value(J, v, lo, hi, lam, x, r)
    it, code = 0, MAX_ITER
    while True:
        if worst <= tol and abs(_dot(lam, r)) <= gap_tol:
            code = OPTIMAL
            break
        code = _cap(it, max_iter, deadline, ts)
        if code >= 0:
            break
        H, tr = gram(J, 0.0)
        for j in range(m):
            if x[j] <= lo[j] or x[j] >= hi[j]:  # at a bound: not in F
                for a in range(n):
                    for b in range(n):
                        H[a, b] -= J[a, j] * J[b, j]
        rn = math.sqrt(_dot(r, r))
        for a in range(n):
            H[a, a] += rn * min(1.0, rn) + 1e-14 * tr + 1e-300
        chol_solve(H, r, d)
        if _farkas(J, v, lo, hi, r, d, 0, 1):
            code = INFEASIBLE
            break
        slope, t = _dot(r, d), 1.0
        for _ in range(60):
            for a in range(n):
                trial[a] = lam[a] + t * d[a]
            q_trial, w_trial = _dual_value(J, v, lo, hi, trial, x_trial, r_trial)
            if q_trial >= q + _ARMIJO * t * slope or w_trial <= tol:
                break
            t *= 0.5
        lam[:] = trial
        x[:] = x_trial
        r[:] = r_trial
        q, worst = q_trial, w_trial
        it += 1
    return it, code, float(it)


@njit(cache=True)
def _kkt(J, v, lo, hi, x, lam, mu, tol, gap_tol):
    """The preset's test on one module's (x, lambda, mu): primal (equality and box), dual
    residual x + J^T lambda + mu, and the module's share of the duality gap."""
    n, m = J.shape
    gap = 0.0
    for a in range(n):
        s = -v[a]
        for j in range(m):
            s += J[a, j] * x[j]
        if abs(s) > tol:
            return False
        gap += v[a] * lam[a]
    for j in range(m):
        if x[j] < lo[j] - tol or x[j] > hi[j] + tol:
            return False
        s = x[j] + mu[j]
        for a in range(n):
            s += J[a, j] * lam[a]
        if abs(s) > tol:
            return False
        gap += x[j] * x[j] + (lo[j] * mu[j] if mu[j] < 0.0 else hi[j] * mu[j])
    return abs(gap) <= gap_tol


@njit(cache=True)
def _halt(J, v, lo, hi, lam, scratch, r, it, max_iter, deadline, ts):
    """A primal-dual module's stop short of the optimum: INFEASIBLE (a Farkas certificate on
    lam or on J g(-J^T lam) - v, tried every CERT_EVERY steps), MAX_ITER, TIME_LIMIT; or -1."""
    if it % CERT_EVERY == CERT_EVERY - 1:
        field(J, v, lo, hi, lam, scratch, r)
        if _farkas(J, v, lo, hi, lam, r, 0, 1):
            return INFEASIBLE
    return _cap(it, max_iter, deadline, ts)


@njit(cache=True)
def _cap(it, max_iter, deadline, ts):
    """MAX_ITER at the cap, TIME_LIMIT past the deadline (looked at every CHUNK steps), or -1."""
    if it >= max_iter:
        return MAX_ITER
    return TIME_LIMIT if _late(it, deadline, ts) else -1

@njit(cache=True)
def lvi(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts):
    """dy/dt = gamma (I + H^T) e (or gamma e, simplified), e = P_Omega(y - (H y + p)) - y,
    y = [x; u], by Euler with h gamma = `step`, or (full form, step 0) He's projection-
    contraction step relax |e|^2 / |(I + H^T) e|^2."""
    n, m = J.shape
    simple, relax = P[SIMPLE] != 0.0, P[RELAX]
    u = -lam
    ex, eu, dx, du, r = np.empty(m), np.empty(n), np.empty(m), np.empty(n), np.empty(n)
    scratch = np.empty(m)
    if simple and step <= 0.0:  # Euler's stability on the interior: h < min(2, 1 / L)
        G, _ = gram(J, 0.0)
        step = SIMPLE_STEP / max(np.linalg.eigvalsh(G)[-1], 1.0)
    it, code, teps = 0, MAX_ITER, 0.0
    while True:
        for j in range(m):
            s = 0.0
            for a in range(n):
                s += J[a, j] * u[a]
            px = min(max(s, lo[j]), hi[j])
            ex[j] = px - x[j]
            mu[j] = s - px
            scratch[j] = min(max(x[j], lo[j]), hi[j])  # the output: the state in the box
        for a in range(n):
            s = v[a]
            for j in range(m):
                s -= J[a, j] * x[j]
            eu[a] = s
            lam[a] = -u[a]
        # and its dual output g(-J^T lambda) must meet the rule of eq. (14)'s network too
        if _kkt(J, v, lo, hi, scratch, lam, mu, tol, gap_tol) and \
                field(J, v, lo, hi, lam, dx, r) <= tol and abs(_dot(lam, r)) <= gap_tol:
            code = OPTIMAL
            break
        code = _halt(J, v, lo, hi, lam, dx, r, it, max_iter, deadline, ts)
        if code >= 0:
            break
        if simple:
            dx[:] = ex
            du[:] = eu
        else:  # (I + H^T) e with H^T = [[I, J^T], [-J, 0]]
            for j in range(m):
                s = 2.0 * ex[j]
                for a in range(n):
                    s += J[a, j] * eu[a]
                dx[j] = s
            for a in range(n):
                s = eu[a]
                for j in range(m):
                    s -= J[a, j] * ex[j]
                du[a] = s
        h = step
        if h <= 0.0:
            h = relax * (_dot(ex, ex) + _dot(eu, eu)) / max(_dot(dx, dx) + _dot(du, du), 1e-300)
        for j in range(m):
            x[j] += h * dx[j]
        for a in range(n):
            u[a] += h * du[a]
        teps += h
        it += 1
    for j in range(m):
        x[j] = min(max(x[j], lo[j]), hi[j])
    return it, code, teps


@njit(cache=True)
def sdnn(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts):
    """eps du/dt = -x + g(x - u), x = (I - J^T K J) u + J^T K v, K = (J J^T)^-1, u = -mu;
    lambda = K J (u - x). Euler with alpha = h / eps = `step`."""
    n, m = J.shape
    G = regular_gram(J)
    u = -mu
    w, c, kv, scratch, r = np.empty(n), np.empty(n), np.empty(n), np.empty(m), np.empty(n)
    chol_solve(G, v, kv)
    it, code = 0, MAX_ITER
    while True:
        for a in range(n):
            s = 0.0
            for j in range(m):
                s += J[a, j] * u[j]
            w[a] = s
        chol_solve(G, w, c)
        for j in range(m):
            s = u[j]
            for a in range(n):
                s += J[a, j] * (kv[a] - c[a])
            x[j] = s
        for a in range(n):  # w <- J (u - x)
            s = 0.0
            for j in range(m):
                s += J[a, j] * (u[j] - x[j])
            w[a] = s
        chol_solve(G, w, lam)
        for j in range(m):
            mu[j] = -u[j]
        if _kkt(J, v, lo, hi, x, lam, mu, tol, gap_tol):
            code = OPTIMAL
            break
        code = _halt(J, v, lo, hi, lam, scratch, r, it, max_iter, deadline, ts)
        if code >= 0:
            break
        for j in range(m):
            u[j] += step * (min(max(x[j] - u[j], lo[j]), hi[j]) - x[j])
        it += 1
    return it, code, it * step
