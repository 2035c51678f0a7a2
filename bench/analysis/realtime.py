"""The real-time report: the verdict table first, then tails, misses, accuracy at latency and
allocations, from a `dualnet-bench realtime` folder (cells.csv, meta.json).

Writes report.md and report.html (one file, plots inline; `bench.analysis.html`) with a latency
CDF per team (log time axis, one line per solver, the deadline marked: the CDF is drawn from
the cell's quantiles p50..p99.9 and its maximum, drawn at 1/n; the ticks are not kept) and the
accuracy-at-latency plot per team (closed-loop task error and bound violation against the
per-tick p99.9, for the fixed-iteration network and the capped solvers).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from bench.analysis.html import markdown_blocks, write_html
from bench.analysis.tables import markdown_rows
from bench.analysis.verdict import verdict_markdown, verdict_table
from bench.measure.conditions import conditions_line

_Q = (("p50", 0.5), ("p90", 0.9), ("p99", 0.99), ("p999", 0.999))


def load(folder: str | Path) -> tuple[pd.DataFrame, dict]:
    """cells.csv and meta.json of a realtime folder (one line when missing)."""
    folder = Path(folder)
    path = folder / "cells.csv"
    if not path.is_file():
        raise ValueError(f"{path} is missing; run `dualnet-bench realtime --out {folder}` first.")
    df = pd.read_csv(path)
    meta_path = folder / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return df, meta


def verdict_cells(df: pd.DataFrame) -> pd.DataFrame:
    """The per-cell summaries as `verdict_table` takes them (the "tol" cells: each solver at
    its preset); `accurate`: at least 99.9% of ticks satisfy (5) to the preset's accuracy."""
    d = df[df["mode"] == "tol"] if "mode" in df else df
    return pd.DataFrame({
        "family": d["family"].astype(str), "k": d["k"].astype(int),
        "period_s": d["period_s"].astype(float), "solver": d["solver"].astype(str),
        "n": d["n"].astype(int), "meet_rate": d["meet_rate"].astype(float),
        "p50_s": d["call_p50"].astype(float), "p999_s": d["call_p999"].astype(float),
        "p999_lo_s": d["call_p999_lo"].astype(float),
        "p999_hi_s": d["call_p999_hi"].astype(float),
        "accurate": d["accurate_share"].astype(float) >= 0.999})


def closest(cells: pd.DataFrame, table: pd.DataFrame) -> pd.DataFrame:
    """Per (family, k, period) without a qualifying solver: an accurate solver before an
    inaccurate one, then the highest meet rate, then the lower p99.9; with its figures."""
    unmet = set(table.attrs.get("unmet", []))
    rows = []
    for key, g in cells.groupby(["family", "k", "period_s"], sort=True):
        if key not in unmet:
            continue
        b = g.sort_values(["accurate", "meet_rate", "p999_s"],
                          ascending=[False, False, True]).iloc[0]
        rows.append({"family": key[0], "k": int(key[1]), "T (ms)": f"{key[2] * 1e3:g}",
                     "closest": b["solver"], "met": f"{b['meet_rate']:.2%}",
                     "p50 (us)": _us(b["p50_s"]), "p99.9 (us)": _us(b["p999_s"]),
                     "ticks": int(b["n"])})
    return pd.DataFrame(rows)


def _us(v) -> str:
    return f"{float(v) * 1e6:.1f}" if pd.notna(v) and v != "" else "-"


