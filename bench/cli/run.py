"""The measuring subcommands of `dualnet-bench`: run (the grid), check (agreement), report,
precision (the work-precision sweep) and reproduce (the paper's closed loop)."""

from __future__ import annotations

import argparse
import os
import sys

from bench.cli.args import (
    UserError,
    int_list,
    joints_list,
    non_negative_float,
    non_negative_int,
    period_ms,
    positive_float,
    positive_int,
    scenario_names,
    str_list,
)
from bench.cli.robots import add_urdf_flags, urdf_entry
from solvers.base import PRESETS


# --- run, check -------------------------------------------------------------------------------
def add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the benchmark grid and write results.csv + meta.json",
                       description="Run scenario x k x m x solver x preset x mode. With no "
                       "flags: the default grid (both paper tasks, k sweep at m = 6, m sweep "
                       "at k = 2, every solver, presets low/mid/high, cold and warm).")
    p.add_argument("--quick", action="store_true", help="a small subset for CI (~30 s)")
    p.add_argument("--grid", choices=["scale", "conditioning"], help="a named grid: scale = "
                   "random teams of 7-joint arms at k = 1..1024, warm, mid, the solvers that "
                   "fit each k (bench.run.scale; about 10 min on 2 cores); conditioning = each "
                   "shipped robot at configurations of sigma_min(J) and sigma_min(J_F) from "
                   "1e-4 up, every solver, cold, mid (bench.problems.conditioning; a few "
                   "minutes); other flags refine it")
    p.add_argument("--config", help="TOML file whose keys are GridConfig fields")
    p.add_argument("--scenario", type=str_list,
                   help=f"comma-separated: {','.join(scenario_names())}")
    p.add_argument("--k", type=int_list, help="arms for the random teams, e.g. 1,2,4")
    p.add_argument("--m", type=joints_list, help="joints per arm for the random teams, e.g. "
                   "6,7 or 4_6_7 for a mixed team")
    p.add_argument("--solvers", type=str_list, help="comma-separated solver names")
    p.add_argument("--presets", type=str_list, help="comma-separated: low,mid,high")
    p.add_argument("--modes", type=str_list, help="comma-separated: cold,warm")
    p.add_argument("--repeats", type=positive_int, help="fewest timed calls per problem "
                   "(more until they add up to --target-time-s, at most 1000)")
    p.add_argument("--target-time-s", type=non_negative_float, help="measured time the timed "
                   "calls of a problem add up to (default 0.001; 0: exactly --repeats calls)")
    p.add_argument("--count", type=positive_int, help="problems per set")
    p.add_argument("--time-limit-s", "--time-limit", type=positive_float, dest="time_limit_s",
                   help="seconds per solve; an overrun is recorded as time_limit")
    p.add_argument("--period-s", type=positive_float, help="sample period of the sets, s "
                   "(default 0.05 for the benchmark sets, 0.01 with --paper-bounds and for "
                   "the singular task)")
    p.add_argument("--seed", type=int)
    p.add_argument("--paper-bounds", action="store_true", default=None, help="the paper's "
                   "eta = 1 rad/s, items from t = 0 (no bound active on the paper tasks) instead "
                   "of the benchmark sets (eta tightened so bounds are active, items over a lap)")
    p.add_argument("--no-cache", action="store_false", dest="cache", default=None,
                   help="build every problem set afresh instead of reusing the cached copy "
                   "($DUALNET_BENCH_CACHE, default ~/.cache/dualnet-bench)")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--resume", action="store_true", help="skip the rows already in the CSV")
    p.add_argument("--force", action="store_true", help="replace a results CSV that holds "
                   "rows (without it, a run into such a folder is refused)")
    p.add_argument("--isolate", action="store_true", help="solve in a worker process: a crash "
                   "in a backend becomes an error row, an overrun kills the worker")
    _add_cluster(p, "one worker: this process (no cluster to start; what --quick and CI use)")
    add_urdf_flags(p)
    p.set_defaults(func=_cmd_run)



