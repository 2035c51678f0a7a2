"""bench.analysis.results: success recomputed by the harness's own rule
(bench.measure.metrics.success_rule), and the performance profile's shares counted by a
search, equal to a comparison per tau.

The rows here are hand-made TEST DATA, not measurements.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bench.analysis import plots, results
from bench.measure import memory, metrics


def _frame(**columns) -> pd.DataFrame:
    base = {"preset": "low", "found": True, "status": "optimal", "primal_residual": 1e-4,
            "dual_residual": 1e-4, "duality_gap": 1e-4, "bound_violation": 0.0,
            "feasible": True, "success": True}
    n = max(len(v) for v in columns.values())
    return pd.DataFrame({c: columns.get(c, [base[c]] * n) for c in base})


def test_success_is_the_harness_rule_row_by_row() -> None:
    # low: eps_abs 1e-3. A found point within eps but with status max_iter, a bound
    # violated beyond eps, a bound at eps exactly (the near miss: a success), a NaN gap,
    # an infeasible problem certified, and one where something was found anyway.
    df = _frame(status=["optimal", "max_iter", "optimal", "optimal", "optimal", "infeasible",
                        "infeasible"],
                bound_violation=[0.0, 0.0, 2e-3, 1e-3, 0.0, np.nan, np.nan],
                duality_gap=[1e-4, 1e-4, 1e-4, 1e-4, np.nan, np.nan, np.nan],
                found=[True, True, True, True, True, False, True],
                feasible=[True, True, True, True, True, False, False])
    got = results.recompute_success(df)
    assert got.tolist() == [True, False, False, True, False, True, False]
    tol = metrics.get_preset("low").eps_abs
    want = [metrics.success_rule(r.found, r.status, r.primal_residual, r.dual_residual,
                                 r.duality_gap, r.bound_violation, r.feasible, tol)
            for r in df.itertuples()]
    assert got.tolist() == want


def test_an_unknown_preset_keeps_the_files_success() -> None:
    df = _frame(preset=["low", "custom", "custom"], success=[True, True, False],
                status=["max_iter", "max_iter", "optimal"])
    assert results.recompute_success(df).tolist() == [False, True, False]


@pytest.mark.parametrize("seed", [0, 1])
def test_profile_shares_equal_a_comparison_per_tau(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ratios = np.concatenate([1 + rng.exponential(size=50), [1.0, 2.0, np.inf, np.nan, np.nan]])
    taus = np.concatenate([np.logspace(0, 1, 30), [2.0]])  # a tau equal to a ratio
    want = np.array([(pd.Series(ratios) <= tau).mean() for tau in taus])
    np.testing.assert_array_equal(plots._share_within(ratios, taus), want)


def test_a_report_that_would_not_fit_is_refused_with_its_estimate(tmp_path, monkeypatch) -> None:
    from test_report import _test_rows, _write_results

    from bench.analysis import report

    _write_results(tmp_path, _test_rows())
    rows = len(_test_rows())
    need = rows * results.REPORT_ROW_BYTES
    with pytest.raises(ValueError, match=f"at least {rows} rows: a report of them needs about"):
        results.load_results(tmp_path / "results.csv", memory_bytes=need - 1)
    assert len(results.load_results(tmp_path / "results.csv", memory_bytes=need)) == rows
    monkeypatch.setattr(report, "available_bytes", lambda: need - 1)  # what write_report asks
    with pytest.raises(ValueError, match="more than the .* GB available"):
        report.write_report(tmp_path)
    assert not (tmp_path / "report.md").exists()
    assert memory.available_bytes() > 0
