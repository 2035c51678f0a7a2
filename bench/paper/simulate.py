"""Closed-loop simulation of a team of arms on the paper's tasks (Section 5).

`simulate_network` integrates the continuous-time network (eq. 14, its output clipped by g,
eq. 8) together with the arms' kinematics; `bench.paper.sampled.simulate_sampled` lets any
registered solver of QP (5) drive the arms every control period with zero-order hold, on the
measures kept here. Both return a `SimRecord` of numpy arrays. Optional task-space feedback
replaces v_d by v_d + K (r_d - r_r); on a pose task (a scenario with a pose_path) each arm's
v_i by v_i + K e_i, e_i its grasp's pose error.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

from solvers.problem import g

#: What the continuous-time network is called in records and tables.
CONTINUOUS = "network (continuous)"


@dataclass
class SimRecord:
    """Time series of one closed-loop run; every array's first axis is time (N samples), or the
    control periods (S samples) for the per-solve fields: `call_s` is the wall time of the whole
    `Solver.solve` call, `runtime_s` the solver's timed region (`Result.runtime`).

    Errors follow Section 5.1: e_p = r_r - r_d with r_r the mean of the end-effectors,
    e_v = v_r - v_d with v_r their mean velocity. The formation error is the largest change of a
    pairwise end-effector distance since t = 0 (the payload must not be stretched). On a pose
    task `orientation_error` (N,) is the largest rotation angle (rad) of an end-effector from
    its grasp frame M_o(t) G_i (empty otherwise); velocity errors are the linear parts.
    """

    scenario: str
    controller: str
    period_s: float | None  # None: continuous time
    t: np.ndarray  # (N,)
    theta: tuple[np.ndarray, ...]  # per arm (N, m_i)
    theta_dot: tuple[np.ndarray, ...]  # per arm (N, m_i)
    lam: tuple[np.ndarray, ...] | None  # per arm (N, n); None for a controller without one
    end_effectors: np.ndarray  # (N, k, 3)
    reference: np.ndarray  # (N, 3) r_r
    desired: np.ndarray  # (N, 3) r_d
    position_error: np.ndarray  # (N, 3)
    velocity_error: np.ndarray  # (N, 3)
    formation_error: np.ndarray  # (N,)
    bound_violation: np.ndarray  # (N,)
    step_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S,) sample instants
    call_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S,) wall of solve()
    runtime_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S,) Result.runtime
    step_status: tuple[str, ...] = ()  # (S,)
    meta: dict[str, Any] = field(default_factory=dict)
    orientation_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) rad

    @property
    def k(self) -> int:
        return len(self.theta)


# --- helpers ---------------------------------------------------------------------------------


def check_horizon(scenario, duration_s: float | None) -> float:
    if not hasattr(scenario, "trajectory") or not hasattr(scenario, "q0"):
        raise ValueError("scenario must be a bench.scenarios.scenario.Scenario (see "
                         f"make_scenario), got {type(scenario).__name__}.")
    full = float(scenario.trajectory.duration_s)
    if duration_s is None:
        return full
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s}.")
    return float(duration_s)


def corners(scenario, horizon: float) -> tuple[float, ...]:
    """The trajectory's corners (where v_d jumps) inside (0, horizon)."""
    return tuple(sorted(float(c) for c in getattr(scenario.trajectory, "corners_s", ())
                        if 0.0 < c < horizon))


def _segments(scenario, horizon: float) -> list[tuple[float, float]]:
    """[0, horizon] cut at the trajectory's corners."""
    edges = [0.0, *corners(scenario, horizon), horizon]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def inside(t: float, a: float, b: float) -> float:
    """t moved into the open segment (a, b): at its ends the one-sided limit from inside."""
    pad = 1e-9 * max(1.0, b - a)
    return min(max(t, a + pad), b - pad)


def task_at(scenario, t: float) -> np.ndarray:
    """The task of QP (5) at t: `Scenario.task` (v_d (n,), or per-arm v_i (k, n))."""
    task = getattr(scenario, "task", None)
    return np.asarray(task(t) if task else scenario.trajectory.velocity(t), dtype=float)


def _posed(scenario) -> bool:
    return getattr(scenario, "pose_path", None) is not None


def command(scenario, t: float, thetas, gain: float) -> np.ndarray:
    """The arms' targets: the task at t, plus K e with feedback on (e the reference point's
    error; on a pose task each grasp's own pose error, its first n components)."""
    from bench.world.robots import pose_error

    v = task_at(scenario, t)
    if not gain:
        return v
    if _posed(scenario):
        err = [pose_error(arm.pose(q), M)[:scenario.n] for arm, q, M in
               zip(scenario.arms, thetas, scenario.grasp_poses(t), strict=True)]
        return _per_arm(v, len(thetas)) + gain * np.array(err)
    ee = np.array([arm.fk(q) for arm, q in zip(scenario.arms, thetas, strict=True)])
    return v + gain * (_desired(scenario, t) - _reference(scenario, ee, t))