def _add_cluster(p: argparse.ArgumentParser, default: str) -> None:
    """--workers and --scheduler: where the independent jobs run (bench.run.executor.Dask)."""
    p.add_argument("--workers", type=non_negative_int, help="single-threaded Dask worker "
                   f"processes on this machine (an embedded LocalCluster); default {default}; "
                   "0: this process")
    _add_scheduler(p)


def _add_scheduler(p: argparse.ArgumentParser) -> None:
    from bench.run.executor import CONNECT_TIMEOUT_S, WORKERS_PER_CORE

    p.add_argument("--scheduler", metavar="ADDRESS", help="run on the existing Dask cluster "
                   "whose scheduler is at ADDRESS (e.g. tcp://10.0.0.5:8786); --workers on this "
                   f"machine: at most {WORKERS_PER_CORE} per core")
    p.add_argument("--connect-timeout-s", type=positive_float, default=CONNECT_TIMEOUT_S,
                   help="seconds the scheduler has to answer, and then to show a worker "
                   f"(default {CONNECT_TIMEOUT_S:g})")


def _check_cluster(args: argparse.Namespace, workers: int | None) -> None:
    """Before any file: a bound on the workers, and a scheduler that answers with workers."""
    from bench.run.executor import check_workers, scheduler_identity

    if workers:
        check_workers(workers)
    if args.scheduler is not None:
        scheduler_identity(args.scheduler, args.connect_timeout_s)


def _executor(args: argparse.Namespace):
    """The executor `run` asks for; a scheduler that does not answer is refused here, before
    any set is built."""
    from bench.run.executor import make_executor

    if args.scheduler is not None and args.workers:
        raise UserError("--workers starts a cluster on this machine; an existing cluster "
                        "(--scheduler) brings its own workers: give one of the two.")
    if args.workers:
        from bench.run.executor import check_workers

        check_workers(args.workers)
    return make_executor(args.isolate, args.workers, args.scheduler, args.connect_timeout_s)


def _run_config(args: argparse.Namespace):
    from dataclasses import replace

    from bench.run import config as plan

    if args.grid and args.quick:
        raise UserError("--quick and --grid each choose a grid; give one of the two.")
    if args.grid:
        from bench.run import scale

        cfg = scale.named_grid(args.grid)
    else:
        cfg = plan.quick_config() if args.quick else plan.GridConfig()
    if args.config:
        cfg = plan.load_config(args.config, cfg)
    flags = {"scenarios": args.scenario, "ks": args.k, "ms": args.m, "solvers": args.solvers,
             "presets": args.presets, "modes": args.modes, "repeats": args.repeats,
             "target_time_s": args.target_time_s,
             "count": args.count, "time_limit_s": args.time_limit_s,
             "period_s": args.period_s, "seed": args.seed, "paper_bounds": args.paper_bounds,
             "cache": args.cache}
    given = {key: (tuple(v) if isinstance(v, list) else v) for key, v in flags.items()
             if v is not None}
    urdf = urdf_entry(args)
    if urdf:  # the user's arm: its k sweep at its m; no cache (the key does not hold the file)
        given.update(scenarios=(urdf.name,), ks=tuple(args.k or (1, 2)), ms=(urdf.m,),
                     cache=False)
    return replace(cfg, **given)


#: The run's bar: the time left is an estimate from the mean measured time per finished job
#: (tqdm's smoothing=0: every job so far counts alike, so it does not jump with the last one).
ETA_FORMAT = ("{l_bar}{bar}| {n_fmt}/{total_fmt} jobs [{elapsed} elapsed, "
              "estimated {remaining} left]")


