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


COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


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
