"""Results CSV -> report.md with Markdown tables and PNG plots.

One row per (problem, solver, preset, mode) in the schema of `bench.run.store.COLUMNS`. Success is
judged from the returned point (found and the three KKT residuals of eq. 6 within the preset's
tolerance) and, on an infeasible problem, from a reported infeasibility; feasible and
infeasible success are given apart. Runtimes are aggregated by shifted geometric means at two
shifts (one at the scale of the work, qpbenchmark's 10 s beside it) with failures charged at
the time limit, medians and means carry seeded 95% bootstrap intervals, and times are compared
only within one host and CPU. Scaling tables and plots show how the solve time grows with the
number of arms k and joints m (the network's decentralised latency: Remark 2, eq. 14).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from bench.analysis import aggregates, stats, verdict
from bench.analysis import conditioning as report_conditioning
from bench.analysis import scale as report_scale
from bench.analysis.header import header
from bench.analysis.html import markdown_blocks, write_html
from bench.analysis.plots import (
    NETWORK_PREFIX,
    mode_order,
    performance_profile,
    plot_profile,
    plot_sweep,
    scaling_table,
)
from bench.analysis.results import (
    RESIDUALS,
    find_results_csv,
    incomplete_warnings,
    load_meta,
    load_results,
    time_limit_of,
)
from bench.analysis.tables import fmt, markdown_table
from bench.measure import metrics
from bench.measure.memory import available_bytes
from solvers.base import PRESETS

__all__ = ["load_results", "performance_profile", "sgm_table", "timing_table", "write_report"]

#: Time limit charged for failed solves when the meta JSON does not give one (qpbenchmark's).
DEFAULT_TIME_LIMIT_S = 10.0
#: The two shifts of the runtime means (s): the work's scale, and qpbenchmark's.
SHIFTS_S = (metrics.WORK_SHIFT_S, metrics.QPBENCHMARK_SHIFT_S)
#: Seed of every bootstrap interval in a report (the same CSV gives the same report).
BOOTSTRAP_SEED = 0
#: The columns a report reads (results.NEEDED come with them); the rest of a row (repeats,
#: p95, memory, errors against the reference, duals) is the run's record and is not read.
REPORT_COLUMNS = ("problem", "solver", "preset", "mode", "scenario", "k", "m", "runtime",
                  "call_time", "prepare_time", "solve_time", "latency", "time_eps",
                  "iterations", "kappa_free", "status", "reason", "host", "cpu")


# --- formatting -------------------------------------------------------------------------------
def _section(title: str, frame: pd.DataFrame, note: str = "", **kw) -> str:
    """One-line bold title, the table, an optional note."""
    text = f"**{title}**\n\n{markdown_table(frame, **kw)}\n"
    return text + (f"\n{note}\n" if note else "")


def _presets(df: pd.DataFrame) -> list[str]:
    present = df["preset"].unique().tolist()
    return [p for p in PRESETS if p in present] + sorted(p for p in present if p not in PRESETS)


def with_interval(values: Sequence[float] | np.ndarray | pd.Series, problems: pd.Series,
                  kind: str = "median", shift: float = 0.0, scale: float = 1e6) -> str:
    """'v [lo, hi]': the statistic (`stats.weighted`'s kind) of the finite values (one per
    problem, times `scale`: s -> µs by default) and its 95% cluster-bootstrap interval
    (problem sets resampled whole: bench.analysis.stats)."""
    v = pd.Series(np.asarray(values, dtype=float), index=problems.index)
    point, lo, hi = stats.cluster_interval(v, problems, kind, shift=shift)
    if not np.isfinite(point):
        return "—"
    return f"{fmt(point * scale)} [{fmt(lo * scale)}, {fmt(hi * scale)}]"


def host_groups(df: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """(label, rows) per (host, cpu): times are compared only within one machine."""
    groups = df.groupby(["host", "cpu"], sort=True)
    return [(f"host {h}, CPU {c}", g) for (h, c), g in groups]


@functools.cache
def warm_starts(name: str) -> bool | None:
    """The solver class's `warm_starts` (via the registry); None where it cannot be made."""
    import solvers

    try:
        return bool(solvers.info(name).warm_starts)
    except Exception:  # a solver unavailable here: the mark is unknown, not a failure
        return None


