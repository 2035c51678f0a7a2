"""Run-to-run noise: the same grid subset run twice; do the two runs agree within their intervals?

The two runs take turns job by job (one problem set, solver, preset and mode; the first to go
alternates), each with its own solver instances, so a change of the machine's load between the
runs is not read as noise; --sequential runs one whole run after the other instead (through
bench.run.runner, as `dualnet-bench run` does).

A cell is (problem set, solver, preset, mode). Per run and cell: the median runtime over the
cell's problems (`runtime` of results.csv: each problem's own median over its calibrated
repeats) with its seeded 95% percentile bootstrap interval over the problems, as the report
gives it. Two runs agree on a cell when their intervals overlap (`--rule overlap`, the
default), or, stricter, when each run's median lies inside the other run's interval (`--rule
inside`); both shares are printed. The paired view says how far one problem's median moves
between the runs: the median over the cell's problems of |log2(runtime_2 / runtime_1)|, and
the worst cell. The tails, as the grid's verdict judges them: how often the same solver's two
runs are told apart by the p99.9 of the whole call over the cell's problems, with the two
runs' intervals side by side (the verdict's tie rule) and with the runs paired problem by
problem (`bench.analysis.stats.difference_interval`).

    .venv/bin/python benchmarks/noise.py [--k 2,16] [--solvers a,b] [--presets mid] [--sequential]

Prints the share of agreeing cells and every cell that disagrees; exit status 1 below
--need (default 0.9). The default subset: transport and random teams k = 2 and 16 at m = 6,
20 problems per cell, every installed solver but the slow ones (bench.run.config.slow_subsets),
preset mid, cold and warm.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from bench.analysis import stats, verdict
from bench.measure import metrics
from bench.measure.timing import InProcess
from bench.run import config as plan
from bench.run import recipes as sets
from bench.run import runner
from bench.run.executor import run_job

CELL = ["scenario", "k", "m", "solver", "preset", "mode"]
#: Seed of every bootstrap interval here (as the report's: the same CSV, the same interval).
BOOTSTRAP_SEED = 0


def config(args: argparse.Namespace) -> plan.GridConfig:
    names = args.solvers or [n for n in plan.GridConfig().solver_names()
                             if n not in plan.slow_subsets()]
    return plan.GridConfig(scenarios=tuple(args.scenarios), ks=tuple(args.k), ms=(6,),
                           solvers=tuple(names), presets=tuple(args.presets),
                           count=args.count)


def interleaved(cfg: plan.GridConfig) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Both runs' rows, the runs taking turns job by job (as bench.run.runner times each job)."""
    runs: tuple[list, list] = ([], [])
    solves = (InProcess(), InProcess())
    psets = [(spec, sets.build_set(spec, cfg)) for spec in cfg.sets()]
    gc.collect()
    gc.freeze()
    try:
        with threadpool_limits(1):
            for j, job in enumerate(plan.jobs(cfg, psets, cfg.solver_names(), set())):
                for r in ((0, 1) if j % 2 == 0 else (1, 0)):
                    runs[r].extend(run_job(job, solves[r]))
    finally:
        gc.unfreeze()
    return pd.DataFrame(runs[0]), pd.DataFrame(runs[1])


