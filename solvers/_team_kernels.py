"""The whole team of the network (eq. 14) in one compiled call: serial, or parallel (prange).

Every module i runs the single-module kernels of `solvers._dualnet_kernels` on its own slice of
the team's padded arrays (J (k, n, m_max), bounds (k, m_max), targets (k, n); a padded joint has
J = 0 and bounds [0, 0], so its output is exactly 0 and it adds exactly 0 to every sum: the
trajectory is the unpadded module's). The per-shape workspace is two buffers in one piece of
memory (W right after B), so numba's dispatch unboxes few arrays, or none (B's address):

- ``B`` (float64, 1-D): the header (`TOL` .. `ARMS`), then lambda (k n), x (sum m_i), mu
  (sum m_i), per-module iterations, codes, wall times and network times, then the scratch
  (lambda_{k-1} (k n) and theta (k m_max)). Everything up to the scratch is the team's answer:
  one copy of that block is the read-out. A thin API's workspace also holds the team's input
  buffers after the scratch (`inputs_at`).
- ``W`` (int64, (k, 4)): m_i, the offset of arm i in x, and a timespec for arm i's clock reads.

Latency is measured, not modelled: with ``B[MEASURE]`` set, the kernel reads CLOCK_MONOTONIC
(clock_gettime through ctypes, ~20 ns a read here) around each module, on the thread that runs
it; a module's time is the wall time from just before its first step to just after its output
is written. The serial kernel reads the clock k + 1 times (one module's end is the next one's
start), the parallel one runs one chunk of consecutive modules per thread the same way (k +
chunks reads). `clock_cost` measures what one read costs.

Time limit (``B[LIMIT]`` seconds, 0: none): each module checks the clock between chunks of
`CHUNK` steps (a multiple of CERT_EVERY: the certificate checks fall on the same steps, so the
trajectory is that of one unchunked run) and stops with code TIME_LIMIT once past the deadline
(the kernel's start plus the limit).

The functions between a compiled entry (`team` and `solvers._team_calls`' calls) and the
single-module kernels are inlined into it at numba's IR (``inline="always"``): a call between
two compiled functions is a real call (each array passed as its separate fields, an error
status checked on return), inlined LLVM optimises the path as one function. On the 5.1 square
in the race of `benchmarks/speed.py` (the caches a heavy solver leaves) the call on buffers ran
1.29-1.38x as fast with them inlined, bit-identical (an A/B in one race against a copy of the
modules before, itself 0.90-0.96x the repository's copy). The single-module kernels of
`solvers._dualnet_kernels` stay calls: inlining the n = 3 Euler functions too gave another
1.13x but took 450 s to compile the thin calls (35 s without).
"""

from __future__ import annotations

import math
import os
import time

import numba
import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from solvers._dualnet_kernels import (
    CERT_EVERY,
    INFEASIBLE,
    MAX_ITER,
    OPTIMAL,
    default_step,
    euler,
    euler_extrapolated,
    extrapolate,
    least_norm_start,
    rk4,
)
from solvers.problem import team_offsets

# Threads of the prange kernel. OpenMP first: its parallel region starts in ~1.5 us with an idle
# core, numba's own workqueue in ~120 us (TBB is not in numba's pip dependencies). Passive
# waiting by default: a spinning OpenMP thread keeps its core after each region. Measured on 2
# busy cores (load 13-15), k = 1024, two threads, median per call: 13 ms passive, 23 ms active,
# 24 ms with OpenMP's default; the spinning threads slowed the serial kernel beside them to
# 20-24 ms (7 ms passive). OpenMP reads OMP_WAIT_POLICY once, when it is loaded, and qpsolvers,
# proxsuite and pinocchio load it on import: `solvers/__init__.py` sets the default first
# thing (a user's own OMP_WAIT_POLICY or NUMBA_THREADING_LAYER decides).
if "NUMBA_THREADING_LAYER" not in os.environ and \
        "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


TIME_LIMIT = 3
#: Our status word of each code (OPTIMAL, INFEASIBLE, MAX_ITER, TIME_LIMIT).
STATUS_NAMES = ("optimal", "infeasible", "max_iter", "time_limit")
#: Chunks of the parallel team kernel: one per thread numba may start (a compile-time constant,
#: so the kernel can be cached; with fewer threads set, a thread runs several chunks in turn).
CHUNKS = numba.config.NUMBA_NUM_THREADS
#: Kinds of bad input `check_inputs` names (its code is 8 arm + kind).
BAD_J, BAD_V, BAD_BOUND, CROSSED = 1, 2, 3, 4
#: Steps between two looks at the clock under a time limit (~1-10 ms at these sizes).
CHUNK = CERT_EVERY * 2048

