"""Intervals over the unit that was sampled, and how often a rank claim holds.

The grid's problems are not independent draws: each set samples one trajectory (one team, one
task, along its laps), so neighbouring problems of a set are alike. The bootstrap here
resamples whole sets (clusters) of problems; where a group of problems comes from fewer than
`MIN_CLUSTERS` sets (a fixed team's family: one set), it resamples blocks of `BLOCK`
consecutive samples of each set instead, and says so. Every statistic is computed from the
multiplicity each resample gives each unit (a weighted mean, shifted geometric mean or
quantile), so all solvers of a group are resampled on the same draw of units, which is what a
rank interval needs.

scipy.stats.bootstrap draws the resamples (of the units' ids, percentile method, seeded); what
it cannot do is resample clusters of unequal size or several solvers on one draw, so the
statistic turns each resample of ids into unit weights by hand.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats as scipy_stats

__all__ = ["BLOCK", "Design", "MIN_CLUSTERS", "Sample", "cluster_interval", "design",
           "distribution", "interval", "rank_claims", "trajectory", "weighted"]

#: Fewest sets a group needs for the bootstrap to resample sets (else blocks within sets).
MIN_CLUSTERS = 4
#: Consecutive samples of one set per block where sets are too few.
BLOCK = 5
#: Resamples of every cluster bootstrap, and its seed (the same CSV gives the same report).
RESAMPLES = 2000
SEED = 0
#: Level of every interval.
LEVEL = 0.95


def trajectory(problems: pd.Series) -> pd.Series:
    """The set of each problem: its name less the trailing sample index
    ('random-k2-m6-seed1-b0.5-0094' -> 'random-k2-m6-seed1-b0.5')."""
    return problems.astype(str).str.replace(r"-\d+$", "", regex=True)


@dataclass(frozen=True)
class Design:
    """The resampling units of a group of problems: `unit` maps a problem to its unit's code
    (0..n_units-1); `text` says what a unit is ('17 sets', 'blocks of 5 samples in 1 set')."""

    unit: Mapping[str, int]
    n_units: int
    text: str


def design(problems: pd.Series, min_clusters: int = MIN_CLUSTERS, block: int = BLOCK
           ) -> Design:
    """Units over the distinct `problems`: their sets where there are at least
    `min_clusters`, else blocks of `block` consecutive samples (by sample index) of each set."""
    names = pd.Series(pd.unique(problems.astype(str)))
    sets = trajectory(names)
    n_sets = sets.nunique()
    if n_sets >= min_clusters:
        labels, text = sets, f"{n_sets} sets"
    else:
        index = pd.to_numeric(names.str.extract(r"-(\d+)$")[0], errors="coerce").fillna(0)
        order = index.groupby(sets).rank(method="first").astype(int) - 1
        labels = sets + "#" + (order // block).astype(str)
        text = (f"blocks of {block} consecutive samples in {n_sets} set"
                f"{'s' if n_sets != 1 else ''}")
    codes, uniques = pd.factorize(labels)
    return Design(dict(zip(names, codes.tolist(), strict=True)), len(uniques), text)


@dataclass(frozen=True)
class Sample:
    """One solver's values in a group, each with the code of its problem's unit."""

    values: np.ndarray
    units: np.ndarray

    @classmethod
    def of(cls, values: pd.Series, problems: pd.Series, d: Design) -> Sample:
        v = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float)
        u = problems.astype(str).map(d.unit).to_numpy(dtype=int)
        keep = np.isfinite(v)
        return cls(v[keep], u[keep])


def weighted(sample: Sample, counts: np.ndarray, kind: str, q: float = 0.5,
             shift: float = 0.0) -> np.ndarray:
    """The statistic of `sample` under unit multiplicities `counts` (..., n_units): "mean",
    "sgm" (shifted geometric mean, `shift`), "median" (np.median's under unit weights) or
    "quantile" (`q`, inverted CDF: the least value whose weighted share reaches q). NaN where
    a resample leaves the solver no value."""
    counts = np.asarray(counts, dtype=float)
    if sample.values.size == 0:
        return np.full(counts.shape[:-1], np.nan)
    if kind in ("mean", "sgm"):
        v = np.log(sample.values + shift) if kind == "sgm" else sample.values
        n_units = counts.shape[-1]
        sums = np.bincount(sample.units, weights=v, minlength=n_units)
        sizes = np.bincount(sample.units, minlength=n_units).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (counts @ sums) / (counts @ sizes)
        return np.exp(mean) - shift if kind == "sgm" else mean
    if kind in ("quantile", "median"):
        order = np.argsort(sample.values, kind="stable")
        w = counts[..., sample.units[order]]
        cum = np.cumsum(w, axis=-1)
        total = cum[..., -1:]
        last = sample.values.size - 1
        at = 0.5 if kind == "median" else q
        out = sample.values[order][np.minimum((cum < at * total).sum(axis=-1), last)]
        if kind == "median":  # the midpoint of the two middle values, as np.median
            upper = sample.values[order][np.minimum((cum <= at * total).sum(axis=-1), last)]
            out = 0.5 * (out + upper)
        return np.where(total[..., 0] > 0, out, np.nan)
    raise ValueError(f"unknown statistic {kind!r}; use mean, sgm, median or quantile.")


def distribution(stat: Callable[[np.ndarray], np.ndarray], n_units: int,
                 resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """The bootstrap distribution (outputs, resamples) of `stat`, a function of the unit
    multiplicities (resamples, n_units) -> (outputs, resamples); NaN with fewer than 2 units
    (nothing to resample)."""
    ids = np.arange(n_units)
    if n_units < 2:
        point = np.asarray(stat(np.ones((1, max(n_units, 1)))))
        return np.full((point.shape[0], resamples), np.nan)

    def statistic(sample: np.ndarray, axis: int = -1) -> np.ndarray:
        sample = np.moveaxis(sample, axis, -1)
        counts = (sample[..., None] == ids).sum(axis=-2)
        return np.asarray(stat(counts))

    with warnings.catch_warnings():  # only the distribution is used: scipy's own interval
        warnings.simplefilter("ignore", scipy_stats.DegenerateDataWarning)  # may be degenerate
        res = scipy_stats.bootstrap((ids,), statistic, n_resamples=resamples, batch=500,
                                    vectorized=True, method="percentile",
                                    rng=np.random.default_rng(seed))
    return np.atleast_2d(res.bootstrap_distribution)


def cluster_interval(values: pd.Series, problems: pd.Series, kind: str, q: float = 0.5,
                     shift: float = 0.0) -> tuple[float, float, float]:
    """(point, lo, hi) of one statistic of `values` (one per problem), sets resampled whole
    (`design`); NaNs where there is no finite value."""
    d = design(problems)
    s = Sample.of(values, problems, d)
    if s.values.size == 0:
        return np.nan, np.nan, np.nan
    point = float(weighted(s, np.ones(d.n_units), kind, q, shift))
    dist = distribution(lambda c: weighted(s, c, kind, q, shift)[None], d.n_units)
    lo, hi = interval(dist)
    return point, float(lo[0]), float(hi[0])


def interval(dist: np.ndarray, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval per output row of a bootstrap distribution (NaN-aware)."""
    tail = 100 * (1 - level) / 2
    with np.errstate(all="ignore"):
        if np.all(np.isnan(dist)):
            nan = np.full(dist.shape[0], np.nan)
            return nan, nan
        return (np.nanpercentile(dist, tail, axis=-1),
                np.nanpercentile(dist, 100 - tail, axis=-1))


def rank_claims(names: list[str], point: np.ndarray, dist: np.ndarray,
                level: float = LEVEL) -> pd.DataFrame:
    """Per solver (lower is better): its rank on the point estimates, the rank's interval
    over the resamples, the share of resamples in which that rank holds exactly, and the
    share in which it stays ahead of the next-ranked solver. NaN shares without resamples."""
    rank = scipy_stats.rankdata(point, method="min").astype(int)
    valid = ~np.isnan(dist).any(axis=0)
    draws = scipy_stats.rankdata(dist[:, valid], axis=0, method="min") if valid.any() else None
    order = np.argsort(point, kind="stable")
    nxt = {order[i]: order[i + 1] for i in range(len(order) - 1)}
    rows = {}
    tail = 100 * (1 - level) / 2
    for i, name in enumerate(names):
        row = {"rank": int(rank[i]), "rank lo": np.nan, "rank hi": np.nan,
               "held %": np.nan, "ahead of next %": np.nan}
        if draws is not None:
            row.update({"rank lo": float(np.percentile(draws[i], tail, method="lower")),
                        "rank hi": float(np.percentile(draws[i], 100 - tail,
                                                       method="higher")),
                        "held %": 100.0 * float(np.mean(draws[i] == rank[i]))})
            if i in nxt:
                row["ahead of next %"] = 100.0 * float(
                    np.mean(dist[i, valid] < dist[nxt[i], valid]))
        rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index")
