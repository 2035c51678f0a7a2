"""benchmarks/noise.py: the tails' check tells a solver's two runs apart only when they differ
(hand-made rows, TEST DATA), and the command runs end to end on a tiny subset."""

from __future__ import annotations

import numpy as np
import pandas as pd

from benchmarks import noise


def _run(scale: float, hardest: float | None = None) -> pd.DataFrame:
    """One run's rows: one cell, 40 problems of 8 sets, whole-call times over a decade, x
    `scale` (the slowest problem's x `hardest` where given)."""
    times = 10e-6 * 10 ** np.random.default_rng(4).uniform(0, 1, 40)
    calls = times * scale
    if hardest is not None:
        calls[times.argmax()] = times.max() * hardest
    return pd.DataFrame({"scenario": "transport", "k": 2, "m": 6, "solver": "daqp",
                         "preset": "mid", "mode": "warm", "runtime": calls, "call_time": calls,
                         "problem": [f"transport-k2-s{j // 5}-{j % 5:04d}" for j in range(40)]})


def test_a_solver_is_told_apart_from_itself_only_when_its_runs_differ():
    """The same times twice: neither rule separates them. 2% slower everywhere in the second
    run: paired, they are apart; side by side, the intervals still overlap. The near miss:
    2% slower except on the slowest problem, which sets the p99.9: paired, not apart."""
    same = noise.tail_separations(_run(1.0), _run(1.0)).iloc[0]
    assert not same.separated and not same.apart and same["diff"] == 0.0
    slower = noise.tail_separations(_run(1.0), _run(1.02)).iloc[0]
    assert slower.separated and not slower.apart and slower["diff"] > 0
    tail_equal = noise.tail_separations(_run(1.0), _run(1.02, hardest=1.0)).iloc[0]
    assert not tail_equal.separated
    faster = noise.tail_separations(_run(1.0), _run(0.98)).iloc[0]  # either way round
    assert faster.separated and not faster.apart and faster["diff"] < 0
    for scale in (3.0, 1 / 3):
        far = noise.tail_separations(_run(1.0), _run(scale)).iloc[0]
        assert far.separated and far.apart


def test_the_command_runs_on_a_tiny_subset(capsys):
    noise.main(["--scenarios", "transport", "--k", "2", "--solvers", "exact,daqp",
                "--count", "4", "--need", "0"])
    out = capsys.readouterr().out
    assert "/4 cells agree" in out
    assert "told apart from itself in" in out and "(the grid verdict's tie rule): apart in" in out
