"""bench.analysis.stats: the resamples are scipy.stats.bootstrap's own draws, counted per unit
without the ids x ids comparison, evaluated a batch at a time.

The values here are TEST DATA (seeded random numbers), not measurements.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from bench.analysis import stats


def _scipy_distribution(values: np.ndarray, units: np.ndarray, n_units: int, kind: str,
                        seed: int, resamples: int) -> np.ndarray:
    """The distribution the way it was first drawn: scipy.stats.bootstrap of the ids, each
    resample's counts found by comparing its ids with every id."""
    ids = np.arange(n_units)
    sample = stats.Sample(values, units)

    def statistic(draw: np.ndarray, axis: int = -1) -> np.ndarray:
        counts = (np.moveaxis(draw, axis, -1)[..., None] == ids).sum(axis=-2)
        return stats.weighted(sample, counts, kind, shift=1e-5)[None]

    res = scipy_stats.bootstrap((ids,), statistic, n_resamples=resamples, batch=stats.BATCH,
                                vectorized=True, method="percentile",
                                rng=np.random.default_rng(seed))
    return np.atleast_2d(res.bootstrap_distribution)


@pytest.mark.parametrize("kind", ["mean", "sgm", "median", "quantile"])
@pytest.mark.parametrize("n_units", [2, 7, 40])
def test_distribution_is_scipys_bootstrap_bit_for_bit(kind: str, n_units: int) -> None:
    rng = np.random.default_rng(n_units)
    units = rng.integers(0, n_units, size=5 * n_units)
    values = rng.lognormal(-10, 1, size=units.size)
    sample = stats.Sample(values, units)
    resamples = 1200  # three batches, the last one short
    ours = stats.distribution(lambda c: stats.weighted(sample, c, kind, shift=1e-5)[None],
                              n_units, resamples=resamples, seed=3)
    want = _scipy_distribution(values, units, n_units, kind, 3, resamples)
    assert ours.shape == (1, resamples)
    np.testing.assert_array_equal(ours, want)
    other = stats.distribution(lambda c: stats.weighted(sample, c, kind, shift=1e-5)[None],
                               n_units, resamples=resamples, seed=4)
    assert not np.array_equal(other, want)  # the seed matters: the match is not vacuous


def test_resample_counts_sum_to_the_units_and_are_cached_read_only() -> None:
    batches = stats.resample_counts(9, resamples=1100, seed=0)
    assert [b.shape for b in batches] == [(500, 9), (500, 9), (100, 9)]
    assert all((b.sum(axis=1) == 9).all() for b in batches)
    assert stats.resample_counts(9, resamples=1100, seed=0) is batches
    with pytest.raises(ValueError):
        batches[0][0, 0] = 3


def test_counts_pushed_out_of_the_cache_are_drawn_again_the_same(monkeypatch) -> None:
    monkeypatch.setattr(stats, "_COUNTS", {})
    monkeypatch.setattr(stats, "COUNTS_CACHE_BYTES", 60 * 500 * 8)  # one batch of 50 units
    first = stats.resample_counts(50, resamples=500, seed=0)
    stats.resample_counts(40, resamples=500, seed=0)  # pushes the 50 out
    assert list(stats._COUNTS) == [(40, 500, 0)]
    again = stats.resample_counts(50, resamples=500, seed=0)
    assert again is not first
    np.testing.assert_array_equal(again[0], first[0])


def test_fewer_than_two_units_give_no_interval() -> None:
    dist = stats.distribution(lambda c: c.sum(axis=-1)[None], 1)
    assert dist.shape == (1, stats.RESAMPLES) and np.isnan(dist).all()
    point, lo, hi = stats.cluster_interval(pd.Series([1.0, 2.0]), pd.Series(["a-0", "a-1"]),
                                           "mean")
    assert point == 1.5 and np.isnan(lo) and np.isnan(hi)


def _direct(sample: stats.Sample, counts: np.ndarray, kind: str, q: float) -> np.ndarray:
    """The weighted quantile as first written: the cumulative weight at every sorted value."""
    order = np.argsort(sample.values, kind="stable")
    cum = np.cumsum(np.asarray(counts, dtype=float)[..., sample.units[order]], axis=-1)
    total = cum[..., -1:]
    last = sample.values.size - 1
    at = 0.5 if kind == "median" else q
    out = sample.values[order][np.minimum((cum < at * total).sum(axis=-1), last)]
    if kind == "median":
        upper = sample.values[order][np.minimum((cum <= at * total).sum(axis=-1), last)]
        out = 0.5 * (out + upper)
    return np.where(total[..., 0] > 0, out, np.nan)


