"""bench.analysis.verdict: qualifying solvers ranked by p99.9, the recommendation per range of
k, the one-screen Markdown. The cells here are hand-made TEST DATA (not measurements)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bench.analysis.verdict import (
    CELL_COLUMNS,
    period_label,
    recommendation,
    verdict_markdown,
    verdict_table,
)


def _cell(solver: str, k: int, p999: float, rate: float = 1.0, accurate: bool = True,
          family: str = "random", period: float = 1e-3) -> dict:
    return {"family": family, "k": k, "period_s": period, "solver": solver, "n": 2000,
            "meet_rate": rate, "p50_s": p999 / 2, "p999_s": p999, "p999_lo_s": 0.9 * p999,
            "p999_hi_s": 1.1 * p999, "accurate": accurate}


def _cells() -> pd.DataFrame:
    rows = []
    for k in (1, 4, 16):
        rows += [_cell("daqp", k, 10e-6 * k), _cell("osqp", k, 100e-6)]
    for k in (32, 64):
        rows += [_cell("daqp", k, 900e-6, rate=0.95), _cell("osqp", k, 120e-6 + k * 1e-6)]
    return pd.DataFrame(rows)


def test_ranked_by_p999_within_each_group():
    table = verdict_table(_cells())
    k1 = table[table["k"] == 1]
    assert k1["solver"].tolist() == ["daqp", "osqp"] and k1["rank"].tolist() == [1, 2]
    k16 = table[table["k"] == 16]  # daqp 160 us, osqp 100 us: osqp first
    assert k16["solver"].tolist() == ["osqp", "daqp"]
    assert table[table["k"] == 64]["solver"].tolist() == ["osqp"]  # daqp misses 5%


def test_recommendation_names_the_first_solver_per_range_of_k():
    assert recommendation(verdict_table(_cells())) == [
        "random, 1 kHz: k <= 4: daqp; k >= 16: osqp"]


def test_changing_input_rows_changes_the_verdict():
    cells = _cells()
    before = recommendation(verdict_table(cells))
    at = (cells["solver"] == "osqp") & (cells["k"] == 16)
    cells.loc[at, ["p999_s", "p999_lo_s", "p999_hi_s"]] = 500e-6, 450e-6, 550e-6
    after = recommendation(verdict_table(cells))
    assert after != before
    assert after == ["random, 1 kHz: k <= 16: daqp; k >= 32: osqp"]


@pytest.mark.parametrize("rate, qualifies", [(0.999, True), (0.9989, False), (1.0, True)])
def test_meet_rate_threshold_near_miss(rate, qualifies):
    cells = pd.DataFrame([_cell("daqp", 1, 10e-6, rate=rate), _cell("osqp", 1, 50e-6)])
    table = verdict_table(cells)
    assert ("daqp" in table["solver"].tolist()) is qualifies


def test_an_inaccurate_cell_is_excluded_however_fast():
    cells = pd.DataFrame([_cell("dualnet", 1, 1e-6, accurate=False), _cell("daqp", 1, 10e-6)])
    table = verdict_table(cells)
    assert table["solver"].tolist() == ["daqp"]
    cells.loc[0, "accurate"] = True
    assert verdict_table(cells)["solver"].tolist() == ["dualnet", "daqp"]


def test_a_group_with_no_qualifier_says_none():
    cells = pd.DataFrame([_cell("daqp", 1, 10e-6), _cell("daqp", 64, 1e-3, rate=0.5)])
    table = verdict_table(cells)
    assert table.attrs["unmet"] == [("random", 64, 1e-3)]
    assert recommendation(table) == ["random, 1 kHz: k = 1: daqp; k = 64: none"]
    assert "none qualifies" in verdict_markdown(table)


def test_families_and_periods_are_judged_apart():
    cells = pd.DataFrame([_cell("daqp", 2, 10e-6, family="paper"),
                          _cell("osqp", 2, 5e-6, family="paper", period=2e-3),
                          _cell("daqp", 2, 15e-6, family="paper", period=2e-3)])
    assert recommendation(verdict_table(cells)) == [
        "paper, 1 kHz: k = 2: daqp", "paper, 500 Hz: k = 2: osqp"]


def test_markdown_fits_one_screen_and_carries_the_figures():
    text = verdict_markdown(verdict_table(_cells()))
    assert len(text.splitlines()) <= 40
    assert "daqp 10 [9, 11] µs, 100% of 2000" in text
    assert "- 1 kHz: osqp for every family and k, except random: k <= 4: daqp; k >= 16: osqp" \
        in text


def test_markdown_escapes_names():
    cells = pd.DataFrame([_cell("<script>alert(1)</script>|x", 1, 10e-6)])
    text = verdict_markdown(verdict_table(cells))
    assert "<script>" not in text and "&lt;script&gt;" in text and "\\|x" in text


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="meet_rate"):
        verdict_table(_cells().drop(columns="meet_rate"))
    with pytest.raises(ValueError, match="min_rate"):
        verdict_table(_cells(), min_rate=0.0)
    assert set(CELL_COLUMNS) <= set(_cells().columns)


def test_period_label():
    assert [period_label(p) for p in (1e-3, 2e-3, 4e-4)] == ["1 kHz", "500 Hz", "2.5 kHz"]


def test_families_sort_naturally_and_subsets_are_marked():
    from bench.analysis.verdict import mark_subsets

    cells = pd.DataFrame([_cell("daqp", 2, 10e-6, family="random m=10"),
                          _cell("daqp", 2, 10e-6, family="random m=4"),
                          {**_cell("fast", 2, 1e-6, family="random m=4"), "n": 5}])
    table = verdict_table(mark_subsets(cells))
    assert recommendation(table) == ["random m=4, 1 kHz: k = 2: fast†",
                                     "random m=10, 1 kHz: k = 2: daqp"]
    assert table["solver"].tolist() == ["fast†", "daqp", "daqp"]


def test_grid_cells_judge_the_call_time_against_half_the_period():
    from bench.analysis.verdict import grid_cells, grid_verdict

    rows = []
    for j in range(20):  # 20 problems of one set; slow takes 0.6 ms on one, 0.1 ms elsewhere
        base = {"scenario": "transport", "k": 2, "m": 6, "problem": f"transport-k2-b-{j:04d}",
                "success": True}
        rows.append({**base, "solver": "fast", "call_time": 20e-6, "runtime": 10e-6})
        rows.append({**base, "solver": "slow", "call_time": 6e-4 if j == 7 else 1e-4,
                     "runtime": 1e-5})
    df = pd.DataFrame(rows)
    cells = grid_cells(df, 1e-3).set_index("solver")
    assert cells.at["slow", "meet_rate"] == pytest.approx(19 / 20)
    assert cells.at["slow", "p999_s"] == pytest.approx(6e-4)  # the tail of the call time
    assert cells.at["fast", "p50_s"] == pytest.approx(20e-6)
    table = grid_verdict(df)  # 0.6 ms misses 0.5 ms, meets 1 ms
    assert table[table["period_s"] == 1e-3]["solver"].tolist() == ["fast"]
    assert table[table["period_s"] == 2e-3]["solver"].tolist() == ["fast", "slow"]
    df.loc[(df["solver"] == "fast") & (df["problem"].str.endswith("0003")), "success"] = False
    table = grid_verdict(df)  # one inaccurate problem of 20: fast is out
    assert table[table["period_s"] == 1e-3].empty
    assert recommendation(table) == ["transport, 1 kHz: k = 2: none",
                                     "transport, 500 Hz: k = 2: slow"]


def test_summary_names_the_usual_winner_and_the_exceptions():
    from bench.analysis.verdict import summary

    cells = pd.DataFrame([_cell("daqp", 2, 10e-6, family="transport"),
                          _cell("daqp", 3, 10e-6, family="tracking"),
                          _cell("daqp", 8, 10e-6), _cell("daqp", 64, 1e-3, rate=0.5),
                          _cell("osqp", 64, 2e-4)])
    assert summary(verdict_table(cells)) == [
        "1 kHz: daqp for every family and k, except random: k = 8: daqp; k = 64: osqp"]
    cells.loc[4, "accurate"] = False  # the near miss: nobody left at k = 64
    assert summary(verdict_table(cells)) == [
        "1 kHz: daqp for every family and k, except random: k = 8: daqp; k = 64: none"]


def _tied(first_hi: float, second_lo: float, third_lo: float = 1.0) -> pd.DataFrame:
    """Three solvers of one cell: daqp first (p99.9 10 us), osqp second (12 us) and clarabel
    third (14 us), with the given interval ends (s)."""
    rows = [_cell("daqp", 2, 10e-6), _cell("osqp", 2, 12e-6), _cell("clarabel", 2, 14e-6)]
    rows[0]["p999_hi_s"], rows[1]["p999_lo_s"], rows[2]["p999_lo_s"] = (first_hi, second_lo,
                                                                          third_lo)
    for row in rows[1:]:
        row["p999_hi_s"] = 20e-6
    return pd.DataFrame(rows)


@pytest.mark.parametrize("second_lo, tied", [(11e-6, True), (11.5e-6, True),
                                             (np.nextafter(11.5e-6, 1.0), False)])
def test_a_second_solver_whose_interval_reaches_the_first_is_tied(second_lo, tied):
    """First place names every solver whose p99.9 interval reaches the first's (its lower end
    at or below the first's upper end, 11.5 us here); one just past it is not tied."""
    table = verdict_table(_tied(11.5e-6, second_lo))
    want = "daqp ≈ osqp" if tied else "daqp"
    assert recommendation(table) == [f"random, 1 kHz: k = 2: {want}"]


