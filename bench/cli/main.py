"""The `dualnet-bench` command line: the parser, `main`, and the problem-set commands
(problems, export, solvers); run, check, report, precision and reproduce are in
bench/cli/run.py, robots in bench/cli/robots.py, the shared argument types in bench/cli/args.py.

Each subcommand is a pair of functions: `add_<name>(subparsers)` declares its flags and sets
`func` to `_cmd_<name>(args) -> int`. Adding a command is one pair plus one line in `COMMANDS`.

A user's mistake (bad flag value, unreadable file, unknown solver...) surfaces as a
`ValueError` or `FileNotFoundError` with one clear sentence; `main` prints it and exits 2,
without a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from bench.cli.args import UserError, joints, positive_float, positive_int, scenario_names
from bench.cli.realtime import add_commands as add_realtime_commands
from bench.cli.robots import add_robots, add_urdf_flags, urdf_entry
from bench.cli.run import (  # noqa: F401 (_run_config re-exported for callers of bench.cli.main)
    _run_config,
    add_check,
    add_precision,
    add_report,
    add_reproduce,
    add_run,
)


# --- problems ---------------------------------------------------------------------------------
def add_problems(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("problems", help="generate problem sets of QP (5) and print summaries",
                       description="Print a summary of the QPs a scenario produces along its "
                       "trajectory. By default the benchmark's sets: the paper's speed with eta "
                       "tightened so bounds are active (bench.problems.generator.benchmark_set); "
                       "with --eta or --speed-scale, the scenario as given, sampled from t = 0.")
    p.add_argument("--scenario", choices=scenario_names(),
                   help="default: every scenario but the hard ones; a scenario with a "
                   "certified span (singular) gives the set `run` uses")
    p.add_argument("--grid", action="store_true", help="the sets of `dualnet-bench run`'s "
                   "default grid, exactly as it builds them (--count, --seed, --period and "
                   "--paper-bounds as for run)")
    p.add_argument("--paper-bounds", action="store_true",
                   help="with --grid: the grid's sets at the paper's eta = 1 rad/s")
    p.add_argument("--k", type=positive_int, help="arms of the random team (default 4)")
    p.add_argument("--m", type=joints, help="joints per arm of the random team, 6 or 4_6_7")
    p.add_argument("--period-s", "--period", type=positive_float, dest="period",
                   help="control period, s (default 0.05; 0.01 with --eta/--speed-scale)")
    p.add_argument("--count", type=positive_int, help="problems per set (default 100; what "
                   "fits a certified span, 21 for singular; with --grid as `run`)")
    p.add_argument("--speed-scale", type=positive_float, help="task speed x this")
    p.add_argument("--eta", type=positive_float, help="joint-speed bound, rad/s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save", metavar="PATH", help="write the (single) set to PATH (.npz)")
    p.add_argument("--save-agreement", metavar="PATH",
                   help="rebuild the agreement set (bench.problems.agreement.build: the same "
                   "bytes each time) to PATH")
    add_urdf_flags(p)
    p.set_defaults(func=_cmd_problems)


def _problem_sets(args: argparse.Namespace) -> list:
    from bench.problems import generator
    from bench.run import config as plan
    from bench.run import recipes as sets
    from bench.scenarios import registry as scenarios

    if args.paper_bounds and not args.grid:
        raise UserError("--paper-bounds applies to --grid; for one set give --eta 1 instead.")
    urdf = urdf_entry(args, args.k or 2)
    if urdf:
        args.scenario = urdf.name
    spanned = args.scenario is not None and sets.span_count(args.scenario) is not None
    if args.grid or spanned:
        base = {"count": args.count, "seed": args.seed, "period_s": args.period,
                "paper_bounds": args.paper_bounds, "cache": False if urdf else None}
        if spanned and args.count is None:
            base["count"] = sets.span_count(args.scenario, args.period)
        cfg = plan.GridConfig(**{key: v for key, v in base.items() if v is not None})
        specs = cfg.sets() if args.grid else [plan.SetSpec(args.scenario)]
        return [sets.build_set(spec, cfg) for spec in specs]
    names = [args.scenario] if args.scenario else scenarios.names(hard=False)
    plain = args.eta is not None or args.speed_scale is not None
    args.count = args.count or 100
    # the run's bounds and size check (count, seed, team, memory) before any set is built
    sized = plan.GridConfig(count=args.count, seed=args.seed, period_s=args.period,
                            cache=False)
    out = []
    for name in names:
        entry = scenarios.entry(name)
        k, m = (args.k, args.m) if entry.any_team else (None, None)
        sets.check_size(plan.SetSpec(name, k, m), sized)
        if plain:
            kw = {key: v for key, v in (("eta", args.eta), ("speed_scale", args.speed_scale))
                  if v is not None}
            out.append(generator.problem_set(name, period_s=args.period or
                                             scenarios.PAPER_PERIOD_S, count=args.count,
                                             seed=args.seed, k=k, m=m, **kw))
        else:
            out.append(generator.benchmark_set(name, k, m, seed=args.seed, count=args.count,
                                               period_s=args.period or entry.period_s))
    return out


def _eta_text(ps) -> str:
    """The joint-speed bounds (eta) the set's QPs hold: one value when every joint of every
    problem has the same upper bound, else their range (the URDF's limits, a budget's box)."""
    import numpy as np

    ub = np.concatenate([it.qp.ub for it in ps.items]) if ps.items else np.zeros(0)
    if not ub.size:
        return "eta = none (no problems)"
    lo, hi = float(ub.min()), float(ub.max())
    if f"{lo:.4g}" == f"{hi:.4g}":
        return f"eta = {hi:.4g} rad/s"
    return f"eta = {lo:.4g}..{hi:.4g} rad/s (median {float(np.median(ub)):.4g})"


def _cmd_problems(args: argparse.Namespace) -> int:

    for flag, path in (("--save", args.save), ("--save-agreement", args.save_agreement)):
        if path is not None and not path.endswith(".npz"):  # numpy would append it silently
            raise UserError(f"{flag} {path}: the file name must end in .npz.")
    if args.save_agreement:
        from bench.problems import agreement

        ps = agreement.build()
        agreement.save(ps, args.save_agreement)
        print(f"wrote {len(ps)} problems to {args.save_agreement}")
        return 0
    sets = _problem_sets(args)
    if args.save and len(sets) != 1:
        raise UserError("--save writes one set; choose it with --scenario.")
    for ps in sets:
        s = ps.summary()
        print(f"{s['scenario']}: {s['count']} problems, k = {s['k']}, m = {s['m']}, "
              f"{_eta_text(ps)}, period {s['period_s']} s, "
              f"t = {s['t_range_s'][0]:.2f}..{s['t_range_s'][1]:.2f} s")
        print(f"  singular values of J_i: {s['sigma_min']:.3g} .. {s['sigma_max']:.3g}")
        print(f"  with >= 1 active bound: {s['active_share']:.0%} of problems "
              f"({s['active_joint_share']:.1%} of joints); infeasible: {s['infeasible']}")
    if args.save:
        sets[0].save(args.save)  # .npz checked before any work
        print(f"wrote {len(sets[0])} problems to {args.save}")
    return 0



def add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a problem set as qpsolvers Problem files plus a "
                       "qpbenchmark test-set module")
    p.add_argument("--out", required=True, help="folder to write into")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", choices=scenario_names(),
                       help="generate a problem set along this scenario's trajectory")
    which.add_argument("--set", choices=["agreement"], dest="named_set",
                       help="export a committed problem set")
    p.add_argument("--k", type=positive_int, help="arms (random scenario)")
    p.add_argument("--m", type=joints, help="joints per arm: 6, or 4_6_7 (random scenario)")
    p.add_argument("--count", type=positive_int,
                   help="problems (default: as `dualnet-bench run`)")
    p.add_argument("--period-s", type=positive_float,
                   help="sample period along the trajectory, s (default: as `dualnet-bench run`)")
    p.add_argument("--seed", type=int, help="scenario seed (default: as `dualnet-bench run`)")
    p.add_argument("--module", default="dualnet_bench",
                   help="name of the test-set module (default dualnet_bench)")
    p.add_argument("--time-limit-s", type=positive_float, default=10.0,
                   help="qpbenchmark time limit per solve, s (default 10)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from bench.problems.export import export_problem_set

    if args.time_limit_s > 3600:  # a solve allowed more than an hour is a typo
        raise UserError(f"--time-limit-s {args.time_limit_s:g}: at most 3600 s per solve.")
    given = {key: getattr(args, key) for key in ("k", "m", "count", "period_s", "seed")
             if getattr(args, key) is not None}
    if args.named_set:
        if given:
            flags = ", ".join("--" + key.replace("_", "-") for key in given)
            raise UserError(f"{flags} apply only to a generated set (--scenario), not to --set.")
        from bench.problems.agreement import load

        pset = load()
    else:  # exactly the set `dualnet-bench run` solves at this grid point
        from bench.run import config as plan
        from bench.run import recipes as sets

        cfg = plan.GridConfig(**{key: given[key] for key in ("count", "period_s", "seed")
                                   if key in given})
        pset = sets.build_set(plan.SetSpec(args.scenario, args.k, args.m), cfg)
    meta = {"scenario": pset.scenario, "period_s": pset.period_s, **pset.meta}
    done = export_problem_set(pset, args.out, module_name=args.module, meta=meta,
                              time_limit_s=args.time_limit_s)
    print(f"wrote {len(done.problems)} problems to {done.module.parent / 'data'}, "
          f"exact solutions to {done.solutions},\n"
          f"and the qpbenchmark test set {done.class_name} to {done.module}; "
          f"run it with: python {done.module} run;\n"
          f"the same as a qpbenchmark ParquetTestSet: {done.parquet} ({done.parquet_module})")
    for name, stem in done.renamed.items():
        print(f"note: problem {name} shares its name with an earlier one; written as {stem}")
    return 0


def add_solvers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solvers", help="list the available solvers and why others are missing")
    p.set_defaults(func=_cmd_solvers)


def _cmd_solvers(args: argparse.Namespace) -> int:
    import solvers

    names = solvers.available()
    print(f"available solvers ({len(names)}):")
    for name in names:
        print(f"  {name}")
    missing = solvers.unavailable()
    if missing:
        print(f"unavailable backends ({len(missing)}):")
        for name, reason in sorted(missing.items()):
            print(f"  {name}: {reason}")
    return 0



COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    add_problems, add_run, add_check, add_report, add_precision, add_export,
    add_solvers, add_reproduce, add_robots, add_realtime_commands,
]


class Parser(argparse.ArgumentParser):
    """argparse's parser, whose errors are one line and a pointer to --help (not the usage)."""

    def error(self, message: str):  # type: ignore[override]
        first = " ".join(message.split())
        print(f"{self.prog}: error: {first} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="dualnet-bench",
        description="Benchmark the recurrent dual network of Li et al. (2012) against QP solvers "
        "on cooperative-manipulator QPs (paper eq. 5).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    parser.set_defaults(commands=sub.choices)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the command's own parser: `dualnet-bench run: error: ...`
        args.commands.get(args.command, parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"dualnet-bench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file the command writes: full disk, a file in the way...
        where = f": {exc.filename}" if exc.filename else ""
        print(f"dualnet-bench {args.command}: error: {exc.strerror or exc}{where}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dualnet-bench {args.command}: interrupted.", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
