"""Intervals over the unit that was sampled, and how often a rank claim holds.

The grid's problems are not independent draws: each set samples one trajectory (one team, one
task, along its laps), so neighbouring problems of a set are alike. The bootstrap here
resamples whole sets (clusters) of problems; where a group of problems comes from fewer than
`MIN_CLUSTERS` sets (a fixed team's family: one set), it resamples blocks of `BLOCK`
consecutive samples of each set instead, and says so. Every statistic is computed from the
multiplicity each resample gives each unit (a weighted mean, shifted geometric mean or
quantile), so all solvers of a group are resampled on the same draw of units, which is what a
rank interval needs.

The resamples are the draws scipy.stats.bootstrap makes of the units' ids (percentile method,
seeded, in batches), made here directly as unit multiplicities: what scipy cannot do is
resample clusters of unequal size or several solvers on one draw, and counting its resampled
ids against every id costs ids x ids per resample (gigabytes at a thousand sets).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import sparse
from scipy import stats as scipy_stats

__all__ = ["BATCH", "BLOCK", "Design", "MIN_CLUSTERS", "Sample", "cluster_interval", "design",
           "difference_interval", "distribution", "interval", "rank_claims", "resample_counts",
           "trajectory", "weighted"]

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


#: The sets of the categories of the last few categorical problem columns (by identity: the
#: groups of one frame share its column's categories), so a group's design looks its
#: problems' sets up rather than parsing their names again.
_SETS: dict[int, tuple[pd.Index, pd.Series]] = {}


def _category_sets(categories: pd.Index) -> pd.Series:
    hit = _SETS.get(id(categories))
    if hit is None or hit[0] is not categories:
        if len(_SETS) >= 4:
            _SETS.pop(next(iter(_SETS)))
        hit = (categories, trajectory(pd.Series(categories)))
        _SETS[id(categories)] = hit
    return hit[1]


@dataclass(frozen=True)
class Design:
    """The resampling units of a group of problems: `names` are its distinct problems (in
    order of first appearance), `codes` the unit of each (0..n_units-1); `text` says what a
    unit is ('17 sets', 'blocks of 5 samples in 1 set'). Where the problems were categorical,
    `dtype` is theirs and `lut` the unit of each category (-1: not in the group)."""

    names: pd.Index
    codes: np.ndarray
    n_units: int
    text: str
    dtype: pd.CategoricalDtype | None = None
    lut: np.ndarray | None = None

    def units_of(self, problems: pd.Series) -> np.ndarray:
        """The unit code of each of `problems` (by category code where they share the
        design's categories: no name is looked up)."""
        if self.lut is not None and (problems.dtype is self.dtype
                                     or problems.dtype == self.dtype):
            codes = problems.cat.codes.to_numpy()
            units = np.where(codes >= 0, self.lut[codes], -1)
        else:
            pos = self.names.get_indexer(problems.astype(str))
            units = np.where(pos >= 0, self.codes[pos], -1)
        if (units < 0).any():
            raise ValueError("a problem outside the design's problems has no unit.")
        return units


def design(problems: pd.Series, min_clusters: int = MIN_CLUSTERS, block: int = BLOCK
           ) -> Design:
    """Units over the distinct `problems`: their sets where there are at least
    `min_clusters`, else blocks of `block` consecutive samples (by sample index) of each set."""
    categorical = isinstance(problems.dtype, pd.CategoricalDtype)
    if categorical:
        seen = pd.unique(problems.cat.codes.to_numpy())  # in order of first appearance
        seen = seen[seen >= 0]
        names = pd.Series(problems.cat.categories[seen]).astype(str)
        sets = _category_sets(problems.cat.categories).iloc[seen].reset_index(drop=True)
    else:
        names = pd.Series(pd.unique(problems)).astype(str)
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
    if not categorical:
        return Design(pd.Index(names), codes, len(uniques), text)
    lut = np.full(len(problems.cat.categories), -1)
    lut[seen] = codes
    return Design(pd.Index(names), codes, len(uniques), text, problems.dtype, lut)


@dataclass(frozen=True)
class Sample:
    """One solver's values in a group, each with the code of its problem's unit."""

    values: np.ndarray
    units: np.ndarray

    @classmethod
    def of(cls, values: pd.Series, problems: pd.Series, d: Design) -> Sample:
        v = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float)
        u = d.units_of(problems)
        keep = np.isfinite(v)
        return cls(v[keep], u[keep])

    @functools.cached_property
    def ranked(self) -> tuple[np.ndarray, np.ndarray]:
        """The values in ascending order (stable: ties keep their order) and their units."""
        order = np.argsort(self.values, kind="stable")
        return self.values[order], self.units[order]

    @functools.cached_property
    def _members(self) -> dict[tuple[int, int], sparse.csr_array]:
        return {}

    def members(self, n_units: int, size: int) -> sparse.csr_array:
        """Blocks of `size` consecutive ranked values x units: how many values of each unit
        each block holds (kept with the sample: every batch of resamples uses it)."""
        if (n_units, size) not in self._members:
            n = self.values.size
            self._members[n_units, size] = sparse.csr_array(
                (np.ones(n, dtype=np.int64), (np.arange(n) // size, self.ranked[1])),
                shape=(-(-n // size), n_units))
        return self._members[n_units, size]


def weighted(sample: Sample, counts: np.ndarray, kind: str, q: float = 0.5,
             shift: float = 0.0) -> np.ndarray:
    """The statistic of `sample` under unit multiplicities `counts` (..., n_units): "mean",
    "sgm" (shifted geometric mean, `shift`), "median" (np.median's under unit weights) or
    "quantile" (`q`, inverted CDF: the least value whose weighted share reaches q). NaN where
    a resample leaves the solver no value."""
    counts = np.asarray(counts)
    if sample.values.size == 0:
        return np.full(counts.shape[:-1], np.nan)
    if kind in ("mean", "sgm"):
        counts = np.asarray(counts, dtype=float)  # no copy of the (float) resample counts
        v = np.log(sample.values + shift) if kind == "sgm" else sample.values
        n_units = counts.shape[-1]
        sums = np.bincount(sample.units, weights=v, minlength=n_units)
        sizes = np.bincount(sample.units, minlength=n_units).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (counts @ sums) / (counts @ sizes)
        return np.exp(mean) - shift if kind == "sgm" else mean
    if kind in ("quantile", "median"):
        ranked = sample.ranked[0]
        at = 0.5 if kind == "median" else q
        cum = _Cumulative(sample, counts.reshape(-1, counts.shape[-1]))
        x = at * cum.total
        last = ranked.size - 1
        out = ranked[np.minimum(cum.count(x, below=True), last)]
        if kind == "median":  # the midpoint of the two middle values, as np.median
            out = 0.5 * (out + ranked[np.minimum(cum.count(x, below=False), last)])
        return np.where(cum.total > 0, out, np.nan).reshape(counts.shape[:-1])
    raise ValueError(f"unknown statistic {kind!r}; use mean, sgm, median or quantile.")


class _Cumulative:
    """The weighted cumulative count along values in ascending order, each value weighted by
    its unit's multiplicity in each resample (`counts`: rows x n_units), without forming it
    for every value: its sums at the ends of blocks of about sqrt(n) values come from one
    sparse product (exact: sums of integers), and only the block where a threshold is crossed
    is summed value by value."""

    def __init__(self, sample: Sample, counts: np.ndarray) -> None:
        self.units, self.counts, self.n = sample.ranked[1], counts, sample.values.size
        self.size = max(1, math.isqrt(self.n))
        member = sample.members(counts.shape[-1], self.size)
        self.ends = np.cumsum((member @ counts.T).T, axis=1)  # rows x blocks
        self.total = self.ends[:, -1]

    def count(self, x: np.ndarray, below: bool) -> np.ndarray:
        """Per row: how many values have a cumulative count < x (`below`) or <= x there
        (the cumulative count never falls, so these are the values before a crossing)."""
        ends = self.ends
        block = ((ends < x[:, None]) if below else (ends <= x[:, None])).sum(axis=1)
        at = np.minimum(block, ends.shape[1] - 1)
        start = at * self.size
        pos = start[:, None] + np.arange(self.size)
        inside = pos < self.n
        rows = np.arange(ends.shape[0])[:, None]
        weights = np.where(inside, self.counts[rows, self.units[np.minimum(pos, self.n - 1)]],
                           0.0)
        before = np.where(at > 0, ends[rows[:, 0], np.maximum(at - 1, 0)], 0.0)
        cum = before[:, None] + np.cumsum(weights, axis=1)
        hits = inside & ((cum < x[:, None]) if below else (cum <= x[:, None]))
        return np.where(block < ends.shape[1], start + hits.sum(axis=1), self.n)


#: Resamples drawn and evaluated at a time (scipy.stats.bootstrap's `batch` of the same draws).
BATCH = 500


#: Bytes of resample counts kept between groups (the most recently used sizes first).
COUNTS_CACHE_BYTES = 128 * 2**20
_COUNTS: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = {}


def resample_counts(n_units: int, resamples: int = RESAMPLES, seed: int = SEED
                    ) -> tuple[np.ndarray, ...]:
    """The unit multiplicities of every resample, in batches of BATCH (each (rows, n_units),
    whole numbers as float64, read-only): the draws scipy.stats.bootstrap makes of the ids
    0..n_units-1 with `rng=np.random.default_rng(seed)` and `batch=BATCH` (one
    `integers(0, n_units, (rows, n_units))` per batch), counted with one bincount rather than
    an ids x ids comparison. Kept (up to COUNTS_CACHE_BYTES): every group of the same size is
    resampled on the same draws."""
    key = (n_units, resamples, seed)
    if key in _COUNTS:
        _COUNTS[key] = _COUNTS.pop(key)  # most recent last
        return _COUNTS[key]
    rng = np.random.default_rng(seed)
    batches = []
    for start in range(0, resamples, BATCH):
        rows = min(BATCH, resamples - start)
        ids = rng.integers(0, n_units, (rows, n_units), dtype="int64")
        flat = (ids + n_units * np.arange(rows)[:, None]).ravel()
        counts = np.bincount(flat, minlength=rows * n_units).reshape(rows, n_units)
        counts = counts.astype(float)  # exact: small integers, the type the statistics use
        counts.flags.writeable = False
        batches.append(counts)
    _COUNTS[key] = tuple(batches)
    while sum(b.nbytes for v in _COUNTS.values() for b in v) > COUNTS_CACHE_BYTES \
            and len(_COUNTS) > 1:
        _COUNTS.pop(next(iter(_COUNTS)))
    return _COUNTS[key]


def distribution(stat: Callable[[np.ndarray], np.ndarray], n_units: int,
                 resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """The bootstrap distribution (outputs, resamples) of `stat`, a function of the unit
    multiplicities (resamples, n_units) -> (outputs, resamples), evaluated a batch at a time
    (`resample_counts`); NaN with fewer than 2 units (nothing to resample)."""
    if n_units < 2:
        point = np.asarray(stat(np.ones((1, max(n_units, 1)))))
        return np.full((point.shape[0], resamples), np.nan)
    parts = [np.asarray(stat(c)) for c in resample_counts(n_units, resamples, seed)]
    return np.atleast_2d(np.concatenate(parts, axis=-1))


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


def difference_interval(a: pd.Series, b: pd.Series, kind: str, q: float = 0.5
                        ) -> tuple[float, float, float]:
    """(point, lo, hi) of stat(b) - stat(a) for two solvers' values indexed by problem, over
    the problems both have, sets resampled whole and together (one draw for both: a paired
    interval, narrower than two intervals side by side wherever the two solvers find the same
    problems hard); NaNs without a common problem.

    Raises:
        ValueError: a problem appears twice in `a` or `b`.
    """
    if not (a.index.is_unique and b.index.is_unique):
        raise ValueError("each problem must appear once per solver to pair two solvers.")
    common = a.index.intersection(b.index)
    problems = pd.Series(common, index=common)
    d = design(problems)
    first, second = (Sample.of(x.loc[common], problems, d) for x in (a, b))

    def diff(c: np.ndarray) -> np.ndarray:
        return (weighted(second, c, kind, q) - weighted(first, c, kind, q))[None]

    ones = np.ones(d.n_units)
    point = float(weighted(second, ones, kind, q) - weighted(first, ones, kind, q))
    lo, hi = interval(distribution(diff, d.n_units))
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
