"""Success against conditioning: the conditioning grid's plots, and success by margin and kappa.

A conditioning run (`dualnet-bench run --grid conditioning`, bench.problems.conditioning) holds
one set per shipped robot, its problems named `conditioning-k1-m<m>-n6-<robot>-<family>-<i>`.
Per robot, `plot` draws each solver's success rate and median iterations against kappa of the
free-joint block J_F J_F^T at x* (the `kappa_free` column; eq. 14 converges at a rate set by
it); `drop_kappa` gives the kappa at which each solver's success first falls below 90%.
`success_by_margin_kappa` breaks any run's success down by the problems' feasibility margin
and kappa (bench.problems.margin), the two columns every row carries.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from bench.analysis.plots import line_styles, plt
from bench.analysis.tables import fmt
from bench.names import parse_problem

SCENARIO = "conditioning"
#: Success rate under which a solver counts as failing a kappa bin.
THRESHOLD = 0.9
#: Edges of the kappa bins: decades from 1 to 1e12 (the conditioning sweep spans 1e2-1e9).
KAPPA_EDGES = tuple(10.0 ** e for e in range(0, 13))
#: Edges of the margin bins (relative box shrink to infeasibility; < 0: infeasible).
MARGIN_EDGES = (-np.inf, 0.0, 0.01, 0.05, 0.2, np.inf)
MARGIN_LABELS = ("infeasible", "<1%", "1-5%", "5-20%", ">=20%")


def is_conditioning(df: pd.DataFrame) -> bool:
    """Whether the rows hold a conditioning run."""
    return bool((df["scenario"] == SCENARIO).any())


def conditioning_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The conditioning rows with their robot, family and kappa bin (its lower edge)."""
    rows = df[df["scenario"] == SCENARIO].copy()
    tags = rows["problem"].astype(str).map(lambda name: parse_problem(name).tags)
    rows["robot"] = tags.map(lambda t: t[1])
    rows["family"] = tags.map(lambda t: t[2])
    rows["kappa_bin"] = kappa_bins(rows["kappa_free"])
    return rows


def kappa_bins(kappa: pd.Series) -> pd.Series:
    """The lower decade edge of each kappa (NaN where none: an infeasible problem)."""
    edges = np.asarray(KAPPA_EDGES)
    idx = np.searchsorted(edges, kappa.to_numpy(dtype=float), side="right") - 1
    out = np.where(np.isfinite(kappa) & (idx >= 0), edges[np.clip(idx, 0, None)], np.nan)
    return pd.Series(out, index=kappa.index)


def curves(rows: pd.DataFrame) -> pd.DataFrame:
    """Per robot, solver and kappa bin: n, success rate, median iterations."""
    grouped = rows.groupby(["robot", "solver", "kappa_bin"])
    return grouped.agg(n=("success", "size"), success=("success", "mean"),
                       iterations=("iterations", "median")).reset_index()


def drop_kappa(rows: pd.DataFrame, by: tuple[str, ...] = ("solver",)) -> pd.DataFrame:
    """Per `by` group (pooled over robots by default): the lowest kappa bin whose success
    rate is under THRESHOLD (NaN: none), the n of that bin, and the largest kappa reached."""
    out = []
    for key, g in rows.groupby(list(by)):
        rate = g.groupby("kappa_bin")["success"].agg(["mean", "size"]).sort_index()
        low = rate[rate["mean"] < THRESHOLD]
        key = key if isinstance(key, tuple) else (key,)
        out.append({**dict(zip(by, key, strict=True)),
                    "drops_below_90pct_at_kappa": low.index[0] if len(low) else np.nan,
                    "n_there": int(low["size"].iloc[0]) if len(low) else 0,
                    "success": float(g["success"].mean()), "n": len(g),
                    "max_kappa": float(g["kappa_free"].max())})
    return pd.DataFrame(out)


def plot(rows: pd.DataFrame, folder: str | Path) -> list[Path]:
    """One PNG per robot (conditioning_<robot>.png): success rate and median iterations
    against kappa (bin lower edges, log axis), one line per solver."""
    paths = []
    data = curves(rows)
    styles = line_styles(sorted(data["solver"].unique()))
    for robot, g in data.groupby("robot"):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), squeeze=False)
        for solver, s in g.groupby("solver"):
            s = s.sort_values("kappa_bin")
            axes[0][0].plot(s["kappa_bin"], s["success"], marker="o", label=solver,
                            **styles[solver])
            axes[0][1].plot(s["kappa_bin"], s["iterations"].clip(lower=1), marker="o",
                            label=solver, **styles[solver])
        axes[0][0].set(xscale="log", xlabel="kappa(J_F J_F^T) at x* (bin lower edge)",
                       ylabel="success rate", ylim=(-0.05, 1.05))
        axes[0][0].axhline(THRESHOLD, color="grey", lw=0.8, ls=":")
        axes[0][1].set(xscale="log", yscale="log", xlabel="kappa(J_F J_F^T) at x*",
                       ylabel="median iterations")
        axes[0][1].legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
        fig.suptitle(f"{robot}: success and iterations against conditioning")
        fig.tight_layout()
        path = Path(folder) / f"conditioning_{robot}.png"
        fig.savefig(path, dpi=100, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def section(df: pd.DataFrame, folder: str | Path) -> str:
    """The report's conditioning section ('' when the rows hold no conditioning run)."""
    if not is_conditioning(df):
        return ""
    rows = conditioning_rows(df)
    drops = drop_kappa(rows).sort_values(["drops_below_90pct_at_kappa", "solver"])
    lines = ["## Conditioning: success against kappa(J_F J_F^T)\n",
             f"{rows['problem'].nunique()} problems on {rows['robot'].nunique()} robots; "
             "the kappa bin (decade, lower edge) where each solver's success, pooled over "
             "the robots, first falls below 90% (blank: never).\n",
             _markdown(drops), ""]
    lines += [f"![{p.stem}]({p.name})\n" for p in plot(rows, folder)]
    return "\n".join(lines)


def success_by_margin_kappa(frame: pd.DataFrame) -> pd.DataFrame:
    """Success per solver, feasibility-margin bin (MARGIN_LABELS) and kappa decade of the
    rows' problems (columns margin, kappa_free): solver, margin_bin, kappa_bin (lower edge,
    NaN for an infeasible problem), n, success rate. Rows without a margin are left out."""
    rows = frame[np.isfinite(frame["margin"].astype(float))].copy()
    rows["margin_bin"] = pd.cut(rows["margin"].astype(float), MARGIN_EDGES,
                                labels=MARGIN_LABELS, right=False)
    rows["kappa_bin"] = kappa_bins(rows["kappa_free"].astype(float))
    grouped = rows.groupby(["solver", "margin_bin", "kappa_bin"], observed=True, dropna=False)
    return grouped.agg(n=("success", "size"), success=("success", "mean")).reset_index()


def _markdown(frame: pd.DataFrame) -> str:
    cols = list(frame.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in frame.iterrows():
        lines.append("| " + " | ".join(_cell(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def _cell(value) -> str:
    if isinstance(value, float):
        return "" if np.isnan(value) else fmt(value)
    return str(value)