def tails_table(df: pd.DataFrame) -> pd.DataFrame:
    """The tails of the whole call per cell, in us, with intervals, and the misses: team by
    team in the run's order, then by period and solver (cells end in any order when they
    take turns)."""
    d = df[df["mode"] == "tol"]
    teams = {team: i for i, team in enumerate(dict.fromkeys(d["team"]))}
    d = d.assign(_team=d["team"].map(teams)).sort_values(["_team", "period_s", "solver"],
                                                         kind="stable")
    out = pd.DataFrame({
        "team": d["team"], "T (ms)": (d["period_s"] * 1e3).map("{:g}".format),
        "solver": d["solver"], "ticks": d["n"].astype(int).astype(str)
        + np.where(d["stopped_early"].astype(bool), " (early stop)", ""),
        "p50 (us)": [f"{_us(a)} [{_us(b)}, {_us(c)}]" for a, b, c in
                     zip(d["call_p50"], d["call_p50_lo"], d["call_p50_hi"], strict=True)],
        "p99 (us)": [f"{_us(a)} [{_us(b)}, {_us(c)}]" for a, b, c in
                     zip(d["call_p99"], d["call_p99_lo"], d["call_p99_hi"], strict=True)],
        "p99.9 (us)": [f"{_us(a)} [{_us(b)}, {_us(c)}]" for a, b, c in
                       zip(d["call_p999"], d["call_p999_lo"], d["call_p999_hi"], strict=True)],
        "max (us)": d["call_max"].map(_us),
        "timed p99.9 (us)": d["rt_p999"].map(_us),
        "miss rate [95%]": [f"{m:.4f} [{a:.4f}, {b:.4f}]" for m, a, b in
                            zip(d["miss_rate"], d["miss_lo"], d["miss_hi"], strict=True)],
        "longest miss run": d["longest_miss_run"].astype(int),
        "iterations p50/p99/max": [f"{a:g}/{b:g}/{c:g}" for a, b, c in
                                   zip(d["iter_p50"], d["iter_p99"], d["iter_max"],
                                       strict=True)],
        "task err max (m)": d["task_err_max_m"].map("{:.2e}".format),
        "orient err max (rad)": d["orient_err_max_rad"].map(
            lambda v: "-" if pd.isna(v) else f"{v:.2e}"),
        "bound viol max": d["bound_viol_max"].map("{:.1e}".format),
        "alloc/tick (B, Python)": d["alloc_peak_b"].map("{:.0f}".format)})
    return out.reset_index(drop=True)


def fixed_table(df: pd.DataFrame) -> pd.DataFrame:
    """Accuracy at latency: the fixed-iteration network and the capped solvers per team."""
    d = df[df["mode"] != "tol"].copy()
    d["order"] = d["iterations"].astype(int)
    d = d.sort_values(["team", "period_s", "mode", "order"])
    return pd.DataFrame({
        "team": d["team"], "T (ms)": (d["period_s"] * 1e3).map("{:g}".format),
        "controller": d["label"], "ticks": d["n"].astype(int),
        "p50 (us)": d["call_p50"].map(_us), "p99.9 (us)": d["call_p999"].map(_us),
        "max (us)": d["call_max"].map(_us), "miss rate": d["miss_rate"].map("{:.4f}".format),
        "task err max (m)": d["task_err_max_m"].map("{:.2e}".format),
        "task err rms (m)": d["task_err_rms_m"].map("{:.2e}".format),
        "bound viol max": d["bound_viol_max"].map("{:.1e}".format),
        "honours the cap": np.where(_own_p99(d) <= d["budget_s"].astype(float), "yes",
                                    "no (p99 over budget)")}).reset_index(drop=True)


def _own_p99(d: pd.DataFrame) -> pd.Series:
    """The p99 of the solver's own timed region (the whole call's where it has none): a cap
    is honoured when the solver's own work stays within it; preemption by other processes
    (the whole call's maximum under contention) is not the solver's to honour."""
    own = pd.to_numeric(d["rt_p99"], errors="coerce")
    return own.fillna(pd.to_numeric(d["call_p99"], errors="coerce"))


