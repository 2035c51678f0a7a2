"""The thin controller API's compiled calls (`solvers.team_api`): a caller's J_i, v and bounds
copied into a team's padded buffers and checked, the start state set from the history, and
the team kernel of `solvers._team_kernels` run, all in one call per period (the peers' calls
on the same buffers: `solvers._peer_calls`).

A team's own buffers and the data its call writes are views of one float64 array (the
network's workspace B, `inputs_at`; a peer's store: J, bounds, v, then the library's data),
so that a call unboxes that array and W (numba's dispatch unboxes each array argument,
~0.1-0.5 us apiece with the caches a heavy solver leaves); the network's cheapest calls
(`step_at`, `solve_packed`) take B and W by address instead (`workspace_at`: an integer to
unbox).

A caller's parts come as per-arm tuples (J_i (n, m_i), bounds (m_i,)) or stacked arrays
((k, n, m), (k, m)); `parts[i]` is arm i's either way, so one function serves both. Faults
are returned as codes, never raised: 8 i + kind for arm i (`SHAPE` or a kind of
`check_inputs`), negated where a status code is returned otherwise.

numba stamps each cached function with its own file only, and these calls carry the kernels
of `solvers._team_kernels` and `solvers._dualnet_kernels` in their code: `solvers._kernel_cache`
drops every cached kernel when any of their sources changes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from solvers._team_kernels import (
    ARMS,
    BAD_BOUND,
    BAD_J,
    BAD_V,
    CHECKS,
    COLD,
    HEAD,
    INFEASIBLE,
    PERIODS,
    PREDICT,
    SIZE,
    STATUS,
    TASK_DIM,
    W_COLUMNS,
    WIDTH,
    X_SUM,
    arms_at,
    array_at,
    check_inputs,
    inputs_at,
    layout,
    team,
    team_parallel,
)

#: The fault kind of parts whose shapes do not fit the team (nothing is copied then).
SHAPE = 5
#: `solve_packed`'s code for an answer x with a NaN or inf entry.
NOT_FINITE = -1


@njit(cache=True, inline="always")
def _fits(Js, v, los, his, J, W):
    """Whether k parts J_i (n, m_i), bounds (m_i,) and v (n,) or (k, n) fit the team."""
    k, n, _ = J.shape
    if len(Js) != k or len(los) != k or len(his) != k or v.shape[-1] != n:
        return False
    if v.ndim == 2 and v.shape[0] != k:
        return False
    for i in range(k):
        m = W[i, 0]
        if Js[i].shape[0] != n or Js[i].shape[1] != m or los[i].shape[0] != m or \
                his[i].shape[0] != m:
            return False
    return True


@njit(cache=True)
def load_arms(Js, v, los, his, J, lo, hi, V, W):
    """Copy a caller's J_i, v and bounds (per-arm tuples or stacked arrays) into the team's
    padded buffers, then `check_inputs`: 0, or the fault as 8 i + kind (`SHAPE`: nothing was
    copied)."""
    if not _fits(Js, v, los, his, J, W):
        return SHAPE
    k, n, _ = J.shape
    rows = np.atleast_2d(v)
    shared = v.ndim == 1
    for i in range(k):
        m = W[i, 0]
        Ji, a, b = Js[i], los[i], his[i]
        for r in range(n):
            V[i, r] = rows[0, r] if shared else rows[i, r]
            for j in range(m):
                J[i, r, j] = Ji[r, j]
        for j in range(m):
            lo[i, j] = a[j]
            hi[i, j] = b[j]
    return check_inputs(J, lo, hi, V, W)


@njit(cache=True, inline="always")
def arms(S, W, n, width, start):
    """Views of the team's input buffers in one float64 array S from `start` (`arms_at`): J,
    lower, upper, v; and where they end."""
    k = W.shape[0]
    j0, lo0, hi0, v0, end = arms_at(start, k, n, width)
    return (S[j0:lo0].reshape((k, n, width)), S[lo0:hi0].reshape((k, width)),
            S[hi0:v0].reshape((k, width)), S[v0:end].reshape((k, n)), end)


@njit(cache=True, inline="always")
def buffers(B, W):
    """The team's own input buffers in its workspace B (`inputs_at`): J, lower, upper, v."""
    k, n, width = W.shape[0], int(B[TASK_DIM]), int(B[WIDTH])
    start = inputs_at(k, n, W[k - 1, 0] + W[k - 1, 1], width)[0]
    J, lo, hi, V, _ = arms(B, W, n, width, start)
    return J, lo, hi, V


@njit(cache=True, inline="always")
def begin(J, B, W):
    """The start state from the history of B[PERIODS] solves since the last cold start: 0
    (lambda = 0), 1 (lambda_k, which becomes lambda_{k-1}) or more (the guarded prediction)."""
    k, n, width = J.shape
    at = layout(k, n, W[k - 1, 0] + W[k - 1, 1], width)
    y0, prev0 = at[0], at[8]
    periods = B[PERIODS]
    if periods == 0.0:
        B[y0:y0 + k * n] = 0.0
    elif periods == 1.0:
        B[prev0:prev0 + k * n] = B[y0:y0 + k * n]
    B[PREDICT] = 1.0 if periods >= 2.0 else 0.0
    B[COLD] = 1.0 if periods == 0.0 else 0.0


@njit(cache=True, inline="always")
def ended(B):
    """The team's status code; the history grows by this solve (restarts after infeasible)."""
    status = int(B[STATUS])
    B[PERIODS] = 0.0 if status == INFEASIBLE else B[PERIODS] + 1.0
    return status


