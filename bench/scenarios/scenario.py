"""A team of arms with its task (eq. 3-5): `Scenario`, what every builder of the registry
(bench.scenarios.registry) returns; `qp(q, t)` is QP (5) at configurations q and time t."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin

from bench.scenarios.tasks import PoseTask, PositionTask, task_of
from bench.world.limits import team_bounds
from bench.world.poses import PosePath
from bench.world.robots import Arm, require_joints
from bench.world.trajectories import CirclePath, SquarePath
from solvers.problem import CoopQP

Trajectory = SquarePath | CirclePath


def facing_base(position, centre=(0.0, 0.0, 0.0)) -> pin.SE3:
    """A base at `position`, turned about z so that its x axis points at `centre`."""
    p = np.asarray(position, dtype=float)
    d = np.asarray(centre, dtype=float) - p
    return pin.SE3(pin.utils.rotate("z", float(np.arctan2(d[1], d[0]))), p)


def read_only(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Scenario:
    """A team of k arms, their start configurations and the task of eq. (3)-(5).

    Attributes:
        name: a label.
        arms: the k arms.
        q0: start configurations, one (m_i,) array per arm (from inverse kinematics).
        grasp_offsets: each end-effector minus the reference point, (3,) per arm.
        trajectory: the reference point's desired path: position(t), velocity(t) = v_d.
        eta_minus, eta_plus: joint-speed bounds per arm (eq. 5).
        eps: the network's scaling factor epsilon (eq. 14; the paper: 1e-3).
        joint_limits: when True the bounds also carry Remark 1's joint-angle limits.
        c0: Remark 1's coefficient.
        n: the task dimension: 3 (grasp point velocity) or 6 (grasp twist, `Arm.jacobian6`).
        pose_path: a rigid payload's pose M_o(t) (bench.world.poses.PosePath, its `path` is
            `trajectory`); None: the paper's translating reference point.
        grasps: with pose_path, each arm's grasp frame G_i in the payload's frame; arm i's
            end-effector is to follow M_o(t) G_i, its task is that frame's twist.
    """

    name: str
    arms: tuple[Arm, ...]
    q0: tuple[np.ndarray, ...]
    grasp_offsets: tuple[np.ndarray, ...]
    trajectory: Trajectory
    eta_minus: tuple[np.ndarray, ...]
    eta_plus: tuple[np.ndarray, ...]
    eps: float = 1e-3
    joint_limits: bool = False
    c0: float = 1.0
    n: int = 3
    pose_path: PosePath | None = None
    grasps: tuple[pin.SE3, ...] | None = None

    def __post_init__(self) -> None:
        k = len(self.arms)
        self._check_task(k)
        if k < 1:
            raise ValueError("a scenario needs k >= 1 arms; got none.")
        for what in ("q0", "grasp_offsets", "eta_minus", "eta_plus"):
            if len(getattr(self, what)) != k:
                raise ValueError(f"{what} has {len(getattr(self, what))} entries for k = {k} arms.")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a positive finite scaling factor, got {self.eps}.")
        if not (np.isfinite(self.c0) and self.c0 > 0):
            raise ValueError(f"c0 must be positive and finite, got {self.c0}.")
        q0 = tuple(read_only(arm.check_q(q)) for arm, q in zip(self.arms, self.q0, strict=True))
        offsets = tuple(read_only(o) for o in self.grasp_offsets)
        if any(o.shape != (3,) or not np.all(np.isfinite(o)) for o in offsets):
            raise ValueError("each grasp offset must be a finite vector (3,).")
        lo = tuple(read_only(b) for b in self.eta_minus)
        hi = tuple(read_only(b) for b in self.eta_plus)
        for i, (arm, a, b) in enumerate(zip(self.arms, lo, hi, strict=True)):
            if a.shape != (arm.m,) or b.shape != (arm.m,):
                raise ValueError(f"eta bounds of arm {i} must have shape ({arm.m},).")
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a <= b)):
                raise ValueError(f"eta bounds of arm {i} must be finite, eta_minus <= eta_plus.")
        for name, value in (("arms", tuple(self.arms)), ("q0", q0), ("grasp_offsets", offsets),
                            ("eta_minus", lo), ("eta_plus", hi)):
            object.__setattr__(self, name, value)

    def _check_task(self, k: int) -> None:
        if self.n not in (3, 6):
            raise ValueError(f"task dimension n must be 3 (position) or 6 (pose), got {self.n!r}.")
        for arm in self.arms:
            require_joints(arm, self.n)
        if self.n == 6 and self.pose_path is None:
            raise ValueError("a pose task (n = 6) needs a pose_path and grasp frames.")
        if self.pose_path is None:
            return
        if self.grasps is None or len(self.grasps) != k:
            raise ValueError(f"a pose_path needs one grasp frame per arm (k = {k}), got "
                             f"{None if self.grasps is None else len(self.grasps)}.")
        object.__setattr__(self, "grasps", tuple(pin.SE3(g) for g in self.grasps))

    @property
    def k(self) -> int:
        """Number of arms."""
        return len(self.arms)

    @property
    def ms(self) -> tuple[int, ...]:
        """Joints per arm."""
        return tuple(arm.m for arm in self.arms)

    def _configs(self, q) -> list[np.ndarray]:
        ok = q.ndim == 2 if isinstance(q, np.ndarray) else isinstance(q, Sequence)
        if not ok or len(q) != self.k:
            raise ValueError(f"q must be a sequence of k = {self.k} per-arm joint vectors.")
        return [arm.check_q(qi) for arm, qi in zip(self.arms, q, strict=True)]

    def bounds(self, q) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """Per-arm (lower, upper) speed bounds at q: eta, or with Remark 1's joint limits."""
        if not self.joint_limits:
            self._configs(q)
            return self.eta_minus, self.eta_plus
        return team_bounds(self.eta_minus, self.eta_plus, self._configs(q),
                           [arm.lower_limits for arm in self.arms],
                           [arm.upper_limits for arm in self.arms], self.c0)

    @cached_property
    def motion(self) -> PositionTask | PoseTask:
        """What the team is asked to do (bench.scenarios.tasks): a PoseTask where there is a
        pose_path, else the paper's PositionTask."""
        return task_of(self.trajectory, self.grasp_offsets, self.pose_path, self.grasps, self.n)

    def task(self, t: float) -> np.ndarray:
        """The task of QP (5) at t (`motion.velocity`): v_d(t) (n,), or with a pose_path each
        grasp's v_i (k, n) of a rigid payload."""
        return self.motion.velocity(t)

    def qp(self, q, t: float, v_d=None) -> CoopQP:
        """QP (5) at configurations q and time t: J_i(q_i) (n rows, `Arm.task_jacobian`), the
        task `task(t)` unless v_d is given ((n,) or per arm (k, n)), and `bounds(q)`."""
        qs = self._configs(q)
        jacs = tuple(arm.task_jacobian(qi, self.n) for arm, qi in zip(self.arms, qs, strict=True))
        lower, upper = self.bounds(qs)
        return CoopQP(jacs, self.task(t) if v_d is None else v_d, lower, upper)

    def grasp_poses(self, t: float) -> list[pin.SE3]:
        """Desired end-effector placements M_o(t) G_i (pose tasks only)."""
        if isinstance(self.motion, PositionTask):
            raise ValueError(f"scenario {self.name} has no pose path; it tracks positions.")
        return self.motion.grasp_poses(t)

    def end_effectors(self, q) -> np.ndarray:
        """End-effector positions, (k, 3)."""
        return np.array([arm.fk(qi) for arm, qi in zip(self.arms, self._configs(q), strict=True)])

    def reference_point(self, q) -> np.ndarray:
        """The payload's reference point r_r: mean of the end-effectors minus the mean offset
        (= the plain mean of the end-effectors, as in Section 5.1, in all built-in scenarios,
        whose offsets sum to zero)."""
        return self.end_effectors(q).mean(axis=0) - np.mean(self.grasp_offsets, axis=0)

    def mean_offset(self, t: float) -> np.ndarray:
        """The mean grasp offset at t (world axes): fixed, or turning with a pose_path's
        payload, R_o(t) mean_i g_i; r_r = mean of the end-effectors minus this."""
        return self.motion.mean_offset(t)

    def targets(self, t: float) -> np.ndarray:
        """Desired end-effector positions r_d(t) + offset_i, (k, 3) (with a pose_path, the
        grasp frames' positions: the offsets turn with the payload)."""
        return self.motion.targets(t)
