"""Reproduction of the paper's Sections 5.1 and 5.2 in closed loop: figures, table, eps sweep.

`reproduce(out)` runs

* the continuous-time network (eq. 14) on both tasks, full horizon (48 s square, 31.4 s
  circle) -> the paper's Figs. 1-6 and its error bounds, ours beside them;
* every requested solver as a sampled-data controller at each control period; the
  discrete-time network ("dualnet") takes a set number of Euler iterations per period;
* an eps sweep of the continuous-time network (tracking error and integration cost);

and writes PNG figures, `table.md`, `eps_sweep.md` and `runs.csv` under `out`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.scenarios import make_scenario
from bench.simulate import CONTINUOUS, SimRecord, simulate_network, simulate_sampled

TASKS = ("transport", "tracking")
SECTION = {"transport": "5.1", "tracking": "5.2"}
#: The paper's claims: (task, quantity, bound per axis).
CLAIMS: tuple[tuple[str, str, float], ...] = (
    ("transport", "position", 1e-3),
    ("tracking", "position", 8e-4),
    ("tracking", "velocity", 1e-4),
)
#: "After the initial transient": errors are taken over t >= TRANSIENT_S (100 eps at the
#: paper's eps = 1e-3); velocity errors also skip TRANSIENT_S after each corner, where v_d jumps.
TRANSIENT_S = 0.1
PERIODS_S = (1e-3, 1e-2)
EPS_SWEEP = (1e-2, 1e-3, 1e-4, 1e-5)
#: The discrete-time network: forward-Euler iterations per control period, from the previous
#: period's lambda (tol below reach, so each period runs exactly this many).
NETWORK_ITERATIONS = 10
NETWORK_OPTIONS = {"max_iter": NETWORK_ITERATIONS, "tol": 1e-300}
#: At T_s = 1 ms, runs of these solvers (the network and the native APIs, each well under a
#: millisecond per solve) cover the full tasks; the others (CVXPY, the qpsolvers path and the
#: ODE network, 1-9 ms per solve) the first SHORT_HORIZON_S: all of them in full at 1 ms would
#: take about 35 min on 2 cores.
FULL_AT_1MS = ("dualnet", "dualnet-rk4", "exact", "pinv", "osqp", "proxsuite",
               "proxsuite-modules", "clarabel")
SHORT_HORIZON_S = 2.0
QUICK_HORIZON_S = 1.0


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


@dataclass
class Outcome:
    """Everything `reproduce` wrote."""

    table: pd.DataFrame
    sweep: pd.DataFrame
    files: list[Path] = field(default_factory=list)


@lru_cache(maxsize=8)
def _scenario(task: str, eps: float | None = None):
    return make_scenario(task) if eps is None else make_scenario(task, eps=eps)


def execute(run: Run) -> SimRecord:
    """Simulate one Run (also in a worker process)."""
    sc = _scenario(run.task)
    if run.solver is None:
        return simulate_network(sc, duration_s=run.duration_s, eps=run.eps,
                                feedback_gain=run.feedback_gain)
    return simulate_sampled(sc, run.solver, run.period_s, duration_s=run.duration_s,
                            options=dict(run.options), feedback_gain=run.feedback_gain)


def plan(solvers: Sequence[str], periods: Sequence[float] = PERIODS_S,
         quick: bool = False) -> list[Run]:
    """The closed-loop runs of the table: continuous network (without and with feedback) and
    every solver at every period, on both tasks."""
    from solvers import check_names

    check_names(solvers)
    short = QUICK_HORIZON_S if quick else None
    runs = []
    for task in TASKS:
        runs += [Run(task, duration_s=short), Run(task, duration_s=short, feedback_gain=10.0)]
        for period in periods:
            for name in solvers:
                horizon = short
                if not quick and period < 5e-3 and name not in FULL_AT_1MS:
                    horizon = SHORT_HORIZON_S
                opts = tuple(NETWORK_OPTIONS.items()) if name == "dualnet" else ()
                runs.append(Run(task, name, period, horizon, options=opts))
    return runs


# --- measurement -----------------------------------------------------------------------------


def _corners(task: str) -> tuple[float, ...]:
    return tuple(getattr(_scenario(task).trajectory, "corners_s", ()))


def settled(record: SimRecord, transient_s: float, corners: Sequence[float] = ()) -> np.ndarray:
    """Mask of samples at least transient_s after the start and after every corner."""
    mask = record.t >= transient_s
    for c in corners:
        mask &= ~((record.t >= c) & (record.t < c + transient_s))
    return mask


def summarize(run: Run, rec: SimRecord, transient_s: float = TRANSIENT_S) -> dict[str, Any]:
    """One table row: the largest errors per axis after the transient, and the costs."""
    pos = rec.t >= transient_s
    vel = settled(rec, transient_s, _corners(run.task))
    row = {
        "section": SECTION[run.task], "task": run.task, "controller": run.label,
        "period_ms": None if rec.period_s is None else rec.period_s * 1e3,
        "feedback_gain": run.feedback_gain,
        "horizon_s": float(rec.t[-1]), "full_s": float(_scenario(run.task).trajectory.duration_s),
        "position_error_m": float(np.max(np.abs(rec.position_error[pos]))),
        "velocity_error_mps": float(np.max(np.abs(rec.velocity_error[vel]))),
        "formation_error_m": float(np.max(rec.formation_error)),
        "bound_violation": float(np.max(rec.bound_violation)),
        "wall_s": float(rec.meta.get("wall_s", np.nan)),
    }
    if rec.period_s is None:
        row.update(rhs_evaluations=rec.meta["nfev"], compute_median_us=np.nan,
                   compute_p99_us=np.nan, non_optimal_steps=0, failed_steps=0)
    else:
        row.update(rhs_evaluations=np.nan,
                   compute_median_us=float(np.median(rec.compute_s) * 1e6),
                   compute_p99_us=float(np.percentile(rec.compute_s, 99) * 1e6),
                   non_optimal_steps=rec.meta["non_optimal_steps"],
                   failed_steps=rec.meta["failed_steps"])
    return row


def claims_met(row: dict[str, Any]) -> str:
    """The paper's claims for this row's task, each with ours: e.g. "pos 1.6e-4 < 1e-3 yes"."""
    parts = []
    for task, quantity, bound in CLAIMS:
        if task != row["task"]:
            continue
        ours = row["position_error_m" if quantity == "position" else "velocity_error_mps"]
        parts.append(f"{quantity[:3]} {'yes' if ours < bound else 'NO'}")
    return ", ".join(parts)


# --- tables ----------------------------------------------------------------------------------


def _fmt(value: Any, spec: str = ".2e") -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return format(value, spec)


def table_markdown(rows: pd.DataFrame) -> str:
    """The claims table: the paper's bound beside our largest error per axis."""
    claim = {("transport", "position"): "< 1e-3 m after the transient",
             ("tracking", "position"): "< 8e-4 m", ("tracking", "velocity"): "< 1e-4 m/s"}
    head = ("| Sec. | controller | T_s (ms) | simulated (s) | max abs e_p (m) | max abs e_v (m/s) "
            "| formation (m) | bound viol. | compute/step median, p99 (us) | paper's claim met |")
    lines = [head, "|" + "---|" * 10]
    for _, r in rows.iterrows():
        step = 1e-3 * r.period_ms if np.isfinite(r.period_ms) else 0.0
        horizon = f"{r.horizon_s:.1f}" + ("" if r.horizon_s >= r.full_s - step - 1e-9
                                          else f" of {r.full_s:.1f}")
        ctrl = r.controller + (f" + feedback K={r.feedback_gain:g}/s" if r.feedback_gain else "")
        cost = (f"{r.rhs_evaluations:.0f} RHS evals, {r.wall_s:.2f} s"
                if not np.isfinite(r.compute_median_us) else
                f"{r.compute_median_us:.0f}, {r.compute_p99_us:.0f}")
        lines.append(f"| {r.section} | {ctrl} | {_fmt(r.period_ms, 'g')} | {horizon} "
                     f"| {_fmt(r.position_error_m)} | {_fmt(r.velocity_error_mps)} "
                     f"| {_fmt(r.formation_error_m)} | {_fmt(r.bound_violation, '.1e')} "
                     f"| {cost} | {claims_met(r)} |")
    notes = [
        "", "The paper's claims: " + "; ".join(f"{SECTION[t]} {q} error {claim[(t, q)]} on each "
                                               "axis" for t, q, _ in CLAIMS) + ".",
        f"Errors are the largest over the three axes for t >= {TRANSIENT_S:g} s; velocity "
        f"errors also skip {TRANSIENT_S:g} s after each corner of the square, where v_d jumps. "
        "Formation: the largest change of an end-effector pairwise distance since t = 0. "
        "Compute/step: wall time of one solve call (build + solve) per control period.",
    ]
    return "\n".join(lines + notes) + "\n"