def _per_arm(v: np.ndarray, k: int) -> np.ndarray:
    """The task velocity as one row per arm, (k, n), read as `CoopQP.targets` reads v_d."""
    return np.broadcast_to(v, (k, v.shape[-1]))


def _desired(scenario, t: float) -> np.ndarray:
    """r_d(t), the reference point's desired position."""
    return np.asarray(scenario.trajectory.position(t), dtype=float)


def _reference(scenario, ee: np.ndarray, t) -> np.ndarray:
    """r_r: the mean of the end-effectors less the mean grasp offset at t (Section 5.1; on a
    pose task the offsets turn with the desired payload), (..., 3) for t scalar or (N,)."""
    if not _posed(scenario):
        return ee.mean(axis=-2) - np.mean(np.asarray(scenario.grasp_offsets, float), axis=0)
    return ee.mean(axis=-2) - np.array([scenario.mean_offset(ti) for ti in np.ravel(t)]
                                       ).reshape(np.shape(ee.mean(axis=-2)))


def bounds_fn(scenario) -> Callable[[Sequence[np.ndarray]], tuple]:
    """q -> (lower, upper); cached when the bounds do not depend on q (no Remark 1)."""
    if getattr(scenario, "joint_limits", False):
        return scenario.bounds
    fixed = scenario.bounds(scenario.q0)
    return lambda q: fixed


def _pairwise(ee: np.ndarray) -> np.ndarray:
    """(N, k, 3) -> (N, P) pairwise distances (P = 0 for one arm)."""
    pairs = list(combinations(range(ee.shape[1]), 2))
    if not pairs:
        return np.zeros((ee.shape[0], 0))
    return np.stack([np.linalg.norm(ee[:, a] - ee[:, b], axis=1) for a, b in pairs], axis=1)


def _formation_error(ee: np.ndarray) -> np.ndarray:
    d = _pairwise(ee)
    if d.shape[1] == 0:
        return np.zeros(ee.shape[0])
    return np.max(np.abs(d - d[0]), axis=1)


def _violation(theta_dot: Sequence[np.ndarray], bounds: tuple) -> float:
    lo, hi = bounds
    return float(max(max(np.max(lo_i - x), np.max(x - hi_i), 0.0)
                     for x, lo_i, hi_i in zip(theta_dot, lo, hi, strict=True)))


def measure(scenario, t: float, thetas, theta_dots, v_d: np.ndarray, bounds) -> tuple:
    """End-effectors, velocity error of the reference point (the mean of the arms' linear
    errors against their targets), bound violation and, on a pose task, the largest rotation
    angle of an end-effector from its grasp frame (NaN otherwise) at one instant."""
    n, posed = v_d.shape[-1], _posed(scenario)
    desired = scenario.grasp_poses(t) if posed else None
    ee, vel, rot = [], [], []
    for i, (arm, q, qd) in enumerate(zip(scenario.arms, thetas, theta_dots, strict=True)):
        M, J = arm.pose_jacobian6(q)  # one Pinocchio pass for all
        ee.append(M.translation)
        vel.append(J[:n] @ qd)
        if posed:
            rot.append(np.linalg.norm(pin.log3(desired[i].rotation.T @ M.rotation)))
    verr = np.mean(np.asarray(vel) - _per_arm(v_d, len(vel)), axis=0)[:3]
    return np.array(ee), verr, _violation(theta_dots, bounds), max(rot, default=np.nan)


def finish(scenario, controller: str, period_s, t, thetas, theta_dots, lams, ee, verr, viol,
            rot, **extra) -> SimRecord:
    t = np.asarray(t, dtype=float)
    ee = np.asarray(ee, dtype=float)
    desired = np.array([_desired(scenario, ti) for ti in t])
    reference = _reference(scenario, ee, t)
    k = len(scenario.arms)
    per_arm = lambda rows: tuple(np.array([r[i] for r in rows]) for i in range(k))  # noqa: E731
    return SimRecord(
        scenario=getattr(scenario, "name", "?"), controller=controller, period_s=period_s,
        t=t, theta=per_arm(thetas), theta_dot=per_arm(theta_dots),
        lam=None if lams is None else per_arm(lams), end_effectors=ee, reference=reference,
        desired=desired, position_error=reference - desired, velocity_error=np.asarray(verr),
        formation_error=_formation_error(ee), bound_violation=np.asarray(viol),
        orientation_error=np.asarray(rot, dtype=float) if _posed(scenario) else np.zeros(0),
        **extra)


