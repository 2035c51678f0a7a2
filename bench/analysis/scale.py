"""The report's scale section: runtime against the team size k on log axes, the fitted cost
~ k^p per solver, the crossover points, and the parallel speed-up, within one host.

It reads the rows of one mode and preset (warm and mid where present) of the random teams at
one joint count, wherever a run holds at least three team sizes (`dualnet-bench run --grid
scale`); otherwise it writes nothing.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from bench.analysis.tables import fmt, markdown_rows

#: Fewest team sizes a solver needs for a fitted exponent.
MIN_POINTS = 3
#: The network and its parallel twin: the speed-up pair; the rest are its peers.
NETWORK, PARALLEL = "dualnet", "dualnet-parallel"


def scale_frame(df: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """Median runtime and call time per (solver, k), s, over the successful rows of the
    random teams at the joint count with the most team sizes; and a label of what was kept."""
    rows = df[(df["scenario"] == "random") & df["success"].astype(bool)]
    if rows.empty:
        return pd.DataFrame(), ""
    mode = "warm" if "warm" in set(rows["mode"]) else sorted(set(rows["mode"]))[0]
    preset = "mid" if "mid" in set(rows["preset"]) else sorted(set(rows["preset"]))[0]
    rows = rows[(rows["mode"] == mode) & (rows["preset"] == preset)]
    sizes = rows.groupby("m")["k"].nunique()
    if sizes.empty or sizes.max() < MIN_POINTS:
        return pd.DataFrame(), ""
    m = sizes.idxmax()
    rows = rows[rows["m"] == m]
    med = rows.groupby(["solver", "k"])[["runtime", "call_time"]].median().reset_index()
    return med, f"random teams of {m}-joint arms, {mode} mode, preset {preset}"


def fit_exponent(ks: np.ndarray, times: np.ndarray) -> float:
    """p of the least-squares line log t = log c + p log k (cost ~ k^p); NaN below
    MIN_POINTS sizes."""
    ok = np.isfinite(times) & (times > 0)
    if ok.sum() < MIN_POINTS or len(set(ks[ok])) < MIN_POINTS:
        return math.nan
    return float(np.polyfit(np.log(ks[ok]), np.log(times[ok]), 1)[0])


def crossovers(med: pd.DataFrame, ref: str = NETWORK) -> list[tuple[str, float, str]]:
    """(peer, k, who is faster above it) where the median runtimes of `ref` and a peer change
    order between two measured team sizes; k interpolated on log axes."""
    table = med.pivot(index="k", columns="solver", values="runtime").sort_index()
    if ref not in table:
        return []
    out = []
    for peer in table.columns:
        if peer == ref:
            continue
        pair = table[[ref, peer]].dropna()
        gap = np.log(pair[ref].to_numpy()) - np.log(pair[peer].to_numpy())
        ks = pair.index.to_numpy(dtype=float)
        for i in range(len(gap) - 1):
            if gap[i] == 0 or np.sign(gap[i]) == np.sign(gap[i + 1]):
                continue
            w = gap[i] / (gap[i] - gap[i + 1])
            k = float(np.exp(np.log(ks[i]) + w * (np.log(ks[i + 1]) - np.log(ks[i]))))
            out.append((peer, k, ref if gap[i + 1] < 0 else peer))
    return out


def _ms(value: float) -> str:
    return fmt(value * 1e3, spec=".3g") if np.isfinite(value) else "-"


def _tables(med: pd.DataFrame) -> list[str]:
    table = med.pivot(index="solver", columns="k", values="runtime")
    ks = list(table.columns)
    fits = {s: fit_exponent(np.array(ks, float), table.loc[s].to_numpy(float))
            for s in table.index}
    order = sorted(table.index, key=lambda s: (table.loc[s].isna().sum(), s))
    body = [(s, *(_ms(table.loc[s, k]) for k in ks), fmt(fits[s], spec=".2f"))
            for s in order]
    parts = ["**Median timed region (`runtime`) per call, ms, and the fitted exponent p of "
             "cost ~ k^p** (least squares on log axes over the sizes a solver ran; `-`: not "
             "run, capped or unsuccessful)\n",
             markdown_rows(("solver", *(f"k = {k}" for k in ks), "p"), body), ""]
    cross = crossovers(med)
    if cross:
        parts.append("Crossovers with " + NETWORK + ": " + "; ".join(
            f"{peer} at k ~ {k:.3g} ({fast} faster above)" for peer, k, fast in cross) + ".\n")
    else:
        parts.append(f"No crossover: {NETWORK} keeps its order against every peer over the "
                     "sizes both ran.\n")
    parts.append(_speedup(table))
    parts.append(_largest(med))
    return parts


def _speedup(table: pd.DataFrame) -> str:
    if NETWORK not in table.index or PARALLEL not in table.index:
        return ""
    ratio = table.loc[NETWORK] / table.loc[PARALLEL]
    cells = ", ".join(f"k = {k}: {r:.2f}x" for k, r in ratio.items() if np.isfinite(r))
    return f"Parallel speed-up ({NETWORK} / {PARALLEL} runtime): {cells}.\n"


def _largest(med: pd.DataFrame) -> str:
    """At the largest k: the network's time per call and its lead over the fastest peer."""
    k = med["k"].max()
    at = med[med["k"] == k].set_index("solver")
    if NETWORK not in at.index:
        return ""
    peers = at.drop(index=[s for s in (NETWORK, PARALLEL) if s in at.index])
    line = (f"At k = {k}: {NETWORK} {_ms(at.loc[NETWORK, 'runtime'])} ms timed region, "
            f"{_ms(at.loc[NETWORK, 'call_time'])} ms per solve() call")
    if not peers.empty:
        best = peers["runtime"].idxmin()
        line += (f"; fastest peer {best} {_ms(peers.loc[best, 'runtime'])} ms, "
                 f"{peers.loc[best, 'runtime'] / at.loc[NETWORK, 'runtime']:.3g}x slower")
    return line + ".\n"


def plot(med: pd.DataFrame, path: Path, title: str) -> Path:
    """Runtime against k on log axes, one line per solver."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for solver, rows in med.groupby("solver"):
        rows = rows.sort_values("k")
        ax.plot(rows["k"], rows["runtime"] * 1e3, marker="o", label=solver,
                linewidth=2.5 if solver.startswith(NETWORK) else 1.2)
    ax.set(xscale="log", yscale="log", xlabel="arms k", ylabel="runtime per call (ms)",
           title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def section(groups: list[tuple[str, pd.DataFrame]], folder: str | Path) -> str:
    """The scale section for each host group that holds a scale sweep ('' where none does)."""
    parts = []
    for i, (label, rows) in enumerate(groups):
        med, what = scale_frame(rows)
        if med.empty:
            continue
        name = "scale_runtime.png" if len(groups) == 1 else f"scale_runtime_host{i}.png"
        plot(med, Path(folder) / name, f"runtime vs k ({label})")
        parts += [f"## Scale: runtime against k ({label})\n", f"{what}; times within this "
                  "host only.\n", *_tables(med), f"![runtime against k]({name})\n"]
    return "\n".join(parts)
