"""Tail statistics of tick latencies: quantiles with block-bootstrap intervals, the deadline
miss rate with a Wilson interval, the longest run of consecutive misses, the early-stop rule.

Ticks of a closed loop are autocorrelated (a hard stretch of the path makes several slow
ticks in a row), so intervals resample whole blocks of consecutive ticks (the circular block
bootstrap) of length `block_length(n)`; the miss rate's Wilson interval treats ticks as
independent and is stated as such.
"""

from __future__ import annotations

import math

import numpy as np

#: The quantiles reported per cell, and their column names.
QUANTILES = (0.5, 0.9, 0.99, 0.999)
NAMES = ("p50", "p90", "p99", "p999")
#: Bootstrap resamples per interval, and the interval's coverage.
RESAMPLES = 200
LEVEL = 0.95
_Z = 1.959963984540054  # the two-sided 95% normal quantile
#: Miss rate whose Wilson lower bound stops a cell early, the ticks seen before it may, and
#: how often (in kept ticks) the rule is checked.
STOP_RATE = 0.01
STOP_AFTER = 200
STOP_EVERY = 100


def block_length(n: int) -> int:
    """Block length of the bootstrap: n^(1/2), within [10, 2000] and at most n (at 1 kHz a
    block of 316 ticks spans 0.3 s of the path for 10^5 ticks)."""
    return int(max(1, min(n, max(10, min(2000, round(math.sqrt(n)))))))


def quantiles(x: np.ndarray, seed: int = 0) -> dict[str, float]:
    """p50, p90, p99, p99.9 and the maximum of `x`, each quantile with its 95% circular block
    bootstrap interval (`<name>_lo`, `<name>_hi`), and the block length used."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n == 0:
        raise ValueError("no ticks to summarise.")
    est = np.quantile(x, QUANTILES)
    b = block_length(n)
    rng = np.random.default_rng(seed)
    blocks = -(-n // b)
    offsets = np.arange(b)
    draws = np.empty((RESAMPLES, len(QUANTILES)))
    for r in range(RESAMPLES):
        starts = rng.integers(0, n, size=blocks)
        idx = ((starts[:, None] + offsets) % n).ravel()[:n]
        draws[r] = np.quantile(x[idx], QUANTILES)
    lo, hi = np.quantile(draws, [(1 - LEVEL) / 2, (1 + LEVEL) / 2], axis=0)
    out: dict[str, float] = {"block_len": b, "max": float(x.max())}
    for name, e, a, c in zip(NAMES, est, lo, hi, strict=True):
        out[name], out[f"{name}_lo"], out[f"{name}_hi"] = float(e), float(a), float(c)
    return out


def wilson(misses: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a rate misses / n (ticks counted as independent)."""
    if n <= 0 or not 0 <= misses <= n:
        raise ValueError(f"need 0 <= misses <= n and n >= 1, got {misses} of {n}.")
    p = misses / n
    z2 = _Z * _Z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = _Z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def longest_run(flags: np.ndarray) -> int:
    """The longest run of consecutive True values (consecutive missed deadlines)."""
    f = np.asarray(flags, dtype=bool)
    if not f.any():
        return 0
    edges = np.diff(np.concatenate([[0], f.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int((ends - starts).max())


def should_stop(misses: int, n: int) -> bool:
    """Whether a cell stops early: after STOP_AFTER ticks, once the Wilson lower bound of its
    miss rate is above STOP_RATE (it misses more than 1% of deadlines, surely)."""
    return n >= STOP_AFTER and wilson(misses, n)[0] > STOP_RATE


def histogram(values: np.ndarray) -> str:
    """An integer distribution as 'value:count' pairs for the few most common values, and the
    range ('3:9120 4:700 ... [2, 17]')."""
    v = np.asarray(values, dtype=np.int64)
    if v.size == 0:
        return ""
    vals, counts = np.unique(v, return_counts=True)
    top = np.argsort(-counts, kind="stable")[:6]
    pairs = " ".join(f"{int(vals[i])}:{int(counts[i])}" for i in sorted(top))
    return f"{pairs} [{int(v.min())}, {int(v.max())}]"
