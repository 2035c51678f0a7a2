"""benchmarks/overhead.py's judgement: the paired ratio timed/raw against max(2 us, 10%), with
an interval over problems that must decide clear cases and refuse to decide unclear ones."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
overhead = importlib.import_module("benchmarks.overhead")


def _times(raw_us: float, ratio: float, noise: float = 0.02, drift: float = 0.0,
           shape: tuple[int, int] = (20, 10), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Paired (problems, repeats) times: per-problem spread x3, a shared load factor per call
    (1 + drift x a random walk), independent noise on each call."""
    rng = np.random.default_rng(seed)
    base = raw_us * 1e-6 * rng.uniform(1.0, 3.0, size=(shape[0], 1))
    load = 1.0 + drift * np.abs(np.cumsum(rng.standard_normal(shape), axis=1))
    raw = base * load * (1 + noise * rng.standard_normal(shape))
    run = ratio * base * load * (1 + noise * rng.standard_normal(shape))
    return raw, run


def _goal(raw: np.ndarray, run: np.ndarray) -> str:
    return overhead.verdict(raw, run, np.random.default_rng(1))[0]


@pytest.mark.parametrize(("ratio", "goal"), [(1.00, "met"), (1.07, "met"), (1.13, "MISSED"),
                                             (0.90, "met")])
def test_ten_percent_is_decided_either_way(ratio, goal):
    assert _goal(*_times(100.0, ratio)) == goal


def test_near_misses_around_the_ten_percent_line():
    """1.085 must pass and 1.115 fail at this noise: a verdict that drops the allowance, or
    takes 20% for 10%, flips one of them."""
    assert _goal(*_times(100.0, 1.085, noise=0.005)) == "met"
    assert _goal(*_times(100.0, 1.115, noise=0.005)) == "MISSED"


def test_two_microseconds_allowed_below_twenty():
    """At a 5 us raw call 2 us is 40%: +1.5 us (30%) meets the goal, +2.5 us (50%) does not."""
    raw, _ = _times(5.0, 1.0, noise=0.005, shape=(20, 10))
    med = float(np.median(raw))
    assert overhead.allowed_ratio(med) == pytest.approx(1 + 2e-6 / med)
    assert _goal(raw, raw + 1.5e-6 * raw / med) == "met"
    assert _goal(raw, raw + 2.5e-6 * raw / med) == "MISSED"


def test_pairing_cancels_drift_an_unpaired_judgement_could_not():
    """Load drifting by up to 3x along the run hits both sides of each pair alike: the paired
    ratio still decides 1.02 (met) and 1.25 (MISSED)."""
    assert _goal(*_times(50.0, 1.02, drift=0.5)) == "met"
    assert _goal(*_times(50.0, 1.25, drift=0.5)) == "MISSED"


def test_too_few_problems_decide_nothing():
    """Four problems at a clear 1.00 are "unclear" (a bootstrap over four clusters is no
    interval); the near miss, five, decides."""
    assert _goal(*_times(100.0, 1.0, noise=0.005, shape=(4, 10))) == "unclear"
    assert _goal(*_times(100.0, 1.0, noise=0.005, shape=(5, 10))) == "met"


def test_noisy_data_at_the_line_is_unclear():
    raw, run = _times(100.0, 1.10, noise=0.3, shape=(8, 3))
    assert _goal(raw, run) == "unclear"


def test_bad_input_is_refused_or_unclear():
    raw, run = _times(10.0, 1.0)
    with pytest.raises(ValueError, match="equal"):
        overhead.verdict(raw, run[:, :3], np.random.default_rng(0))
    run[0, 0] = np.nan
    assert _goal(raw, run) == "unclear"


@pytest.mark.parametrize(("per_problem", "expected"), [
    (0.0005, (60, 20)),  # fast: the most repeats, every problem
    (0.005, (15, 20)),   # 1.5 s / (20 x 5 ms)
    (0.05, (3, 20)),     # the fewest repeats, 3 s <= 4 x 1.5 s: every problem
    (0.15, (3, 13)),     # 9 s over the cap: 6 s / (3 x 0.15 s) = 13 problems
    (1.0, (3, 8)),       # never under 8 problems
    (0.0, (60, 20)),
])
def test_a_cell_is_planned_to_fill_its_time(per_problem, expected):
    assert overhead.plan(per_problem, 20, 1.5, (3, 60)) == expected


def test_a_plan_never_asks_for_more_problems_than_there_are():
    assert overhead.plan(1.0, 5, 1.5, (3, 60)) == (3, 5)


def test_a_cell_pairs_raw_and_wrapper_calls():
    """A real cell, tiny: DAQP at k = 1 on two warm pairs gives (problems, repeats) arrays
    of positive times (no time is asserted)."""
    problems = overhead.pairs(1, 2)
    t = overhead.measure("daqp", "high", problems, True, 2)
    assert all(v.shape == (2, 2) and np.all(v > 0) for v in t.values())
