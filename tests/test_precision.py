"""The work-precision sweep (bench/analysis/precision.py): 20 problems per point by default,
n beside every point, a point on fewer flagged and kept out of the plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import solvers
from bench.analysis import precision


def _rows(solver: str, n: int, tol: float = 1e-6, k: int = 1) -> list[dict]:
    return [{"solver": solver, "k": k, "m": 6, "tolerance": tol, "problem": f"p{i}",
             "kkt": tol / 2, "primal_residual": tol / 2, "dual_residual": 0.0,
             "duality_gap": 0.0, "runtime": 1e-5 * (1 + i), "repeats": 5,
             "status": "optimal", "found": True, "host": "h", "cpu": "c"} for i in range(n)]


def test_the_default_sweep_rests_every_point_on_twenty_problems():
    assert precision.PROBLEMS >= precision.MIN_PROBLEMS == 20
    items = precision.problems(1)
    assert len(items) == precision.PROBLEMS and all(it.feasible for it in items)
    assert len({it.name for it in items}) == len(items)


def test_the_network_family_is_swept_by_default():
    family = {"dualnet", "dualnet-accel", "dualnet-newton", "lvi-pdnn", "sdnn"}
    available = family & set(solvers.available())
    assert available and available <= set(precision.default_solvers())


def test_a_point_on_nineteen_problems_is_flagged_and_twenty_is_not():
    """The near miss: 19 problems (one short) flagged, 20 not; n counts the problems whose
    time and residual are finite."""
    failed = _rows("c", 21)
    failed[0]["runtime"] = failed[1]["kkt"] = np.nan  # two of 21 count for nothing: n = 19
    df = pd.DataFrame(_rows("a", 19) + _rows("b", 20) + failed)
    table = precision.summary(df).set_index("solver")
    assert table.loc["a", "n"] == 19 and table.loc["a", "flag"] == "under 20"
    assert table.loc["b", "n"] == 20 and table.loc["b", "flag"] == ""
    assert table.loc["c", "n"] == 19 and table.loc["c", "flag"] == "under 20"
    drawn, enough = precision.plotted(df)
    assert enough and set(drawn["solver"]) == {"b"}


def test_the_report_names_the_flagged_points_and_leaves_them_out_of_the_plot(
        tmp_path: Path, monkeypatch):
    df = pd.DataFrame(_rows("a", 19) + _rows("b", 20))
    path = tmp_path / precision.CSV_NAME
    df.to_csv(path, index=False)
    seen = []
    monkeypatch.setattr(precision, "plot_precision", lambda d, *a: seen.append(d) or True)
    text = precision.report_section(path, tmp_path)
    assert "1 of 2 points rest on fewer than 20 problems" in text and "| 19 | under 20 |" in text
    assert set(seen[0]["solver"]) == {"b"}


def test_a_smoke_sweep_is_drawn_whole_and_said_to_be_one(tmp_path: Path, monkeypatch):
    df = pd.DataFrame(_rows("a", 3) + _rows("b", 2))
    path = tmp_path / precision.CSV_NAME
    df.to_csv(path, index=False)
    seen = []
    monkeypatch.setattr(precision, "plot_precision", lambda d, *a: seen.append(d) or True)
    text = precision.report_section(path, tmp_path)
    assert "2 of 2 points" in text and "smoke run" in text
    assert set(seen[0]["solver"]) == {"a", "b"}


def test_a_short_set_is_drawn_larger_until_it_holds_the_count(monkeypatch):
    """Every other QP infeasible: the set is redrawn larger and the picks spread over it."""
    import bench.problems.generator as generator

    calls = []

    class Item:
        def __init__(self, i):
            self.name, self.feasible = f"q{i}", i % 2 == 0

    def fake(name, k, m, seed, count):
        calls.append(count)
        return [Item(i) for i in range(count)]

    monkeypatch.setattr(generator, "benchmark_set", fake)
    items = precision.problems(1, 20)
    assert len(items) == 20 and all(it.feasible for it in items) and calls[0] == 20
    assert len({it.name for it in items}) == 20
    monkeypatch.setattr(generator, "benchmark_set",
                        lambda name, k, m, seed, count: [Item(1) for _ in range(count)])
    with pytest.raises(ValueError, match="feasible"):
        precision.problems(1, 20)
