"""The desired motions of the payload's reference point in Section 5 of the paper.

Each trajectory gives r_d(t) (`position`) and v_d(t) = dr_d/dt (`velocity`, the v_d of eq. 3-5)
at a constant speed. Both paths are closed, so times beyond `duration_s` go round again
(t is taken modulo duration_s). `speed_scale` traverses the same path faster, which the
benchmark uses to make the joint-speed bounds of (5) active.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _positive(value: float, what: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{what} must be a positive finite number, got {value}.")
    return value


def _time(t: float) -> float:
    t = float(t)
    if not (np.isfinite(t) and t >= 0):
        raise ValueError(f"time t must be finite and >= 0 seconds, got {t}.")
    return t


def rot_y(angle: float) -> np.ndarray:
    """Right-handed rotation by `angle` about the y axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, eq=False)
class SquarePath:
    """The square of Section 5.1 in the plane x = 0, at constant speed.

    Corners (0, h, -h) -> (0, h, h) -> (0, -h, h) -> (0, -h, -h) -> back, h = side_m / 2; with
    the paper's side 0.6 m and 0.05 m/s the corners are passed at 12, 24, 36 s and the lap ends
    at 48 s. At a corner time the velocity is that of the side about to start.
    """

    side_m: float = 0.6
    speed_mps: float = 0.05
    speed_scale: float = 1.0
    corners: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        h = _positive(self.side_m, "side_m") / 2
        _positive(self.speed_mps, "speed_mps")
        _positive(self.speed_scale, "speed_scale")
        pts = np.array([[0, h, -h], [0, h, h], [0, -h, h], [0, -h, -h], [0, h, -h]], float)
        pts.setflags(write=False)
        object.__setattr__(self, "corners", pts)

    @property
    def speed(self) -> float:
        """Actual traversal speed, m/s."""
        return self.speed_mps * self.speed_scale

    @property
    def side_s(self) -> float:
        """Time to run one side."""
        return self.side_m / self.speed

    @property
    def duration_s(self) -> float:
        """One lap."""
        return 4 * self.side_s

    @property
    def corners_s(self) -> tuple[float, ...]:
        """Times within a lap where the velocity jumps (12, 24, 36 s for the paper's square)."""
        return tuple(i * self.side_s for i in (1, 2, 3))

    def _side(self, t: float) -> tuple[int, float]:
        tau = _time(t) % self.duration_s
        i = min(int(tau // self.side_s), 3)
        return i, tau - i * self.side_s

    def position(self, t: float) -> np.ndarray:
        """r_d(t), (3,)."""
        i, rest = self._side(t)
        a, b = self.corners[i], self.corners[i + 1]
        return a + (b - a) * (rest / self.side_s)

    def velocity(self, t: float) -> np.ndarray:
        """v_d(t), (3,): speed along the current side."""
        i, _ = self._side(t)
        a, b = self.corners[i], self.corners[i + 1]
        return (b - a) * (self.speed / self.side_m)


@dataclass(frozen=True, eq=False)
class CirclePath:
    """A circle at constant speed; by default the one of Section 5.2.

    r_d(t) = centre + R r (0, sin(w t), cos(w t)), w = speed / r: before the rotation R the
    circle lies in the plane x = 0 (like the square) and starts at (0, 0, r), the paper's stated
    start (0, 0, 0.2); the paper's circle is this one turned pi/6 about y (R = rot_y(pi/6)),
    so its start is R (0, 0, 0.2) = (0.1, 0, 0.1732).
    """

    diameter_m: float = 0.4
    speed_mps: float = 0.04
    speed_scale: float = 1.0
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: np.ndarray | None = None  # 3x3; None = rot_y(pi/6)

    def __post_init__(self) -> None:
        _positive(self.diameter_m, "diameter_m")
        _positive(self.speed_mps, "speed_mps")
        _positive(self.speed_scale, "speed_scale")
        c = np.array(self.centre, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"centre must be a finite point (3,), got {self.centre!r}.")
        R = rot_y(np.pi / 6) if self.rotation is None else np.array(self.rotation, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
            raise ValueError("rotation must be a 3x3 rotation matrix (orthonormal).")
        c.setflags(write=False)
        R.setflags(write=False)
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "rotation", R)

    @property
    def radius_m(self) -> float:
        return self.diameter_m / 2

    @property
    def speed(self) -> float:
        """Actual traversal speed, m/s."""
        return self.speed_mps * self.speed_scale

    @property
    def duration_s(self) -> float:
        """One lap: pi d / speed (31.4 s for the paper's circle)."""
        return np.pi * self.diameter_m / self.speed

    @property
    def corners_s(self) -> tuple[float, ...]:
        """No velocity jumps: the circle is smooth."""
        return ()

    def _phase(self, t: float) -> float:
        return (_time(t) % self.duration_s) * self.speed / self.radius_m

    def position(self, t: float) -> np.ndarray:
        """r_d(t), (3,)."""
        w = self._phase(t)
        return self.centre + self.rotation @ (self.radius_m * np.array([0.0, np.sin(w), np.cos(w)]))

    def velocity(self, t: float) -> np.ndarray:
        """v_d(t), (3,), tangent with |v_d| = speed."""
        w = self._phase(t)
        return self.rotation @ (self.speed * np.array([0.0, np.cos(w), -np.sin(w)]))