def _warm_label(name: str, mode: str) -> str:
    """The solver's name, marked in warm tables where it cannot warm start (* none, ? unknown)."""
    if mode != "warm":
        return name
    flag = warm_starts(name)
    return name + (" *" if flag is False else " ?" if flag is None else "")


WARM_NOTE = ("* = cannot warm start (solves every period cold; `warm_starts` of its class); "
             "? = solver not available here to ask.")


# --- tables -----------------------------------------------------------------------------------
def success_table(df: pd.DataFrame, preset: str) -> pd.DataFrame:
    """Success rate (%) per solver (rows), mode and problem kind (columns) at one preset:
    feasible problems (KKT within tolerance) and infeasible ones (infeasibility reported)
    apart."""
    sub = df[df["preset"] == preset].assign(
        kind=lambda d: np.where(d["feasible"], "feasible", "infeasible"))
    table = sub.pivot_table(index="solver", columns=["mode", "kind"], values="success",
                            aggfunc=lambda s: 100.0 * s.mean())
    cols = [(m, k) for m in mode_order(sub) for k in ("feasible", "infeasible")
            if (m, k) in table.columns]
    table = table.reindex(columns=cols).sort_index()
    table.columns = [f"{m}, {k}" for m, k in cols]
    return table


def runtime_means(df: pd.DataFrame, time_limit_s: float,
                  shifts: Sequence[float] = SHIFTS_S) -> pd.DataFrame:
    """Per solver (rows): the shifted geometric mean of runtime (s) at each shift (columns),
    every unsuccessful solve charged at `time_limit_s`."""
    out = {}
    for solver, g in df.groupby("solver"):
        charged = metrics.charged_runtimes(g["runtime"], g["success"], time_limit_s)
        out[solver] = {s: metrics.shifted_geometric_mean(charged, s) for s in shifts}
    return pd.DataFrame.from_dict(out, orient="index").sort_index()


def rank_changes(means: pd.DataFrame) -> list[str]:
    """'solver: rank a at shift s1, b at shift s2' for each solver whose rank moves."""
    ranks = means.rank(method="min").astype(int)
    moved = ranks[ranks.nunique(axis=1) > 1]
    return [f"{solver}: " + ", ".join(f"{r} at {_shift_label(s)}" for s, r in row.items())
            for solver, row in moved.iterrows()]


def _shift_label(shift: float) -> str:
    return f"{fmt(shift * 1e6)} µs" if shift < 1e-3 else f"{fmt(shift)} s"


