"""bench.analysis.report: titled tables, intervals, two shifts, feasible/infeasible success apart,
the verdict first, set-resampled aggregates, the HTML twin, the timing columns, host groups,
warnings on NaN runtimes and duplicates, refusal of a wrong CSV.

The results here are hand-made TEST DATA (not measurements): a k sweep at m = 6 and an m sweep
at k = 2, three solvers, two presets, cold and warm, with known successes and failures.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.analysis import report
from bench.analysis.report import load_results, performance_profile, sgm_table, write_report
from bench.run.store import COLUMNS


def _row(problem: str, solver: str, preset: str, mode: str, k: int, m: str, t: float,
         ok: bool = True, **kw) -> dict:
    tol = {"low": 1e-3, "mid": 1e-6}[preset]
    res = 0.1 * tol if ok else 10 * tol
    row = {
        "problem": problem, "solver": solver, "preset": preset, "runtime": t, "found": ok,
        "primal_residual": res, "dual_residual": res, "duality_gap": res,
        "scenario": "random", "k": k, "m": m, "n": 3, "mode": mode, "call_time": t + 2e-6,
        "prepare_time": 3e-6, "solve_time": 0.9 * t, "runtime_p95": 1.2 * t, "repeats": 5,
        "iterations": 10, "time_eps": 5.0 * k if solver == "dualnet" else np.nan,
        "latency": 0.9 * t / k if solver == "dualnet" else np.nan,
        "optimality_gap": 0.0, "x_error": res, "bound_violation": 0.0,
        "status": "optimal" if ok else "max_iter", "success": ok, "found_disagrees": False,
        "feasible": True, "margin": np.nan, "kappa_free": np.nan, "duals": "solver",
        "peak_memory": np.nan, "host": "box",
        "cpu": "test CPU", "reason": "",
    }
    return {**row, **kw}


def _test_rows() -> list[dict]:
    rows = []
    grid = [(k, "6") for k in (1, 2, 4, 8)] + [(2, m) for m in ("4", "10", "4-6-7")]
    for preset in ("low", "mid"):
        for mode in ("cold", "warm"):
            for k, m in grid:
                for j in range(2):
                    name = f"random_k{k}_m{m}_{j}"
                    rows.append(_row(name, "osqp", preset, mode, k, m, 1e-4 * k))
                    rows.append(_row(name, "dualnet", preset, mode, k, m, 2e-4,
                                     ok=not (preset == "mid" and k == 8)))
                    rows.append(_row(name, "pinv", preset, mode, k, m, 5e-5, ok=False))
    return rows


def _write_results(folder: Path, rows: list[dict]) -> None:
    pd.DataFrame(rows).to_csv(folder / "results.csv", index=False)
    meta = {"date": "2026-01-01", "status": "finished",
            "machine": {"cpu": "test CPU", "python": "3.11", "libraries": {"numpy": "2.4"}},
            "config": {"time_limit_s": 1.0, "repeats": 3},
            "harness_overhead": {"median_s": 2e-6, "p95_s": 3e-6},
            "solvers": {"osqp": {"osqp": "1.1.3"}, "dualnet": {}}}
    (folder / "meta.json").write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The test data's folder and its report.md text (written once: plots take seconds)."""
    folder = tmp_path_factory.mktemp("results")
    _write_results(folder, _test_rows())
    return folder, write_report(folder).read_text()


def test_report_has_titled_tables_and_plots(written: tuple[Path, str]) -> None:
    results_dir, text = written
    for title in ("Success rate (%) at preset low", "Success rate (%) at preset mid",
                  "Shifted geometric means at preset mid, warm start (host box, CPU test CPU)",
                  "Per-call times [µs] at preset mid, cold start",
                  "Median runtime per call [µs] vs k at m = 6, cold start",
                  "Median runtime per call [µs] vs m at k = 2, warm start",
                  "Median network latency (slowest module) [µs] vs k",
                  "Unsuccessful solves per solver", "Library and backend versions"):
        assert f"**{title}" in text, title
    lines = text.splitlines()
    for i, line in enumerate(lines):  # every table follows a bold title and a blank line
        if line.startswith("| ") and not lines[i - 1].startswith("|"):
            assert lines[i - 1] == "" and lines[i - 2].startswith("**"), lines[i - 2]
    assert "median 2 µs, p95 3 µs" in text and "CPU: test CPU" in text
    assert "| osqp | 1.1.3 |" in text and "failed solve: 1 s\n" in text
    assert "compared only within one host and CPU" in text and "Warning" not in text
    for png in re.findall(r"\]\((\S+\.png)\)", text):
        assert (results_dir / png).stat().st_size > 1000, png
    assert {"time_vs_k.png", "time_vs_m.png", "profile_low.png", "profile_mid.png"} <= {
        p.name for p in results_dir.glob("*.png")}