def _cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from bench.run import runner, store
    from bench.run.recipes import check_size
    from bench.run.scale import check_dense

    cfg = _run_config(args)
    names = cfg.solver_names()
    sets = cfg.sets()
    for spec in sets:  # every size and team checked before the plan is printed
        check_size(spec, cfg)
    check_dense(cfg)
    executor = _executor(args)
    print(f"plan: {len(sets)} problem sets x {len(names)} solvers x {len(cfg.presets)} presets "
          f"x {len(cfg.modes)} modes, {cfg.count} problems each, >= {cfg.repeats} repeats: "
          f"~{cfg.planned_solves()} solver calls", flush=True)
    # made once the run holds its folder and lock, so an error before that prints alone
    bars: list[tqdm] = []

    def start(total: int) -> None:
        bars.append(tqdm(total=total, unit="job", file=sys.stderr, dynamic_ncols=True,
                         smoothing=0, bar_format=ETA_FORMAT))

    def close_bar() -> None:
        for bar in bars:
            bar.close()

    try:
        summary = runner.run(cfg, args.out, resume=args.resume,
                             progress=lambda n: bars[0].update(n), on_start=start,
                             isolate=args.isolate, executor=executor, force=args.force)
    except KeyboardInterrupt:
        close_bar()
        csv_path = Path(args.out) / store.CSV_NAME
        kept = max(0, len(csv_path.read_text().splitlines()) - 1) if csv_path.exists() else 0
        print(f"interrupted: {kept} finished rows kept in {csv_path}; rerun the same command "
              "with --resume to complete it.", file=sys.stderr)
        return 130
    except BaseException:
        close_bar()  # the error message gets a line of its own
        raise
    close_bar()
    print(f"wrote {summary.rows} rows ({summary.skipped} already done) to {summary.csv} and "
          f"{summary.meta} in {summary.wall_s:.1f} s")
    return 0


def add_check(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="every solver at every preset, cold and warm, judged at "
                       "the preset's tolerance (recomputed KKT residuals, x against the committed "
                       "exact solutions, bench/data/agreement.npz); exit 1 on disagreement")
    p.add_argument("--solvers", type=str_list, help="comma-separated solver names (default: all)")
    p.add_argument("--preset", choices=[*PRESETS, "all"], default="all",
                   help="the preset(s) to judge at (default: all)")
    p.add_argument("--warm", action=argparse.BooleanOptionalAction, default=True,
                   help="also solve each item warm after its earlier QPs (default: on)")
    p.add_argument("--exclude", type=str_list, default=[],
                   help="comma-separated solver names left out of the default (all)")
    p.add_argument("--jobs", type=positive_int, default=1, metavar="N",
                   help="worker processes sharing the solvers (default: 1)")
    p.set_defaults(func=_cmd_check)


def _cmd_check(args: argparse.Namespace) -> int:
    from bench.analysis import check

    if args.solvers == []:  # `--solvers ""` would check nothing and pass
        raise UserError("--solvers names no solver; give one or more, e.g. --solvers osqp,dualnet.")
    presets = tuple(PRESETS) if args.preset == "all" else (args.preset,)
    modes = ("cold", "warm") if args.warm else ("cold",)
    names = args.solvers
    if args.exclude:
        from solvers import available, check_names

        check_names(args.exclude)
        names = [n for n in (names or available()) if n not in args.exclude]
    rows = check.check_agreement(names, presets, modes, jobs=args.jobs)
    for line in check.summary_lines(rows):
        print(line)
    return 1 if check.failures(rows) else 0