# header of B: inputs, then the team's outputs
TOL, GAP_TOL, STEP, MAX_ITER_SLOT, BUDGET, PREDICT, LIMIT, MEASURE, RK4 = range(9)
STATUS, ITERATIONS, TIME_EPS, LATENCY, SOLVE_TIME = range(9, 14)
#: COLD: set by the start writers when the start is lambda = 0; LEAST_NORM: the option that
#: then starts each module from `least_norm_start` instead.
COLD, LEAST_NORM = 14, 15
#: The sum of x's entries in order (finite exactly when `solvers.base`'s finiteness test of x
#: passes): a reader checks the answer from one header entry.
X_SUM = 16
#: The thin API's own state (`solvers._team_calls.solve_own`): the team's shape (task dimension
#: n, m_max), the solves since its last cold start, and whether to check its buffers first.
TASK_DIM, WIDTH, PERIODS, CHECKS = 17, 18, 19, 20
#: B's length and the team's k: W lies right after B in the same memory (`workspace`), so B's
#: address alone locates both (`solvers._team_calls.workspace_at`).
SIZE, ARMS = 21, 22
HEAD = 23
#: Columns of the team's layout W: arm i's m_i, its first column in x, a clock scratch pair.
W_COLUMNS = 4

# clock_gettime(clockid, struct timespec *) from the C library, linked by name (so the compiled
# kernels can be cached, which a ctypes function pointer would prevent); the pointer is passed
# as an integer of its width
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.intp))
_MONOTONIC = time.CLOCK_MONOTONIC  # the clock of time.monotonic and perf_counter on Linux


@njit(cache=True, inline="always")
def now(ts):
    """CLOCK_MONOTONIC in seconds; ts is an int64 pair (tv_sec, tv_nsec) to write into."""
    _clock_gettime(_MONOTONIC, ts.ctypes.data)
    return ts[0] + 1e-9 * ts[1]


@intrinsic
def bare(typingctx, arr):
    """The array `arr` without its meminfo (and parent): the same data, shape and strides.

    numba counts references to an array through its meminfo, atomically: every view (a module's
    J[i], lo[i], B[y0 + i n : ...]) and every array argument of a call that is not inlined
    increments and decrements it. The serial kernel does ~10 such atomic pairs per Euler step
    per module, which made it ~2x slower than the same code in a prange body (whose arrays
    numba passes as bare pointers, without a meminfo). On a bare array, and on every view of
    it, the reference counting finds a null meminfo and does nothing. Only for the duration
    of a call whose caller holds the real arrays (here: the kernel's own arguments).
    """
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, value=args[0])
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    return arr(arr), codegen


@intrinsic
def array_at(typingctx, address, size, dtype):
    """The C-contiguous 1-D array of `size` entries of `dtype` (np.float64, np.int64) at the
    memory `address`, without a meminfo (as `bare`): for a call whose caller keeps the array
    that owns that memory alive (`solvers.team_api.NetworkTeam.step`). An integer argument
    costs numba's dispatch less than an array's unboxing (measured on the 5.1 square: 0.2-0.5
    us of a 2-6 us call)."""
    kind = dtype.dtype
    arr = types.Array(kind, 1, "C")

    def codegen(context, builder, sig, args):
        item = context.get_value_type(kind)
        data = builder.inttoptr(args[0], item.as_pointer())
        ary = context.make_array(arr)(context, builder)
        width = context.get_constant(types.intp, context.get_abi_sizeof(item))
        context.populate_array(ary, data=data, shape=cgutils.pack_array(builder, [args[1]]),
                               strides=cgutils.pack_array(builder, [width]), itemsize=width,
                               meminfo=None)
        return ary._getvalue()
    return arr(types.intp, types.intp, dtype), codegen


@njit(cache=True)
def clock_cost(ts, reads):
    """Seconds one `now` costs, averaged over `reads` back-to-back reads."""
    t0 = now(ts)
    for _ in range(reads):
        now(ts)
    return (now(ts) - t0) / (reads + 1)


@njit(cache=True)
def layout(k, n, size, width):
    """Offsets in B of (lambda, x, mu, iterations, codes, times, time_eps, answer's end,
    lambda_{k-1}, theta, B's end) for k modules, task dimension n, sum m_i = size, m_max."""
    y = HEAD
    x = y + k * n
    z = x + size
    its = z + size
    codes = its + k
    times = codes + k
    teps = times + k
    end = teps + k
    prev = end
    theta = prev + k * n
    return y, x, z, its, codes, times, teps, end, prev, theta, theta + k * width


