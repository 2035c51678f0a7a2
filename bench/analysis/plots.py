"""The report's sweeps over k and m (tables and plots) and its performance profiles."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from bench.analysis.tables import fmt  # noqa: E402

NETWORK_PREFIX = "dualnet"
#: The scenario whose k and m sweeps the scaling tables and plots show.
SWEEP_SCENARIO = "random"
_AXIS = {"k": "number of arms k", "m": "joints per arm m"}


def mode_order(df: pd.DataFrame) -> list[str]:
    present = df["mode"].unique().tolist()
    return [m for m in ("cold", "warm") if m in present] + sorted(
        m for m in present if m not in ("cold", "warm"))


def sweep_rows(df: pd.DataFrame, vary: str, fixed: str) -> tuple[pd.DataFrame, str | None]:
    """Rows of the largest sweep over `vary` at one value of `fixed` (the value with the most
    distinct `vary`); (empty, None) when no value of `fixed` has two or more. The sweeps are
    random teams: where there are any, the paper tasks' rows stay out of the cells."""
    if (df["scenario"] == SWEEP_SCENARIO).any():
        df = df[df["scenario"] == SWEEP_SCENARIO]
    counts = df.groupby(fixed)[vary].nunique()
    if counts.empty or counts.max() < 2:
        return df.iloc[0:0], None
    value = counts.idxmax()
    return df[df[fixed] == value], value


def _m_order(value: str) -> tuple[float, str]:
    """Sort key for m: '6' < '10', and a team '4-6-7' by its mean joints."""
    parts = [float(p) for p in str(value).split("-") if p.replace(".", "").isdigit()]
    return (sum(parts) / len(parts) if parts else math.inf, str(value))


def scaling_table(df: pd.DataFrame, vary: str, fixed: str, metric: str = "runtime",
                  solvers: Sequence[str] | None = None, scale: float = 1e6
                  ) -> tuple[pd.DataFrame, str | None]:
    """Median `metric` times `scale` (s -> µs by default) per solver (rows) over the sweep of
    `vary` (columns) at a fixed value of `fixed`; a cell holding an unsuccessful solve carries
    a dagger."""
    rows, value = sweep_rows(df, vary, fixed)
    if solvers is not None:
        rows = rows[rows["solver"].isin(solvers)]
    if rows.empty:
        return pd.DataFrame(), value
    vals = pd.to_numeric(rows[metric], errors="coerce") * scale
    med = rows.assign(v=vals).pivot_table(index="solver", columns=vary, values="v",
                                          aggfunc="median", dropna=False)
    fails = rows.pivot_table(index="solver", columns=vary, values="success",
                             aggfunc=lambda s: not s.all())
    key = (lambda c: _m_order(c)) if vary == "m" else (lambda c: float(c))
    cols = sorted(med.columns, key=key)
    out = med.reindex(columns=cols).astype(object)
    for solver in out.index:
        for col in cols:
            mark = " †" if bool(fails.at[solver, col]) else ""
            out.at[solver, col] = fmt(med.at[solver, col]) + mark
    return out, value


def line_styles(solvers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """One look per solver in every plot of a report: 18 solvers outrun a 10-colour cycle, so
    colours come from tab20 in name order, the qpsolvers path is dashed, and the network (the
    subject of the benchmark) is drawn thick."""
    cmap = plt.get_cmap("tab20")
    styles = {}
    for i, name in enumerate(sorted(set(solvers))):
        style: dict[str, Any] = {"color": cmap(i % 20), "ls": "--" if ":" in name else "-"}
        if name.startswith(NETWORK_PREFIX):
            style["lw"] = 2.6
        styles[name] = style
    return styles


def plot_sweep(df: pd.DataFrame, vary: str, fixed: str, preset: str, path: Path) -> bool:
    """Median runtime per call vs `vary`, one line per solver, cold and warm side by side,
    log axes."""
    styles = line_styles(df["solver"])
    rows, value = sweep_rows(df[df["preset"] == preset], vary, fixed)
    if vary == "m":  # heterogeneous teams have no single m to place on an axis
        rows = rows[rows["m"].astype(str).str.fullmatch(r"\d+")]
    if rows.empty or rows[vary].nunique() < 2:
        return False
    modes = mode_order(rows)
    fig, axes = plt.subplots(1, len(modes), figsize=(6.4 * len(modes), 4.8), squeeze=False,
                             sharey=True)
    for ax, mode in zip(axes[0], modes, strict=True):
        sub = rows[rows["mode"] == mode].assign(x=lambda d: d[vary].astype(str).astype(float))
        for solver, g in sub.groupby("solver"):
            med = g.groupby("x")["runtime"].median().sort_index() * 1e6
            failed = ~g.groupby("x")["success"].all().reindex(med.index)
            (line,) = ax.plot(med.index, med.values, marker="o", label=solver,
                              **styles[solver])
            ax.plot(med.index[failed], med.values[failed], ls="none", marker="x", ms=10,
                    color=line.get_color())
        ax.plot([], [], ls="none", marker="x", color="gray", label="× = a failed solve there")
        ax.set(xscale="log", yscale="log", xlabel=_AXIS[vary],
               title=f"{mode} start, preset {preset}, {fixed} = {value}")
        _plain_log_ticks(ax.xaxis, sorted(sub["x"].unique()))
        _plain_log_ticks(ax.yaxis)
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, axes, "median runtime per call (timed region) [µs]",
                 f"Runtime per call vs {_AXIS[vary]}", path)


