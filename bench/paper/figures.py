"""The paper reproduction's figures: Figs. 1-6 analogues for the continuous network (eq. 14),
every sampled-data controller of QP (5) beside it, and the eps sweep.

Each function takes `SimRecord`s (or the sweep's frame) and a path, writes one PNG and
returns the path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from bench.paper.simulate import SimRecord

DPI = 100
AXES = "xyz"
COLOURS = ("tab:green", "tab:blue", "gold", "tab:purple", "tab:orange")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return Path(path)


def motion_figure(rec: SimRecord, scenario, path: Path, every_s: float) -> Path:
    """Figs. 1 and 4: the arms' links every `every_s`, the end-effector paths in red."""
    plt = _pyplot()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    picks = np.unique(np.searchsorted(rec.t, np.arange(0.0, rec.t[-1] + 1e-9, every_s)))
    for i, arm in enumerate(scenario.arms):
        for idx in picks[picks < len(rec.t)]:
            ax.plot(*arm.joint_positions(rec.theta[i][idx]).T, color=COLOURS[i % len(COLOURS)],
                    lw=0.8, alpha=0.7)
        ax.plot(*rec.end_effectors[:, i].T, color="red", lw=1.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{scenario.name}: {scenario.k} arms, {rec.controller}")
    return _save(fig, path)


def states_figure(rec: SimRecord, path: Path) -> Path:
    """Figs. 2 and 5: theta, lambda and theta_dot against time, one column per arm."""
    plt = _pyplot()
    series = [("theta (rad)", rec.theta), ("theta_dot (rad/s)", rec.theta_dot)]
    if rec.lam is not None:
        series.insert(1, ("lambda", rec.lam))
    fig, axes = plt.subplots(len(series), rec.k, figsize=(3.2 * rec.k, 6.5), sharex=True,
                             squeeze=False)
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


def errors_figure(rec: SimRecord, path: Path, transient_s: float) -> Path:
    """Figs. 3 and 6: position and velocity errors of the reference point per axis; the
    velocity axis is scaled to the errors after `transient_s` (the start and the corners
    spike to |v_d| and are clipped)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for j, a in enumerate(AXES):
        axes[0].plot(rec.t, rec.position_error[:, j], lw=0.8, label=f"e_p{a}")
        axes[1].plot(rec.t, rec.velocity_error[:, j], lw=0.8, label=f"e_v{a}")
    axes[0].set_ylabel("position error (m)")
    axes[1].set_ylabel("velocity error (m/s)")
    axes[1].set_xlabel("t (s)")
    settled = np.abs(rec.velocity_error[rec.t >= transient_s])
    if settled.size and np.max(settled) > 0:
        lim = 3 * float(np.max(settled))
        axes[1].set_ylim(-lim, lim)
    for ax in axes:
        ax.legend(loc="upper right", ncol=3, fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def paper_figures(rec: SimRecord, scenario, out: Path, first_figure: int,
                  transient_s: float) -> list[Path]:
    """The paper's three figures of one task, numbered like the paper's."""
    every = 1.0 if scenario.name == "transport" else rec.t[-1] / 5  # as in Figs. 1 and 4
    stem = f"{scenario.name}"
    out = Path(out)
    return [motion_figure(rec, scenario, out / f"fig{first_figure}_{stem}_motion.png", every),
            states_figure(rec, out / f"fig{first_figure + 1}_{stem}_states.png"),
            errors_figure(rec, out / f"fig{first_figure + 2}_{stem}_errors.png", transient_s)]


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


def eps_figure(sweep: pd.DataFrame, path: Path) -> Path:
    """The eps sweep: largest position and velocity errors against eps (eq. 14), log-log,
    one line per task, with the integration cost (right-hand-side evaluations) beside."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for task, rows in sweep.groupby("task", sort=False):
        rows = rows.sort_values("eps")
        axes[0].loglog(rows.eps, rows.position_error_m, "o-", label=f"{task}: e_p (m)")
        axes[0].loglog(rows.eps, rows.velocity_error_mps, "s--", label=f"{task}: e_v (m/s)")
        axes[1].semilogx(rows.eps, rows.rhs_evaluations, "o-", label=task)
    axes[0].set_xlabel("eps")
    axes[0].set_ylabel("largest error after the transient")
    axes[1].set_xlabel("eps")
    axes[1].set_ylabel("right-hand-side evaluations")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