def test_ties_are_with_the_first_in_rank_order_and_not_chained():
    """clarabel's interval reaches osqp's but not daqp's: not tied for first; when it reaches
    daqp's too, the names come in rank order. Unknown intervals tie nothing."""
    table = verdict_table(_tied(11.5e-6, 11e-6, third_lo=12e-6))
    assert recommendation(table) == ["random, 1 kHz: k = 2: daqp ≈ osqp"]
    table = verdict_table(_tied(11.5e-6, 11e-6, third_lo=11e-6))
    assert recommendation(table) == ["random, 1 kHz: k = 2: daqp ≈ osqp ≈ clarabel"]
    table = verdict_table(_tied(float("nan"), 11e-6, third_lo=11e-6))
    assert recommendation(table) == ["random, 1 kHz: k = 2: daqp"]
    cells = _tied(11.5e-6, 11e-6)
    cells.loc[1, "p999_lo_s"] = float("nan")
    assert recommendation(verdict_table(cells)) == ["random, 1 kHz: k = 2: daqp"]


def test_the_summary_and_the_markdown_name_the_tie():
    from bench.analysis.verdict import summary

    table = verdict_table(_tied(11.5e-6, 11e-6))
    assert summary(table) == ["1 kHz: daqp ≈ osqp for every family and k"]
    text = verdict_markdown(table)
    assert "- 1 kHz: daqp ≈ osqp for every family and k" in text
    assert "≈ joining the solvers whose p99.9 interval overlaps the first's" in text