#: Offsets of a team's input buffers in one float64 array (`solvers.problem.team_offsets`).
arms_at = njit(cache=True)(team_offsets)


@njit(cache=True)
def inputs_at(k, n, size, width):
    """`arms_at` in a workspace made with `inputs`: after B's end."""
    return arms_at(layout(k, n, size, width)[-1], k, n, width)


@njit(cache=True, inline="always")
def _integrate(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter, rk):
    if rk:
        return rk4(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter)
    return euler(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, max_iter)


@njit(cache=True, inline="always")
def run_module(J, v, lo, hi, lam, prev, theta, B, deadline, ts):
    """One module from its start state lam (in place): the guarded prediction from prev when
    B[PREDICT], then Euler (or RK4) steps in chunks. Returns (iterations, code, alpha)."""
    rk = B[RK4] != 0.0
    alpha = B[STEP] if B[STEP] > 0.0 else default_step(J, rk)
    max_iter = int(B[MAX_ITER_SLOT])
    if B[BUDGET] > 0.0:
        max_iter = min(max_iter, max(1, int(B[BUDGET] / alpha)))
    chunk = CHUNK if deadline < math.inf else max_iter
    tol, gap_tol = B[TOL], B[GAP_TOL]
    first = min(chunk, max_iter)
    if B[COLD] != 0.0 and B[LEAST_NORM] != 0.0:
        least_norm_start(J, v, lam)
    if B[PREDICT] != 0.0 and not rk:  # guard and Euler fused (n = 3: one field evaluation less)
        done, code, _ = euler_extrapolated(J, v, lo, hi, lam, prev, theta, tol, gap_tol, alpha,
                                           first)
    else:
        if B[PREDICT] != 0.0:
            extrapolate(J, v, lo, hi, lam, prev, theta)
        done, code, _ = _integrate(J, v, lo, hi, lam, theta, tol, gap_tol, alpha, first, rk)
    while code == MAX_ITER and done < max_iter:
        if now(ts) > deadline:
            return done, TIME_LIMIT, alpha
        its, code, _ = _integrate(J, v, lo, hi, lam, theta, tol, gap_tol, alpha,
                                  min(chunk, max_iter - done), rk)
        done += its
    return done, code, alpha


@njit(cache=True, inline="always")
def _module(i, J, lo, hi, V, B, W, deadline, at):
    """Module i of the team: run it, then write x_i, mu_i (eq. 9) and its counters into B."""
    k, n, width = J.shape
    m, off = W[i, 0], W[i, 1]
    y0, x0, z0, its0, codes0, _, teps0, _, prev0, theta0, _ = at
    lam = B[y0 + i * n:y0 + (i + 1) * n]
    theta = B[theta0 + i * width:theta0 + (i + 1) * width]
    Ji, loi, hii = J[i], lo[i], hi[i]
    done, code, alpha = run_module(Ji, V[i], loi, hii, lam, B[prev0 + i * n:prev0 + (i + 1) * n],
                                   theta, B, deadline, W[i, 2:4])
    for j in range(m):
        B[x0 + off + j] = theta[j]
        s = 0.0
        if n == 3:  # the field's order of operations: mu = s - g(s) is exactly 0 when free
            s = -(Ji[0, j] * lam[0] + Ji[1, j] * lam[1] + Ji[2, j] * lam[2])
        else:
            for a in range(n):
                s -= Ji[a, j] * lam[a]
        B[z0 + off + j] = s - min(max(s, loi[j]), hii[j])
    B[its0 + i] = done
    B[codes0 + i] = code
    B[teps0 + i] = done * alpha


@njit(cache=True, inline="always")
def summarise(B, k, at):
    """The team's status (infeasible > time_limit > max_iter > optimal), iterations and
    network time (the slowest module's: modules run side by side) and latency."""
    _, x0, z0, its0, codes0, times0, teps0, _, _, _, _ = at
    seen = 0  # bit c set: some module stopped with code c
    its, teps, slowest = 0.0, 0.0, 0.0
    for i in range(k):
        seen |= 1 << int(B[codes0 + i])
        its = max(its, B[its0 + i])
        teps = max(teps, B[teps0 + i])
        slowest = max(slowest, B[times0 + i])
    status = OPTIMAL
    for code in (MAX_ITER, TIME_LIMIT, INFEASIBLE):  # in rising precedence
        if seen & (1 << code):
            status = code
    B[STATUS], B[ITERATIONS], B[TIME_EPS] = status, its, teps
    B[LATENCY] = slowest if B[MEASURE] != 0.0 else math.nan
    total = 0.0
    for j in range(x0, z0):
        total += B[j]
    B[X_SUM] = total