def _plain_log_ticks(axis, ticks: Sequence[float] | None = None) -> None:
    """Ticks as plain numbers (1, 2, 4, 8) rather than powers like 2x10^0."""
    if ticks is not None:
        axis.set_ticks(ticks)
    else:
        axis.set_major_locator(mticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(mticker.FormatStrFormatter("%g"))
    axis.set_minor_formatter(mticker.NullFormatter())


def performance_profile(df: pd.DataFrame) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Dolan-Moré profile of runtimes: for each solver, the fraction of problems it solves
    within a factor tau of the fastest successful solver, on a grid of tau >= 1."""
    key = ["scenario", "k", "m", "problem", "mode"]
    t = df.assign(r=df["runtime"].where(df["success"], np.inf))
    wide = t.pivot_table(index=key, columns="solver", values="r", aggfunc="min")
    best = wide.min(axis=1)
    ratios = wide.divide(best.where(np.isfinite(best) & (best > 0)), axis=0)
    finite = ratios.to_numpy()[np.isfinite(ratios.to_numpy())]
    top = max(2.0, float(finite.max()) * 1.5) if finite.size else 10.0
    taus = np.logspace(0.0, math.log10(top), 200)
    profile = {s: _share_within(ratios[s].to_numpy(dtype=float), taus) for s in ratios}
    return profile, taus


def _share_within(ratios: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The share of `ratios` (NaN: not run there, counted as not solved) at most each tau:
    one sort and a search instead of a comparison per tau."""
    ranked = np.sort(ratios[~np.isnan(ratios)])
    return np.searchsorted(ranked, taus, side="right") / ratios.size


def plot_profile(df: pd.DataFrame, preset: str, path: Path) -> bool:
    styles = line_styles(df["solver"])
    sub = df[df["preset"] == preset]
    if sub.empty:
        return False
    modes = mode_order(sub)
    fig, axes = plt.subplots(1, len(modes), figsize=(6.4 * len(modes), 4.8), squeeze=False,
                             sharey=True)
    for ax, mode in zip(axes[0], modes, strict=True):
        profile, taus = performance_profile(sub[sub["mode"] == mode])
        for solver, frac in profile.items():
            ax.step(taus, frac, where="post", label=solver, **styles[solver])
        ax.set(xscale="log", ylim=(-0.02, 1.02), title=f"{mode} start, preset {preset}",
               xlabel="runtime ratio to the fastest successful solver, tau")
        _plain_log_ticks(ax.xaxis)
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, axes, "fraction of problems solved within tau",
                 "Performance profile (Dolan-Moré), runtime", path)


def _save(fig, axes, ylabel: str, title: str, path: Path) -> bool:
    """One row of panels finished the same way: y label, legend outside, title, PNG."""
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return True


def plot_precision(df: pd.DataFrame, path: Path, styles: dict[str, dict[str, Any]]) -> bool:
    """Work-precision diagrams: achieved max KKT residual (y) against median per-call time (x),
    log-log, one line per solver through its tolerances, one panel per k."""
    teams = sorted(df["k"].unique())
    if not teams:
        return False
    fig, axes = plt.subplots(1, len(teams), figsize=(5.2 * len(teams), 4.6), squeeze=False,
                             sharey=True)
    floor = 1e-17  # exact answers: residuals at rounding, drawn at the floor
    for ax, k in zip(axes[0], teams, strict=True):
        sub = df[df["k"] == k]
        for solver, g in sub.groupby("solver"):
            pts = g.groupby("tolerance")[["runtime", "kkt"]].median().sort_index(ascending=False)
            pts = pts[np.isfinite(pts["runtime"]) & np.isfinite(pts["kkt"])]
            if pts.empty:
                continue
            ax.plot(pts["runtime"] * 1e6, pts["kkt"].clip(lower=floor), marker="o", ms=3,
                    label=solver, **styles[solver])
        ax.set(xscale="log", yscale="log", title=f"k = {k}", xlabel="per-call time [µs]")
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, axes, "achieved max KKT residual",
                 "Work-precision: tolerance 1e-2 .. 1e-10 per solver", path)
