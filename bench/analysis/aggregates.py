"""Aggregates that say what they rest on: per scenario family beside the pooled one, intervals
over whole problem sets, rank claims with the share of resamples that keep them, the timed
region beside the whole call, the accuracy delivered (not floored at the tolerance), and
set-up work that dwarfs the solve.

Runtimes are shifted geometric means at the work's shift (bench.measure.metrics), every
unsuccessful solve charged at the time limit; intervals and rank shares come from the cluster
bootstrap of bench.analysis.stats (one draw of units for every solver of a group). Only solvers
measured on every problem of a group are ranked; the others (an evenly spread subset) are
shown unranked.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from bench.analysis import stats
from bench.analysis.results import RESIDUALS
from bench.analysis.tables import fmt, markdown_table
from bench.measure import metrics

__all__ = ["POOLED", "PREPARE_RATIO", "family_table", "group_aggregates", "rank_table",
           "sections"]

#: The label of the aggregate over every family.
POOLED = "pooled"
#: prepare_time above this many runtimes (medians) is flagged.
PREPARE_RATIO = 10.0
SHIFT_S = metrics.WORK_SHIFT_S


def _charged(g: pd.DataFrame, column: str, time_limit_s: float) -> pd.Series:
    t = pd.to_numeric(g[column], errors="coerce")
    return pd.Series(metrics.charged_runtimes(t, g["success"], time_limit_s), index=g.index)


def group_aggregates(sub: pd.DataFrame, time_limit_s: float, column: str = "runtime"
                     ) -> tuple[pd.DataFrame, str]:
    """Per solver of one group of rows (one preset and mode): n, success share, the charged
    shifted geometric mean of `column` (s) with its cluster interval, and (for the solvers on
    every problem) the rank claims of `stats.rank_claims`. Returns (table, what a unit is)."""
    d = stats.design(sub["problem"])
    every = sub["problem"].nunique()
    samples, full = {}, []
    for solver, g in sub.groupby("solver", sort=True):
        samples[solver] = stats.Sample.of(_charged(g, column, time_limit_s), g["problem"], d)
        if g["problem"].nunique() == every:
            full.append(solver)
    names = list(samples)
    ones = np.ones(d.n_units)
    point = np.array([stats.weighted(samples[s], ones, "sgm", shift=SHIFT_S) for s in names])
    dist = stats.distribution(lambda c: np.stack(
        [stats.weighted(samples[s], c, "sgm", shift=SHIFT_S) for s in names]), d.n_units)
    lo, hi = stats.interval(dist)
    table = pd.DataFrame({"n": sub.groupby("solver")["problem"].size(),
                          "success": sub.groupby("solver")["success"].mean(),
                          "sgm_s": point, "lo_s": lo, "hi_s": hi}, index=names)
    rows = [names.index(s) for s in full]
    claims = stats.rank_claims(full, point[rows], dist[rows])
    return table.join(claims), d.text


def _pct(value: float) -> str:
    return "—" if pd.isna(value) else f"{value:.0f}%"


def _cell(row: pd.Series) -> str:
    """'12.3 [11, 14] · #2 (61%)' or '12.3 [11, 14] · subset'."""
    text = f"{fmt(row['sgm_s'] * 1e6)} [{fmt(row['lo_s'] * 1e6)}, {fmt(row['hi_s'] * 1e6)}]"
    if pd.isna(row.get("rank")):
        return text + " · subset"
    return text + f" · #{int(row['rank'])} ({_pct(row['held %'])})"


def _groups(sub: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    return [(POOLED, sub)] + [(str(f), g) for f, g in sub.groupby("scenario", sort=True)]


def family_table(sub: pd.DataFrame, time_limit_s: float) -> tuple[pd.DataFrame, list[str]]:
    """Per solver (rows) and group (columns: pooled, then each scenario family): the charged
    runtime's shifted geometric mean [cluster interval] in µs, its rank and the share of
    resamples that keep that rank. Returns (table, one line per group: its units and n)."""
    columns, notes = {}, []
    for label, g in _groups(sub):
        table, text = group_aggregates(g, time_limit_s)
        columns[label] = table.apply(_cell, axis=1)
        notes.append(f"{label}: {g['problem'].nunique()} problems, resampled as {text}")
    return pd.DataFrame(columns), notes


def _rank_text(row: pd.Series) -> str:
    if pd.isna(row.get("rank")):
        return "subset"
    return (f"{int(row['rank'])} [{int(row['rank lo'])}-{int(row['rank hi'])}], "
            f"held {_pct(row['held %'])}, ahead of next {_pct(row['ahead of next %'])}"
            if pd.notna(row["rank lo"]) else f"{int(row['rank'])}")


def delivered_accuracy(sub: pd.DataFrame) -> pd.Series:
    """Per solver: the median over its feasible problems of the largest of the three KKT
    residuals of eq. 6 (not floored at the tolerance: what the caller gets)."""
    feas = sub[sub["feasible"].astype(bool) & sub["found"].astype(bool)]
    worst = feas[list(RESIDUALS)].apply(pd.to_numeric, errors="coerce").max(axis=1)
    return worst.groupby(feas["solver"]).median()


def prepare_flags(sub: pd.DataFrame, ratio: float = PREPARE_RATIO) -> pd.Series:
    """Per solver: the median prepare_time / median runtime, as text, flagged with '!' above
    `ratio` (work moved out of the timed region)."""
    prep = pd.to_numeric(sub["prepare_time"], errors="coerce").groupby(sub["solver"]).median()
    run = pd.to_numeric(sub["runtime"], errors="coerce").groupby(sub["solver"]).median()
    r = prep / run.where(run > 0)
    return r.map(lambda v: "—" if pd.isna(v) else f"{fmt(v)}" + (" !" if v > ratio else ""))


def rank_table(sub: pd.DataFrame, time_limit_s: float) -> tuple[pd.DataFrame, str]:
    """The pooled rows of one preset and mode, per solver: n and success % (n beside the
    rate), the timed region's ranking (runtime) beside the whole call's (call_time), each as
    a mean [interval] and its rank claim, the delivered accuracy and the prepare ratio."""
    run, text = group_aggregates(sub, time_limit_s, "runtime")
    call, _ = group_aggregates(sub, time_limit_s, "call_time")
    accuracy = delivered_accuracy(sub)
    out = pd.DataFrame(index=run.index)
    out["n"] = run["n"]
    out["success % (n)"] = [f"{fmt(100 * s, 4)} ({n})"
                            for s, n in zip(run["success"], run["n"], strict=True)]
    for label, t in (("runtime", run), ("call_time", call)):
        out[f"{label} mean [µs]"] = [
            f"{fmt(a * 1e6)} [{fmt(b * 1e6)}, {fmt(c * 1e6)}]"
            for a, b, c in zip(t["sgm_s"], t["lo_s"], t["hi_s"], strict=True)]
        out[f"{label} rank [95%]"] = t.apply(_rank_text, axis=1)
    out["median max residual"] = [fmt(accuracy.get(s), spec=".2e") for s in out.index]
    out["prepare / runtime"] = prepare_flags(sub).reindex(out.index).fillna("—")
    order = run["rank"].fillna(len(run) + 1).sort_values(kind="stable").index
    return out.loc[order], text


def _section(title: str, frame: pd.DataFrame, note: str) -> str:
    return f"**{title}**\n\n{markdown_table(frame, index_name='solver')}\n\n{note}\n"


def sections(sub: pd.DataFrame, where: str, time_limit_s: float,
             label: Callable[[str], str] = str) -> list[str]:
    """The Markdown of one preset and mode (`where` names them): the runtime per family beside
    the pooled one, and the pooled rank claims (timed region beside the whole call, delivered
    accuracy, prepare ratio). `label` names a solver in the tables."""
    if sub.empty:
        return []
    families, notes = family_table(sub, time_limit_s)
    ranks, units = rank_table(sub, time_limit_s)
    flagged = [s for s, v in ranks["prepare / runtime"].items() if str(v).endswith("!")]
    return [
        _section(f"Runtime per family {where}", families.rename(index=label),
                 note=f"Shifted geometric mean of the runtime [µs] (shift "
                      f"{fmt(SHIFT_S * 1e6)} µs, failures charged at {time_limit_s:g} s) "
                      "[95% interval] · rank among the solvers run on every problem of the "
                      "column (share of resamples that keep exactly that rank); subset: run "
                      "on part of them, unranked. Units: " + "; ".join(notes) + "."),
        _section(f"Rank claims, pooled, {where}", ranks.rename(index=label),
                 note=f"Resampled as {units}. Rank [95% range over resamples], the share of "
                      "resamples in which the rank holds, and in which the solver stays ahead "
                      "of the next one; runtime is the timed region, call_time the whole "
                      "call as a caller makes it. Median max residual: the largest KKT "
                      "residual (eq. 6) over feasible found problems, median, not floored at "
                      "the tolerance. prepare / runtime: medians; ! marks untimed set-up over "
                      f"{fmt(PREPARE_RATIO)}x the timed solve"
                      + (f" ({', '.join(flagged)})." if flagged else "."))]
