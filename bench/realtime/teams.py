"""The teams of the real-time measurement and the per-tick QP of a closed loop.

A `TeamSpec` names a registered scenario (and k for the random teams); `Plant` holds its
arms' state and builds, every tick, QP (5) at the current configuration: J_i(theta_i) (eq. 2,
n = 3 or 6 rows), each arm's target with task-space feedback (v_d + K (r_d - r_r) on the
paper's position tasks; v_i + K e_i on a pose task, e_i the grasp's pose error), and the speed
bounds (Remark 1 where the scenario folds in joint limits). The same kinematics pass gives
the tick's task error, so measuring it costs no second pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from bench.scenarios.registry import Scenario, make_scenario
from bench.world.robots import pose_error
from solvers.problem import CoopQP

#: Task-space feedback gain of the closed loop, 1/s (as the real-robot closed loop uses).
GAIN = 10.0


#: The scenario name of a team of k copies of one catalog robot (`recommend --robot`).
ROBOT = "robot"


@dataclass(frozen=True)
class TeamSpec:
    """A team: a registered scenario name, k for a team of any size (None: the scenario's);
    `robot` for k copies of a catalog arm, `urdf` = (path, frame) for k copies of a user's
    URDF arm (registered again wherever the team is built, a spawned process too)."""

    scenario: str
    k: int | None = None
    robot: str | None = None
    urdf: tuple[str, str] | None = None

    @property
    def label(self) -> str:
        name = self.robot or (self.scenario if self.urdf is None else "urdf")
        return name if self.k is None else f"{name}-k{self.k}"

    @property
    def family(self) -> str:
        if self.robot or self.urdf:
            return self.robot or f"urdf {Path(self.urdf[0]).stem}"  # type: ignore[index]
        return {"transport": "paper 5.1", "tracking": "paper 5.2"}.get(self.scenario,
                                                                       self.scenario)

    def build(self) -> Scenario:
        """The team's Scenario, made once per process (its start poses cost an IK solve)."""
        return _built(self)

    def _make(self) -> Scenario:
        if self.robot is not None:
            return robot_team(self.robot, self.k or 2)
        if self.urdf is not None:
            from bench.scenarios.robots import register_urdf

            register_urdf(*self.urdf, k=self.k or 2)
        return make_scenario(self.scenario, k=self.k)


@lru_cache(maxsize=16)
def _built(spec: TeamSpec) -> Scenario:
    return spec._make()


def robot_team(robot: str, k: int, seed: int = 0) -> Scenario:
    """k copies of the catalog arm `robot` placed as real_random places its arms (bases on a
    0.6 m ring facing the centre), carrying a turning tray round a level circle (pose task)."""
    from bench.scenarios import robots as real
    from bench.world.models import spec
    from bench.world.trajectories import rot_y

    spec(robot)  # an unknown robot: the error lists the known ones
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"k must be an integer >= 1 (number of arms), got {k!r}.")
    angles = 2 * np.pi * np.arange(k) / k + np.random.default_rng(seed).uniform(-0.3, 0.3, k)
    team = real.Team((robot,) * k, real._ring(angles, 0.6),
                     real._circle(0.2, 0.04, (0.0, 0.0, 0.4), rot_y(np.pi / 2)),
                     (0.0, 0.0, 1.0), 0.03, real._centred(0.15, angles), 6)
    return real.pose_team(f"{robot}-k{k}", team)


#: The teams of the full run: the paper's Section 5.1 and 5.2, the real-robot teams, and
#: random teams of 1, 8 and 64 arms.
TEAMS: tuple[TeamSpec, ...] = (
    TeamSpec("transport"), TeamSpec("tracking"), TeamSpec("pandas_tray"),
    TeamSpec("ur5_trio"), TeamSpec("baxter_box"), TeamSpec("random", 1),
    TeamSpec("random", 8), TeamSpec("random", 64),
)
#: The team of `realtime --quick`.
QUICK_TEAMS: tuple[TeamSpec, ...] = (TeamSpec("transport"),)