# --- continuous-time network (eq. 14) --------------------------------------------------------


class _NetworkODE:
    """Right-hand side of eq. 14 coupled with the arms, z = [theta_1..theta_k, lambda_1..k]:

        d(theta_i)/dt      = g(-J_i^T lambda_i)                (14b, g of eq. 8)
        eps d(lambda_i)/dt = J_i g(-J_i^T lambda_i) - v_i(t)   (14a; v_i = v_d in the paper)

    and its Jacobian for the implicit integrator: exact in lambda and in the feedback term,
    neglecting dJ/dtheta (it only steers Newton's iteration; the tolerances set the accuracy).
    """

    def __init__(self, scenario, eps: float, gain: float) -> None:
        self.sc, self.eps, self.gain = scenario, eps, gain
        self.arms = scenario.arms
        self.ms = [int(arm.m) for arm in self.arms]
        self.n = int(getattr(scenario, "n", 3))
        self.k = len(self.arms)
        ends = np.cumsum([0, *self.ms])
        self.th = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:], strict=True)]
        off = int(ends[-1])
        self.la = [slice(off + self.n * i, off + self.n * (i + 1)) for i in range(self.k)]
        self.size = off + self.n * self.k
        self.bounds = bounds_fn(scenario)
        self.segment = (0.0, float(scenario.trajectory.duration_s))
        self.nfev = 0

    def split(self, z: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return [z[s] for s in self.th], [z[s] for s in self.la]

    def command(self, t: float, thetas) -> np.ndarray:
        """The arms' targets v_i (k, n) (`command`) inside the current corner-free segment."""
        return _per_arm(command(self.sc, inside(t, *self.segment), thetas, self.gain), self.k)

    def jacobians(self, thetas) -> list[np.ndarray]:
        return [arm.task_jacobian(q, self.n) for arm, q in zip(self.arms, thetas, strict=True)]

    def outputs(self, thetas, lams) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Jacobians and theta_dot_i = g(-J_i^T lambda_i) (eq. 14b)."""
        lo, hi = self.bounds(thetas)
        jacs = self.jacobians(thetas)
        tds = [g(-J.T @ lam, lo_i, hi_i) for J, lam, lo_i, hi_i in zip(jacs, lams, lo, hi,
                                                                       strict=True)]
        return jacs, tds

    def __call__(self, t: float, z: np.ndarray) -> np.ndarray:
        self.nfev += 1
        thetas, lams = self.split(z)
        targets = self.command(t, thetas)
        jacs, tds = self.outputs(thetas, lams)
        dz = np.empty(self.size)
        for i in range(self.k):
            dz[self.th[i]] = tds[i]
            dz[self.la[i]] = (jacs[i] @ tds[i] - targets[i]) / self.eps
        return dz

    def jac(self, t: float, z: np.ndarray) -> np.ndarray:
        thetas, lams = self.split(z)
        lo, hi = self.bounds(thetas)
        out = np.zeros((self.size, self.size))
        jacs = self.jacobians(thetas)
        for i, (J, lam) in enumerate(zip(jacs, lams, strict=True)):
            d = -J.T @ lam
            free = ((d >= lo[i]) & (d <= hi[i])).astype(float)  # D^+ g, eq. 17
            DJt = free[:, None] * J.T
            out[self.th[i], self.la[i]] = -DJt
            out[self.la[i], self.la[i]] = -(J @ DJt) / self.eps
            if self.gain and _posed(self.sc):  # v_i + K e_i: d e_i / d theta_i ~ -J_i
                out[self.la[i], self.th[i]] = self.gain * J / self.eps
            elif self.gain:  # v = v_d + K (r_d - mean_j fk_j): d(lambda_dot_i)/d(theta_j)
                for j, Jj in enumerate(jacs):
                    out[self.la[i], self.th[j]] = self.gain * Jj / (self.k * self.eps)
        return out


def simulate_network(
    scenario,
    duration_s: float | None = None,
    eps: float | None = None,
    lam0: Sequence[np.ndarray] | None = None,
    feedback_gain: float = 0.0,
    record_dt: float = 0.01,
    method: str = "Radau",
    rtol: float = 1e-8,
    atol: float = 1e-10,
) -> SimRecord:
    """The continuous-time network (eq. 14) driving the arms over [0, duration_s].

    Args:
        scenario: a bench.scenarios.registry.Scenario (arms, q0, trajectory, bounds, eps).
        duration_s: horizon; the trajectory's full duration when None.
        eps: the network's scaling factor; the scenario's (paper: 1e-3) when None.
        lam0: initial lambda_i per arm; zeros (theta_dot = 0 at t = 0) when None.
        feedback_gain: K of the optional task-space feedback v_d + K (r_d - r), 1/s.
        record_dt: spacing of the recorded samples (corners are recorded too).
        method, rtol, atol: passed to scipy.integrate.solve_ivp.

    Returns:
        A SimRecord; meta holds nfev (right-hand-side evaluations), njev, nlu, wall_s.
    """
    # Over 60 lines (62): the argument checks and the segment-by-segment integration share
    # the ODE state; the record is built apart (_record_network).
    horizon = check_horizon(scenario, duration_s)
    eps = float(scenario.eps if eps is None else eps)
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a positive scaling factor, got {eps}.")
    if not (np.isfinite(record_dt) and record_dt > 0):
        raise ValueError(f"record_dt must be a positive number of seconds, got {record_dt}.")
    ode = _NetworkODE(scenario, eps, float(feedback_gain))
    n = ode.n
    lam0 = [np.zeros(n)] * ode.k if lam0 is None else [np.asarray(v, float) for v in lam0]
    if len(lam0) != ode.k or any(v.shape != (n,) or not np.all(np.isfinite(v)) for v in lam0):
        raise ValueError(f"lam0 must be k = {ode.k} finite vectors of shape ({n},), one per arm.")
    z = np.concatenate([*(np.asarray(q, float) for q in scenario.q0), *lam0])
    grid = np.arange(0.0, horizon + 0.5 * record_dt, record_dt)
    grid = np.unique(np.concatenate([grid[grid <= horizon], [horizon]]))
    states, times, stats = [], [], {"nfev": 0, "njev": 0, "nlu": 0, "steps": 0}
    t0 = time.perf_counter()
    for a, b in _segments(scenario, horizon):
        ode.segment = (a, b)
        t_eval = grid[(grid >= a) & (grid < b)]
        t_eval = np.unique(np.concatenate([[a], t_eval]))
        sol = solve_ivp(ode, (a, b), z, method=method, t_eval=t_eval, rtol=rtol, atol=atol,
                        jac=ode.jac if method in ("Radau", "BDF", "LSODA") else None)
        if not sol.success:
            raise RuntimeError(f"the integrator failed on [{a}, {b}] s: {sol.message}")
        for key in ("nfev", "njev", "nlu"):
            stats[key] += int(getattr(sol, key))
        stats["steps"] += len(sol.t)
        times.append(sol.t)
        states.append(sol.y.T)
        z = sol.sol(b) if sol.sol is not None else _final(ode, sol, a, b, method, rtol, atol)
    wall = time.perf_counter() - t0
    times.append([horizon])
    states.append(z[None, :])
    return _record_network(scenario, ode, np.concatenate(times), np.concatenate(states), eps,
                           dict(stats, wall_s=wall, method=method, rtol=rtol, atol=atol,
                                eps=eps, feedback_gain=feedback_gain, horizon_s=horizon,
                                corners_s=corners(scenario, horizon)))


def _final(ode, sol, a, b, method, rtol, atol) -> np.ndarray:
    """State at the segment's end b (solve_ivp's last point is b itself when t_eval omits it)."""
    if sol.t[-1] == b:
        return sol.y[:, -1]
    ode.segment = (a, b)
    end = solve_ivp(ode, (sol.t[-1], b), sol.y[:, -1], method=method, rtol=rtol, atol=atol,
                    jac=ode.jac if method in ("Radau", "BDF", "LSODA") else None)
    return end.y[:, -1]


def _record_network(scenario, ode: _NetworkODE, t, Z, eps, meta) -> SimRecord:
    corners = [c for c in getattr(scenario.trajectory, "corners_s", ())]
    rows = {"th": [], "td": [], "la": [], "ee": [], "ve": [], "bv": [], "ro": []}
    horizon = meta["horizon_s"]
    for ti, z in zip(t, Z, strict=True):
        ode.segment = _segment_of(ti, corners, horizon)
        thetas, lams = ode.split(z)
        _, tds = ode.outputs(thetas, lams)
        v_d = task_at(scenario, inside(ti, *ode.segment))
        measured = measure(scenario, ti, thetas, tds, v_d, ode.bounds(thetas))
        for key, val in zip(rows, (thetas, tds, lams, *measured), strict=True):
            rows[key].append(val)
    return finish(scenario, CONTINUOUS, None, t, *rows.values(), meta=meta)


def _segment_of(t: float, corners: Sequence[float], horizon: float) -> tuple[float, float]:
    """The corner-free segment [a, b) holding t (the last one holds the horizon itself)."""
    edges = [0.0, *sorted(c for c in corners if 0.0 < c < horizon), horizon]
    idx = int(np.searchsorted(edges, t, side="right")) - 1
    idx = min(max(idx, 0), len(edges) - 2)
    return edges[idx], edges[idx + 1]
