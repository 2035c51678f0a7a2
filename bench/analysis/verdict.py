"""The verdict: which solver for a control loop of a given family, team size k and period.

A cell is one (family, k, period_s, solver) summary: n ticks or calls, the share of them that
met the per-call budget at the preset's accuracy (`meet_rate`), the latency's median and
p99.9 with the p99.9's interval, and whether the cell delivers the preset's accuracy (the KKT
residuals of eq. 6 within the tolerance). A solver qualifies for a (family, k, period) when
it meets the budget in at least `min_rate` of its calls and is accurate; the qualifying
solvers are ranked by p99.9 (equal p99.9s by p50, then by name). The recommendation names the
first solver for each range of k, at each period, with the solvers tied with it: those whose
p99.9 interval overlaps the first's, which the calls measured do not tell apart (`firsts`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
import pandas as pd

from bench.analysis import stats
from bench.analysis.tables import cell, fmt, markdown_rows

__all__ = ["CELL_COLUMNS", "TIE", "VERDICT_COLUMNS", "call_time", "firsts", "grid_cells",
           "grid_markdown", "grid_verdict", "period_label", "recommendation", "summary",
           "verdict_markdown", "verdict_table"]

#: The columns of a per-cell summary (the input of `verdict_table`).
CELL_COLUMNS = ("family", "k", "period_s", "solver", "n", "meet_rate", "p50_s", "p999_s",
                "p999_lo_s", "p999_hi_s", "accurate")
#: The columns of the verdict table (one row per qualifying solver of a group, ranked).
VERDICT_COLUMNS = ("family", "k", "period_s", "rank", "solver", "n", "meet_rate", "p50_s",
                   "p999_s", "p999_lo_s", "p999_hi_s")
_GROUP = ["family", "k", "period_s"]
#: Solvers shown per group in the Markdown verdict (the rest are counted), to fit one screen.
SHOWN = 3


def _check_cells(cells: pd.DataFrame, min_rate: float) -> None:
    missing = [c for c in CELL_COLUMNS if c not in cells.columns]
    if missing:
        raise ValueError(f"the cell summaries lack the columns {', '.join(missing)}.")
    if not 0.0 < min_rate <= 1.0:
        raise ValueError(f"min_rate must lie in (0, 1], got {min_rate}.")


def _natural(values: pd.Series) -> pd.Series:
    """Sort keys that order 'random m=4' before 'random m=10'."""
    def key(text: str) -> tuple:
        return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))

    order = {v: i for i, v in enumerate(sorted(set(values.astype(str)), key=key))}
    return values.astype(str).map(order)


def verdict_table(cells: pd.DataFrame, min_rate: float = 0.999) -> pd.DataFrame:
    """Per (family, k, period_s): the solvers with meet_rate >= `min_rate` that are accurate,
    ranked by p99.9 (1 = fastest tail), with n, the meet rate, p50, p99.9 and its interval.

    Groups where no solver qualifies are listed in `attrs["unmet"]` as (family, k, period_s)
    tuples, and `attrs["min_rate"]` keeps the threshold.

    Raises:
        ValueError: a column of `CELL_COLUMNS` is missing, or `min_rate` is outside (0, 1].
    """
    _check_cells(cells, min_rate)
    frame = cells.loc[:, list(CELL_COLUMNS)].copy()
    rate = pd.to_numeric(frame["meet_rate"], errors="coerce")
    ok = (rate >= min_rate) & frame["accurate"].astype(bool)
    frame = frame.assign(_order=_natural(frame["family"]))
    good = frame[ok].sort_values(["_order", "k", "period_s", "p999_s", "p50_s", "solver"],
                                 kind="stable")
    good = good.assign(rank=good.groupby(_GROUP, sort=False).cumcount() + 1)
    table = good.loc[:, list(VERDICT_COLUMNS)].reset_index(drop=True)
    groups = frame.drop_duplicates(_GROUP).sort_values(["_order", "k", "period_s"])[_GROUP]
    have = set(map(tuple, table[_GROUP].itertuples(index=False, name=None)))
    table.attrs["unmet"] = [g for g in groups.itertuples(index=False, name=None)
                            if g not in have]
    table.attrs["min_rate"] = float(min_rate)
    return table


def period_label(period_s: float) -> str:
    """'1 kHz', '500 Hz', '2.5 kHz' for a control period in seconds."""
    hz = 1.0 / float(period_s)
    return f"{hz / 1e3:g} kHz" if hz >= 1e3 else f"{hz:g} Hz"


def _k_range(ks: Sequence[int], every: Sequence[int]) -> str:
    """'k <= 16', 'k >= 32', 'k = 4-8', 'k = 4', 'every k' for a run of consecutive ks."""
    lo, hi = min(ks), max(ks)
    first, last = lo == min(every), hi == max(every)
    if lo == hi:
        return f"k = {lo}"
    if first and last:
        return "every k"
    if first:
        return f"k <= {hi}"
    if last:
        return f"k >= {lo}"
    return f"k = {lo}-{hi}"


def _runs(best: list[tuple[int, str]]) -> list[tuple[list[int], str]]:
    """Consecutive ks with the same first solver, merged."""
    runs: list[tuple[list[int], str]] = []
    for k, name in best:
        if runs and runs[-1][1] == name:
            runs[-1][0].append(k)
        else:
            runs.append(([k], name))
    return runs


def _unmet(table: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(list(table.attrs.get("unmet", [])), columns=_GROUP)


#: Joins the names of the solvers tied for first place in a group.
TIE = " ≈ "


def firsts(table: pd.DataFrame) -> pd.DataFrame:
    """Per group (family, k, period_s) of the verdict table: its first place as one name,
    `solver`. A solver whose p99.9 interval reaches the first's (its lower end at or below the
    first's upper end) is tied with it: these calls do not tell their tails apart; the tied
    names are joined by TIE in rank order ('dualnet ≈ daqp'). Intervals not known: no tie."""
    first = table[table["rank"] == 1].set_index(_GROUP)["p999_hi_s"].rename("_first_hi")
    ranked = table.join(first, on=_GROUP)
    lo = pd.to_numeric(ranked["p999_lo_s"], errors="coerce")
    tied = ranked[(ranked["rank"] == 1) | (lo <= ranked["_first_hi"])].sort_values("rank")
    names = tied.groupby(_GROUP, sort=False)["solver"].agg(lambda s: TIE.join(map(str, s)))
    return names.reset_index()


def _places(table: pd.DataFrame) -> pd.DataFrame:
    """`firsts`, and 'none' for every group where no solver qualifies."""
    return pd.concat([firsts(table), _unmet(table).assign(solver="none")], ignore_index=True)


def recommendation(table: pd.DataFrame) -> list[str]:
    """One line per (family, period): the first place per range of k (`firsts`: with the
    solvers tied with it), e.g. 'random, 1 kHz: k <= 16: daqp; k >= 32: osqp ≈ clarabel'
    ('none' where no solver qualifies)."""
    every = _places(table)
    lines = []
    every = every.assign(_order=_natural(every["family"]))
    for (_, family, period), g in every.groupby(["_order", "family", "period_s"], sort=True):
        g = g.sort_values("k")
        ks = [int(k) for k in g["k"]]
        best = list(zip(ks, g["solver"].astype(str), strict=True))
        parts = [f"{_k_range(run, ks)}: {name}" for run, name in _runs(best)]
        lines.append(f"{family}, {period_label(period)}: " + "; ".join(parts))
    return lines


def summary(table: pd.DataFrame) -> list[str]:
    """One line per period: the solver ranked first in most (family, k) cells, then the
    exceptions per family, e.g. '1 kHz: daqp for every family and k, except random m=6:
    k = 16-32: osqp; k = 64: none'."""
    lines = []
    for period, g in _places(table).groupby("period_s", sort=True):
        default = g["solver"].value_counts().index[0]
        g = g.assign(_order=_natural(g["family"]))
        parts = []
        for (_, family), f in g.groupby(["_order", "family"], sort=True):
            f = f.sort_values("k")
            ks = [int(k) for k in f["k"]]
            runs = _runs(list(zip(ks, f["solver"].astype(str), strict=True)))
            if any(name != default for _, name in runs):
                parts.append(f"{family}: " + "; ".join(f"{_k_range(run, ks)}: {name}"
                                                        for run, name in runs))
        line = f"{period_label(period)}: {default} for every family and k"
        lines.append(line + (", except " + " | ".join(parts) if parts else ""))
    return lines