@njit(cache=True)
def solve_given(Js, v, los, his, B, W):
    """`load_arms` into the team's buffers in B, `begin` and `team` in one call: the team's
    status code, or -fault."""
    J, lo, hi, V = buffers(B, W)
    fault = load_arms(Js, v, los, his, J, lo, hi, V, W)
    if fault != 0:
        return -fault
    begin(J, B, W)
    team(J, lo, hi, V, B, W)
    return ended(B)


@njit(cache=True)
def solve_given_parallel(Js, v, los, his, B, W):
    """`solve_given` with `team_parallel`."""
    J, lo, hi, V = buffers(B, W)
    fault = load_arms(Js, v, los, his, J, lo, hi, V, W)
    if fault != 0:
        return -fault
    begin(J, B, W)
    team_parallel(J, lo, hi, V, B, W)
    return ended(B)


@njit(cache=True, inline="always")
def solve_own(B, W):
    """`solve_given` on the data already in the buffers (B[CHECKS]: `check_inputs` first)."""
    J, lo, hi, V = buffers(B, W)
    fault = check_inputs(J, lo, hi, V, W) if B[CHECKS] != 0.0 else 0
    if fault != 0:
        return -fault
    begin(J, B, W)
    team(J, lo, hi, V, B, W)
    return ended(B)


@njit(cache=True)
def solve_own_parallel(B, W):
    """`solve_own` with `team_parallel`."""
    J, lo, hi, V = buffers(B, W)
    fault = check_inputs(J, lo, hi, V, W) if B[CHECKS] != 0.0 else 0
    if fault != 0:
        return -fault
    begin(J, B, W)
    team_parallel(J, lo, hi, V, B, W)
    return ended(B)


@njit(cache=True)
def solve_packed(D, address):
    """`team` on a QP's packed data D (`solvers.problem.TeamArrays.data`) and the workspace at
    `address` (`workspace_at`) from the start state already in B (`write_start`): the team's
    status code, or NOT_FINITE where x has a NaN or inf entry (B[X_SUM]). One array to unbox,
    not six: `solvers.dualnet`'s call."""
    B, W = workspace_at(address)
    J, lo, hi, V, _ = arms(D, W, int(B[TASK_DIM]), int(B[WIDTH]), 0)
    team(J, lo, hi, V, B, W)
    return int(B[STATUS]) if math.isfinite(B[X_SUM]) else NOT_FINITE


@njit(cache=True)
def solve_packed_parallel(D, address):
    """`solve_packed` with `team_parallel`."""
    B, W = workspace_at(address)
    J, lo, hi, V, _ = arms(D, W, int(B[TASK_DIM]), int(B[WIDTH]), 0)
    team_parallel(J, lo, hi, V, B, W)
    return int(B[STATUS]) if math.isfinite(B[X_SUM]) else NOT_FINITE


@njit(cache=True, inline="always")
def fault_words(kind):
    """The words before and after the arm's index in the sentence of a `check_inputs` fault
    kind (the one place of these sentences: `step_own` raises them, `solvers.team_api`
    formats them)."""
    if kind == BAD_J:
        return "J_", " has NaN or inf entries"
    if kind == BAD_V:
        return "v for arm ", " has NaN or inf entries"
    if kind == BAD_BOUND:
        return "the bounds of arm ", " have NaN or inf entries"
    return "lower > upper for arm ", ""


@njit(cache=True, inline="always")
def _raised(code):
    """A status code (>= 0) as it is; a fault's ValueError sentence raised (code: -(8 i +
    kind))."""
    if code < 0:
        i, kind = divmod(-code, 8)
        head, tail = fault_words(kind)
        raise ValueError(head + str(i) + tail + "; the team was not solved.")
    return code


@njit(cache=True, inline="always")
def step_own(B, W):
    """`solve_own` as the whole call of a controller that writes the buffers itself: its
    status code, bad data raising its sentence here, so the call from Python is this compiled
    call alone. The answer stays in B (returning x, even as the caller's own array handed
    back, cost ~2 us a call with the caches a controller's other work leaves)."""
    return _raised(solve_own(B, W))


@njit(cache=True, inline="always")
def workspace_at(address):
    """A team's workspace (B, W) from B's address (`solvers.team_api.NetworkTeam.address`,
    whose caller keeps the team alive): B's length and k from its header, W right after B
    (`solvers._team_kernels.workspace`)."""
    head = array_at(address, HEAD, np.float64)
    size, k = int(head[SIZE]), int(head[ARMS])
    return (array_at(address, size, np.float64),
            array_at(address + 8 * size, W_COLUMNS * k, np.int64).reshape((k, W_COLUMNS)))


@njit(cache=True)
def step_at(address):
    """`step_own` on the workspace at `address` (`workspace_at`)."""
    B, W = workspace_at(address)
    return step_own(B, W)


@njit(cache=True)
def step_own_parallel(B, W):
    """`step_own` with `team_parallel`."""
    return _raised(solve_own_parallel(B, W))


@njit(cache=True, inline="always")
def _finite(a, size):
    if a.size != size:
        return False
    for j in range(size):
        if not math.isfinite(a[j]):
            return False
    return True


@njit(cache=True)
def write_start(B, y, y_prev, predict, y0, prev0, size):
    """The network's start state from a warm answer, as `WarmStart` checks its parts: lambda =
    y where y has `size` finite entries, else 0 (cold); with `predict`, lambda_{k-1} = y_prev
    and the prediction on where y_prev has them too (else off). True: y was taken."""
    if not _finite(y, size):
        B[y0:y0 + size] = 0.0
        B[PREDICT], B[COLD] = 0.0, 1.0
        return False
    B[y0:y0 + size] = y
    B[COLD] = 0.0
    use = predict and _finite(y_prev, size)
    if use:
        B[prev0:prev0 + size] = y_prev
    B[PREDICT] = 1.0 if use else 0.0
    return True