def sgm_table(df: pd.DataFrame, preset: str, mode: str, time_limit_s: float
              ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The aggregates of one preset and mode: per solver the success rate, the runtime's
    shifted geometric mean (µs, with its bootstrap interval) and rank at each shift, and
    the residuals' geometric means relative to the best (floored at the preset's tolerance).
    Returns (the formatted table, the raw means in s)."""
    sub = df[(df["preset"] == preset) & (df["mode"] == mode)]
    tol = PRESETS[preset].eps_abs if preset in PRESETS else 1e-300
    raw = runtime_means(sub, time_limit_s)
    ranks = raw.rank(method="min").astype(int)
    table = pd.DataFrame(index=raw.index)
    rate = sub.groupby("solver")["success"].agg(["mean", "size"])
    table["success % (n)"] = [f"{fmt(100 * r, 4)} ({n})" for r, n in
                              zip(rate["mean"], rate["size"], strict=True)]
    for shift in SHIFTS_S:
        table[f"runtime mean, shift {_shift_label(shift)} [µs]"] = [
            with_interval(metrics.charged_runtimes(g["runtime"], g["success"], time_limit_s),
                          g["problem"], "sgm", shift) for _, g in sub.groupby("solver")]
        table[f"rank ({_shift_label(shift)})"] = ranks[shift]
    resid = {}
    for solver, g in sub.groupby("solver"):
        resid[solver] = [metrics.residual_gm(pd.to_numeric(g[c], errors="coerce")
                                             .where(g["found"], math.inf).fillna(math.inf),
                                             tol) for c in RESIDUALS]
    rel = pd.DataFrame.from_dict(resid, orient="index", columns=list(RESIDUALS))
    rel = rel.divide(rel.replace(math.inf, np.nan).min().replace(0.0, np.nan))
    table = table.join(rel.rename(columns=lambda c: f"{c} / best"))
    table.index = [_warm_label(s, mode) for s in table.index]
    return table, raw


def _us(col: pd.Series) -> pd.Series:
    return pd.to_numeric(col, errors="coerce")


def timing_table(df: pd.DataFrame, preset: str, mode: str) -> pd.DataFrame:
    """Per solver, over its successful solves at one preset and mode (µs): the per-call
    wall time of the timed region (runtime: median and mean with bootstrap intervals), the
    backend's own reported solve time, the harness overhead (call_time - runtime: the Python
    path around the timed region), the untimed prepare time, and the network's measured
    decentralised latency where there is one."""
    sub = df[(df["preset"] == preset) & (df["mode"] == mode) & df["success"]]
    rows = {}
    for solver, g in sub.groupby("solver"):
        overhead = _us(g["call_time"]) - _us(g["runtime"])
        latency = _us(g["latency"])
        p = g["problem"]
        rows[_warm_label(solver, mode)] = {
            "solves": len(g),
            "runtime median": with_interval(_us(g["runtime"]), p),
            "runtime mean": with_interval(_us(g["runtime"]), p, "mean"),
            "backend solve_time median": fmt(np.nanmedian(_us(g["solve_time"])) * 1e6
                                             if _us(g["solve_time"]).notna().any() else None),
            "overhead median": with_interval(overhead, p),
            "prepare median": fmt(float(np.nanmedian(_us(g["prepare_time"]))) * 1e6
                                  if _us(g["prepare_time"]).notna().any() else None),
            "latency median": with_interval(latency, p) if latency.notna().any() else "—",
        }
    return pd.DataFrame.from_dict(rows, orient="index")


#: What a status means when the solver gave no reason of its own.
_STATUS_REASONS = {
    "optimal": "claims optimal, residuals above tolerance",
    "max_iter": "iteration budget spent short of the tolerance",
    "time_limit": "stopped at the time limit",
    "infeasible": "reports infeasible",
    "error": "backend error",
}


def failures_table(df: pd.DataFrame) -> pd.DataFrame:
    """Unsuccessful solves per solver, preset, problem kind, status and reason."""
    bad = df[~df["success"]].copy()
    if bad.empty:
        return pd.DataFrame()
    bad["reason"] = bad["reason"].astype(object).where(bad["reason"].notna(), "").astype(str)
    bad.loc[bad["reason"] == "", "reason"] = (bad["status"].astype(str).map(_STATUS_REASONS)
                                               .fillna(""))
    bad["problem kind"] = np.where(bad["feasible"], "feasible", "infeasible")
    return (bad.groupby(["solver", "preset", "problem kind", "status", "reason"]).size()
            .rename("count").reset_index().set_index("solver"))

# --- the report -------------------------------------------------------------------------------
def _success_section(df: pd.DataFrame, preset: str) -> str:
    tol = PRESETS[preset].eps_abs if preset in PRESETS else math.nan
    rates = success_table(df, preset)
    sub = df[df["preset"] == preset].assign(
        kind=lambda d: np.where(d["feasible"], "feasible", "infeasible"))
    counts = sub.groupby(["solver", "mode", "kind"]).size()
    shown = rates.astype(object).copy()
    for col in rates.columns:
        mode, kind = col.split(", ")
        shown[col] = [f"{fmt(v, 4)} ({counts.get((s, mode, kind), 0)})" if pd.notna(v) else "—"
                      for s, v in rates[col].items()]
    return _section(
        f"Success rate (%) at preset {preset}", shown,
        note=f"In brackets: the number of problems each rate rests on. Feasible: found and "
             f"primal/dual residual and duality gap <= {tol:g} (recomputed from x). "
             "Infeasible: the solver reported infeasibility; an error, time or iteration "
             "limit, or crash is a failure.")


def _verdict_section(df: pd.DataFrame) -> str:
    """The verdict, from the rows of preset mid (else the first), warm start (else the first
    mode), on the host with the most rows."""
    presets, modes = _presets(df), mode_order(df)
    preset = "mid" if "mid" in presets else presets[0]
    mode = "warm" if "warm" in modes else modes[0]
    where, rows = max(host_groups(df), key=lambda g: len(g[1]))
    return verdict.grid_markdown(rows[(rows["preset"] == preset) & (rows["mode"] == mode)],
                                 f"preset {preset}, {mode} start ({where})")


def _timing_sections(df: pd.DataFrame, preset: str, time_limit_s: float, where: str
                     ) -> list[str]:
    """Aggregates and per-call times of one preset on one host."""
    out = []
    for mode in mode_order(df[df["preset"] == preset]):
        out += aggregates.sections(df[(df["preset"] == preset) & (df["mode"] == mode)],
                                   f"at preset {preset}, {mode} start ({where})",
                                   time_limit_s, lambda name, m=mode: _warm_label(name, m))
        table, raw = sgm_table(df, preset, mode, time_limit_s)
        moved = rank_changes(raw)
        change = ("The ranking changes with the shift: " + "; ".join(moved) + "."
                  if moved else "The ranking is the same at both shifts.")
        warm = f" {WARM_NOTE}" if mode == "warm" else ""
        out.append(_section(
            f"Shifted geometric means at preset {preset}, {mode} start ({where})", table,
            index_name="solver",
            note=f"Runtime: shifted geometric mean with shift {_shift_label(SHIFTS_S[0])} (the "
                 f"scale of the work) and {_shift_label(SHIFTS_S[1])} (qpbenchmark's), each "
                 f"failure charged at the {time_limit_s:g} s time limit. {change} Residuals: "
                 f"geometric means floored at the tolerance, best = 1.{warm}"))
        times = timing_table(df, preset, mode)
        if not times.empty:
            out.append(_section(
                f"Per-call times [µs] at preset {preset}, {mode} start ({where})", times,
                index_name="solver",
                note="Successful solves only. runtime: wall time of the timed region (backend "
                     "calls and read-out); solve_time: the backend's own report; overhead: "
                     "call_time - runtime, the Python path around the timed region; prepare: "
                     f"the untimed input preparation; latency: slowest module, measured.{warm}"))
    return out


def _scaling_sections(df: pd.DataFrame, preset: str, where: str) -> list[str]:
    sub = df[df["preset"] == preset]
    network = sorted(s for s in sub["solver"].unique() if s.startswith(NETWORK_PREFIX))
    out = [f"## Scaling at preset `{preset}` ({where})\n",
           "Medians over the problems of each cell; † marks a cell with an unsuccessful "
           "solve.\n"]
    specs = [("k", "m", "runtime", None, "runtime per call"),
             ("m", "k", "runtime", None, "runtime per call")]
    if network:
        specs += [("k", "m", "latency", network, "network latency (slowest module)"),
                  ("k", "m", "time_eps", network, "network time_eps (time / eps)")]
    for vary, fixed, metric, names, label in specs:
        for mode in mode_order(sub):
            scale, unit = (1.0, "") if metric == "time_eps" else (1e6, " [µs]")
            table, value = scaling_table(sub[sub["mode"] == mode], vary, fixed, metric,
                                         names, scale)
            if not table.empty:
                out.append(_section(f"Median {label}{unit} vs {vary} at {fixed} = {value}, "
                                    f"{mode} start", table, index_name="solver"))
    return out


def write_report(results_dir: str | Path = "results") -> Path:
    """Write `report.md`, its PNG plots and `report.html` (the same report in one
    self-contained page) into `results_dir` from the results CSV there (and the
    work-precision diagrams of precision.csv where a sweep left one there). The report opens
    with the verdict.

    Raises:
        ValueError: no results CSV, one without the expected columns (named), or one with
            more rows than a report of them fits in the memory this machine has free.
    """
    csv_path = find_results_csv(results_dir)
    for name in ("report.md", "report.html"):  # never written through a link to elsewhere
        if (csv_path.parent / name).is_symlink():
            raise ValueError(f"{csv_path.parent / name} is a symlink; the report is written "
                             "only to a plain file (remove the link).")
    df = load_results(csv_path, REPORT_COLUMNS, available_bytes())
    if df.empty:
        raise ValueError(f"{csv_path} has no result rows; run `dualnet-bench run` first.")
    meta = load_meta(csv_path)
    df.attrs["warnings"] += incomplete_warnings(meta)
    limit = time_limit_of(meta)
    time_limit_s = limit if limit is not None else DEFAULT_TIME_LIMIT_S
    folder = csv_path.parent
    groups = host_groups(df)
    parts = ["# dualnet-bench report\n", _verdict_section(df),
             header(df, meta, csv_path, time_limit_s, limit is not None, _presets(df),
                    mode_order(df), [label for label, _ in groups])]
    scaling_preset = "mid" if "mid" in _presets(df) else _presets(df)[0]
    for preset in _presets(df):
        tol = PRESETS[preset].eps_abs if preset in PRESETS else math.nan
        parts += [f"## Preset `{preset}` (eps_abs = {tol:g})\n", _success_section(df, preset)]
        for label, rows in groups:
            parts += _timing_sections(rows, preset, time_limit_s, label)
    for label, rows in groups:
        parts += _scaling_sections(rows, scaling_preset, label)
    parts.append(report_scale.section(groups, folder))  # runtime vs k: the scale grid
    parts.append(report_conditioning.section(df, folder))  # success vs kappa: conditioning
    failures = failures_table(df)
    parts.append("## Failures\n")
    parts.append(_section("Unsuccessful solves per solver, preset, status and reason", failures)
                 if not failures.empty else "No unsuccessful solve.\n")
    parts.append(_plots(groups, folder, scaling_preset))
    if (folder / "precision.csv").is_file():
        from bench.analysis import precision  # the work-precision sweep's own tables and plot

        parts.append(precision.report_section(folder / "precision.csv", folder))
    report = folder / "report.md"
    text = "\n".join(parts)
    report.write_text(text)
    write_html(folder / "report.html", "dualnet-bench report", markdown_blocks(text, folder))
    return report


def _plots(groups: list[tuple[str, pd.DataFrame]], folder: Path, scaling_preset: str) -> str:
    lines = ["## Plots\n"]
    for i, (label, df) in enumerate(groups):
        tag = "" if len(groups) == 1 else f"_host{i}"
        where = "" if len(groups) == 1 else f" ({label})"
        for vary, fixed in (("k", "m"), ("m", "k")):
            name = f"time_vs_{vary}{tag}.png"
            if plot_sweep(df, vary, fixed, scaling_preset, folder / name):
                lines.append(f"![Median runtime per call vs {vary}{where}]({name})\n")
        for preset in _presets(df):
            name = f"profile_{preset}{tag}.png"
            if plot_profile(df, preset, folder / name):
                lines.append(f"![Performance profile at preset {preset}{where}]({name})\n")
    return "\n".join(lines)