def _us(value: float) -> str:
    return fmt(float(value) * 1e6) if value is not None and math.isfinite(value) else "—"


def _entry(row: pd.Series) -> str:
    """'daqp 12 [11, 13] µs, 99.95% of 2000'."""
    rate = 100.0 * float(row["meet_rate"])
    return (f"{row['solver']} {_us(row['p999_s'])} [{_us(row['p999_lo_s'])}, "
            f"{_us(row['p999_hi_s'])}] µs, {fmt(rate, 5)}% of {int(row['n'])}")


def verdict_markdown(table: pd.DataFrame, periods: Sequence[float] | None = None) -> str:
    """The verdict as Markdown of at most one screen: the recommendation (`summary`: one
    line per period), then a titled table, one row per (family, k, period) of `periods` (None: all),
    with the first `SHOWN` solvers (p99.9 [interval], the meet rate and n) and the count of
    the other qualifying ones."""
    min_rate = table.attrs.get("min_rate", 0.999)
    lines = ["**Recommendation** (first-ranked solver per range of k, ≈ joining the solvers "
             "whose p99.9 interval overlaps the first's: these calls do not tell them apart; "
             f"p99.9 latency within the budget in >= {fmt(100 * min_rate, 4)}% of calls at the "
             "preset's accuracy)", ""]
    safe = table.assign(solver=table["solver"].astype(str).map(cell),
                        family=table["family"].astype(str).map(cell))
    safe.attrs = {**table.attrs, "unmet": [(cell(str(f)), k, p) for f, k, p in
                                          table.attrs.get("unmet", [])]}
    lines += [f"- {line}" for line in summary(safe)] or ["- no cell to judge"]
    rows = []
    unmet = _unmet(table).assign(rank=np.nan)
    allg = pd.concat([table[_GROUP + ["rank"]], unmet], ignore_index=True)
    allg = allg.assign(_order=_natural(allg["family"]))
    if periods is not None:
        allg = allg[allg["period_s"].isin(list(periods))]
    for (_, family, k, period), _ in allg.groupby(["_order"] + _GROUP, sort=True):
        g = table[(table["family"] == family) & (table["k"] == k)
                  & (table["period_s"] == period)].sort_values("rank")
        shown = [_entry(r) for _, r in g.head(SHOWN).iterrows()]
        shown += ["—"] * (SHOWN - len(shown))
        if g.empty:
            shown[0] = "none qualifies"
        rows.append([str(family), str(int(k)), period_label(period), *shown,
                     str(max(len(g) - SHOWN, 0))])
    head = ["family", "k", "rate", *[f"#{i + 1}: p99.9 [95% CI], met" for i in range(SHOWN)],
            "more"]
    shown_at = sorted(set(allg["period_s"]))
    title = ("**Qualifying solvers ranked by p99.9 latency, at "
             + ", ".join(period_label(p) for p in shown_at) + "**")
    return "\n".join(lines) + f"\n\n{title}\n\n" + markdown_rows(head, rows) + "\n"