def eps_sweep(tasks: Sequence[str] = TASKS, values: Sequence[float] = EPS_SWEEP,
              duration_s: float | None = None) -> pd.DataFrame:
    """Continuous network at several eps: largest errors after 100 eps and the integration
    cost (RHS evaluations, LU factorisations, wall time)."""
    rows = []
    for task in tasks:
        for eps in values:
            rec = simulate_network(_scenario(task), duration_s=duration_s, eps=eps)
            after = max(TRANSIENT_S, 100 * eps)
            vel = settled(rec, after, _corners(task))
            rows.append({"task": task, "eps": eps, "transient_s": after,
                         "position_error_m": float(np.max(np.abs(
                             rec.position_error[rec.t >= after]))),
                         "velocity_error_mps": float(np.max(np.abs(rec.velocity_error[vel]))),
                         "formation_error_m": float(np.max(rec.formation_error)),
                         "rhs_evaluations": rec.meta["nfev"], "lu": rec.meta["nlu"],
                         "wall_s": rec.meta["wall_s"]})
    return pd.DataFrame(rows)


def sweep_markdown(df: pd.DataFrame) -> str:
    lines = ["| task | eps | max abs e_p (m) | max abs e_v (m/s) | formation (m) "
             "| RHS evals | LU | wall (s) |", "|" + "---|" * 8]
    for _, r in df.iterrows():
        lines.append(f"| {r.task} | {r.eps:g} | {r.position_error_m:.2e} "
                     f"| {r.velocity_error_mps:.2e} | {r.formation_error_m:.2e} "
                     f"| {r.rhs_evaluations:.0f} | {r.lu:.0f} | {r.wall_s:.2f} |")
    lines.append("\nErrors over t >= max(0.1 s, 100 eps), velocity also away from the corners; "
                 "the integrator is scipy's Radau (rtol 1e-8, atol 1e-10), restarted at corners.")
    return "\n".join(lines) + "\n"


