"""The `realtime` and `recommend` subcommands: argument parsing and printing only.

`realtime` measures the tick-level closed loop (bench.realtime) into a resumable CSV and writes
its report (bench.analysis.realtime); `recommend` runs a short closed loop on the user's own
team and prints the verdict table for it. Every mistake in the flags is one line
`dualnet-bench <cmd>: error: ...` with exit 2, before any work.
"""

from __future__ import annotations

import argparse
import sys
import time

from bench.cli.args import UserError, positive_int, str_list
from bench.cli.robots import add_urdf_flags

#: `realtime --quick`: one team, two solvers and two fixed-budget cells, few ticks.
QUICK = {"teams": ["transport"], "solvers": ["dualnet", "daqp"], "periods_ms": ["1"],
         "ticks": 500, "ticks_other": 200}
#: `recommend`'s default solvers and kept ticks per solver (under two minutes in all).
RECOMMEND_SOLVERS = ["dualnet", "daqp", "osqp", "proxsuite", "clarabel"]
RECOMMEND_TICKS = 1000


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register `realtime` and `recommend`."""
    add_realtime(sub)
    add_recommend(sub)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--solvers", type=str_list, help="comma-separated solver names")
    p.add_argument("--budget-frac", default="0.5", help="the solver's share of the period, "
                   "in (0, 1] (default 0.5: the other half is the controller's)")
    p.add_argument("--ticks", help="kept ticks per cell for a solver that can meet the "
                   "deadline (the pre-run decides)")


def add_realtime(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("realtime", help="tick-level closed loop: latency tails, deadline "
                       "misses, fixed-budget accuracy, allocations (writes cells.csv, "
                       "meta.json, report.md, report.html)")
    p.add_argument("--quick", action="store_true", help="a small run for CI (under a minute)")
    p.add_argument("--out", default="results/realtime", help="folder (default "
                   "results/realtime)")
    p.add_argument("--teams", type=str_list, help="comma-separated: transport, tracking, "
                   "pandas_tray, ur5_trio, baxter_box, random-k8 ... (default: all of the "
                   "full run)")
    p.add_argument("--period-ms", type=str_list, dest="periods_ms",
                   help="control periods in ms, comma-separated (default 1,2)")
    p.add_argument("--ticks-other", help="kept ticks per cell for the others (default 10000)")
    p.add_argument("--no-fixed", action="store_true", help="leave out the fixed-budget cells")
    p.add_argument("--no-early-stop", action="store_true", help="run every tick, also once "
                   "a cell surely misses more than 1%% of deadlines")
    p.add_argument("--resume", action="store_true", help="keep the finished cells of --out")
    p.add_argument("--workers", type=positive_int, default=1, help="groups of cells (a team "
                   "and period each) in parallel on a local Dask cluster (default 1: in this "
                   "process; timings need quiet cores)")
    p.add_argument("--report-only", action="store_true", help="rewrite the report of --out")
    _common(p)
    p.set_defaults(func=cmd_realtime)


def add_recommend(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recommend", help="which solver for my loop: a short closed loop on "
                       "your team and the verdict table for it")
    p.add_argument("--robot", help="k copies of a catalog arm (`dualnet-bench robots`)")
    add_urdf_flags(p)
    p.add_argument("--k", default="2", help="arms (default 2)")
    p.add_argument("--hz", default="1000", help="control rate in Hz (default 1000)")
    _common(p)
    p.set_defaults(func=cmd_recommend)


def _number(text: str, kind: type, flag: str):
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise UserError(f"{flag} expects a number, got {text!r}.") from None


def _periods(texts) -> list[float]:
    from bench.realtime.cells import check_period

    return [check_period(_number(t, float, "--period-ms") / 1e3) for t in texts]


def _ticks(text, default: int, flag: str) -> int:
    value = default if text is None else _number(text, int, flag)
    if value < 1:
        raise UserError(f"{flag} must be at least 1, got {value}.")
    return value


def _teams(names) -> list:
    from bench.realtime.teams import parse_team
    from bench.scenarios.registry import entry

    teams = [parse_team(n) for n in names]
    for t in teams:
        entry(t.scenario)  # an unknown scenario: the error lists the known ones
    return teams


def _solvers(names, default):
    from solvers import check_names

    return check_names(names if names is not None else default)


def _plan(args: argparse.Namespace):
    """Everything the run needs, checked before any work."""
    from bench.realtime import cells as C
    from bench.realtime.teams import TEAMS

    quick = QUICK if args.quick else {}
    frac = C.check_budget_frac(_number(args.budget_frac, float, "--budget-frac"))
    periods = _periods(args.periods_ms or quick.get("periods_ms") or
                       [f"{p * 1e3:g}" for p in C.PERIODS_S])
    teams = _teams(args.teams) if args.teams else _teams(quick["teams"]) if quick else TEAMS
    names = _solvers(args.solvers, quick.get("solvers", list(C.SOLVERS)))
    ticks = _ticks(args.ticks, quick.get("ticks", 100_000), "--ticks")
    other = _ticks(args.ticks_other, quick.get("ticks_other", 10_000), "--ticks-other")
    cells = C.plan(teams, names, periods, frac, fixed=not args.no_fixed)
    if args.quick and not args.no_fixed:  # two fixed-budget cells, one capped solver
        cells = [c for c in cells if c.mode == "tol" or c.iterations in (1, 10)
                 or c.label == "daqp (capped)"]
    return cells, ticks, other


def _progress(row: dict) -> None:
    print(f"  {row['team']:<14} {row['period_s']:>6} s  {row['label']:<22} n={row['n']:<7} "
          f"p50 {float(row['call_p50']) * 1e6:8.1f} us  p99.9 "
          f"{float(row['call_p999']) * 1e6:8.1f} us  miss {float(row['miss_rate']):.4f}"
          f"{'  (stopped early)' if row['stopped_early'] else ''}", flush=True)


def cmd_realtime(args: argparse.Namespace) -> int:
    from bench.analysis.realtime import write_report
    from bench.measure.conditions import contention
    from bench.realtime.run import run

    if not args.report_only:
        cells, ticks, other = _plan(args)
        warning = contention()
        if warning:
            print(f"note: {warning}")
        print(f"{len(cells)} cells, {ticks} ticks each ({other} for solvers that cannot meet "
              "the deadline), early stop at a miss rate surely above 1%")
        t0 = time.perf_counter()
        run(args.out, cells, ticks, other, resume=args.resume, workers=args.workers,
            stop_early=not args.no_early_stop, progress=_progress,
            config={"quick": args.quick, "argv": sys.argv[1:] if sys.argv[1:2] == ["realtime"]
                    else ["realtime"]})
        print(f"measured in {time.perf_counter() - t0:.0f} s")
    for path in write_report(args.out):
        print(f"wrote {path}")
    return 0


def _recommend_team(args: argparse.Namespace):
    from bench.realtime.teams import TeamSpec

    k = _number(args.k, int, "--k")
    if k < 1:
        raise UserError(f"--k must be at least 1, got {k}.")
    if args.robot and (args.urdf or args.frame):
        raise UserError("--robot and --urdf are two ways to name the arm: give one.")
    if args.robot:
        from bench.world.models import spec

        spec(args.robot)
        return TeamSpec("robot", k, robot=args.robot)
    if not (args.urdf and args.frame):
        raise UserError("name the arm: --robot NAME, or --urdf PATH with --frame NAME.")
    from bench.cli.robots import urdf_entry

    urdf_entry(args, k)  # the URDF, its frame and the reach, checked here in one line
    return TeamSpec("urdf", k, urdf=(args.urdf, args.frame))


def cmd_recommend(args: argparse.Namespace) -> int:
    from bench.analysis.realtime import verdict_cells
    from bench.analysis.verdict import verdict_markdown, verdict_table
    from bench.measure.conditions import conditions, conditions_line, contention
    from bench.realtime import cells as C
    from bench.realtime.run import group_rows, groups

    hz = _number(args.hz, float, "--hz")
    if not hz > 0:
        raise UserError(f"--hz must be a positive rate, got {args.hz}.")
    period = _periods([f"{1e3 / hz!r}"])[0]
    frac = C.check_budget_frac(_number(args.budget_frac, float, "--budget-frac"))
    ticks = _ticks(args.ticks, RECOMMEND_TICKS, "--ticks")
    team = _recommend_team(args)
    names = _solvers(args.solvers, RECOMMEND_SOLVERS)
    t0 = time.perf_counter()
    cond = conditions()
    print(f"conditions: {conditions_line(cond)}")
    warning = contention()
    if warning:
        print(f"note: {warning}")
    rows = []
    for group in groups([C.Cell(team, name, period, frac) for name in names]):
        for row in group_rows(group, ticks, max(300, ticks // 4)):  # the solvers take turns
            _progress(row)
            rows.append(row)
    import pandas as pd

    cells = verdict_cells(pd.DataFrame(rows))
    table = verdict_table(cells)
    print(verdict_markdown(table))
    if table.empty:
        best = cells.sort_values(["meet_rate", "p999_s"], ascending=[False, True]).iloc[0]
        print(f"closest: {best.solver}, deadline met at accuracy in {best.meet_rate:.2%} of "
              f"ticks (p99.9 {best.p999_s * 1e6:.0f} us); the verdict asks for 99.9%.")
    print(f"(measured in {time.perf_counter() - t0:.0f} s; {ticks} ticks per solver: a first "
          "look, not a full run)")
    return 0