# --- the verdict of the grid ------------------------------------------------------------------
#: Control periods the grid's verdict judges (s): 1 kHz and 500 Hz loops.
CONTROL_PERIODS_S = (1e-3, 2e-3)
#: Share of the period a solver call may take (the rest is the controller's).
BUDGET_FRAC = 0.5


def verdict_family(df: pd.DataFrame) -> pd.Series:
    """The family of each row: its scenario, with m for the random teams (whose k and m
    sweeps would otherwise mix joint counts at one k)."""
    random = df["scenario"].astype(str) == "random"
    return df["scenario"].astype(str).where(~random, "random m=" + df["m"].astype(str))


def call_time(df: pd.DataFrame) -> pd.Series:
    """The whole call's time where measured, else the timed region's."""
    call = pd.to_numeric(df["call_time"], errors="coerce")
    return call.where(call.notna(), pd.to_numeric(df["runtime"], errors="coerce"))


def grid_cells(df: pd.DataFrame, period_s: float, budget_frac: float = BUDGET_FRAC,
               min_rate: float = 0.999) -> pd.DataFrame:
    """Per (family, k, solver) of the rows: n problems, the share solved to the preset's
    tolerance within budget_frac x period_s per call (each problem's median call_time), the
    median and p99.9 over the problems with the p99.9's cluster-bootstrap interval
    (bench.analysis.stats: sets resampled whole), and `accurate` (success on at least
    `min_rate` of them). The rows of one preset and mode."""
    frame = df.assign(family=verdict_family(df), call=call_time(df))
    budget = budget_frac * period_s
    rows = []
    for (family, k, solver), g in frame.groupby(["family", "k", "solver"], sort=True):
        p999, lo, hi = stats.cluster_interval(g["call"], g["problem"], "quantile", q=0.999)
        p50 = stats.cluster_interval(g["call"], g["problem"], "median")[0]
        ok = g["success"].astype(bool)
        rows.append({"family": family, "k": int(k), "period_s": period_s, "solver": solver,
                     "n": len(g), "meet_rate": float((ok & (g["call"] <= budget)).mean()),
                     "p50_s": p50, "p999_s": p999, "p999_lo_s": lo, "p999_hi_s": hi,
                     "accurate": bool(ok.mean() >= min_rate)})
    return pd.DataFrame(rows, columns=list(CELL_COLUMNS))


