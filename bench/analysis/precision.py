"""Work-precision diagrams: per solver, a tolerance sweep, achieved accuracy against time.

Each solver is made at tolerances from 1e-2 to 1e-10 (`solvers.base.Tolerance`, not a preset)
and solves 20 feasible random-team QPs (m = 6) at each of k = 1, 8 and 64, spread over one lap
of the team's path. Every point (solver, k, tolerance) is a median over its problems, and the
report gives n beside each: a point resting on fewer than MIN_PROBLEMS (20) is flagged in the
table and left out of the plot. The accuracy is the largest of the
three KKT residuals of eq. (6), recomputed by `bench.measure.metrics` from the returned x (the
solver's duals where they fit), never the solver's own report; the time is the median per-call
wall time of the timed region (`Result.runtime`) over repeated cold calls after one untimed
warm-up call (compilation, workspace set-up for the shape).
"""

from __future__ import annotations

import math
import platform
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

import solvers
from bench.analysis.plots import line_styles, plot_precision
from bench.analysis.tables import fmt, markdown_table
from bench.measure import metrics
from bench.measure.timing import cpu_model
from solvers.base import Tolerance

CSV_NAME = "precision.csv"
TOLERANCES = (1e-2, 1e-4, 1e-6, 1e-8, 1e-10)
TEAMS = (1, 8, 64)
JOINTS = 6
#: Problems per point: the sweep's default, and the fewest a point may rest on unflagged.
PROBLEMS = MIN_PROBLEMS = 20
REPEATS = 5
#: Bounds of the sweep: problems per team and arms per team (beyond, a sweep of every solver
#: at every tolerance would run for days or build QPs that do not fit in memory).
MAX_COUNT, MAX_TEAM = 100, 1024
#: Left out of the default sweep for their time (the ODE network, the numpy reference, the
#: modelling layer, the qpsolvers path); name them to sweep them.
SLOW = ("dualnet-ode", "dualnet-numpy", "cvxpy")
COLUMNS = ("solver", "k", "m", "tolerance", "problem", "kkt", "primal_residual",
           "dual_residual", "duality_gap", "runtime", "repeats", "status", "found", "host",
           "cpu")


def default_solvers() -> list[str]:
    """The available solvers but the slow ones (SLOW and every `qpsolvers:` path)."""
    return [s for s in solvers.available() if s not in SLOW and not s.startswith("qpsolvers:")]


def problems(k: int, count: int = PROBLEMS, seed: int = 0) -> list:
    """`count` feasible items of a random-team benchmark set of k arms with JOINTS joints,
    evenly spread over the set's lap: the set is drawn larger until it holds that many.

    Raises:
        ValueError: fewer than `count` feasible items in a set of 4 `count` items.
    """
    from bench.problems.generator import benchmark_set

    drawn = count
    while True:
        items = [it for it in benchmark_set("random", k=k, m=JOINTS, seed=seed, count=drawn)
                 if it.feasible]
        if len(items) >= count:
            pick = np.linspace(0, len(items) - 1, count).round().astype(int)
            return [items[i] for i in pick]
        if drawn >= 4 * count:
            raise ValueError(f"only {len(items)} of {drawn} random-team QPs at k = {k} are "
                             f"feasible; fewer than the {count} asked.")
        drawn = min(4 * count, math.ceil(drawn * count / max(len(items), 1)) + 2)


def measure(name: str, tol: float, item, repeats: int = REPEATS) -> dict:
    """One solver at tolerance `tol` on one item: the median Result.runtime of `repeats` cold
    calls (after an untimed one) and the achieved residuals of the last."""
    tolerance = Tolerance(f"tol{tol:g}", tol)
    solver = solvers.make(name, tolerance)
    solver.solve(item.qp, None)  # untimed: compilation, workspace for the shape
    times, result = [], None
    for _ in range(repeats):
        result = solver.solve(item.qp, None)
        times.append(result.runtime)
    m = metrics.evaluate(item.qp, result, item.solution, tolerance)
    finite = [t for t in times if math.isfinite(t)]
    return {"solver": name, "k": item.qp.k, "m": JOINTS, "tolerance": tol,
            "problem": item.name, "kkt": metrics.max_kkt(m),
            "primal_residual": m.primal_residual, "dual_residual": m.dual_residual,
            "duality_gap": m.duality_gap,
            "runtime": float(np.median(finite)) if finite else math.nan, "repeats": repeats,
            "status": result.status, "found": bool(result.found), "host": platform.node(),
            "cpu": cpu_model()}