def parse_team(text: str) -> TeamSpec:
    """'transport' or 'random-k64' as a TeamSpec (the scenario is checked when built)."""
    name, sep, k = text.partition("-k")
    if sep and not k.isdigit():
        raise ValueError(f"a team is a scenario name or NAME-kK (e.g. random-k8), got {text!r}.")
    return TeamSpec(name, int(k) if sep else None)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def trusted_qp(jacs, v, lower, upper) -> CoopQP:
    """A CoopQP of data the plant made itself (finite, consistent shapes by construction),
    without the constructor's checks, which cost more than most solves at large k; every
    array is read-only as the constructor makes it."""
    qp = object.__new__(CoopQP)
    for name, value in (("jacobians", tuple(_readonly(J) for J in jacs)),
                        ("v_d", _readonly(v)),
                        ("lower", tuple(_readonly(b) for b in lower)),
                        ("upper", tuple(_readonly(b) for b in upper))):
        object.__setattr__(qp, name, value)
    return qp


class Plant:
    """The arms of a scenario under zero-order hold, and QP (5) at their state each tick."""

    def __init__(self, scenario: Scenario, gain: float = GAIN) -> None:
        self.sc, self.gain = scenario, float(gain)
        self.n = int(scenario.n)
        self.posed = scenario.pose_path is not None
        self.lap_s = float(scenario.trajectory.duration_s)
        self.q0 = [np.array(q, dtype=float) for q in scenario.q0]
        self.fixed_bounds = None if scenario.joint_limits else scenario.bounds(self.q0)
        self.offset = np.mean(np.asarray(scenario.grasp_offsets, float), axis=0)
        self.uniform = len(set(scenario.ms)) == 1
        self.J: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        """Back to the start configuration (a new lap)."""
        self.q = [q.copy() for q in self.q0]

    def _kinematics(self) -> tuple[list[np.ndarray], list[pin.SE3]]:
        jacs, poses = [], []
        for arm, q in zip(self.sc.arms, self.q, strict=True):
            J = pin.computeFrameJacobian(arm.model, arm.data, q, arm.frame_id,
                                         pin.LOCAL_WORLD_ALIGNED)
            M = pin.updateFramePlacement(arm.model, arm.data, arm.frame_id)
            jacs.append(J[:self.n].copy())
            poses.append(pin.SE3(M))
        return jacs, poses

    def tick(self, t: float) -> tuple[CoopQP, float, float]:
        """QP (5) at the current state and time t, with the task error there: (qp, position
        error in m, orientation error in rad (NaN on a position task))."""
        jacs, poses = self._kinematics()
        if self.posed:
            want = self.sc.grasp_poses(t)
            errs = np.array([pose_error(M, W) for M, W in zip(poses, want, strict=True)])
            v = self.sc.task(t) + self.gain * errs[:, :self.n]
            pos = float(np.max(np.linalg.norm(errs[:, :3], axis=1)))
            rot = float(np.max(np.linalg.norm(errs[:, 3:], axis=1)))
        else:
            ee = np.array([M.translation for M in poses])
            e = np.asarray(self.sc.trajectory.position(t), float) - (ee.mean(axis=0)
                                                                      - self.offset)
            v = np.asarray(self.sc.trajectory.velocity(t), float) + self.gain * e
            pos, rot = float(np.linalg.norm(e)), float("nan")
        lower, upper = self.fixed_bounds or self.sc.bounds(self.q)
        self.J = np.stack(jacs) if self.uniform else None
        self.v = np.broadcast_to(v, (len(jacs), self.n))
        return trusted_qp(jacs, v, lower, upper), pos, rot

    def residual(self, qp: CoopQP, x: np.ndarray) -> float:
        """|J_i x_i - v_i|_inf over the arms, at the QP of the last tick."""
        if self.J is not None:
            k, _, m = self.J.shape
            return float(np.max(np.abs(np.einsum("knm,km->kn", self.J, x.reshape(k, m))
                                       - self.v)))
        return max(float(np.max(np.abs(J @ x[s] - v))) for J, s, v in
                   zip(qp.jacobians, qp.slices, qp.targets, strict=True))

    def apply(self, qp: CoopQP, x: np.ndarray, period_s: float) -> float:
        """Hold the joint speeds x for one period (theta integrates exactly); returns their
        bound violation (0 when lb <= x <= ub)."""
        lb, ub = qp.lb, qp.ub
        viol = float(max(np.max(lb - x), np.max(x - ub), 0.0))
        for i, s in enumerate(qp.slices):
            self.q[i] = self.q[i] + period_s * x[s]
        return viol
