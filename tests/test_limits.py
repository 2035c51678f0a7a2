"""Remark 1: joint-angle limits folded into the speed bounds of QP (5) (bench.world.limits),
for one arm (Arm.speed_bounds, with a URDF's limits) and for a team."""

from __future__ import annotations

import numpy as np
import pytest

from bench.world import limits
from bench.world.robots import puma560
from bench.world.urdf import load_robot


def test_speed_bounds_fold_the_urdf_limits_into_the_speed_limits():
    arm = load_robot("panda")
    lo, hi, eta = arm.lower_limits, arm.upper_limits, arm.velocity_limits
    mid = (lo + hi) / 2
    # At mid-range with a stiff c0 the speed limits bind; with c0 = 1 the angle terms do
    # wherever the half-range is below eta.
    np.testing.assert_array_equal(arm.speed_bounds(mid, c0=10.0), (-eta, eta))
    half = (hi - lo) / 2
    np.testing.assert_allclose(arm.speed_bounds(mid), (-np.minimum(eta, half),
                                                       np.minimum(eta, half)))
    q = mid.copy()
    q[3] = hi[3] - 0.5       # 0.5 rad below the upper limit: c0 (theta_max - q) = 1.0 < eta
    q[5] = lo[5] + 0.2       # 0.2 rad above the lower limit
    low, up = arm.speed_bounds(q, c0=2.0)
    assert up[3] == pytest.approx(1.0) and low[3] == -eta[3]
    assert low[5] == pytest.approx(-0.4) and up[5] == eta[5]
    assert np.all(low <= up)
    # Past a limit the joint is pulled back.
    q[3] = hi[3] + 0.1
    low, up = arm.speed_bounds(q)
    assert up[3] <= 0 and low[3] <= up[3]


def test_speed_bounds_need_speed_limits():
    arm = puma560()
    with pytest.raises(ValueError, match="positive finite joint-speed limits"):
        arm.speed_bounds(arm.nominal)
    low, up = arm.speed_bounds(arm.nominal, eta=0.5)
    np.testing.assert_array_equal(up, np.minimum(0.5, arm.upper_limits - arm.nominal))
    np.testing.assert_array_equal(low, np.maximum(-0.5, arm.lower_limits - arm.nominal))


def test_remark_1_lives_in_one_module():
    lo, hi = limits.team_bounds([-np.ones(2)], [np.ones(2)], [np.array([0.9, -0.2])],
                                [-np.ones(2)], [np.ones(2)], c0=2.0)
    np.testing.assert_allclose(lo[0], [-1.0, -1.0])
    np.testing.assert_allclose(hi[0], [0.2, 1.0])  # 2 (1 - 0.9) near its upper limit
