"""bench.analysis.verdict: qualifying solvers ranked by p99.9, the recommendation per range of
k, the one-screen Markdown. The cells here are hand-made TEST DATA (not measurements)."""

from __future__ import annotations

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
    cells.loc[(cells["solver"] == "osqp") & (cells["k"] == 16), "p999_s"] = 500e-6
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
