"""The paper's experiments (Sections 5.1 and 5.2) as closed-loop Runs, and the table of claims.

`plan` lists the Runs: the continuous network (eq. 14, output through g of eq. 8) on both tasks,
with and without task-space feedback; every solver of QP (5) as a sampled-data controller at
each control period; the eps sweep of eq. 14. `reproduce` maps `execute` over all of them at
once (on Dask worker processes that die with their parent), measures each record, writes the tables
and hands the records to `bench.paper.figures`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.analysis.tables import fmt, markdown_rows
from bench.paper.sampled import simulate_sampled
from bench.paper.simulate import CONTINUOUS, SimRecord, simulate_network
from bench.paper.workers import run_each
from bench.scenarios.registry import make_scenario

TASKS = ("transport", "tracking")
SECTION = {"transport": "5.1", "tracking": "5.2"}
#: The paper's claims: (task, quantity, bound per axis, as the paper states it).
CLAIMS: tuple[tuple[str, str, float, str], ...] = (
    ("transport", "position", 1e-3, "< 1e-3 m after the transient"),
    ("tracking", "position", 8e-4, "< 8e-4 m"),
    ("tracking", "velocity", 1e-4, "< 1e-4 m/s"),
)
#: "After the initial transient": errors are taken over t >= TRANSIENT_S (100 eps at the
#: paper's eps = 1e-3); velocity errors also skip TRANSIENT_S after each corner, where v_d jumps.
TRANSIENT_S = 0.1
PERIODS_S = (1e-3, 1e-2)
EPS_SWEEP = (1e-2, 1e-3, 1e-4, 1e-5)
FEEDBACK_GAIN = 10.0
#: The discrete-time network: forward-Euler iterations per control period, from the previous
#: period's lambda (tol below reach, so each period runs exactly this many).
NETWORK_ITERATIONS = 10
NETWORK_OPTIONS = {"max_iter": NETWORK_ITERATIONS, "tol": 1e-300}
#: Periods below FAST_PERIOD_S run the full tasks only for solvers whose class says `realtime`
#: (solvers.base.Solver.realtime); the others cover the first SHORT_HORIZON_S.
FAST_PERIOD_S = 5e-3
SHORT_HORIZON_S = 2.0
QUICK_HORIZON_S = 1.0
QUICK_SWEEP_S = 2.0
#: Sampled runs at periods from here up are drawn beside the network (controllers figure).
DRAWN_PERIOD_S = 5e-3


@dataclass(frozen=True)
class Run:
    """One closed-loop run: a controller (None = continuous network) on a task."""

    task: str
    solver: str | None = None
    period_s: float | None = None
    duration_s: float | None = None
    eps: float | None = None
    feedback_gain: float = 0.0
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        if self.solver is None:
            return CONTINUOUS
        if self.solver == "dualnet" and dict(self.options) == NETWORK_OPTIONS:
            return f"network (discrete, {NETWORK_ITERATIONS} Euler steps/period)"
        return self.solver


@dataclass(frozen=True)
class Plan:
    """The Runs of the claims table and of the eps sweep; `runs` holds each distinct one once
    (the sweep's run at the paper's eps is the table's continuous run on the full tasks)."""

    table: tuple[Run, ...]
    sweep: tuple[Run, ...]

    @property
    def runs(self) -> tuple[Run, ...]:
        return tuple(dict.fromkeys(self.table + self.sweep))

    def __len__(self) -> int:
        return len(self.runs)

    def __iter__(self) -> Iterator[Run]:
        return iter(self.runs)


@dataclass
class Reproduction:
    """Everything `reproduce` wrote: the claims table, the eps sweep, the files."""

    table: pd.DataFrame
    sweep: pd.DataFrame
    files: list[Path] = field(default_factory=list)


@lru_cache(maxsize=8)
def _scenario(task: str):
    return make_scenario(task)


def execute(run: Run) -> SimRecord:
    """Simulate one Run (also in a worker process)."""
    sc = _scenario(run.task)
    if run.solver is None:
        return simulate_network(sc, duration_s=run.duration_s, eps=run.eps,
                                feedback_gain=run.feedback_gain)
    return simulate_sampled(sc, run.solver, run.period_s, duration_s=run.duration_s,
                            options=dict(run.options), feedback_gain=run.feedback_gain)


def plan(solvers: Sequence[str], periods: Sequence[float] = PERIODS_S,
         quick: bool = False) -> Plan:
    """The Runs of the table (continuous network without and with feedback, every solver at
    every period, both tasks) and of the eps sweep (continuous network at each eps)."""
    from solvers import check_names, info

    check_names(solvers)
    short = QUICK_HORIZON_S if quick else None
    full_at_fast = {name: quick or info(name).realtime for name in solvers}
    table: list[Run] = []
    for task in TASKS:
        eps = float(_scenario(task).eps)
        table += [Run(task, duration_s=short, eps=eps),
                  Run(task, duration_s=short, eps=eps, feedback_gain=FEEDBACK_GAIN)]
        for period in periods:
            for name in solvers:
                horizon = short
                if period < FAST_PERIOD_S and not full_at_fast[name]:
                    horizon = SHORT_HORIZON_S
                opts = tuple(NETWORK_OPTIONS.items()) if name == "dualnet" else ()
                table.append(Run(task, name, period, horizon, options=opts))
    sweep = tuple(Run(task, duration_s=QUICK_SWEEP_S if quick else None, eps=float(e))
                  for task in TASKS for e in EPS_SWEEP)
    return Plan(tuple(table), sweep)


# --- measurement -----------------------------------------------------------------------------


def _corners(task: str) -> tuple[float, ...]:
    return tuple(getattr(_scenario(task).trajectory, "corners_s", ()))


def settled(record: SimRecord, transient_s: float, corners: Sequence[float] = ()) -> np.ndarray:
    """Mask of samples at least transient_s after the start and after every corner."""
    mask = record.t >= transient_s
    for c in corners:
        mask &= ~((record.t >= c) & (record.t < c + transient_s))
    return mask


def _largest(values: np.ndarray) -> float:
    """The largest absolute entry, NaN for none (a horizon inside the transient)."""
    return float(np.max(np.abs(values))) if values.size else float("nan")


def _errors(run: Run, rec: SimRecord, transient_s: float) -> dict[str, float]:
    vel = settled(rec, transient_s, _corners(run.task))
    return {"position_error_m": _largest(rec.position_error[rec.t >= transient_s]),
            "velocity_error_mps": _largest(rec.velocity_error[vel]),
            "formation_error_m": float(np.max(rec.formation_error))}


def _us(seconds: np.ndarray, q: float) -> float:
    return float(np.percentile(seconds, q) * 1e6) if len(seconds) else float("nan")


def summarize(run: Run, rec: SimRecord, transient_s: float = TRANSIENT_S) -> dict[str, Any]:
    """One table row: the largest errors per axis after the transient, and the costs. Per
    control period: `call_*` the wall time of the whole solve call, `runtime_*` the solver's
    timed region (Result.runtime)."""
    row = {
        "section": SECTION[run.task], "task": run.task, "controller": run.label,
        "period_ms": np.nan if rec.period_s is None else rec.period_s * 1e3,
        "feedback_gain": run.feedback_gain,
        "horizon_s": float(rec.t[-1]), "full_s": float(_scenario(run.task).trajectory.duration_s),
        **_errors(run, rec, transient_s),
        "bound_violation": float(np.max(rec.bound_violation)),
        "wall_s": float(rec.meta.get("wall_s", np.nan)),
    }
    sampled = rec.period_s is not None
    row.update(
        rhs_evaluations=np.nan if sampled else rec.meta["nfev"],
        call_median_us=_us(rec.call_s, 50), call_p99_us=_us(rec.call_s, 99),
        runtime_median_us=_us(rec.runtime_s, 50), runtime_p99_us=_us(rec.runtime_s, 99),
        non_optimal_steps=rec.meta["non_optimal_steps"] if sampled else 0,
        failed_steps=rec.meta["failed_steps"] if sampled else 0)
    return row


def sweep_row(run: Run, rec: SimRecord) -> dict[str, Any]:
    """One eps sweep row: the largest errors after max(TRANSIENT_S, 100 eps) and the
    integration cost (RHS evaluations, LU factorisations, wall time)."""
    after = max(TRANSIENT_S, 100 * run.eps)
    return {"task": run.task, "eps": run.eps, "transient_s": after, **_errors(run, rec, after),
            "rhs_evaluations": rec.meta["nfev"], "lu": rec.meta["nlu"],
            "wall_s": rec.meta["wall_s"]}


def claims_met(row: dict[str, Any]) -> str:
    """The paper's claims for this row's task, each judged on ours: e.g. "pos yes, vel NO"."""
    parts = []
    for task, quantity, bound, _ in CLAIMS:
        if task != row["task"]:
            continue
        ours = row["position_error_m" if quantity == "position" else "velocity_error_mps"]
        parts.append(f"{quantity[:3]} {'yes' if ours < bound else 'NO'}")
    return ", ".join(parts)


# --- tables ----------------------------------------------------------------------------------


def _e(value: Any, spec: str = ".2e") -> str:
    return fmt(value, spec=spec)


def _horizon(r: pd.Series) -> str:
    step = 1e-3 * r.period_ms if np.isfinite(r.period_ms) else 0.0
    full = r.horizon_s >= r.full_s - step - 1e-9
    return f"{r.horizon_s:.1f}" + ("" if full else f" of {r.full_s:.1f}")


def _cost(r: pd.Series) -> str:
    if np.isfinite(r.rhs_evaluations):
        return f"{r.rhs_evaluations:.0f} RHS evals, {r.wall_s:.2f} s"
    return (f"{fmt(r.call_median_us, spec='.0f')}, {fmt(r.call_p99_us, spec='.0f')}; "
            f"{fmt(r.runtime_median_us, spec='.0f')}, {fmt(r.runtime_p99_us, spec='.0f')}")


def table_markdown(rows: pd.DataFrame) -> str:
    """The claims table: the paper's bound beside our largest error per axis."""
    header = ("Sec.", "controller", "T_s (ms)", "simulated (s)", "max abs e_p (m)",
              "max abs e_v (m/s)", "formation (m)", "bound viol.",
              "compute/step median, p99 (us): solve() call; timed region",
              "paper's claim met")
    body = []
    for _, r in rows.iterrows():
        ctrl = r.controller + (f" + feedback K={r.feedback_gain:g}/s" if r.feedback_gain else "")
        body.append((r.section, ctrl, fmt(r.period_ms, spec="g"), _horizon(r),
                     _e(r.position_error_m), _e(r.velocity_error_mps), _e(r.formation_error_m),
                     _e(r.bound_violation, ".1e"), _cost(r), claims_met(r)))
    notes = [
        "", "The paper's claims: " + "; ".join(f"{SECTION[t]} {q} error {said} on each axis"
                                               for t, q, _, said in CLAIMS) + ".",
        f"Errors are the largest over the three axes for t >= {TRANSIENT_S:g} s; velocity "
        f"errors also skip {TRANSIENT_S:g} s after each corner of the square, where v_d jumps. "
        "Formation: the largest change of an end-effector pairwise distance since t = 0. "
        "Compute/step, per control period: the wall time of the whole `Solver.solve` call, then "
        "the solver's timed region (`Result.runtime`: the backend's own calls and read-out).",
    ]
    return markdown_rows(header, body) + "\n" + "\n".join(notes) + "\n"


def sweep_markdown(df: pd.DataFrame) -> str:
    """The eps sweep as a Markdown table, with how its errors are taken."""
    header = ("task", "eps", "max abs e_p (m)", "max abs e_v (m/s)", "formation (m)",
              "RHS evals", "LU", "wall (s)")
    body = [(r.task, fmt(r.eps, spec="g"), _e(r.position_error_m), _e(r.velocity_error_mps),
             _e(r.formation_error_m), fmt(int(r.rhs_evaluations)), fmt(int(r.lu)),
             fmt(r.wall_s, spec=".2f")) for _, r in df.iterrows()]
    note = ("Errors over t >= max(0.1 s, 100 eps), velocity also away from the corners; the "
            "integrator is scipy's Radau (rtol 1e-8, atol 1e-10), restarted at corners.")
    return markdown_rows(header, body) + "\n\n" + note + "\n"


# --- running the Runs ------------------------------------------------------------------------

def run_all(runs: Sequence[Run], jobs: int = 1,
            progress: Callable[[Run], None] | None = None,
            scheduler: str | None = None) -> Iterator[tuple[Run, SimRecord]]:
    """(run, record) for every Run as each finishes (bench.paper.workers.run_each: `jobs`
    Dask worker processes, or this process for jobs = 1 without a scheduler)."""
    return run_each(execute, runs, jobs, scheduler, progress)


# --- the whole reproduction ------------------------------------------------------------------


def reproduce(out: str | os.PathLike = "results/paper", solvers: Sequence[str] | None = None,
              periods: Sequence[float] = PERIODS_S, quick: bool = False, jobs: int = 1,
              progress: Callable[[Run], None] | None = None,
              scheduler: str | None = None) -> Reproduction:
    """Run the plan and write `runs.csv`, `table.md`, `eps_sweep.csv`, `eps_sweep.md` and the
    figures under `out` (files in that order).

    Args:
        solvers: registry names for the sampled-data rows; all available ones when None.
        quick: every table run over QUICK_HORIZON_S, the sweep over QUICK_SWEEP_S (a smoke test).
        jobs: Dask worker processes for the runs (bench.run.executor.Dask; 1: this process).
        progress: called after each finished run.
        scheduler: address of an existing Dask cluster's scheduler to run them on.
    """
    from bench.paper import figures
    from bench.paper import robots as reproduce_robots
    from solvers import available

    names = list(available() if solvers is None else solvers)
    todo = plan(names, periods, quick)
    finished = run_all(todo.runs, jobs, progress, scheduler)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    in_table, in_sweep = set(todo.table), set(todo.sweep)
    table_rows: dict[Run, dict] = {}
    sweep_rows: dict[Run, dict] = {}
    network: dict[str, SimRecord] = {}
    sampled: dict[Run, SimRecord] = {}
    with contextlib.closing(finished):  # an interrupt here ends the cluster at once
        for run, rec in finished:
            if run in in_table:
                table_rows[run] = summarize(run, rec)
            if run in in_sweep:
                sweep_rows[run] = sweep_row(run, rec)
            if run.solver is None and not run.feedback_gain and run in in_table:
                network[run.task] = rec
            elif run.period_s is not None and run.period_s >= DRAWN_PERIOD_S:
                sampled[run] = rec
    table = pd.DataFrame([table_rows[r] for r in todo.table])
    sweep = pd.DataFrame([sweep_rows[r] for r in todo.sweep])
    files = [out / "runs.csv", out / "table.md", out / "eps_sweep.csv", out / "eps_sweep.md"]
    table.to_csv(files[0], index=False)
    files[1].write_text(table_markdown(table))
    sweep.to_csv(files[2], index=False)
    files[3].write_text(sweep_markdown(sweep))
    for num, task in ((1, "transport"), (4, "tracking")):
        files += figures.paper_figures(network[task], _scenario(task), out, num, TRANSIENT_S)
        drawn = [sampled[r] for r in todo.table if r in sampled and r.task == task]
        files.append(figures.controllers_figure(drawn, network[task],
                                                out / f"controllers_{task}.png"))
    files.append(figures.eps_figure(sweep, out / "eps_sweep.png"))
    files += reproduce_robots.reproduce_robots(out, names, quick, jobs)  # robots.csv, robots.md
    return Reproduction(table, sweep, files)
