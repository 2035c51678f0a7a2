"""The `robots` subcommand and the `--urdf PATH --frame NAME` flags of problems, run and
reproduce (a user's own arm as the `urdf` scenario: k copies carrying a turning tray)."""

from __future__ import annotations

import argparse


def add_robots(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robots", help="list the shipped robot arms (example-robot-data): "
                       "joints, end-effector frame, joint and speed limits")
    p.add_argument("name", nargs="?", help="one arm only (a catalog name, e.g. panda)")
    p.set_defaults(func=cmd_robots)


def _span(lo: float, hi: float) -> str:
    return f"[{lo:+.2f}, {hi:+.2f}]"


def cmd_robots(args: argparse.Namespace) -> int:
    from bench.analysis.tables import markdown_rows
    from bench.world.models import BIMANUAL, spec
    from bench.world.urdf import catalog

    rows = catalog()
    if args.name is not None:
        spec(args.name)  # an unknown name: the error lists the known ones
        rows = [r for r in rows if r["name"] == args.name]
    print(markdown_rows(
        ("name", "robot", "m", "end-effector frame", "joint limits (rad)", "speed limits (rad/s)"),
        [(r["name"], r["robot"], r["joints"], r["frame"],
          " ".join(_span(a, b) for a, b in zip(r["lower"], r["upper"], strict=True)),
          " ".join(f"{v:.2f}" for v in r["velocity"])) for r in rows]))
    print("bimanual: " + ", ".join(f"{k} = {' + '.join(v)}" for k, v in BIMANUAL.items()))
    return 0


def add_urdf_flags(p: argparse.ArgumentParser) -> None:
    """--urdf PATH --frame NAME: the user's arm instead of the registered scenarios."""
    p.add_argument("--urdf", metavar="PATH", help="your own arm: a URDF file (with --frame); "
                   "k copies carry a turning tray (pose task, n = 6, Remark 1 bounds from the "
                   "URDF's limits) as the scenario `urdf`")
    p.add_argument("--frame", metavar="NAME", help="the URDF's end-effector frame (a link)")


def urdf_entry(args: argparse.Namespace, k: int = 2):
    """Register the `urdf` scenario when --urdf is given (None otherwise): the URDF must parse,
    have the frame and at least n = 6 joints, and every arm must reach the task; each mistake
    is one ValueError sentence."""
    path, frame = getattr(args, "urdf", None), getattr(args, "frame", None)
    if path is None and frame is None:
        return None
    if not path or not frame:
        raise ValueError("--urdf PATH and --frame NAME go together: give both (the frame is "
                         "the end-effector link of the URDF).")
    if getattr(args, "scenario", None) not in (None, [], "urdf", ["urdf"]):
        raise ValueError("--urdf replaces --scenario: give one of the two.")
    from bench.scenarios import registry as scenarios
    from bench.scenarios.registry import make_scenario
    from bench.scenarios.robots import register_urdf

    entry = register_urdf(path, frame, k)
    try:
        make_scenario(entry.name)  # the reach check, here rather than minutes into a run
    except ValueError:
        scenarios.unregister(entry.name)
        raise
    return entry
