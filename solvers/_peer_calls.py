"""The thin controller API's compiled calls for the native peers (`solvers.team_peers`): a
team's buffers (`solvers._team_calls`) written into a library's own QP data, only where they
changed: DAQP's and ProxQP's dense A and bounds, OSQP's and Clarabel's sparse Ax and rhs.

The library's data lies after the team's input buffers in the peer's one float64 store
(`dense_at`, `sparse_at`), so that a call unboxes that store and W. Faults come back as
`solvers._team_calls` returns them (8 i + kind, negated).
"""

from __future__ import annotations

from numba import njit

from solvers._team_calls import arms, load_arms
from solvers._team_kernels import check_inputs


@njit(cache=True)
def dense_blocks(J, lo, hi, V, W, A, bu, bl):
    """The team's buffers into a dense QP's data (A = blockdiag J_i (k n, N), bounds, then
    v_i as equality bounds), writing only what differs: bit 1 set when A changed, bit 2 when
    a bound did."""
    k, n, _ = J.shape
    N = W[k - 1, 0] + W[k - 1, 1]
    changed = 0
    for i in range(k):
        m, off = W[i, 0], W[i, 1]
        for r in range(n):
            for j in range(m):
                if A[i * n + r, off + j] != J[i, r, j]:
                    A[i * n + r, off + j] = J[i, r, j]
                    changed |= 1
            row = N + i * n + r
            if bu[row] != V[i, r] or bl[row] != V[i, r]:
                bu[row] = bl[row] = V[i, r]
                changed |= 2
        for j in range(m):
            if bu[off + j] != hi[i, j] or bl[off + j] != lo[i, j]:
                bu[off + j], bl[off + j] = hi[i, j], lo[i, j]
                changed |= 2
    return changed


@njit(cache=True)
def dense_at(start, kn, N):
    """Offsets of a dense QP's data from `start` in one float64 array: A (k n, N), then bu
    and bl (N + k n each); and their end."""
    bu = start + kn * N
    bl = bu + N + kn
    return start, bu, bl, bl + N + kn


@njit(cache=True)
def _dense_parts(S, W, n, width):
    """The team's buffers (from 0) and the dense QP's data after them, views of one store S."""
    k = W.shape[0]
    kn, N = k * n, W[k - 1, 0] + W[k - 1, 1]
    J, lo, hi, V, end = arms(S, W, n, width, 0)
    a0, bu0, bl0, stop = dense_at(end, kn, N)
    return J, lo, hi, V, S[a0:bu0].reshape((kn, N)), S[bu0:bl0], S[bl0:stop]


@njit(cache=True)
def dense_given(Js, v, los, his, S, W, n, width):
    """`load_arms` then `dense_blocks` on a dense team's store S: the changed bits, or
    -fault."""
    J, lo, hi, V, A, bu, bl = _dense_parts(S, W, n, width)
    fault = load_arms(Js, v, los, his, J, lo, hi, V, W)
    if fault != 0:
        return -fault
    return dense_blocks(J, lo, hi, V, W, A, bu, bl)


@njit(cache=True)
def dense_own(S, W, n, width):
    """`dense_given` on the data already in the buffers."""
    J, lo, hi, V, A, bu, bl = _dense_parts(S, W, n, width)
    fault = check_inputs(J, lo, hi, V, W)
    if fault != 0:
        return -fault
    return dense_blocks(J, lo, hi, V, W, A, bu, bl)


@njit(cache=True)
def sparse_blocks(J, lo, hi, V, W, Ax, rhs, negated):
    """The team's buffers into a sparse QP's data. Ax: the values of A = [blockdiag J_i; I]
    (OSQP's) or, negated, [blockdiag J_i; I; -I] (Clarabel's), in CSC order: column c (joint
    j of arm i) holds J_i[:, j], then its identity entries. rhs: OSQP's l and u one after the
    other, [v; lower] and [v; upper] (2 (k n + N) entries), or Clarabel's b = [v; upper;
    -lower] (k n + 2 N), negated."""
    k, n, _ = J.shape
    kn, N = k * n, W[k - 1, 0] + W[k - 1, 1]
    per_column = n + 2 if negated else n + 1
    # where each part of rhs starts: v (and v again), the first and the second bound
    v2, first, second = (0, kn, kn + N) if negated else (kn + N, kn, 2 * kn + N)
    for i in range(k):
        m, off = W[i, 0], W[i, 1]
        for r in range(n):
            rhs[i * n + r] = rhs[v2 + i * n + r] = V[i, r]
        for j in range(m):
            base = (off + j) * per_column
            for r in range(n):
                Ax[base + r] = J[i, r, j]
            Ax[base + n] = 1.0
            if negated:
                Ax[base + n + 1] = -1.0
                rhs[first + off + j], rhs[second + off + j] = hi[i, j], -lo[i, j]
            else:
                rhs[first + off + j], rhs[second + off + j] = lo[i, j], hi[i, j]


@njit(cache=True)
def sparse_at(start, kn, N, n, negated):
    """Offsets of a sparse QP's data from `start` in one float64 array: Ax (`sparse_blocks`'
    N (n + 1) values, or N (n + 2) negated), then rhs (2 (k n + N), or k n + 2 N); and their
    end."""
    rhs = start + N * (n + 2 if negated else n + 1)
    return start, rhs, rhs + (kn + 2 * N if negated else 2 * (kn + N))


@njit(cache=True)
def _sparse_parts(S, W, n, width, negated):
    """The team's buffers (from 0) and the sparse QP's data after them, views of one store
    S."""
    k = W.shape[0]
    J, lo, hi, V, end = arms(S, W, n, width, 0)
    ax0, rhs0, stop = sparse_at(end, k * n, W[k - 1, 0] + W[k - 1, 1], n, negated)
    return J, lo, hi, V, S[ax0:rhs0], S[rhs0:stop]


@njit(cache=True)
def sparse_given(Js, v, los, his, S, W, n, width, negated):
    """`load_arms` then `sparse_blocks` on a sparse team's store S: 0, or -fault."""
    J, lo, hi, V, Ax, rhs = _sparse_parts(S, W, n, width, negated)
    fault = load_arms(Js, v, los, his, J, lo, hi, V, W)
    if fault != 0:
        return -fault
    sparse_blocks(J, lo, hi, V, W, Ax, rhs, negated)
    return 0


@njit(cache=True)
def sparse_own(S, W, n, width, negated):
    """`sparse_given` on the data already in the buffers."""
    J, lo, hi, V, Ax, rhs = _sparse_parts(S, W, n, width, negated)
    fault = check_inputs(J, lo, hi, V, W)
    if fault != 0:
        return -fault
    sparse_blocks(J, lo, hi, V, W, Ax, rhs, negated)
    return 0