#: Marks a solver measured on a subset of its cell's problems (fewer n than the others).
SUBSET_MARK = "†"


def mark_subsets(cells: pd.DataFrame) -> pd.DataFrame:
    """Solver names marked with SUBSET_MARK where the cell has fewer problems than the
    largest cell of its (family, k, period)."""
    most = cells.groupby(_GROUP)["n"].transform("max")
    return cells.assign(solver=cells["solver"].where(cells["n"] >= most,
                                                     cells["solver"] + SUBSET_MARK))


def grid_verdict(df: pd.DataFrame, periods: Sequence[float] = CONTROL_PERIODS_S,
                 budget_frac: float = BUDGET_FRAC, min_rate: float = 0.999) -> pd.DataFrame:
    """The verdict table of the rows (one preset and mode) at every control period, solvers
    on a subset of the problems marked (`mark_subsets`)."""
    cells = grid_cells(df, periods[0], budget_frac, min_rate)
    every = pd.concat([grid_cells_at(df, cells, p, budget_frac) for p in periods],
                      ignore_index=True)
    return verdict_table(mark_subsets(every), min_rate)


def grid_cells_at(df: pd.DataFrame, cells: pd.DataFrame, period_s: float,
                  budget_frac: float = BUDGET_FRAC) -> pd.DataFrame:
    """`cells` judged at another period: only the meet rate changes (the tails do not)."""
    frame = df.assign(family=verdict_family(df), call=call_time(df))
    meet = (frame["success"].astype(bool) & (frame["call"] <= budget_frac * period_s))
    rate = meet.groupby([frame["family"], frame["k"], frame["solver"]]).mean()
    keys = list(zip(cells["family"], cells["k"], cells["solver"], strict=True))
    return cells.assign(period_s=period_s, meet_rate=[float(rate[key]) for key in keys])


def grid_markdown(rows: pd.DataFrame, where: str) -> str:
    """The grid report's opening section: the verdict of `rows` (one preset and mode, named
    by `where`) at each control period (the table at the shortest), with how it was judged."""
    lines = ["## Verdict: which solver for a control loop", "",
             f"From the grid's rows at {where}: a problem meets the loop when it is solved to "
             "the preset's tolerance and its whole call (call_time: each problem's median "
             f"over its calls) takes at most {fmt(BUDGET_FRAC)} of the control period. p50 "
             "and p99.9 over the problems of a cell (below 1000 problems the p99.9 is their "
             "maximum) with the p99.9's 95% interval, problem sets resampled whole. "
             f"{SUBSET_MARK}: run on a subset of the cell's problems. Per-tick tails in "
             "closed loop: `dualnet-bench realtime`.", "",
             verdict_markdown(grid_verdict(rows), periods=CONTROL_PERIODS_S[:1])]
    return "\n".join(lines) + "\n"