def test_report_of_the_test_data_is_unchanged(written: tuple[Path, str]) -> None:
    """The hand-made rows' report equals the one the code wrote before its reading and
    resampling were made cheaper (tests/data/report_golden/hand.md; seeds fixed)."""
    from test_report_golden import GOLDEN, assert_same_text

    assert_same_text(written[1], GOLDEN / "hand.md")


def test_success_follows_the_rows(written: tuple[Path, str]) -> None:
    _, text = written
    # dualnet fails the 2 k=8 problems of 14 at mid in each mode: 12/14 = 85.71 %
    assert re.search(r"\| dualnet \| 85\.71 \(14\) \| 85\.71 \(14\) \|", text)
    assert re.search(r"\| pinv \| 0 \(14\) \| 0 \(14\) \|", text)  # n beside every rate


def test_means_state_both_shifts_and_the_time_limit(written: tuple[Path, str]) -> None:
    results_dir, text = written
    df = load_results(results_dir / "results.csv")
    table, raw = sgm_table(df, "low", "cold", time_limit_s=1.0)
    assert list(raw.columns) == [1e-5, 10.0]
    # pinv fails everything: every solve charged at the 1 s limit, at either shift
    assert raw.at["pinv", 1e-5] == pytest.approx(1.0) and raw.at["pinv", 10.0] == pytest.approx(1.0)
    assert table.at["pinv", "rank (10 µs)"] == 3
    # shift 10 us, osqp's runtimes 1e-4 k: exp(mean log(1e-4 k + 1e-5)) - 1e-5 over the grid
    ks = np.array([1, 1, 2, 2, 4, 4, 8, 8, 2, 2, 2, 2, 2, 2])
    want = np.exp(np.mean(np.log(1e-4 * ks + 1e-5))) - 1e-5
    assert raw.at["osqp", 1e-5] == pytest.approx(want)
    assert "shift 10 µs (the scale of the work) and 10 s (qpbenchmark's)" in text
    assert "charged at the 1 s time limit" in text


def test_the_ranking_change_with_the_shift_is_named(tmp_path: Path) -> None:
    # fast fails 1 of 20 solves (charged 1 s); steady takes 1 ms always. Shift 10 us: fast's
    # 19 solves at 1 us win; shift 10 s: the mean is arithmetic and the 1 s failure loses.
    rows = [_row(f"p{i}", "fast", "low", "cold", 2, "6", 1e-6, ok=i > 0) for i in range(20)]
    rows += [_row(f"p{i}", "steady", "low", "cold", 2, "6", 1e-3) for i in range(20)]
    df = load_results(_csv(tmp_path, rows))
    _, raw = sgm_table(df, "low", "cold", 1.0)
    moved = report.rank_changes(raw)
    assert moved == ["fast: 1 at 10 µs, 2 at 10 s", "steady: 2 at 10 µs, 1 at 10 s"]
    # a near miss: with no failure the rankings agree at both shifts, and none is named
    df.loc[:, "success"] = True
    assert report.rank_changes(sgm_table(df, "low", "cold", 1.0)[1]) == []


def test_tables_carry_reproducible_bootstrap_intervals(written: tuple[Path, str]) -> None:
    results_dir, _ = written
    df = load_results(results_dir / "results.csv")
    first = report.timing_table(df, "low", "cold")
    assert first.equals(report.timing_table(df, "low", "cold"))  # seeded
    cell = first.at["osqp", "runtime median"]
    point, lo, hi = map(float, re.match(r"(\S+) \[(\S+), (\S+)\]", cell).groups())
    assert lo <= point <= hi and lo < hi  # osqp's runtimes differ across k
    assert first.at["osqp", "overhead median"].startswith("2 [")  # call_time - runtime = 2 us
    assert first.at["dualnet", "latency median"] != "—"
    assert first.at["osqp", "latency median"] == "—"


def test_warm_tables_mark_solvers_that_cannot_warm_start(monkeypatch) -> None:
    flags = {"pinv": False, "osqp": True}
    monkeypatch.setattr(report, "warm_starts", lambda name: flags.get(name))
    assert report._warm_label("pinv", "warm") == "pinv *"
    assert report._warm_label("osqp", "warm") == "osqp"
    assert report._warm_label("gone", "warm") == "gone ?"
    assert report._warm_label("pinv", "cold") == "pinv"


