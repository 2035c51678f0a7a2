"""Rigid-payload pose kinematics: grasp twists and pose paths against finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from bench.world.poses import LinePath, PosePath, grasp_offsets, grasp_poses, grasp_targets
from bench.world.trajectories import CirclePath, SquarePath
from solvers.problem import CoopQP

GRASPS = np.array([[0.25, 0.1, 0.0], [-0.25, 0.1, 0.02], [0.0, -0.3, 0.05]])


def _tray(path=None) -> PosePath:
    return PosePath(path or CirclePath(), axis=(0.3, -0.2, 1.0), rate_rps=0.4,
                    rotation0=pin.utils.rotate("x", 0.3), origin=(0.5, 0.0, 0.4))


def _local_twist_fd(pose_of_t, t: float, h: float = 1e-5) -> np.ndarray:
    """Body twist of M(t) by central differences of log6(M(t)^-1 M(t +- h))."""
    M = pose_of_t(t)
    ahead = pin.log6(M.actInv(pose_of_t(t + h))).vector
    behind = pin.log6(M.actInv(pose_of_t(t - h))).vector
    return (ahead - behind) / (2 * h)


def _world_aligned(M: pin.SE3, local: np.ndarray) -> np.ndarray:
    """A body twist (v, w) in the axes of M, rotated into world axes (origin kept at M's)."""
    return np.concatenate([M.rotation @ local[:3], M.rotation @ local[3:]])


@pytest.mark.parametrize("path", [CirclePath(), LinePath((0.1, 0.2, 0.3), (0.05, -0.02, 0.01)),
                                  SquarePath()])
def test_pose_path_twist_matches_finite_differences(path):
    tray = _tray(path)
    for t in (0.3, 5.1, 17.0):
        fd = _world_aligned(tray.pose(t), _local_twist_fd(tray.pose, t))
        np.testing.assert_allclose(tray.twist(t), fd, atol=1e-7)


def test_grasp_twists_match_finite_differences_of_grasp_frames():
    tray = _tray()
    frames = [pin.SE3(pin.utils.rotate("z", 0.5 * i), g) for i, g in enumerate(GRASPS)]
    for t in (0.01, 2.5, 11.0):
        targets = tray.targets(t, GRASPS, 6)
        assert targets.shape == (3, 6) and not targets.flags.writeable
        for i, G in enumerate(frames):
            def grasp(s, G=G):
                return grasp_poses(tray.pose(s), [G])[0]
            fd = _world_aligned(grasp(t), _local_twist_fd(grasp, t))
            np.testing.assert_allclose(targets[i], fd, atol=1e-7)


def test_a_wrong_lever_arm_sign_fails_the_finite_difference_check():
    # Near miss: v_o + r_i x omega_o (the cross product reversed) must be caught.
    tray, t = _tray(), 2.5
    v = tray.twist(t)
    r = grasp_offsets(tray.pose(t), GRASPS)
    right, wrong = v[:3] + np.cross(v[3:], r[0]), v[:3] + np.cross(r[0], v[3:])

    def point(s):
        return tray.pose(s).act(GRASPS[0])
    fd = (point(t + 1e-5) - point(t - 1e-5)) / 2e-5
    np.testing.assert_allclose(right, fd, atol=1e-7)
    assert np.linalg.norm(wrong - fd) > 1e-2


def test_position_task_and_the_paper_case():
    v, w = np.array([0.05, -0.01, 0.02]), np.array([0.0, 0.1, 0.3])
    six, three = grasp_targets(v, w, GRASPS, 6), grasp_targets(v, w, GRASPS, 3)
    np.testing.assert_array_equal(three, six[:, :3])
    np.testing.assert_array_equal(six[:, 3:], np.tile(w, (3, 1)))
    # omega_o = 0, n = 3: every arm gets the paper's shared v_d (eq. 5).
    np.testing.assert_array_equal(grasp_targets(v, np.zeros(3), GRASPS, 3), np.tile(v, (3, 1)))


def test_offsets_turn_with_the_payload():
    M = pin.SE3(pin.utils.rotate("z", np.pi / 2), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(grasp_offsets(M, [[1.0, 0.0, 0.0]]), [[0.0, 1.0, 0.0]],
                               atol=1e-15)


def test_targets_feed_the_cooperative_qp():
    rng = np.random.default_rng(0)
    targets = _tray().targets(1.0, GRASPS[:2], 6)
    J = [rng.normal(size=(6, 7)), rng.normal(size=(6, 7))]
    qp = CoopQP(J, targets, [-np.ones(7)] * 2, [np.ones(7)] * 2)
    np.testing.assert_array_equal(qp.targets, targets)


@pytest.mark.parametrize("call, words", [
    (lambda: grasp_targets(np.zeros(3), np.zeros(3), GRASPS, 4), "n must be 3"),
    (lambda: grasp_targets(np.zeros(2), np.zeros(3), GRASPS, 6), "v_o must be a finite"),
    (lambda: grasp_targets(np.zeros(3), [0, np.nan, 0], GRASPS, 6), "omega_o must be"),
    (lambda: grasp_targets(np.zeros(3), np.zeros(3), np.zeros((2, 2)), 6), "grasp offsets"),
    (lambda: PosePath(CirclePath(), axis=(0, 0, 0)), "axis must be a nonzero"),
    (lambda: PosePath(CirclePath(), rate_rps=np.inf), "rate_rps must be"),
    (lambda: PosePath(CirclePath(), rotation0=np.diag([1.0, 1.0, -1.0])), "rotation0 must"),
    (lambda: LinePath(velocity_mps=(1.0, 2.0)), "velocity_mps must be"),
])
def test_bad_input(call, words):
    with pytest.raises(ValueError, match=words):
        call()
