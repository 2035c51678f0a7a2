"""What a team is asked to do: a task class per kind, each with `targets(t)` and `velocity(t)`.

`PositionTask` is the paper's (eq. 3-5): a reference point r_d(t) with fixed grasp offsets
o_i; every end-effector follows

    r_i(t) = r_d(t) + o_i,        v_d(t) = d r_d / dt   (one v_d for all arms, eq. 5, n = 3).

`PoseTask` is a rigid payload with pose M_o(t) = (R_o(t), p_o(t)) and twist (v_o, omega_o)
(bench.world.poses.PosePath), grasped at frames G_i fixed in the payload (g_i their origins):

    M_i(t) = M_o(t) G_i,          v_i(t) = (v_o + omega_o x R_o g_i, omega_o)   (n = 6),

or only the translational rows for n = 3. Either feeds QP (5) through `velocity(t)`, of shape
(n,) for the shared v_d or (k, n) for per-arm tasks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from bench.world.poses import PosePath, grasp_poses
from bench.world.trajectories import CirclePath, SquarePath


@dataclass(frozen=True, eq=False)
class PositionTask:
    """The paper's translating reference point: `path` r_d(t), one offset o_i per arm."""

    path: SquarePath | CirclePath
    offsets: tuple[np.ndarray, ...]

    n = 3

    def targets(self, t: float) -> np.ndarray:
        """r_d(t) + o_i per arm, (k, 3)."""
        return self.path.position(t) + np.array(self.offsets)

    def velocity(self, t: float) -> np.ndarray:
        """v_d(t) (3,), the task of every arm in eq. (5)."""
        return np.asarray(self.path.velocity(t), dtype=float)

    def mean_offset(self, t: float) -> np.ndarray:
        """mean_i o_i: the reference point is the end-effectors' mean less this."""
        return np.mean(self.offsets, axis=0)

    def grasp_poses(self, t: float) -> list[pin.SE3]:
        raise ValueError("a position task has no grasp frames; it tracks points.")


@dataclass(frozen=True, eq=False)
class PoseTask:
    """A rigid payload on `pose_path` M_o(t), grasped at `grasps` G_i (payload frame); `n` the
    rows of each arm's task: 6 (twist) or 3 (translation)."""

    pose_path: PosePath
    grasps: tuple[pin.SE3, ...]
    n: int = 6

    def _points(self) -> np.ndarray:
        return np.array([g.translation for g in self.grasps])

    def grasp_poses(self, t: float) -> list[pin.SE3]:
        """M_o(t) G_i per arm: where each end-effector must be."""
        return grasp_poses(self.pose_path.pose(t), list(self.grasps))

    def targets(self, t: float) -> np.ndarray:
        """The grasp frames' positions (k, 3): the offsets turn with the payload."""
        return np.array([M.translation for M in self.grasp_poses(t)])

    def velocity(self, t: float) -> np.ndarray:
        """Each grasp's task v_i (k, n) of a rigid payload (bench.world.poses.grasp_targets)."""
        return self.pose_path.targets(t, self._points(), self.n)

    def mean_offset(self, t: float) -> np.ndarray:
        """R_o(t) mean_i g_i: the reference point is the end-effectors' mean less this."""
        return self.pose_path.pose(t).rotation @ self._points().mean(axis=0)


def task_of(trajectory: SquarePath | CirclePath, offsets: Sequence[np.ndarray],
            pose_path: PosePath | None, grasps: Sequence[pin.SE3] | None,
            n: int) -> PositionTask | PoseTask:
    """The task a scenario's fields describe: a pose task where there is a pose path."""
    if pose_path is None:
        return PositionTask(trajectory, tuple(offsets))
    return PoseTask(pose_path, tuple(grasps or ()), n)