def test_infeasible_success_needs_reported_infeasibility(tmp_path: Path) -> None:
    # on an infeasible problem: "infeasible" succeeds; error and time_limit fail even though
    # nothing was found, and even where an older CSV's success column says otherwise
    rows = [_row("bad", s, "low", "cold", 2, "6", 1e-4, ok=False, feasible=False,
                 status=st, success=True, primal_residual=np.inf)
            for s, st in (("a", "infeasible"), ("b", "error"), ("c", "time_limit"))]
    rows += [_row("good", s, "low", "cold", 2, "6", 1e-4) for s in ("a", "b", "c")]
    df = load_results(_csv(tmp_path, rows))
    assert df[df["problem"] == "bad"].set_index("solver")["success"].to_dict() == {
        "a": True, "b": False, "c": False}
    assert any("success column disagrees" in w for w in df.attrs["warnings"])
    table = report.success_table(df, "low")
    assert list(table.columns) == ["cold, feasible", "cold, infeasible"]
    assert table["cold, infeasible"].to_dict() == {"a": 100.0, "b": 0.0, "c": 0.0}
    assert table["cold, feasible"].to_dict() == {"a": 100.0, "b": 100.0, "c": 100.0}


def test_duplicates_and_nan_runtimes_are_warned_and_counted_once(tmp_path: Path) -> None:
    rows = [_row(f"p{i}", "osqp", "low", "cold", 2, "6", 1e-4) for i in range(3)]
    rows.append(_row("p0", "osqp", "low", "cold", 2, "6", 9e-4))  # the same key again
    rows.append(_row("p3", "osqp", "low", "cold", 2, "6", np.nan))
    df = load_results(_csv(tmp_path, rows))
    assert len(df) == 4 and df.set_index("problem").at["p0", "runtime"] == 9e-4
    warnings = " ".join(df.attrs["warnings"])
    assert "1 duplicate row" in warnings and "1 row(s) with a NaN runtime (osqp 1)" in warnings
    text = write_report(tmp_path).read_text()
    assert "> Warning: 1 duplicate row" in text
    # a near miss: a clean file carries no warning
    assert load_results(_csv(tmp_path, rows[:3])).attrs["warnings"] == []


def test_times_are_grouped_by_host(tmp_path: Path) -> None:
    rows = [_row(f"p{i}", "osqp", "low", "cold", 2, "6", 1e-4) for i in range(3)]
    rows += [_row(f"q{i}", "osqp", "low", "cold", 2, "6", 1e-3, host="other", cpu="B")
             for i in range(3)]
    text = write_report(_csv(tmp_path, rows).parent).read_text()
    assert "at preset low, cold start (host box, CPU test CPU)" in text
    assert "at preset low, cold start (host other, CPU B)" in text


def test_performance_profile_counts_only_successes(written: tuple[Path, str]) -> None:
    results_dir, _ = written
    df = load_results(results_dir / "results.csv")
    sub = df[(df["preset"] == "mid") & (df["mode"] == "cold")]
    profile, taus = performance_profile(sub)
    assert taus[0] == 1.0
    assert profile["pinv"].max() == 0.0
    assert profile["osqp"][-1] == 1.0 and profile["dualnet"][-1] == pytest.approx(12 / 14)


def test_wrong_schema_is_refused_naming_columns(tmp_path: Path) -> None:
    rows = [{k: v for k, v in r.items() if k not in ("latency", "mode")} for r in _test_rows()]
    _write_results(tmp_path, rows)
    with pytest.raises(ValueError, match="lacks the column.*mode, latency"):
        write_report(tmp_path)
    assert set(_row("p", "s", "low", "cold", 1, "6", 1.0)) == set(COLUMNS)


@pytest.mark.parametrize("column, value, message", [
    ("solver", "", "column solver is empty"),
    ("x_error", "abc", "column x_error holds 'abc', not a number"),
    ("iterations", "many", "column iterations holds 'many', not a number"),
])
def test_malformed_cells_are_refused_naming_the_column(tmp_path: Path, column: str,
                                                       value: str, message: str) -> None:
    rows = _test_rows()
    rows[3] = {**rows[3], column: value}
    _write_results(tmp_path, rows)
    with pytest.raises(ValueError, match=f"line 5: {message}"):
        load_results(tmp_path / "results.csv")
    _write_results(tmp_path, _test_rows())  # the near miss: the same rows untouched load
    assert len(load_results(tmp_path / "results.csv")) == len(rows)


