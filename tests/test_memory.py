"""bench.measure.memory.peak_memory: one solve's peak resident memory above its start, or NaN."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from bench.measure import memory

MB = 1e6
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc (Linux)")


def _touch(nbytes: float) -> np.ndarray:
    """An array whose pages are all written (an untouched np.zeros takes no resident memory)."""
    return np.ones(int(nbytes) // 8)


@linux
def test_a_50_mb_array_is_seen():
    assert memory.peak_memory(lambda: _touch(50 * MB)) >= 45 * MB


@linux
def test_a_freed_array_counts_at_its_peak():
    def solve() -> None:
        a = _touch(50 * MB)
        del a

    assert memory.peak_memory(solve) >= 45 * MB


@linux
def test_a_no_op_is_near_zero_after_a_larger_peak():
    # the near miss: without the reset, the 200 MB peak before would be reported again
    big = _touch(200 * MB)
    del big
    assert memory.peak_memory(lambda: None) < 5 * MB


def test_nan_where_the_peak_cannot_be_reset(tmp_path):
    calls = []
    assert math.isnan(memory.peak_memory(lambda: calls.append(1), proc=tmp_path / "missing"))
    assert calls == [1]  # the solve still runs, once