# --- report, precision ------------------------------------------------------------------------
def add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write report.md and PNG plots from a results folder")
    p.add_argument("dir", nargs="?", default="results",
                   help="folder holding the results CSV and its meta JSON (default: results)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from bench.analysis.report import write_report

    print(f"wrote {write_report(args.dir)}")
    return 0


def add_precision(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("precision", help="work-precision sweep: each solver at tolerances "
                       "1e-2..1e-10 on random teams (k = 1, 8, 64), achieved max KKT residual "
                       "vs per-call time, into DIR/precision.csv (`report DIR` plots it)")
    p.add_argument("--out", default="results", help="folder to write into (default: results)")
    p.add_argument("--solvers", type=str_list, default=None, help="comma-separated solver "
                   "names (default: all available but dualnet-ode, dualnet-numpy, cvxpy and "
                   "the qpsolvers: paths)")
    p.add_argument("--k", type=int_list, default=None, help="team sizes (default 1,8,64)")
    p.add_argument("--count", type=positive_int, default=None,
                   help="problems per team size (default 20)")
    p.set_defaults(func=_cmd_precision)


def _cmd_precision(args: argparse.Namespace) -> int:
    import time

    from bench.analysis import precision

    if args.solvers == []:
        raise UserError("--solvers names no solver; give one or more, e.g. --solvers osqp,dualnet.")
    if args.k == []:
        raise UserError("--k names no team size; give one or more, e.g. --k 1,8.")
    kw = {key: v for key, v in (("names", args.solvers), ("teams", args.k),
                                ("count", args.count)) if v is not None}
    if args.count is not None and args.count > precision.MAX_COUNT:
        raise UserError(f"--count {args.count}: at most {precision.MAX_COUNT} problems per team.")
    big = [k for k in args.k or () if k > precision.MAX_TEAM]
    if big:
        raise UserError(f"--k {big[0]}: at most {precision.MAX_TEAM} arms per team.")
    t0 = time.perf_counter()
    path = precision.run(args.out, progress=lambda s: print(s, file=sys.stderr, flush=True), **kw)
    print(f"wrote {path} in {time.perf_counter() - t0:.0f} s; {_precision_hint(args.out)}")
    return 0


def _precision_hint(out: str) -> str:
    """How to see the sweep: `report OUT` draws it beside a run's results (it needs one)."""
    from bench.analysis.results import find_results_csv

    try:
        find_results_csv(out)
    except ValueError:
        return (f"`dualnet-bench report {out}` draws it beside a run's results: run "
                f"`dualnet-bench run --quick --out {out}` first (the sweep is kept).")
    return f"`dualnet-bench report {out}` draws it"




# --- reproduce --------------------------------------------------------------------------------
def add_reproduce(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="Sections 5.1 and 5.2 in closed loop: the paper's "
                       "figures, its error bounds beside ours, an eps sweep")
    p.add_argument("--out", default="results/paper", help="output folder (results/paper)")
    p.add_argument("--solvers", type=str_list, default=None,
                   help="comma-separated solvers for the sampled-data rows (all available)")
    p.add_argument("--periods-ms", type=lambda t: [period_ms(x) for x in str_list(t)],
                   default=[1.0, 10.0], help="control periods in ms (1,10)")
    p.add_argument("--quick", action="store_true", help="1 s horizons: a smoke test")
    p.add_argument("--jobs", "--workers", type=positive_int, default=os.cpu_count() or 1,
                   dest="jobs", help="single-threaded Dask worker processes on this machine "
                   "for the closed-loop runs (default: one per core; 1: this process)")
    _add_scheduler(p)
    add_urdf_flags(p)
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from bench.paper import reproduce
    from bench.run.store import results_dir
    from solvers import available

    for flag, given in (("--solvers", args.solvers), ("--periods-ms", args.periods_ms)):
        if given == []:
            raise UserError(f"{flag} names nothing; give one or more comma-separated values.")
    if args.scheduler is not None and args.urdf is not None:
        raise UserError("--urdf runs the real-robot closed loop on this machine's cores; "
                        "leave out --scheduler (or --urdf).")
    _check_cluster(args, args.jobs)
    names = available() if args.solvers is None else args.solvers
    urdf = urdf_entry(args)
    results_dir(args.out)  # a folder that cannot be written fails now, not after the runs
    if urdf:  # only the real-robot closed loop, on the user's arm
        from bench.paper.robots import reproduce_robots

        files = reproduce_robots(args.out, names, args.quick, 1, urdf=(args.urdf, args.frame))
        print(files[1].read_text())
        return 0
    periods = [ms * 1e-3 for ms in args.periods_ms]
    runs = reproduce.plan(names, periods, args.quick)
    print(f"{len(runs)} closed-loop runs (the eps sweep among them), then the figures",
          flush=True)
    t0 = time.perf_counter()
    with tqdm(total=len(runs), unit="run", file=sys.stderr, dynamic_ncols=True) as bar:
        def step(run: reproduce.Run) -> None:
            bar.set_postfix_str(f"{run.task} {run.label}", refresh=False)
            bar.update()

        out = reproduce.reproduce(args.out, names, periods, args.quick, args.jobs, step,
                                  args.scheduler)
    print((out.files[1]).read_text())
    print(f"wrote {len(out.files)} files to {args.out} in {time.perf_counter() - t0:.0f} s")
    return 0

