"""The team of the network family in one compiled call, on the team workspace of eq. (14).

The layout is `solvers._team_kernels`' (header, lambda, x, mu, per-module iterations, codes,
wall times and network times, then the scratch), with the family's `NPAR` parameter slots
after its end (`family_workspace`). Module i starts from its slice of lambda (and, for the
primal-dual methods, of x and mu), runs its method of `solvers._family_kernels` on J_i, v_i and
its bounds only, and writes its answer back in place; latency and the time limit are measured
and applied as in `solvers._team_kernels.team` (the modules one after another, on one thread).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from solvers import _team_kernels as team
from solvers._dualnet_kernels import extrapolate, field
from solvers._family_kernels import ACCEL, LVI, METHOD, NEWTON, NPAR, accel, lvi, newton, sdnn
from solvers._team_kernels import (
    GAP_TOL,
    LIMIT,
    MAX_ITER_SLOT,
    MEASURE,
    PREDICT,
    SOLVE_TIME,
    STEP,
    TOL,
    layout,
    now,
    summarise,
)


@njit(cache=True)
def _run(method, J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts):
    if method == ACCEL:
        return accel(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts)
    if method == NEWTON:
        return newton(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts)
    if method == LVI:
        return lvi(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts)
    return sdnn(J, v, lo, hi, lam, x, mu, tol, gap_tol, step, max_iter, P, deadline, ts)


@njit(cache=True)
def _module(i, J, lo, hi, V, B, W, deadline, at, P):
    """Module i from its start in B (lambda; x and mu for the primal-dual methods), its
    answer and counters written back into B."""
    k, n, width = J.shape
    m, off = W[i, 0], W[i, 1]
    y0, x0, z0, its0, codes0, _, teps0, _, prev0, theta0, _ = at
    method = int(P[METHOD])
    lam = B[y0 + i * n:y0 + (i + 1) * n]
    x = B[theta0 + i * width:theta0 + (i + 1) * width]
    mu = np.zeros(width)
    x[:] = 0.0
    for j in range(m):
        x[j] = B[x0 + off + j]
        mu[j] = B[z0 + off + j]
    Ji, vi, loi, hii = J[i], V[i], lo[i], hi[i]
    dual = method == ACCEL or method == NEWTON
    if dual and B[PREDICT] != 0.0:
        extrapolate(Ji, vi, loi, hii, lam, B[prev0 + i * n:prev0 + (i + 1) * n], x)
    done, code, teps = _run(method, Ji, vi, loi, hii, lam, x, mu, B[TOL], B[GAP_TOL], B[STEP],
                            int(B[MAX_ITER_SLOT]), P, deadline, W[i, 2:4])
    if dual:
        field(Ji, vi, loi, hii, lam, x, np.empty(n))  # x = g(-J^T lambda) (eq. 14b)
    for j in range(m):
        B[x0 + off + j] = x[j]
        if dual:  # mu = s - g(s) (eq. 9)
            s = 0.0
            for a in range(n):
                s -= Ji[a, j] * lam[a]
            B[z0 + off + j] = s - x[j]
        else:
            B[z0 + off + j] = mu[j]
    B[its0 + i] = done
    B[codes0 + i] = code
    B[teps0 + i] = teps


@njit(cache=True)
def family_team(J, lo, hi, V, B, W):
    """All k modules one after another, in place on B, W (the team call of `team.team`)."""
    k, n, width = J.shape
    at = layout(k, n, W[k - 1, 0] + W[k - 1, 1], width)
    P = B[at[10]:at[10] + NPAR]
    ts = W[0, 2:4]
    start = now(ts)
    deadline = start + B[LIMIT] if B[LIMIT] > 0.0 else math.inf
    measure = B[MEASURE] != 0.0
    t = start
    for i in range(k):
        _module(i, J, lo, hi, V, B, W, deadline, at, P)
        if measure:
            end = now(ts)
            B[at[5] + i] = end - t
            t = end
        else:
            B[at[5] + i] = math.nan
    summarise(B, k, at)
    B[SOLVE_TIME] = now(ts) - start


def family_workspace(ms: tuple[int, ...], n: int) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(B, W, offsets): the team workspace (`team.workspace`) with NPAR parameter slots after
    its end."""
    B, W, at = team.workspace(ms, n)
    return np.concatenate([B, np.zeros(NPAR)]), W, at
