"""Argument types shared by the `dualnet-bench` subcommands, and `UserError`."""

from __future__ import annotations

import argparse


class UserError(ValueError):
    """A mistake in what the user asked for; printed as one line, exit code 2."""


def _parsed(text: str, kind: type, expected: str) -> int | float:
    """`kind(text)`, or the argparse error "expected <expected>, got 'text'"."""
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = _parsed(text, int, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = _parsed(text, int, "an integer >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = _parsed(text, float, "a positive number")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite float >= 0."""
    value = _parsed(text, float, "a number >= 0")
    if not (0 <= value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def int_list(text: str) -> list[int]:
    """argparse type: comma-separated positive integers, e.g. `1,2,4` (an empty list is
    refused by the command that gets it)."""
    return [positive_int(part) for part in text.split(",") if part.strip()]


def str_list(text: str) -> list[str]:
    """argparse type: comma-separated names (an empty list is refused by its command)."""
    return [part.strip() for part in text.split(",") if part.strip()]


def period_ms(text: str) -> float:
    """argparse type: a control period in ms, from 0.1 ms (a 10 s task is then 1e5 periods)
    to 1000 ms (beyond, the closed loop takes no step in a horizon)."""
    value = positive_float(text)
    if not 0.1 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"expected a period from 0.1 to 1000 ms, got {text}")
    return value


def joints(text: str) -> int | tuple[int, ...]:
    """argparse type: joints per arm, `6`, or `4_6_7` for a mixed team
    (bench.scenarios.registry)."""
    from bench.names import parse_m

    try:
        return parse_m(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).rstrip(".")) from None


def joints_list(text: str) -> list[int | tuple[int, ...]]:
    """argparse type: comma-separated joints per arm, each `6` or a mixed team `4_6_7`."""
    return [joints(part) for part in str_list(text)]


def scenario_names(**where: bool) -> tuple[str, ...]:
    from bench.scenarios import registry as scenarios

    return scenarios.names(**where)

