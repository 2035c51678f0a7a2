"""Rigid-payload kinematics for pose tasks: the per-arm task v_i of each grasp, and pose paths.

A payload (tray, box) held by k arms moves rigidly with twist (v_o, omega_o): v_o the velocity of
its reference point o, omega_o its angular velocity, both in world axes. Grasp i sits at the
offset r_i = p_i - p_o (world axes) and so moves with

    v_i = v_o + omega_o x r_i,   omega_i = omega_o.

With n = 6 arm i's task is the twist (v_i, omega_i) (its J_i = `Arm.jacobian6`, world axes at
the tool point); with n = 3 it is the point velocity v_i alone (J_i = `Arm.jacobian`). The
paper's QP (5) is the case omega_o = 0, n = 3, where every v_i equals v_d. `grasp_targets`
gives the (k, n) array that `solvers.problem.CoopQP(jacobians, targets, lower, upper)` takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin


class Path3(Protocol):
    """A reference-point path: position r(t) (3,) and velocity dr/dt (3,), t in seconds."""

    def position(self, t: float) -> np.ndarray: ...

    def velocity(self, t: float) -> np.ndarray: ...


def _vec3(value, what: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be a finite 3-vector, got {value!r}.")
    return arr


def _offsets(offsets) -> np.ndarray:
    r = np.array(offsets, dtype=float)
    if r.ndim == 1:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1 or not np.all(np.isfinite(r)):
        raise ValueError(f"grasp offsets must be a finite (k, 3) array with k >= 1, "
                         f"got shape {np.shape(offsets)}.")
    return r


def grasp_targets(v_o, omega_o, offsets, n: int) -> np.ndarray:
    """The per-arm tasks (k, n) of grasps at world offsets r_i (k, 3) from the payload's point o:

        n = 6: (v_o + omega_o x r_i, omega_o);   n = 3: v_o + omega_o x r_i.

    Row i is arm i's v_i in eq. (5) with J_i theta_dot_i = v_i; the result is read-only.
    """
    if n not in (3, 6):
        raise ValueError(f"task dimension n must be 3 (position) or 6 (pose), got {n!r}.")
    v, w, r = _vec3(v_o, "v_o"), _vec3(omega_o, "omega_o"), _offsets(offsets)
    linear = v + np.cross(w, r)
    out = linear if n == 3 else np.hstack([linear, np.broadcast_to(w, linear.shape)])
    out = np.ascontiguousarray(out)
    out.setflags(write=False)
    return out


def grasp_offsets(payload: pin.SE3, grasps_local) -> np.ndarray:
    """World offsets r_i = R_o g_i (k, 3) of grasp points g_i given in the payload's frame."""
    return _offsets(grasps_local) @ payload.rotation.T


def grasp_poses(payload: pin.SE3, grasps: list[pin.SE3]) -> list[pin.SE3]:
    """World placements M_o G_i of grasp frames G_i given in the payload's frame."""
    return [payload * g for g in grasps]


def _rotation(value) -> np.ndarray:
    R = np.array(np.eye(3) if value is None else value, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) \
            or np.linalg.det(R) <= 0:
        raise ValueError("rotation0 must be a 3x3 rotation matrix (orthonormal, det +1).")
    return R


@dataclass(frozen=True, eq=False)
class LinePath:
    """A straight line at constant velocity: r(t) = start + velocity t, dr/dt = velocity."""

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_mps: tuple[float, float, float] = (0.05, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", tuple(_vec3(self.start, "start")))
        object.__setattr__(self, "velocity_mps", tuple(_vec3(self.velocity_mps, "velocity_mps")))

    def position(self, t: float) -> np.ndarray:
        return np.add(self.start, float(t) * np.asarray(self.velocity_mps))

    def velocity(self, t: float) -> np.ndarray:
        return np.array(self.velocity_mps)


@dataclass(frozen=True, eq=False)
class PosePath:
    """Payload pose M_o(t) = (R(t), p(t)): the reference point follows `path` while the payload
    turns at a constant rate about a fixed world axis a (unit) through that point,

        p(t) = path.position(t) + origin,      R(t) = exp(rate t [a]_x) R_0,

    so its twist (world axes, at o) is constant in its angular part:

        v_o(t) = path.velocity(t),             omega_o = rate a.

    (d/dt R = [omega_o]_x R because exp(rate t [a]_x) and [a]_x commute.) `path` is any object
    with position(t) and velocity(t): bench.world.trajectories' square and circle, or `LinePath`.
    """

    path: Path3
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rate_rps: float = 0.0
    rotation0: np.ndarray | None = None
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _axis: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        a = _vec3(self.axis, "axis")
        norm = float(np.linalg.norm(a))
        if norm < 1e-12:
            raise ValueError(f"axis must be a nonzero 3-vector, got {self.axis!r}.")
        if not np.isfinite(self.rate_rps):
            raise ValueError(f"rate_rps must be a finite angular speed in rad/s, "
                             f"got {self.rate_rps}.")
        object.__setattr__(self, "_axis", a / norm)
        object.__setattr__(self, "rotation0", _rotation(self.rotation0))
        object.__setattr__(self, "origin", tuple(_vec3(self.origin, "origin")))

    @property
    def omega(self) -> np.ndarray:
        """omega_o = rate a, rad/s in world axes."""
        return self.rate_rps * self._axis

    def pose(self, t: float) -> pin.SE3:
        """M_o(t), a pin.SE3."""
        R = pin.exp3(self.omega * float(t)) @ self.rotation0
        return pin.SE3(R, np.asarray(self.path.position(t), float) + np.asarray(self.origin))

    def twist(self, t: float) -> np.ndarray:
        """(v_o(t), omega_o), (6,), world axes at the reference point."""
        return np.concatenate([np.asarray(self.path.velocity(t), float), self.omega])

    def targets(self, t: float, grasps_local, n: int) -> np.ndarray:
        """`grasp_targets` at time t for grasp points g_i fixed in the payload (k, 3)."""
        v = self.twist(t)
        return grasp_targets(v[:3], v[3:], grasp_offsets(self.pose(t), grasps_local), n)