@njit(cache=True, inline="always")
def team(J, lo, hi, V, B, W):
    """All k modules one after another (one processor), in place on the workspace B, W.

    The loop runs on meminfo-free views (`bare`): the same arithmetic, so bit-identical
    answers, without the reference counting that a prange body also does without."""
    _team(bare(J), bare(lo), bare(hi), bare(V), bare(B), bare(W))


@njit(cache=True, inline="always")
def _team(J, lo, hi, V, B, W):
    k, n, width = J.shape
    at = layout(k, n, W[k - 1, 0] + W[k - 1, 1], width)
    ts = W[0, 2:4]
    start = now(ts)
    deadline = start + B[LIMIT] if B[LIMIT] > 0.0 else math.inf
    _modules(0, k, J, lo, hi, V, B, W, deadline, at, ts, start)
    summarise(B, k, at)
    B[SOLVE_TIME] = now(ts) - start


@njit(cache=True, inline="always")
def _modules(first, end, J, lo, hi, V, B, W, deadline, at, ts, t):
    """Modules first .. end - 1 one after another; with B[MEASURE], module i's time is the
    span between two clock reads (ts: this thread's scratch), the first from t."""
    measure = B[MEASURE] != 0.0
    times0 = at[5]
    for i in range(first, end):
        _module(i, J, lo, hi, V, B, W, deadline, at)
        if measure:
            done = now(ts)
            B[times0 + i] = done - t
            t = done
        else:
            B[times0 + i] = math.nan


@njit(cache=True, parallel=True)
def team_parallel(J, lo, hi, V, B, W):
    """`team` with the modules spread over numba's threads: the modules in one contiguous
    chunk per thread (prange over the chunks), each chunk run as the serial kernel runs its
    modules (one clock read between two modules, on the chunk's thread): the same per-module
    arithmetic, so the same results."""
    k, n, width = J.shape
    at = layout(k, n, W[k - 1, 0] + W[k - 1, 1], width)
    start = now(W[0, 2:4])
    deadline = start + B[LIMIT] if B[LIMIT] > 0.0 else math.inf
    measure = B[MEASURE] != 0.0
    chunks = min(k, CHUNKS)
    for c in prange(chunks):
        first, end = c * k // chunks, (c + 1) * k // chunks
        ts = W[first, 2:4]  # the chunk's own clock scratch
        _modules(first, end, J, lo, hi, V, B, W, deadline, at, ts, now(ts) if measure else 0.0)
    summarise(B, k, at)
    B[SOLVE_TIME] = now(W[0, 2:4]) - start


@njit(cache=True)
def check_inputs(J, lo, hi, V, W):
    """0 when every arm's J_i, v_i and bounds are finite with lower <= upper, else the first
    fault as 8 i + kind (`BAD_J`, `BAD_V`, `BAD_BOUND`, `CROSSED`) for arm i: a thin caller's
    guard before the team kernel, at a fraction of numpy's cost on small teams."""
    k, n, _ = J.shape
    for i in range(k):
        m = W[i, 0]
        for a in range(n):
            if not math.isfinite(V[i, a]):
                return 8 * i + BAD_V
            for j in range(m):
                if not math.isfinite(J[i, a, j]):
                    return 8 * i + BAD_J
        for j in range(m):
            if not (math.isfinite(lo[i, j]) and math.isfinite(hi[i, j])):
                return 8 * i + BAD_BOUND
            if lo[i, j] > hi[i, j]:
                return 8 * i + CROSSED
    return 0


def workspace(ms: tuple[int, ...], n: int,
              inputs: bool = False) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(B, W, offsets) for a team of arms with ms joints and task dimension n; `inputs`: B also
    holds the team's input buffers (`inputs_at`), so that one array carries a thin call's
    data (numba's dispatch unboxes each array argument: ~0.1-0.5 us apiece). B and W are
    views of one allocation, W (int64) right after B: one memory page less for a call to
    touch (measured on the 5.1 square with the caches a heavy solver leaves: 0.25 us of a 6
    us call), and B's address and header locate W."""
    k, size, width = len(ms), sum(ms), max(ms)
    at = layout(k, n, size, width)
    length = inputs_at(k, n, size, width)[-1] if inputs else at[-1]
    memory = np.zeros(length + W_COLUMNS * k)  # float64 and int64: the same width
    B = memory[:length]
    B[TASK_DIM], B[WIDTH], B[SIZE], B[ARMS] = n, width, length, k
    W = memory[length:].view(np.int64).reshape(k, W_COLUMNS)
    W[:, 0] = ms
    W[:, 1] = np.cumsum((0,) + tuple(ms))[:-1]
    return B, W, at