def sequential(cfg: plan.GridConfig, root: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Both runs' rows, one whole `bench.run.runner.run` after the other."""
    for run in ("run1", "run2"):
        runner.run(cfg, root / run)
    return (pd.read_csv(root / "run1" / "results.csv"),
            pd.read_csv(root / "run2" / "results.csv"))


def cell_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per cell: median runtime over the problems and its 95% bootstrap interval."""
    df = df.astype({"m": str})
    rows = []
    for key, g in df.groupby(CELL, dropna=False):
        v = g["runtime"].to_numpy(dtype=float)
        lo, hi = metrics.bootstrap_interval(v, np.median, seed=BOOTSTRAP_SEED)
        rows.append((*key, float(np.median(v)), lo, hi, len(v)))
    return pd.DataFrame(rows, columns=[*CELL, "median", "lo", "hi", "n"])


def compare(first: pd.DataFrame, second: pd.DataFrame) -> pd.DataFrame:
    """Both runs' cell statistics side by side, with `agree` and the paired movement."""
    a, b = cell_stats(first), cell_stats(second)
    both = a.merge(b, on=CELL, suffixes=("_1", "_2"))
    both["inside"] = ((both.median_1 >= both.lo_2) & (both.median_1 <= both.hi_2)
                      & (both.median_2 >= both.lo_1) & (both.median_2 <= both.hi_1))
    both["overlap"] = (both.lo_1 <= both.hi_2) & (both.lo_2 <= both.hi_1)
    rows_1, rows_2 = first.astype({"m": str}), second.astype({"m": str})
    paired = rows_1.merge(rows_2, on=[*CELL, "problem"], suffixes=("_1", "_2"))
    paired["shift"] = np.abs(np.log2(paired.runtime_2 / paired.runtime_1))
    moved = paired.groupby(CELL, dropna=False)["shift"].median().rename("paired_shift")
    return both.merge(moved.reset_index(), on=CELL)


def tail_separations(first: pd.DataFrame, second: pd.DataFrame) -> pd.DataFrame:
    """Per cell: the paired 95% interval of p99.9(call time, run 2) - p99.9(run 1) over the
    problems (`stats.difference_interval`) relative to run 1's p99.9, whether it leaves 0 out
    (`separated`), and whether the two runs' own p99.9 intervals are apart (`apart`, the grid
    verdict's rule): each the same solver told apart from itself."""
    def cells(run: pd.DataFrame) -> dict:
        run = run.assign(call=verdict.call_time(run)).astype({"m": str})
        return {key: g.set_index("problem")["call"]
                for key, g in run.groupby(CELL, dropna=False)}

    rows, two = [], [cells(first), cells(second)]
    for key, a in two[0].items():
        if key not in two[1]:
            continue
        b = two[1][key]
        point, lo, hi = stats.difference_interval(a, b, "quantile", 0.999)
        (base, lo_a, hi_a), (_, lo_b, hi_b) = (
            stats.cluster_interval(x, x.index.to_series(), "quantile", q=0.999) for x in (a, b))
        rows.append((*key, point / base, lo / base, hi / base, lo > 0 or hi < 0,
                     lo_a > hi_b or lo_b > hi_a))
    return pd.DataFrame(rows, columns=[*CELL, "diff", "diff_lo", "diff_hi", "separated",
                                       "apart"])


def report_tails(tails: pd.DataFrame) -> None:
    share = float(tails.separated.mean())
    size = tails["diff"].abs()
    print(f"p99.9 of the whole call, the two runs paired problem by problem: the same "
          f"solver told apart from itself in {int(tails.separated.sum())}/{len(tails)} cells "
          f"({share:.1%}; a 95% interval leaves out a true 0 in about 5%); |difference| / "
          f"p99.9: median "
          f"{size.median():.3f}, 90th percentile {size.quantile(0.9):.3f}, worst "
          f"{size.max():.3f} in {_label(tails.loc[size.idxmax()])}")
    print(f"p99.9 of the whole call, the two runs' intervals side by side (the grid verdict's "
          f"tie rule): apart in {int(tails.apart.sum())}/{len(tails)} cells "
          f"({tails.apart.mean():.1%})")


def _label(row: pd.Series) -> str:
    team = "" if pd.isna(row.k) else f"-k{int(row.k)}-m{row.m}"
    return f"{row.scenario}{team} {row.solver} {row.preset} {row['mode']}"


RULES = {"overlap": "the two 95% bootstrap intervals overlap",
         "inside": "each run's median inside the other's 95% bootstrap interval"}


def report(table: pd.DataFrame, need: float, rule: str = "overlap") -> bool:
    table = table.assign(agree=table[rule])
    share = float(table.agree.mean())
    factor = 2 ** table.paired_shift
    for name, what in RULES.items():
        mark = f"; need {need:.0%}" if name == rule else ""
        print(f"{int(table[name].sum())}/{len(table)} cells agree "
              f"({table[name].mean():.1%}{mark}): {what}")
    print(f"paired: one problem's runtime moves by a median factor of {factor.median():.3f} "
          f"between the runs (cells' 90th percentile {factor.quantile(0.9):.3f}, worst "
          f"{factor.max():.3f} in {_label(table.loc[factor.idxmax()])})")
    width = (table.hi_1 - table.lo_1) / table.median_1
    print(f"interval width / median: median {width.median():.3f}, 90th percentile "
          f"{width.quantile(0.9):.3f}")
    for _, r in table[~table.agree].iterrows():
        print(f"DISAGREE {_label(r)}: {r.median_1 * 1e6:.2f} us [{r.lo_1 * 1e6:.2f}, "
              f"{r.hi_1 * 1e6:.2f}] vs {r.median_2 * 1e6:.2f} us [{r.lo_2 * 1e6:.2f}, "
              f"{r.hi_2 * 1e6:.2f}], paired factor {2 ** r.paired_shift:.3f}")
    return share >= need


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=lambda t: t.split(","), default=["transport", "random"])
    ap.add_argument("--k", type=lambda t: [int(x) for x in t.split(",")], default=[2, 16])
    ap.add_argument("--solvers", type=lambda t: t.split(","), default=None)
    ap.add_argument("--presets", type=lambda t: t.split(","), default=["mid"])
    ap.add_argument("--count", type=int, default=20, help="problems per cell (20)")
    ap.add_argument("--need", type=float, default=0.9, help="share of cells that must agree")
    ap.add_argument("--rule", choices=sorted(RULES), default="overlap",
                    help="when two cells agree (overlap)")
    ap.add_argument("--sequential", action="store_true",
                    help="one whole run after the other instead of taking turns job by job")
    args = ap.parse_args(argv)
    cfg = config(args)
    load, t0 = os.getloadavg()[0], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        first, second = sequential(cfg, Path(tmp)) if args.sequential else interleaved(cfg)
    print(f"{len(cfg.sets())} sets x {len(cfg.solver_names())} solvers x "
          f"{len(cfg.presets)} presets x {len(cfg.modes)} modes, {cfg.count} problems per cell, "
          f"{'one run after the other' if args.sequential else 'runs taking turns by job'}: "
          f"{time.perf_counter() - t0:.0f} s; load average {load:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after, on {os.cpu_count()} cores ({time.strftime('%F %T')})")
    agree = report(compare(first, second), args.need, args.rule)
    report_tails(tail_separations(first, second))
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