# --- the whole reproduction ------------------------------------------------------------------


def _map(runs: Sequence[Run], jobs: int, progress: Callable[[Run], None] | None):
    if jobs <= 1:
        for run in runs:
            rec = execute(run)
            if progress:
                progress(run)
            yield run, rec
        return
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for run, rec in zip(runs, pool.map(execute, runs), strict=True):
            if progress:
                progress(run)
            yield run, rec


def reproduce(out: str | os.PathLike = "results/paper", solvers: Sequence[str] | None = None,
              periods: Sequence[float] = PERIODS_S, quick: bool = False, jobs: int = 1,
              progress: Callable[[Run], None] | None = None) -> Outcome:
    """Run everything and write figures and tables under `out`.

    Args:
        solvers: registry names for the sampled-data rows; all available ones when None.
        quick: every run over QUICK_HORIZON_S only, eps sweep over 2 s (a smoke test).
        jobs: worker processes for the closed-loop runs.
        progress: called after each finished run.
    """
    from solvers import available

    names = list(available() if solvers is None else solvers)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(names, periods, quick)
    rows, files, kept = [], [], {}
    for run, rec in _map(runs, jobs, progress):
        rows.append(summarize(run, rec))
        if run.solver is None and not run.feedback_gain:
            kept[run.task] = rec
        elif run.period_s is not None and run.period_s >= 5e-3:
            kept.setdefault(("sampled", run.task), []).append(rec)
    table = pd.DataFrame(rows)
    table.to_csv(out / "runs.csv", index=False)
    (out / "table.md").write_text(table_markdown(table))
    sweep = eps_sweep(duration_s=2.0 if quick else None)
    sweep.to_csv(out / "eps_sweep.csv", index=False)
    (out / "eps_sweep.md").write_text(sweep_markdown(sweep))
    files += [out / "runs.csv", out / "table.md", out / "eps_sweep.csv", out / "eps_sweep.md"]
    for num, task in ((1, "transport"), (4, "tracking")):
        files += paper_figures(kept[task], _scenario(task), out, first_figure=num)
        files.append(controllers_figure(kept.get(("sampled", task), []), kept[task],
                                        out / f"controllers_{task}.png"))
    return Outcome(table, sweep, files)


# --- figures ---------------------------------------------------------------------------------

