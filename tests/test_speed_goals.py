"""benchmarks/speed.py's goal verdicts: met only when the whole 95% interval meets the bound,
missed only when none of it does, inconclusive between, and "not decidable here" where the
machine cannot judge a goal it does not meet (the parallel goal on a machine whose own ceiling
for two threads is below it). The figures here are made up (TEST DATA)."""

from __future__ import annotations

import os

import pytest


@pytest.fixture
def speed(monkeypatch):
    # speed.py sets OMP_WAIT_POLICY at import (before OpenMP loads): keep this process's own
    monkeypatch.setenv("OMP_WAIT_POLICY", os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    from benchmarks import speed

    monkeypatch.setattr(speed, "GOALS", [])
    return speed


@pytest.mark.parametrize("stat, at_least, word", [
    ((3.2, 3.0, 3.3), True, "met"),                 # the interval's lower end at the bound
    ((3.2, 2.999, 3.3), True, "inconclusive"),
    ((2.9, 2.8, 3.0), True, "inconclusive"),        # the upper end at the bound: not missed
    ((2.9, 2.8, 2.999), True, "missed"),
    ((1.0, 0.9, 1.1), False, "met"),                # at most 1.1: the upper end at the bound
    ((1.1, 1.0, 1.2), False, "inconclusive"),
    ((1.2, 1.1, 1.3), False, "inconclusive"),       # the lower end at the bound: not missed
    ((1.2, 1.1000001, 1.3), False, "missed"),
])
def test_a_goal_is_met_only_by_its_whole_interval(speed, stat, at_least, word):
    speed.goal("g", stat, 3.0 if at_least else 1.1, at_least, "figure", "b")
    assert speed.GOALS[-1].split("): ")[1].startswith(word)


def test_a_goal_the_machine_cannot_judge_says_so_unless_it_is_met(speed):
    speed.goal("p", (1.3, 1.2, 1.4), 1.7, True, "figure", "1.7 x", "ceiling 1.5 x")
    assert "(goal >= 1.7 x): not decidable here (ceiling 1.5 x)" in speed.GOALS[-1]
    speed.goal("p", (1.8, 1.75, 1.9), 1.7, True, "figure", "1.7 x", "ceiling 1.5 x")
    assert "(goal >= 1.7 x): met;" in speed.GOALS[-1]
    speed.goal("p", (1.3, 1.2, 1.4), 1.7, True, "figure", "1.7 x")
    assert "(goal >= 1.7 x): missed;" in speed.GOALS[-1]