def sweep(names: Sequence[str] | None = None, tolerances: Sequence[float] = TOLERANCES,
          teams: Sequence[int] = TEAMS, count: int = PROBLEMS, repeats: int = REPEATS,
          seed: int = 0, progress: Callable[[str], None] | None = None) -> pd.DataFrame:
    """Every solver x tolerance x team x problem, one row each (COLUMNS), BLAS on one thread.

    Raises:
        ValueError: an unknown solver, a tolerance outside (0, 1), or no team or tolerance.
    """
    chosen = default_solvers() if names is None else solvers.check_names(list(names))
    if not (isinstance(count, int) and 1 <= count <= MAX_COUNT):
        raise ValueError(f"count must be from 1 to {MAX_COUNT} problems per team, got {count!r}.")
    big = [k for k in teams if not (isinstance(k, int) and 1 <= k <= MAX_TEAM)]
    if big:
        raise ValueError(f"teams must be from 1 to {MAX_TEAM} arms, got {big}.")
    bad = [t for t in tolerances if not 0 < t < 1]
    if bad or not tolerances or not teams:
        raise ValueError(f"tolerances must be numbers in (0, 1) and teams non-empty, got "
                         f"tolerances {list(tolerances)} and teams {list(teams)}.")
    rows = []
    with threadpool_limits(1):
        for k in teams:
            items = problems(k, count, seed)
            for name in chosen:
                if progress:
                    progress(f"k = {k}: {name}")
                for tol in tolerances:
                    rows += [measure(name, tol, item, repeats) for item in items]
    return pd.DataFrame(rows, columns=list(COLUMNS))


def run(out: str | Path, **kw) -> Path:
    """The sweep written to `out`/precision.csv (beside a results CSV, the report shows it)."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CSV_NAME
    sweep(**kw).to_csv(path, index=False)
    return path


# --- the report's section ---------------------------------------------------------------------
def load(path: str | Path) -> pd.DataFrame:
    """A precision CSV, refusing one that lacks any of COLUMNS (named)."""
    df = pd.read_csv(path, dtype={"host": str, "cpu": str})
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{path} is not a work-precision sweep: it lacks the column(s) "
                         f"{', '.join(missing)}.")
    return df


def point_sizes(df: pd.DataFrame) -> pd.Series:
    """n per point (solver, k, tolerance): its distinct problems with a finite time and a
    finite residual, the ones its medians rest on."""
    ok = df[np.isfinite(df["runtime"]) & np.isfinite(df["kkt"])]
    n = ok.groupby(["solver", "k", "tolerance"])["problem"].nunique()
    points = df.groupby(["solver", "k", "tolerance"]).size().index
    return n.reindex(points, fill_value=0).astype(int)


def summary(df: pd.DataFrame, min_problems: int = MIN_PROBLEMS) -> pd.DataFrame:
    """Per solver, k and tolerance: the median per-call time (µs) and median achieved max
    KKT residual over the problems, how many reached the tolerance asked, n (`point_sizes`)
    and a flag where n < `min_problems`."""
    g = df.assign(met=df["kkt"] <= df["tolerance"]).groupby(["solver", "k", "tolerance"])
    n = point_sizes(df)
    out = pd.DataFrame({"runtime [µs]": g["runtime"].median() * 1e6,
                        "max KKT residual": g["kkt"].median(),
                        "reached": g["met"].sum().astype(int).astype(str) + "/" +
                        g["met"].size().astype(str),
                        "n": n,
                        "flag": np.where(n < min_problems, f"under {min_problems}", "")})
    return out.reset_index().sort_values(["k", "solver", "tolerance"], ascending=[True, True,
                                                                                  False])


def plotted(df: pd.DataFrame, min_problems: int = MIN_PROBLEMS) -> tuple[pd.DataFrame, bool]:
    """The rows of the points resting on at least `min_problems` problems, and True; where no
    point does (a smoke sweep), every row and False."""
    n = point_sizes(df)
    keep = n[n >= min_problems].index
    rows = df.set_index(["solver", "k", "tolerance"]).index.isin(keep)
    return (df[rows], True) if rows.any() else (df, False)


def report_section(path: Path, folder: Path) -> str:
    """Markdown: the work-precision plot (one panel per k) and the summary table."""
    df = load(path)
    lines = ["## Work-precision diagrams\n",
             f"From `{path.name}`: {df['solver'].nunique()} solvers at tolerances "
             f"{', '.join(f'{t:g}' for t in sorted(df['tolerance'].unique(), reverse=True))}, "
             f"k = {', '.join(str(k) for k in sorted(df['k'].unique()))}, m = "
             f"{', '.join(str(m) for m in sorted(df['m'].unique()))}; "
             f"host(s) {', '.join(sorted(set(df['host'].astype(str))))}. Achieved max KKT "
             "residual (eq. 6, recomputed from x) against the median per-call time of the "
             "timed region, cold calls; medians over the problems.\n"]
    table = summary(df).set_index("solver")
    few = int((table["flag"] != "").sum())
    drawn, enough = plotted(df)
    if few:
        lines.append(f"**{few} of {len(table)} points rest on fewer than {MIN_PROBLEMS} "
                     f"problems** (flag \"under {MIN_PROBLEMS}\" in the table): "
                     + ("left out of the plot.\n" if enough else "every point does, so the "
                        "plot shows them all; read it as a smoke run, not a result.\n"))
    if plot_precision(drawn, folder / "precision.png", line_styles(df["solver"])):
        lines.append("![Work-precision diagrams](precision.png)\n")
    lines.append(f"**Work-precision points (median over n problems)**\n\n"
                 f"{markdown_table(table, fmt=lambda v: fmt(v, 3), index_name='solver')}\n")
    return "\n".join(lines)