DPI = 100
AXES = "xyz"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def link_points(arm, q: np.ndarray) -> np.ndarray:
    """Joint origins then the tool point, world frame (Pinocchio), (njoints, 3)."""
    import pinocchio as pin

    pin.forwardKinematics(arm.model, arm.data, np.asarray(q, dtype=float))
    pts = [arm.data.oMi[j].translation.copy() for j in range(1, arm.model.njoints)]
    return np.array([arm.base.translation, *pts, arm.fk(q)])


def motion_figure(rec: SimRecord, scenario, path: Path, every_s: float) -> Path:
    """Figs. 1 and 4: the arms' links every `every_s`, the end-effector paths in red."""
    plt = _pyplot()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    colours = ("tab:green", "tab:blue", "gold", "tab:purple", "tab:orange")
    picks = np.unique(np.searchsorted(rec.t, np.arange(0.0, rec.t[-1] + 1e-9, every_s)))
    for i, arm in enumerate(scenario.arms):
        for idx in picks[picks < len(rec.t)]:
            p = link_points(arm, rec.theta[i][idx])
            ax.plot(*p.T, color=colours[i % len(colours)], lw=0.8, alpha=0.7)
        ax.plot(*rec.end_effectors[:, i].T, color="red", lw=1.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{scenario.name}: {scenario.k} Puma 560 arms, continuous network")
    return _save(fig, path)


def states_figure(rec: SimRecord, path: Path) -> Path:
    """Figs. 2 and 5: theta, lambda and theta_dot against time, one column per arm."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, rec.k, figsize=(3.2 * rec.k, 6.5), sharex=True, squeeze=False)
    series = (("theta (rad)", rec.theta), ("lambda", rec.lam), ("theta_dot (rad/s)",
                                                                 rec.theta_dot))
    for row, (name, data) in enumerate(series):
        for i in range(rec.k):
            axes[row, i].plot(rec.t, data[i], lw=0.8)
            axes[row, i].set_ylabel(name if i == 0 else "")
            if row == 0:
                axes[row, i].set_title(f"arm {i + 1}")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    return _save(fig, path)


def errors_figure(rec: SimRecord, path: Path) -> Path:
    """Figs. 3 and 6: position and velocity errors of the reference point per axis."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for j, a in enumerate(AXES):
        axes[0].plot(rec.t, rec.position_error[:, j], lw=0.8, label=f"e_p{a}")
        axes[1].plot(rec.t, rec.velocity_error[:, j], lw=0.8, label=f"e_v{a}")
    axes[0].set_ylabel("position error (m)")
    axes[1].set_ylabel("velocity error (m/s)")
    axes[1].set_xlabel("t (s)")
    lim = 3 * float(np.max(np.abs(rec.velocity_error[rec.t >= TRANSIENT_S])))
    axes[1].set_ylim(-lim, lim)  # the start and the corners spike to |v_d|, clipped here
    for ax in axes:
        ax.legend(loc="upper right", ncol=3, fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def paper_figures(rec: SimRecord, scenario, out: Path, first_figure: int) -> list[Path]:
    """The paper's three figures of one task, numbered like the paper's."""
    every = 1.0 if scenario.name == "transport" else rec.t[-1] / 5  # as in Figs. 1 and 4
    stem = f"{scenario.name}"
    return [motion_figure(rec, scenario, out / f"fig{first_figure}_{stem}_motion.png", every),
            states_figure(rec, out / f"fig{first_figure + 1}_{stem}_states.png"),
            errors_figure(rec, out / f"fig{first_figure + 2}_{stem}_errors.png")]


def controllers_figure(sampled: Sequence[SimRecord], network: SimRecord, path: Path) -> Path:
    """|e_p| and the formation error against time: the network beside every sampled run."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for rec in [network, *sampled]:
        style = {"lw": 1.6, "color": "black"} if rec is network else {"lw": 0.7, "alpha": 0.7}
        label = rec.controller + ("" if rec.period_s is None else f" @ {rec.period_s * 1e3:g} ms")
        axes[0].semilogy(rec.t, np.linalg.norm(rec.position_error, axis=1) + 1e-12,
                         label=label, **style)
        axes[1].semilogy(rec.t, rec.formation_error + 1e-12, **style)
    axes[0].set_ylabel("|e_p| (m)")
    axes[1].set_ylabel("formation error (m)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=6, ncol=3, loc="lower right")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