@pytest.mark.parametrize("n", [1, 2, 3, 15, 16, 17, 250])
@pytest.mark.parametrize(("kind", "q"), [("median", 0.5), ("quantile", 0.999),
                                         ("quantile", 0.5), ("quantile", 1.0),
                                         ("quantile", 0.0)])
def test_blocked_quantile_equals_the_direct_cumulative_sum(n: int, kind: str, q: float) -> None:
    rng = np.random.default_rng(n)
    n_units = max(1, n // 3)
    values = np.round(rng.lognormal(size=n), 1)  # rounded: ties between values
    sample = stats.Sample(values, rng.integers(0, n_units, size=n))
    counts = rng.integers(0, 3, size=(300, n_units))  # zeros: units left out of a resample
    counts[0] = 0  # a resample that leaves no value: NaN
    got = stats.weighted(sample, counts, kind, q=q)
    np.testing.assert_array_equal(got, _direct(sample, counts, kind, q))
    empty = counts @ np.bincount(sample.units, minlength=n_units) == 0
    assert empty[0] and (np.isnan(got) == empty).all()
    one = stats.weighted(sample, np.ones(n_units), kind, q=q)
    assert one.shape == () and one == _direct(sample, np.ones(n_units), kind, q)


@pytest.mark.parametrize("n_sets", [2, 6])  # blocks within sets, and whole sets
def test_a_categorical_column_gets_the_design_of_its_text(n_sets: int) -> None:
    rng = np.random.default_rng(n_sets)
    names = [f"random-k2-m6-seed{s}-b0.5-{i:04d}" for s in range(n_sets) for i in range(12)]
    problems = pd.Series(rng.permutation(names * 3))  # every problem thrice, shuffled
    text, cats = problems.astype(str), problems.astype("category")
    plain, coded = stats.design(text), stats.design(cats)
    assert coded.text == plain.text and coded.n_units == plain.n_units
    assert coded.names.tolist() == plain.names.tolist()
    np.testing.assert_array_equal(coded.codes, plain.codes)
    part = cats[cats.index % 5 == 1]  # a group's rows: the frame's categories, fewer rows
    np.testing.assert_array_equal(coded.units_of(part), plain.units_of(text[part.index]))
    assert coded.lut is not None and plain.lut is None
    with pytest.raises(ValueError, match="no unit"):
        plain.units_of(pd.Series(["elsewhere-0001"]))


def _paired(slower) -> tuple[pd.Series, pd.Series]:
    """Two solvers' times on the same 40 problems (8 sets of 5), spread over a decade: 'b'
    is `slower(t, hardest)` of 'a''s t, `hardest` True on a's slowest problem."""
    times = 10e-6 * 10 ** np.random.default_rng(4).uniform(0, 1, 40)
    index = [f"transport-k2-s{j // 5}-{j % 5:04d}" for j in range(40)]
    b = [slower(t, t == times.max()) for t in times]
    return pd.Series(times, index=index), pd.Series(b, index=index)


def test_the_paired_difference_sees_what_two_intervals_side_by_side_do_not() -> None:
    """b 2% slower than a on every problem: their p99.9 intervals, each alone, overlap; the
    paired interval of the difference (one draw of sets for both) lies above 0. The near
    miss: equal on the hardest problem (the one that makes a's p99.9), the paired interval
    reaches exactly 0."""
    a, b = _paired(lambda t, hardest: 1.02 * t)
    (_, lo_a, hi_a), (_, lo_b, hi_b) = (
        stats.cluster_interval(x, x.index.to_series(), "quantile", q=0.999) for x in (a, b))
    assert lo_b <= hi_a and lo_a <= hi_b
    point, lo, hi = stats.difference_interval(a, b, "quantile", 0.999)
    assert 0 < lo <= point <= hi
    point, lo, _ = stats.difference_interval(*_paired(lambda t, hardest: t if hardest else
                                                      1.02 * t), "quantile", 0.999)
    assert lo == 0.0
    flipped = stats.difference_interval(b, a, "quantile", 0.999)
    assert flipped[2] < 0  # b - a, not a - b


def test_a_problem_twice_cannot_be_paired() -> None:
    a = pd.Series([1.0, 2.0], index=["s-0001", "s-0001"])
    with pytest.raises(ValueError, match="once per solver"):
        stats.difference_interval(a, a.iloc[:1], "quantile", 0.999)
    point, lo, hi = stats.difference_interval(a.iloc[:1], pd.Series([1.0], index=["t-0001"]),
                                              "quantile", 0.999)
    assert np.isnan([point, lo, hi]).all()
