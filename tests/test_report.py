"""bench.report: report.md tables with titles, non-empty PNGs, refusal of a wrong-schema CSV.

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

from bench.report import load_results, performance_profile, sgm_table, write_report


def _row(problem: str, solver: str, preset: str, mode: str, k: int, m: str, t: float,
         ok: bool = True) -> dict:
    tol = {"low": 1e-3, "mid": 1e-6}[preset]
    res = 0.1 * tol if ok else 10 * tol
    return {
        "problem": problem, "solver": solver, "settings": preset, "runtime": t, "found": ok,
        "primal_residual": res, "dual_residual": res, "duality_gap": res,
        "scenario": "random", "k": k, "m": m, "mode": mode, "build_time": 0.1 * t,
        "solve_time": 0.9 * t, "solve_time_p95": t, "iterations": 10,
        "time_eps": 5.0 * k if solver == "dualnet" else np.nan,
        "latency": 0.9 * t / k if solver == "dualnet" else np.nan,
        "optimality_gap": 0.0, "x_error": res, "bound_violation": 0.0,
        "status": "optimal" if ok else "max_iter",
    }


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
    meta = {"date": "2026-01-01", "machine": {"cpu": "test CPU", "python": "3.11",
                                               "libraries": {"numpy": "2.4"}},
            "config": {"time_limit_s": 1.0, "repeats": 3},
            "harness_overhead": {"median_s": 2e-6, "p95_s": 3e-6},
            "solvers": {"osqp": {"osqp": "1.1.3"}, "dualnet": {}}}
    (folder / "meta.json").write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The test data's folder and its report.md text (written once: plots take seconds)."""
    folder = tmp_path_factory.mktemp("results")
    _write_results(folder, _test_rows())
    return folder, write_report(folder).read_text()


def test_report_has_titled_tables_and_plots(report: tuple[Path, str]) -> None:
    results_dir, text = report
    for title in ("Success rate (%) at preset low", "Success rate (%) at preset mid",
                  "Shifted geometric means at preset mid, warm start (best = 1.0)",
                  "Median runtime per call [ms] vs k at m = 6, cold start",
                  "Median runtime per call [ms] vs m at k = 2, warm start",
                  "Median network latency (slowest module) [ms] vs k",
                  "Unsuccessful solves per solver", "Library and backend versions"):
        assert f"**{title}" in text, title
    # every table is preceded by a one-line bold title and a blank line
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("| ") and not lines[i - 1].startswith("|"):
            assert lines[i - 1] == "" and lines[i - 2].startswith("**"), lines[i - 2]
    assert "median 2 µs, p95 3 µs" in text and "CPU: test CPU" in text
    assert "| osqp | 1.1.3 |" in text and "failed solve: 1 s\n" in text
    for png in re.findall(r"\]\((\S+\.png)\)", text):
        assert (results_dir / png).stat().st_size > 1000, png
    assert {"time_vs_k.png", "time_vs_m.png", "profile_low.png", "profile_mid.png"} <= {
        p.name for p in results_dir.glob("*.png")}


def test_success_and_means_follow_the_rows(report: tuple[Path, str]) -> None:
    results_dir, text = report
    # dualnet fails the 2 k=8 problems of 14 at mid in each mode: 12/14 = 85.71 %
    assert re.search(r"\| dualnet \| 85\.71 \| 85\.71 \|", text)
    assert re.search(r"\| pinv \| 0 \| 0 \|", text)
    df = load_results(results_dir / "results.csv")
    rel, raw = sgm_table(df, "low", "cold", time_limit_s=1.0)
    assert rel["runtime"].min() == pytest.approx(1.0)
    assert rel["runtime"].idxmin() in ("dualnet", "osqp")
    assert rel.at["pinv", "runtime"] > 100  # every pinv solve counts as the 1 s time limit


def test_performance_profile_counts_only_successes(report: tuple[Path, str]) -> None:
    results_dir, _ = report
    df = load_results(results_dir / "results.csv")
    sub = df[(df["settings"] == "mid") & (df["mode"] == "cold")]
    profile, taus = performance_profile(sub)
    assert taus[0] == 1.0
    assert profile["pinv"].max() == 0.0
    assert profile["osqp"][-1] == 1.0 and profile["dualnet"][-1] == pytest.approx(12 / 14)


def test_wrong_schema_is_refused_naming_columns(tmp_path: Path) -> None:
    rows = [{k: v for k, v in r.items() if k not in ("latency", "mode")} for r in _test_rows()]
    _write_results(tmp_path, rows)
    with pytest.raises(ValueError, match="lacks the column.*mode, latency"):
        write_report(tmp_path)


def test_missing_results_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        write_report(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="found 0"):
        write_report(tmp_path)


def test_runner_success_column_is_used(tmp_path: Path) -> None:
    rows = _test_rows()[:3]
    for r in rows:  # an infeasible problem: giving up (found False) is the right answer
        r.update(found=False, success=r["solver"] == "pinv")
    _write_results(tmp_path, rows)
    df = load_results(tmp_path / "results.csv")
    assert df.set_index("solver")["success"].to_dict() == {
        "osqp": False, "dualnet": False, "pinv": True}


def test_cli_report_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from bench.cli import main

    assert main(["report", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "does not exist" in err
