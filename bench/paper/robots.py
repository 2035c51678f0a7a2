"""Real robots carrying a turning payload in closed loop: our own error bounds for pose tasks.

Every solver drives each real-robot scenario (bench.scenarios.robots: n = 6 grasp twists,
Remark 1 bounds from the URDF) for one lap as a sampled-data controller (period ROBOT_PERIOD_S,
task-space feedback K = ROBOT_GAIN per grasp), and the continuous network (eq. 14) runs the same
laps open loop. `STATED` holds the bounds we claim; each row says whether it meets them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.analysis.tables import fmt, markdown_rows
from bench.paper.sampled import simulate_sampled
from bench.paper.simulate import CONTINUOUS, SimRecord, simulate_network
from bench.paper.workers import run_each

ROBOT_TASKS = ("pandas_tray", "ur5_trio", "baxter_box", "real_random")
ROBOT_PERIOD_S = 1e-2
ROBOT_GAIN = 10.0
QUICK_HORIZON_S = 1.0
#: Solvers whose class is not `realtime` cover the first SHORT_HORIZON_S of each lap.
SHORT_HORIZON_S = 2.0
#: Our bounds over the simulated horizon: (quantity, controller kind, bound). "sampled": a
#: solver at ROBOT_PERIOD_S with feedback K; "network": eq. 14 at eps = 1e-3, open loop.
STATED: tuple[tuple[str, str, float], ...] = (
    ("position_error_m", "sampled", 5e-5), ("orientation_error_rad", "sampled", 5e-5),
    ("formation_error_m", "sampled", 5e-5), ("bound_violation", "sampled", 1e-6),
    ("position_error_m", "network", 2e-3), ("orientation_error_rad", "network", 2e-3),
    ("formation_error_m", "network", 2e-3), ("bound_violation", "network", 0.0),
)


@dataclass(frozen=True)
class RobotRun:
    """One closed-loop lap: a solver (None = the continuous network) on a real-robot task;
    `urdf` = (path, frame) for the user's URDF team (registered again in a worker)."""

    task: str
    solver: str | None = None
    duration_s: float | None = None
    urdf: tuple[str, str] | None = None

    @property
    def kind(self) -> str:
        return "network" if self.solver is None else "sampled"


def plan(solvers: Sequence[str], quick: bool = False, tasks: Sequence[str] = ROBOT_TASKS,
         urdf: tuple[str, str] | None = None) -> tuple[RobotRun, ...]:
    """The network and every solver on every task (the URDF team alone when urdf is given):
    a lap each, the first SHORT_HORIZON_S for a solver that is not `realtime`."""
    from solvers import check_names, info

    check_names(solvers)
    if urdf is not None:
        from bench.scenarios.robots import URDF_SCENARIO
        tasks = (URDF_SCENARIO,)
    horizon = {name: QUICK_HORIZON_S if quick else None if name is None or info(name).realtime
               else SHORT_HORIZON_S for name in (None, *solvers)}
    return tuple(RobotRun(task, name, horizon[name], urdf)
                 for task in tasks for name in (None, *solvers))


def _scenario(run: RobotRun):
    from bench.scenarios.registry import make_scenario

    if run.urdf is not None:
        from bench.scenarios.robots import register_urdf
        register_urdf(*run.urdf)
    return make_scenario(run.task)


def execute(run: RobotRun) -> SimRecord:
    """Simulate one RobotRun (also in a worker process)."""
    sc = _scenario(run)
    if run.solver is None:
        return simulate_network(sc, duration_s=run.duration_s)
    return simulate_sampled(sc, run.solver, ROBOT_PERIOD_S, duration_s=run.duration_s,
                            substeps=1, feedback_gain=ROBOT_GAIN)


def _max(values: np.ndarray) -> float:
    return float(np.nanmax(np.abs(values))) if np.size(values) else float("nan")


def summarize(run: RobotRun, rec: SimRecord) -> dict[str, Any]:
    """One row: the largest errors over the lap, bound violation, cost per period."""
    sampled = rec.period_s is not None
    row = {"task": run.task, "controller": CONTINUOUS if run.solver is None else run.solver,
           "kind": run.kind, "k": rec.k, "horizon_s": float(rec.t[-1]),
           "position_error_m": _max(rec.position_error),
           "orientation_error_rad": _max(rec.orientation_error),
           "formation_error_m": _max(rec.formation_error),
           "bound_violation": _max(rec.bound_violation),
           "runtime_median_us": float(np.median(rec.runtime_s) * 1e6) if sampled else np.nan,
           "non_optimal_steps": rec.meta.get("non_optimal_steps", 0),
           "failed_steps": rec.meta.get("failed_steps", 0),
           "wall_s": float(rec.meta.get("wall_s", np.nan))}
    row["meets_stated"] = meets(row)
    return row


def meets(row: dict[str, Any]) -> str:
    """Each STATED bound of the row's kind judged on the row: "yes", or the ones missed."""
    missed = [q.split("_")[0] for q, kind, bound in STATED
              if kind == row["kind"] and not row[q] <= bound]
    return "yes" if not missed else "NO: " + ", ".join(missed)


def markdown(df: pd.DataFrame) -> str:
    """The table, with the stated bounds under it."""
    header = ("task", "controller", "k", "simulated (s)", "max e_p (m)", "max e_R (rad)",
              "formation (m)", "bound viol.", "timed region median (us)", "our bounds met")
    body = [(r.task, r.controller, fmt(r.k), f"{r.horizon_s:.1f}", fmt(r.position_error_m,
             spec=".2e"), fmt(r.orientation_error_rad, spec=".2e"),
             fmt(r.formation_error_m, spec=".2e"), fmt(r.bound_violation, spec=".1e"),
             fmt(r.runtime_median_us, spec=".0f"), r.meets_stated) for _, r in df.iterrows()]
    said = "; ".join(f"{kind} {q.replace('_', ' ')} <= {b:g}" for q, kind, b in STATED)
    note = (f"\nOur bounds over the simulated horizon (a lap, {SHORT_HORIZON_S:g} s for the "
            f"solvers that are not real-time): {said}. Sampled: every solver at its mid preset "
            f"drives the arms every {ROBOT_PERIOD_S * 1e3:g} ms (zero-order hold) with each "
            f"grasp's pose error fed back at K = {ROBOT_GAIN:g}/s; network: eq. 14 at eps = "
            "1e-3, open loop. e_p: the payload point (mean of the grasps less the turning mean "
            "offset) against the path; e_R: the largest rotation angle of a hand from its grasp "
            "frame; formation: the largest change of a pairwise hand distance.\n")
    return markdown_rows(header, body) + "\n" + note


def reproduce_robots(out: str | os.PathLike, solvers: Sequence[str], quick: bool = False,
                     jobs: int = 1, progress: Callable[[RobotRun], None] | None = None,
                     urdf: tuple[str, str] | None = None,
                     scheduler: str | None = None) -> list[Path]:
    """Run the plan (bench.paper.workers.run_each: `jobs` Dask worker processes, or this
    process); write robots.csv and robots.md under `out` (returned in that order), the rows in
    the plan's order."""
    runs = plan(solvers, quick, urdf=urdf)
    done = dict(run_each(execute, runs, jobs, scheduler, progress))
    df = pd.DataFrame([summarize(run, done[run]) for run in runs])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "robots.csv", out / "robots.md"]
    df.to_csv(files[0], index=False)
    files[1].write_text(markdown(df))
    return files
