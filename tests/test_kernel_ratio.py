"""The serial team kernel runs as fast as its own body inside a prange loop on one thread.

A benchmark inside a test, judged on a ratio, never on seconds: the two kernels take turns on
one fixed problem, each's best of many calls is kept, and serial / prange-on-one-thread must be
<= 1.15 (numba's reference counting on array views once made it ~2x: see
`solvers._team_kernels.bare`). Noise only slows a call, so the best of many is a fair
estimate of each; a run is tried a few times before the test fails.
"""

from __future__ import annotations

import time

import numba
import numpy as np
import pytest

from solvers import _team_kernels as team
from solvers.problem import CoopQP

RATIO = 1.15
TRIES = 4


def fixed_team(k: int = 48, m: int = 7, seed: int = 3) -> CoopQP:
    """k random 7-joint arms, every bound loose: a few hundred Euler steps per module."""
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((3, m)) * 0.5 for _ in range(k)]
    v = rng.standard_normal(3) * 0.1
    return CoopQP(jacs, v, [np.full(m, -5.0)] * k, [np.full(m, 5.0)] * k)


def workspace(qp: CoopQP) -> tuple:
    B, W, _ = team.workspace(qp.ms, qp.n)
    B[team.TOL], B[team.GAP_TOL], B[team.MAX_ITER_SLOT] = 1e-9, 1e-9 / qp.k, 100_000
    t = qp.team
    return t.J, t.lower, t.upper, t.targets, B, W


def same_answer(qp: CoopQP, B1: np.ndarray, B2: np.ndarray) -> bool:
    """lambda, x, mu, iterations and codes of two workspaces bit for bit (not the times)."""
    _, _, _, _, _, times, _, _, _, _, _ = team.layout(qp.k, qp.n, qp.size, max(qp.ms))
    head = (team.STATUS, team.ITERATIONS, team.TIME_EPS)
    return np.array_equal(B1[team.HEAD:times], B2[team.HEAD:times]) and \
        np.array_equal(B1[list(head)], B2[list(head)])


def best_ratio(qp: CoopQP, calls: int = 60) -> tuple[float, np.ndarray, np.ndarray]:
    """(best serial / best prange-on-one-thread, serial B, parallel B), calls interleaved."""
    serial, parallel = workspace(qp), workspace(qp)
    best = {team.team: np.inf, team.team_parallel: np.inf}
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for _ in range(calls):
            for kernel, args in ((team.team, serial), (team.team_parallel, parallel)):
                args[4][team.HEAD:] = 0.0  # a cold start each call: the same work every time
                t0 = time.perf_counter()
                kernel(*args)
                best[kernel] = min(best[kernel], time.perf_counter() - t0)
    finally:
        numba.set_num_threads(before)
    return best[team.team] / best[team.team_parallel], serial[4], parallel[4]


def test_serial_kernel_is_not_slower_than_its_prange_body():
    qp = fixed_team()
    best_ratio(qp, 2)  # compiled and warm
    ratios = []
    for _ in range(TRIES):
        ratio, B_serial, B_parallel = best_ratio(qp)
        ratios.append(ratio)
        if ratio <= RATIO:
            break
    assert same_answer(qp, B_serial, B_parallel), "the two kernels gave different answers"
    assert B_serial[team.ITERATIONS] > 50, "the problem is too easy to time"
    assert min(ratios) <= RATIO, f"serial / prange on one thread: {ratios}"


@pytest.mark.parametrize("k", [1, 2, 5])
def test_bare_views_keep_the_answer_bit_identical(k):
    qp = fixed_team(k=k, seed=k)
    _, B_serial, B_parallel = best_ratio(qp, 1)
    assert same_answer(qp, B_serial, B_parallel)
    B_parallel[team.HEAD] = np.nextafter(B_parallel[team.HEAD], np.inf)  # lambda_1, one ulp
    assert not same_answer(qp, B_serial, B_parallel)
