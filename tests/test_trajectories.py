"""The paths of Section 5: corners, speeds, and velocity = d(position)/dt."""

from __future__ import annotations

import numpy as np
import pytest

from bench.world.trajectories import CirclePath, SquarePath, rot_y


def _fd(path, t, h=1e-6):
    return (path.position(t + h) - path.position(t - h)) / (2 * h)


def test_square_corners_and_timing():
    sq = SquarePath()
    assert sq.duration_s == pytest.approx(48.0)
    assert sq.corners_s == pytest.approx((12.0, 24.0, 36.0))
    expect = [(0, 0.3, -0.3), (0, 0.3, 0.3), (0, -0.3, 0.3), (0, -0.3, -0.3), (0, 0.3, -0.3)]
    for t, p in zip((0, 12, 24, 36, 48), expect, strict=True):
        np.testing.assert_allclose(sq.position(t), p, atol=1e-12)
    # Velocity of the side about to start; the first side goes +z.
    np.testing.assert_allclose(sq.velocity(0.0), (0, 0, 0.05), atol=1e-15)
    np.testing.assert_allclose(sq.velocity(12.0), (0, -0.05, 0), atol=1e-15)


def test_velocity_is_derivative_of_position():
    rng = np.random.default_rng(0)
    paths = (SquarePath(), SquarePath(speed_scale=3.0), CirclePath(), CirclePath(speed_scale=2.5))
    for path in paths:
        for t in rng.uniform(0.01, 2 * path.duration_s, 40):
            if any(abs((t % path.duration_s) - c) < 1e-3 for c in path.corners_s):
                continue
            np.testing.assert_allclose(path.velocity(t), _fd(path, t), atol=1e-8)
            assert np.linalg.norm(path.velocity(t)) == pytest.approx(path.speed)


def test_circle_geometry():
    c = CirclePath()
    assert c.duration_s == pytest.approx(np.pi * 0.4 / 0.04)
    assert c.corners_s == ()
    np.testing.assert_allclose(c.position(0.0), (0.1, 0.0, 0.2 * np.cos(np.pi / 6)), atol=1e-12)
    normal = rot_y(np.pi / 6) @ np.array([1.0, 0.0, 0.0])
    for t in np.linspace(0, c.duration_s, 17):
        p = c.position(t)
        assert np.linalg.norm(p) == pytest.approx(0.2)
        assert abs(p @ normal) < 1e-12


def test_speed_scale_same_path_faster():
    slow, fast = SquarePath(), SquarePath(speed_scale=4.0)
    assert fast.duration_s == pytest.approx(slow.duration_s / 4)
    for t in np.linspace(0, fast.duration_s, 13):
        np.testing.assert_allclose(fast.position(t), slow.position(4 * t), atol=1e-12)
        np.testing.assert_allclose(fast.velocity(t), 4 * slow.velocity(4 * t), atol=1e-12)


def test_periodic():
    c = CirclePath()
    np.testing.assert_allclose(c.position(3.0 + c.duration_s), c.position(3.0), atol=1e-12)


@pytest.mark.parametrize("kw", [dict(speed_mps=0), dict(speed_scale=-1), dict(side_m=np.nan)])
def test_square_bad_parameters(kw):
    with pytest.raises(ValueError, match="positive"):
        SquarePath(**kw)


def test_circle_bad_parameters():
    with pytest.raises(ValueError, match="positive"):
        CirclePath(diameter_m=0)
    with pytest.raises(ValueError, match="rotation"):
        CirclePath(rotation=2 * np.eye(3))
    with pytest.raises(ValueError, match="centre"):
        CirclePath(centre=(0, 0))


@pytest.mark.parametrize("t", [-1.0, np.nan, np.inf])
def test_bad_time(t):
    with pytest.raises(ValueError, match="time t"):
        SquarePath().position(t)
