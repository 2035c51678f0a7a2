"""The `dualnet-bench` command line.

Each subcommand is a pair of functions: `_add_<name>(subparsers)` declares its flags and sets
`func` to `_cmd_<name>(args) -> int`. Adding a command is one pair plus one line in `COMMANDS`.

A user's mistake (bad flag value, unreadable file, unknown solver...) surfaces as a
`ValueError` or `FileNotFoundError` with one clear sentence; `main` prints it and exits 2,
without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence


class UserError(ValueError):
    """A mistake in what the user asked for; printed as one line, exit code 2."""


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text}")
    return value


def int_list(text: str) -> list[int]:
    """argparse type: comma-separated positive integers, e.g. `1,2,4`."""
    return [positive_int(part) for part in text.split(",") if part.strip()]


def str_list(text: str) -> list[str]:
    """argparse type: comma-separated names."""
    return [part.strip() for part in text.split(",") if part.strip()]


# --- commands -------------------------------------------------------------------------------
# (each command module adds its `_add_*` / `_cmd_*` pair below and one line in COMMANDS)


# --- report, export, solvers (engineer F) ----------------------------------------------------
def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write report.md and PNG plots from a results folder")
    p.add_argument("dir", nargs="?", default="results",
                   help="folder holding the results CSV and its meta JSON (default: results)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from bench.report import write_report

    print(f"wrote {write_report(args.dir)}")
    return 0


def _m_spec(text: str) -> int | list[int]:
    """argparse type: joints per arm, `6` or a heterogeneous team `4-6-7` (or `4,6,7`)."""
    parts = [positive_int(p) for p in text.replace(",", "-").split("-") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"expected joints per arm like 6 or 4-6-7, got {text!r}")
    return parts[0] if len(parts) == 1 else parts


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a problem set as qpsolvers Problem files plus a "
                       "qpbenchmark test-set module")
    p.add_argument("--out", required=True, help="folder to write into")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", help="generate a problem set along this scenario's trajectory")
    which.add_argument("--set", choices=["agreement"], dest="named_set",
                       help="export a committed problem set")
    p.add_argument("--k", type=positive_int, help="arms (random scenario)")
    p.add_argument("--m", type=_m_spec, help="joints per arm: 6, or 4-6-7 (random scenario)")
    p.add_argument("--count", type=positive_int, default=100, help="problems (default 100)")
    p.add_argument("--period-s", type=positive_float, default=0.01,
                   help="sample period along the trajectory, s (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--module", default="dualnet_bench",
                   help="name of the test-set module (default dualnet_bench)")
    p.add_argument("--time-limit-s", type=positive_float, default=10.0,
                   help="qpbenchmark time limit per solve, s (default 10)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from bench import generator
    from bench.export import export_problem_set

    if args.named_set:
        if args.k is not None or args.m is not None:
            raise UserError("--k and --m choose a generated set; they do not apply to --set.")
        pset = generator.agreement_set()
    else:
        kw = {key: val for key, val in (("k", args.k), ("m", args.m)) if val is not None}
        pset = generator.problem_set(args.scenario, period_s=args.period_s, count=args.count,
                                     seed=args.seed, **kw)
    meta = {"scenario": pset.scenario, "period_s": pset.period_s, **pset.meta}
    done = export_problem_set(pset, args.out, module_name=args.module, meta=meta,
                              time_limit_s=args.time_limit_s)
    print(f"wrote {len(done.problems)} problems to {done.module.parent / 'data'}, "
          f"exact solutions to {done.solutions},\n"
          f"and the qpbenchmark test set {done.class_name} to {done.module}; "
          f"run it with: python {done.module} run")
    return 0


def _add_solvers(sub: argparse._SubParsersAction) -> None:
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
    _add_report, _add_export, _add_solvers,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dualnet-bench",
        description="Benchmark the recurrent dual network of Li et al. (2012) against QP solvers "
        "on cooperative-manipulator QPs (paper eq. 5).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"dualnet-bench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dualnet-bench {args.command}: interrupted.", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