def test_a_gzipped_results_csv_is_read_as_the_csv(tmp_path: Path) -> None:
    import gzip
    import shutil

    _write_results(tmp_path, _test_rows())
    with open(tmp_path / "results.csv", "rb") as src, \
            gzip.open(tmp_path / "results.csv.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    plain = load_results(tmp_path / "results.csv")
    (tmp_path / "results.csv").unlink()
    assert report.find_results_csv(tmp_path).name == "results.csv.gz"
    pd.testing.assert_frame_equal(load_results(tmp_path / "results.csv.gz"), plain)


def test_meta_that_is_not_an_object_is_refused(tmp_path: Path) -> None:
    _write_results(tmp_path, _test_rows())
    (tmp_path / "meta.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a run's meta JSON.*list"):
        write_report(tmp_path)


def test_missing_results_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        write_report(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="found 0"):
        write_report(tmp_path)


def test_cli_report_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from bench.cli.main import main

    assert main(["report", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "does not exist" in err


def _csv(folder: Path, rows: list[dict]) -> Path:
    _write_results(folder, rows)
    return folder / "results.csv"


def test_precision_sweep_feeds_the_report(tmp_path: Path) -> None:
    from bench.analysis import precision

    df = precision.sweep(["dualnet", "exact"], tolerances=(1e-2, 1e-6), teams=(1,), count=2,
                         repeats=1)
    assert list(df.columns) == list(precision.COLUMNS) and len(df) > 0
    net = df[df["solver"] == "dualnet"].groupby("tolerance")["kkt"].max()
    assert net[1e-6] <= 1e-6 < net[1e-2] <= 1e-2  # the network stops where it is told
    assert (df["runtime"] > 0).all()
    df.to_csv(tmp_path / precision.CSV_NAME, index=False)
    _write_results(tmp_path, _test_rows()[:6])
    text = write_report(tmp_path).read_text()
    assert "## Work-precision diagrams" in text
    assert "![Work-precision diagrams](precision.png)" in text
    assert (tmp_path / "precision.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="tolerances must be numbers in"):
        precision.sweep(["exact"], tolerances=(0.0,))
    assert not any(s.startswith("qpsolvers:") or s in precision.SLOW
                   for s in precision.default_solvers())


# --- the verdict first, the HTML twin, aggregates that say what they rest on ----------------
def test_the_report_opens_with_the_verdict(written: tuple[Path, str]) -> None:
    _, text = written
    verdict_at = text.index("## Verdict: which solver for a control loop")
    assert verdict_at < text.index("## Measurement conditions") < text.index("## Preset")
    assert text.index("# dualnet-bench report") < verdict_at
    # at mid, warm: osqp calls take 0.1 ms x k + 2 us, dualnet's 0.202 ms (failing k = 8),
    # pinv fails everything; a 1 kHz loop's 0.5 ms budget leaves k = 8 to none, 500 Hz's to
    # osqp; at k = 2 both take 0.202 ms: tied
    assert ("- 1 kHz: dualnet ≈ osqp for every family and k, except random m=6: k = 1: osqp; "
            "k = 2: dualnet ≈ osqp; k = 4: dualnet; k = 8: none\n") in text
    assert ("- 500 Hz: dualnet ≈ osqp for every family and k, except random m=6: k = 1: osqp; "
            "k = 2: dualnet ≈ osqp; k = 4: dualnet; k = 8: osqp\n") in text
    assert "| random m=6 | 4 | 1 kHz | dualnet 202 [202, 202] µs, 100% of 2 | osqp 402" in text


def test_the_html_report_is_the_markdown_one_self_contained(written: tuple[Path, str]) -> None:
    folder, text = written
    page = (folder / "report.html").read_text()
    assert page.count("<table") == text.count("\n|---") and "<h2>Verdict" in page
    assert page.count("data:image/png;base64,") == len(re.findall(r"!\[", text))
    assert not re.search(r"(src|href)=\"(?!data:)", page)


def test_family_aggregates_rank_and_say_their_units(written: tuple[Path, str]) -> None:
    _, text = written
    assert "**Runtime per family at preset low, cold start (host box, CPU test CPU)**" in text
    assert "**Rank claims, pooled, at preset mid, warm start" in text
    # 14 problems, each its own set (no sample index in the names): resampled as 14 sets
    assert "pooled: 14 problems, resampled as 14 sets" in text
    assert "Resampled as 14 sets." in text


def _set_rows(solver: str, times: list[list[float]], **kw) -> list[dict]:
    """One row per problem: set i of `times` holds the runtimes of its samples."""
    return [_row(f"random-k2-m6-seed{i}-b0.5-{j:04d}", solver, "low", "cold", 2, "6", t, **kw)
            for i, ts in enumerate(times) for j, t in enumerate(ts)]


def test_cluster_intervals_are_wider_than_over_problems() -> None:
    from bench.analysis import stats

    rng = np.random.default_rng(1)
    level = rng.lognormal(0, 1, size=8)  # 8 sets, each at its own level, 10 samples alike
    values = pd.Series(np.repeat(level, 10) * (1 + 0.01 * rng.standard_normal(80)))
    sets = pd.Series([f"s{i}-{j:04d}" for i in range(8) for j in range(10)])
    alone = pd.Series([f"p{i}_{j}" for i in range(8) for j in range(10)])  # 80 "sets"
    _, lo_c, hi_c = stats.cluster_interval(values, sets, "mean")
    _, lo_p, hi_p = stats.cluster_interval(values, alone, "mean")
    assert hi_c - lo_c > 2 * (hi_p - lo_p)
    assert stats.design(sets).text == "8 sets"
    assert stats.design(sets[:20]).text == "blocks of 5 consecutive samples in 2 sets"


def test_weighted_statistics_match_numpy_at_unit_weights() -> None:
    from bench.analysis import stats

    v = np.array([5.0, 1.0, 3.0, 2.0, 8.0, 4.0])
    d = stats.design(pd.Series([f"a-{i:04d}" for i in range(6)]), min_clusters=1)
    s = stats.Sample(v, np.zeros(6, dtype=int))
    one = np.ones(d.n_units)
    assert stats.weighted(s, one, "median") == np.median(v)
    assert stats.weighted(s, one, "quantile", q=0.9) == np.quantile(v, 0.9,
                                                                   method="inverted_cdf")
    assert stats.weighted(s, one, "sgm", shift=1.0) == pytest.approx(
        np.exp(np.mean(np.log(v + 1))) - 1)
    with pytest.raises(ValueError, match="unknown statistic"):
        stats.weighted(s, one, "mode")


def test_rank_claims_count_the_resamples_that_keep_them() -> None:
    from bench.analysis import aggregates

    # a: 10 us in every set; b: 20 us in every set (always 2nd); c and d swap set by set
    # (c at 30/50, d at 50/30): their order rests on which sets a resample draws
    rows = (_set_rows("a", [[1e-5] * 5] * 8) + _set_rows("b", [[2e-5] * 5] * 8)
            + _set_rows("c", [[3e-5] * 5, [5e-5] * 5] * 4)
            + _set_rows("d", [[5e-5] * 5, [3e-5] * 5] * 4))
    df = pd.DataFrame(rows)
    table, units = aggregates.group_aggregates(df, 1.0)
    assert units == "8 sets"
    assert table.loc["a", "held %"] == 100 and table.loc["b", "held %"] == 100
    assert table.loc["a", "ahead of next %"] == 100
    assert 20 < table.loc["c", "ahead of next %"] < 80  # a coin, not a claim
    assert table.loc["c", "rank lo"] == 3 and table.loc["d", "rank hi"] == 4


def test_rank_table_carries_call_time_accuracy_and_the_prepare_flag() -> None:
    from bench.analysis import aggregates

    # quick: fastest timed region but 1 ms of whole call and 100x its runtime prepared
    rows = (_set_rows("quick", [[1e-6] * 5] * 4, call_time=1e-3, prepare_time=1e-4,
                      primal_residual=1e-16, dual_residual=1e-16, duality_gap=1e-16)
            + _set_rows("plain", [[1e-5] * 5] * 4, call_time=1.1e-5, prepare_time=1e-6))
    table, _ = aggregates.rank_table(pd.DataFrame(rows), 1.0)
    assert table.loc["quick", "runtime rank [95%]"].startswith("1 ")
    assert table.loc["quick", "call_time rank [95%]"].startswith("2 ")
    assert table.loc["quick", "median max residual"] == "1.00e-16"  # not floored at 1e-3
    assert table.loc["plain", "median max residual"] == "1.00e-04"
    assert table.loc["quick", "prepare / runtime"] == "100 !"
    assert table.loc["plain", "prepare / runtime"] == "0.1"
    assert table.loc["quick", "success % (n)"] == "100 (20)"