def _plot_cdf(df: pd.DataFrame, team: str, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df[(df["team"] == team) & (df["mode"] == "tol")]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    colours = {name: f"C{i % 10}" for i, name in enumerate(dict.fromkeys(d["solver"]))}
    for j, (period, g) in enumerate(d.groupby("period_s")):
        for _, r in g.iterrows():  # the maximum drawn at 1/n, the last tick's share
            xs = [r[f"call_{q}"] for q, _ in _Q] + [r["call_max"]]
            ys = [1 - p for _, p in _Q] + [1.0 / max(int(r["n"]), 1)]
            ax.plot(np.array(xs) * 1e6, ys, marker="o", ms=3, color=colours[r["solver"]],
                    ls=("-", "--", ":", "-.")[j % 4],
                    label=f"{r['solver']} (T = {period * 1e3:g} ms)")
        ax.axvline(g["budget_s"].iloc[0] * 1e6, ls=("-", "--", ":", "-.")[j % 4],
                   color="grey", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("whole call per tick (us); grey: the budget (line style: the period)")
    ax.set_ylabel("share of ticks slower (1 - CDF)")
    ax.set_title(f"{team}: latency tail")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_accuracy(df: pd.DataFrame, team: str, path: Path) -> Path | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df[(df["team"] == team) & (df["mode"] != "tol")]
    if d.empty:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
    net = d[d["mode"] == "fixed"].sort_values("iterations")
    cap = d[d["mode"] == "capped"]
    for ax, col, what in ((axes[0], "task_err_max_m", "task error max (m)"),
                          (axes[1], "bound_viol_max", "bound violation max")):
        ax.plot(net["call_p50"] * 1e6, net[col].clip(lower=1e-16), "o-", label="dualnet xN")
        for _, r in net.iterrows():
            y = max(r[col], 1e-16)
            ax.plot([r["call_p50"] * 1e6, r["call_p999"] * 1e6], [y, y], color="C0", lw=0.5)
            ax.annotate(str(int(r["iterations"])), (r["call_p50"] * 1e6, y), fontsize=6)
        for i, (_, r) in enumerate(cap.iterrows()):
            y = max(r[col], 1e-16)
            ax.plot(r["call_p50"] * 1e6, y, "s", color=f"C{i + 1}", label=r["label"])
            ax.plot([r["call_p50"] * 1e6, r["call_p999"] * 1e6], [y, y], color=f"C{i + 1}",
                    lw=0.5)
        ax.axvline(d["budget_s"].iloc[0] * 1e6, ls="--", color="grey", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("whole call per tick (us): p50, line to p99.9")
        ax.set_ylabel(what + " (0 drawn at 1e-16)")
    axes[0].legend(fontsize=6)
    fig.suptitle(f"{team}: accuracy at latency")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _md(table: pd.DataFrame) -> str:
    return markdown_rows(tuple(table.columns), [tuple(map(str, r)) for r in
                                                 table.itertuples(index=False)])


def _head(meta: dict) -> list[str]:
    cond = meta.get("conditions", {})
    cfg = meta.get("config", {})
    lines = [f"Conditions: {conditions_line(cond)}." if cond else "Conditions: not recorded."]
    for key in ("contention", "contention_after"):
        if meta.get(key):
            lines.append(f"**{meta[key]}**")
    lines.append(f"Run: {cfg.get('cells', '?')} cells, {cfg.get('ticks', '?')} kept ticks per "
                 f"cell for a solver whose pre-run ({cfg.get('prerun', '?')} ticks) median "
                 f"fits the budget, {cfg.get('ticks_other', '?')} for the others, after "
                 f"{cfg.get('warmup', '?')} warm-up ticks; a cell stops early once its miss "
                 "rate's Wilson lower bound passes 1% (checked every 100 kept ticks from the "
                 f"200th). {_turns(cfg)}Status: {_took(meta)}.")
    if cfg.get("argv"):
        lines.append("Command: `dualnet-bench " + " ".join(cfg["argv"]) + "`.")
    return lines


def _turns(cfg: dict) -> str:
    """How the cells shared the machine (a run before turns measured them one by one)."""
    if "turn" not in cfg:
        return "Cells measured one after another. "
    return (f"The cells of a team and period took turns of {cfg['turn']} ticks in a new "
            f"random order each round, each turn after {cfg['settle']} ticks run but not kept "
            "(threaded solvers alone, in their own process). ")


def _took(meta: dict) -> str:
    """How long the run took, or how far it is (a run still going, or interrupted)."""
    if meta.get("status") == "finished":
        last, before = float(meta.get("wall_s", 0.0)), float(meta.get("earlier_wall_s", 0.0))
        resumed = f", last resumed {meta['resumed']}" if meta.get("resumed") else ""
        return (f"first started {meta.get('started')}{resumed}, finished "
                f"{meta.get('finished')}: {last:.0f} s of measurement in the last part"
                + (f", {before:.0f} s recorded before it" if before else
                   (" (a part that was stopped records no time: the span from the first "
                    "start to the finish bounds the whole)" if resumed else "")))
    return f"not finished: started {meta.get('started')}, the cells below are those done " \
           "so far (`--resume` goes on from them)"


def write_report(folder: str | Path) -> list[Path]:
    """report.md (and report.html where bench.analysis.html is present) in `folder`."""
    folder = Path(folder)
    df, meta = load(folder)
    table = verdict_table(verdict_cells(df))
    busy = bool(meta.get("contention") or meta.get("contention_after"))
    mark = " (measured under contention)" if busy else ""
    plots = []
    for team in dict.fromkeys(df["team"]):
        plots.append(_plot_cdf(df, team, folder / f"cdf_{team}.png"))
        acc = _plot_accuracy(df, team, folder / f"accuracy_{team}.png")
        if acc:
            plots.append(acc)
    text = _markdown(_blocks(df, meta, table, mark, plots))
    md_path = folder / "report.md"
    md_path.write_text(text)
    html_path = folder / "report.html"
    write_html(html_path, "dualnet-bench: real-time verdict", markdown_blocks(text, folder))
    return [md_path, html_path]


def _blocks(df, meta, table, mark, plots) -> list[tuple]:
    blocks: list[tuple] = [("h1", "Real-time verdict: which solver for my loop")]
    blocks.append(("p", verdict_markdown(table)))
    near = closest(verdict_cells(df), table)
    if not near.empty:
        blocks.append(("p", "**Where no solver qualifies, the closest** (highest share of "
                       "ticks within the budget at accuracy):"))
        blocks.append(("table", near))
    blocks += [("p", line) for line in _head(meta)]
    blocks.append(("h2", f"Tails and deadline misses{mark}"))
    blocks.append(("p", "Whole call: what a controller calls each tick: the thin team API "
                   "(`NetworkTeam.solve`, `DaqpTeam.solve`, `OsqpTeam.solve`, "
                   "`ProxqpTeam.solve`, `ClarabelTeam.solve`: J, v and bounds copied into the "
                   "object's buffers and the library's arrays, one compiled call or the "
                   "library's update and solve) for the network, DAQP, OSQP, ProxQP and "
                   "Clarabel, `Solver.solve(qp, warm)` for the others (column api in "
                   "cells.csv); timed region: the solver's own calls (`Result.runtime`; the "
                   "network's in-kernel clock; DAQP's own solve_time; the peers' update and "
                   "solve). Intervals: 95% circular "
                   "block bootstrap of the ticks (block length sqrt(n), in cells.csv); miss "
                   "rate: Wilson 95% (ticks counted as independent). A miss is a whole call "
                   "over the budget."))
    blocks.append(("table", tails_table(df)))
    blocks.append(("h2", f"Accuracy at latency: fixed budgets{mark}"))
    blocks.append(("p", "dualnet xN: N steps of eq. 14 per tick, no convergence test; "
                   "(capped): the solver's own time limit set to the budget. A solver whose own "
                   "timed region exceeds the budget in more than 1% of ticks does not honour "
                   "its cap (its p99 over the budget)."))
    fixed = fixed_table(df)
    blocks.append(("table", fixed))
    over = sorted(set(fixed.loc[fixed["honours the cap"] != "yes", "controller"]))
    blocks.append(("p", "Own timed region over the budget in more than 1% of ticks, on at "
                   "least one team, despite the cap: "
                   + (", ".join(over) if over else "none") + "."))
    blocks.append(("h2", "Allocations"))
    blocks.append(("p", "alloc/tick (in the tails table): bytes Python's allocator holds at "
                   "the peak of one warm call above what it held before (tracemalloc, median "
                   "over 50 ticks); memory a C library allocates itself (OSQP, ProxSuite, "
                   "Clarabel, DAQP workspaces, BLAS) is invisible to it."))
    comp = meta.get("compiled_allocations")
    if comp:
        blocks.append(("p", "The network's compiled team call (NetworkTeam's kernel, numba's "
                       f"allocator, {comp.get('team')}): "
                       f"{comp['nrt_allocations_per_call']:g} allocations per call beyond "
                       f"the {comp['boundary_allocations_per_call']:g} that any call from "
                       "Python into numba makes for its array arguments; Python-level peak "
                       f"{comp['python_peak_bytes']} B over 50 calls."))
    blocks.append(("h2", "Plots"))
    blocks += [("img", str(p)) for p in plots]
    return blocks


def _markdown(blocks) -> str:
    out = []
    for kind, value in blocks:
        if kind == "h1":
            out.append(f"# {value}\n")
        elif kind == "h2":
            out.append(f"## {value}\n")
        elif kind == "p":
            out.append(f"{value}\n")
        elif kind == "table":
            out.append(_md(value) + "\n")
        elif kind == "img":
            out.append(f"![{Path(value).stem}]({Path(value).name})\n")
    return "\n".join(out)
