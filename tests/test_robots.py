"""Kinematics: Pinocchio's FK/Jacobians against an independent DH model and finite differences."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from bench.world import models as robot_models
from bench.world.robots import (
    PUMA560_DH,
    inverse_kinematics,
    puma560,
    require_joints,
    serial_arm,
)
from bench.world.urdf import bimanual, catalog, from_urdf, load_robot


def _rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _dh_fk(rows, q, base) -> np.ndarray:
    """Independent standard DH: T = base prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    T = np.array(base, dtype=float)
    for (a, alpha, d), qi in zip(rows, q, strict=True):
        ca, sa = np.cos(alpha), np.sin(alpha)
        link = np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])
        T = T @ _rot_z(qi) @ link
    return T[:3, 3]


def _fd_jacobian(arm, q, h=1e-6) -> np.ndarray:
    cols = [(arm.fk(q + h * e) - arm.fk(q - h * e)) / (2 * h) for e in np.eye(arm.m)]
    return np.column_stack(cols)


def test_puma_matches_independent_dh():
    rng = np.random.default_rng(1)
    base = _rot_z(0.7)
    base[:3, 3] = (0.3, -0.2, 0.1)
    arm = puma560(base)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        np.testing.assert_allclose(arm.fk(q), _dh_fk(PUMA560_DH, q, base), atol=1e-12)


def test_puma_home_pose_by_hand():
    # q = 0: upper arm along x (0.4318), offsets a3 = 0.0203, d3 = 0.15005 along -y,
    # forearm d4 = 0.4318 plus tool 0.3 straight up.
    arm = puma560((-0.7, 0.0, 0.0))
    np.testing.assert_allclose(arm.fk(np.zeros(6)),
                               (-0.7 + 0.4318 + 0.0203, -0.15005, 0.4318 + 0.3), atol=1e-12)


@pytest.mark.parametrize("make", [lambda: puma560((0.5, 0.2, -0.1)),
                                  lambda: serial_arm(4), lambda: serial_arm(7),
                                  lambda: serial_arm(15, base=(1.0, 0.0, 0.5))])
def test_jacobian_matches_finite_differences(make):
    arm = make()
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, arm.m)
        J = arm.jacobian(q)
        assert J.shape == (3, arm.m)
        np.testing.assert_allclose(J, _fd_jacobian(arm, q), atol=1e-7)
        p, J2 = arm.fk_jacobian(q)
        np.testing.assert_array_equal(p, arm.fk(q))
        np.testing.assert_array_equal(J2, J)


def test_base_placement_respected():
    rng = np.random.default_rng(3)
    R = pin.utils.rotate("z", 1.1) @ pin.utils.rotate("x", 0.4)
    t = np.array([0.7, -0.3, 0.2])
    moved, origin = serial_arm(6, base=pin.SE3(R, t)), serial_arm(6)
    for _ in range(10):
        q = rng.uniform(-2, 2, 6)
        np.testing.assert_allclose(moved.fk(q), R @ origin.fk(q) + t, atol=1e-12)
        np.testing.assert_allclose(moved.jacobian(q), R @ origin.jacobian(q), atol=1e-12)


def test_serial_arm_reach_same_for_every_m():
    for m in (4, 9, 30):
        arm = serial_arm(m)
        assert arm.m == m
        # Straight (q = 0) the chain lies along x with total length 0.86 m.
        np.testing.assert_allclose(arm.fk(np.zeros(m)), (0.86, 0.0, 0.0), atol=1e-12)


def test_limits():
    arm = puma560()
    np.testing.assert_allclose(np.rad2deg(arm.lower_limits), (-160, -45, -225, -110, -100, -266))
    assert np.all(serial_arm(5).upper_limits == np.deg2rad(170.0))


def test_inverse_kinematics_reaches_target_inside_limits():
    arm = puma560((-0.7, 0.0, 0.0))
    target = np.array([-0.1, 0.3, -0.3])
    q = inverse_kinematics(arm, target, face_target=True)
    assert np.linalg.norm(arm.fk(q) - target) <= 1e-9
    assert np.all(q > arm.lower_limits) and np.all(q < arm.upper_limits)
    assert np.all(q > -np.pi) and np.all(q <= np.pi)
    with pytest.raises(ValueError, match="out of reach"):
        inverse_kinematics(arm, (3.0, 0.0, 0.0))


URDF = """<?xml version="1.0"?>
<robot name="planar2">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="fixed"><parent link="l2"/><child link="tip"/>
    <origin xyz="0.4 0 0"/></joint>
</robot>
"""


def test_from_urdf(tmp_path):
    path = tmp_path / "planar2.urdf"
    path.write_text(URDF)
    arm = from_urdf(path, "tip", base=(1.0, 2.0, 0.0))
    assert arm.m == 2
    np.testing.assert_allclose(arm.lower_limits, (-2, -2.5))
    q = np.array([0.3, -0.8])
    expect = np.array([1 + 0.5 * np.cos(0.3) + 0.4 * np.cos(-0.5),
                       2 + 0.5 * np.sin(0.3) + 0.4 * np.sin(-0.5), 0.1])
    np.testing.assert_allclose(arm.fk(q), expect, atol=1e-12)
    np.testing.assert_allclose(arm.jacobian(q), _fd_jacobian(arm, q), atol=1e-7)
    with pytest.raises(ValueError, match="unknown end-effector frame"):
        from_urdf(path, "nope")
    with pytest.raises(ValueError, match="does not exist"):
        from_urdf(tmp_path / "missing.urdf", "tip")


@pytest.mark.parametrize("q", [np.zeros(5), np.zeros((6, 1)), np.full(6, np.nan),
                               [0, 0, 0, np.inf, 0, 0]])
def test_bad_q_rejected(q):
    with pytest.raises(ValueError, match="q "):
        puma560().fk(q)
    with pytest.raises(ValueError, match="q "):
        puma560().jacobian(q)


@pytest.mark.parametrize("m", [0, -3, 2.5])
def test_bad_m_rejected(m):
    with pytest.raises(ValueError, match="m must be"):
        serial_arm(m)


def test_bad_base_rejected():
    with pytest.raises(ValueError, match="base must be"):
        puma560((0.0, 1.0))


def test_joint_positions_skeleton():
    base = _rot_z(0.4)
    base[:3, 3] = (0.2, -0.1, 0.3)
    arm = puma560(base)
    q = np.array([0.3, 0.5, -1.0, 0.2, 0.7, -0.4])
    pts = arm.joint_positions(q)
    assert pts.shape == (arm.m + 2, 3)
    np.testing.assert_allclose(pts[0], base[:3, 3], atol=1e-12)
    np.testing.assert_allclose(pts[-1], arm.fk(q), atol=1e-12)
    # Joint i+1's origin is the DH chain cut after row i.
    for i in range(1, arm.m):
        np.testing.assert_allclose(pts[i + 1], _dh_fk(PUMA560_DH[:i], q[:i], base), atol=1e-12)


# ---- the example-robot-data arms -------------------------------------------------------------

NAMES = list(robot_models.ROBOTS)
JOINTS = {"panda": 7, "ur5": 6, "xarm7": 7, "baxter_left": 7, "baxter_right": 7,
          "talos_left": 7, "talos_right": 7}


def _urdf_limits(spec) -> dict[str, tuple[float, float, float]]:
    """(lower, upper, velocity) per joint, read from the URDF's XML (not through Pinocchio)."""
    root = ET.parse(robot_models.robots_dir() / spec.urdf).getroot()
    out = {}
    for joint in root.iter("joint"):
        lim = joint.find("limit")
        if lim is not None:
            out[joint.get("name")] = tuple(float(lim.get(k)) for k in ("lower", "upper",
                                                                     "velocity"))
    return out


def _q_inside(arm, rng) -> np.ndarray:
    lo = np.maximum(arm.lower_limits, -np.pi) + 0.05
    hi = np.minimum(arm.upper_limits, np.pi) - 0.05
    return rng.uniform(lo, hi)


def test_catalog_rows_match_the_urdf_files():
    rows = {row["name"]: row for row in catalog()}
    assert set(rows) == set(JOINTS) and all(rows[n]["joints"] == m for n, m in JOINTS.items())
    for name, row in rows.items():
        spec = robot_models.ROBOTS[name]
        xml = _urdf_limits(spec)
        expect = np.array([xml[j] for j in spec.joints])
        np.testing.assert_allclose(row["lower"], expect[:, 0])
        np.testing.assert_allclose(row["upper"], expect[:, 1])
        np.testing.assert_allclose(row["velocity"], expect[:, 2])
        assert row["frame"] == spec.frame


@pytest.mark.parametrize("name", NAMES)
def test_each_arm_loads_with_its_frame_and_a_nominal_pose_inside_the_limits(name):
    arm = load_robot(name)
    assert arm.m == JOINTS[name] and arm.model.nq == arm.m
    assert arm.model.frames[arm.frame_id].name == robot_models.ROBOTS[name].frame
    assert np.all(arm.nominal > arm.lower_limits) and np.all(arm.nominal < arm.upper_limits)
    # Away from singularities: the IK starts there.
    assert np.linalg.svd(arm.jacobian6(arm.nominal), compute_uv=False)[-1] > 0.05


@pytest.mark.parametrize("name", NAMES)
def test_reduced_arm_matches_the_full_urdf_with_the_other_joints_locked(name):
    spec = robot_models.ROBOTS[name]
    full = pin.buildModelFromUrdf(str(robot_models.robots_dir() / spec.urdf))
    q_full = pin.neutral(full)
    if spec.srdf:
        pin.loadReferenceConfigurations(full, str(robot_models.robots_dir() / spec.srdf), False)
        q_full = full.referenceConfigurations[spec.state].copy()
    data = full.createData()
    arm = load_robot(name)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = _q_inside(arm, rng)
        for j, qj in zip(spec.joints, q, strict=True):
            q_full[full.idx_qs[full.getJointId(j)]] = qj
        pin.framesForwardKinematics(full, data, q_full)
        expect = data.oMf[full.getFrameId(spec.frame)]
        np.testing.assert_allclose(arm.pose(q).homogeneous, expect.homogeneous, atol=1e-12)


def _fd_jacobian6(arm, q, h=1e-6) -> np.ndarray:
    """Columns from log6 of the relative motion, rotated into world axes (LOCAL_WORLD_ALIGNED)."""
    M = arm.pose(q)
    cols = []
    for e in np.eye(arm.m):
        local = (pin.log6(M.actInv(arm.pose(q + h * e))).vector
                 - pin.log6(M.actInv(arm.pose(q - h * e))).vector) / (2 * h)
        cols.append(np.concatenate([M.rotation @ local[:3], M.rotation @ local[3:]]))
    return np.column_stack(cols)


@pytest.mark.parametrize("name", NAMES)
def test_pose_jacobian_matches_finite_differences_of_the_pose(name):
    base = pin.SE3(pin.utils.rotate("z", 0.6), np.array([0.4, -0.3, 0.1]))
    arm = load_robot(name, base=base)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = _q_inside(arm, rng)
        J6 = arm.jacobian6(q)
        assert J6.shape == (6, arm.m)
        np.testing.assert_allclose(J6, _fd_jacobian6(arm, q), atol=1e-7)
        np.testing.assert_array_equal(J6[:3], arm.jacobian(q))
        np.testing.assert_array_equal(arm.task_jacobian(q, 6), J6)
        M, J = arm.pose_jacobian6(q)
        np.testing.assert_array_equal(M.homogeneous, arm.pose(q).homogeneous)
        np.testing.assert_array_equal(J, J6)
        np.testing.assert_array_equal(M.translation, arm.fk(q))


def test_a_local_frame_jacobian_fails_the_world_twist_check():
    # Near miss: Pinocchio's LOCAL Jacobian (tool axes) is not the world twist.
    arm = load_robot("panda")
    q = arm.nominal + 0.1
    local = pin.computeFrameJacobian(arm.model, arm.data, q, arm.frame_id, pin.LOCAL)
    assert np.max(np.abs(local - _fd_jacobian6(arm, q))) > 1e-2


def test_base_moves_the_pose():
    base = pin.SE3(pin.utils.rotate("y", 0.3), np.array([1.0, 0.5, -0.2]))
    moved, origin = load_robot("ur5", base), load_robot("ur5")
    q = origin.nominal
    np.testing.assert_allclose(moved.pose(q).homogeneous, (base * origin.pose(q)).homogeneous,
                               atol=1e-12)


@pytest.mark.parametrize("robot", list(robot_models.BIMANUAL))
def test_bimanual_arms_share_one_torso(robot):
    base = np.array([0.2, 0.0, 0.8])
    left, right = bimanual(robot, base=base)
    assert left.m == right.m == 7
    np.testing.assert_array_equal(left.base.translation, right.base.translation)
    # Mirror-image arms at mirror-image nominal poses: tools mirrored in the plane y = 0.
    pl, pr = left.fk(left.nominal) - base, right.fk(right.nominal) - base
    np.testing.assert_allclose(pl, pr * (1, -1, 1), atol=1e-9)
    assert pl[1] > 0.1


def test_unknown_robot_names_list_the_known_ones():
    with pytest.raises(ValueError, match="unknown robot 'kuka'; choose one of panda, ur5"):
        load_robot("kuka")
    with pytest.raises(ValueError, match="unknown bimanual robot 'panda'; choose one of baxter"):
        bimanual("panda")


def test_joint_positions_of_a_real_arm():
    arm = load_robot("panda", base=(0.1, 0.2, 0.3))
    pts = arm.joint_positions(arm.nominal)
    assert pts.shape == (9, 3)
    np.testing.assert_allclose(pts[0], (0.1, 0.2, 0.3))
    np.testing.assert_allclose(pts[-1], arm.fk(arm.nominal))
    assert np.all(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 0.5)  # no jumps: a chain


def test_pose_inverse_kinematics_reaches_a_pose():
    arm = load_robot("panda")
    start = arm.pose(arm.nominal)
    target = pin.SE3(pin.utils.rotate("x", 0.3) @ start.rotation,
                     start.translation + np.array([0.05, 0.1, -0.05]))
    q = inverse_kinematics(arm, target, tol_m=1e-10)
    assert np.linalg.norm(pin.log6(arm.pose(q).actInv(target)).vector) <= 1e-9
    assert np.all(q > arm.lower_limits) and np.all(q < arm.upper_limits)
    with pytest.raises(ValueError, match="did not reach the pose"):
        inverse_kinematics(arm, pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.0])), max_iter=50)


# ---- URDF input errors -----------------------------------------------------------------------

BRANCHED = URDF.replace("</robot>", """  <link name="finger"/>
  <joint name="jf" type="prismatic"><parent link="l2"/><child link="finger"/>
    <origin xyz="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="0.2"/></joint>
</robot>
""")


def test_from_urdf_keeps_the_chain_to_the_frame(tmp_path):
    path = tmp_path / "branched.urdf"
    path.write_text(BRANCHED)
    arm = from_urdf(path, "tip")
    assert arm.m == 2 and list(arm.model.names[1:]) == ["j1", "j2"]
    np.testing.assert_allclose(arm.velocity_limits, (1.0, 1.0))
    assert from_urdf(path, "finger").m == 3
    assert from_urdf(path, "tip", joints=["j2"]).m == 1
    with pytest.raises(ValueError, match="unknown joint.*'j9'.*j1, j2, jf"):
        from_urdf(path, "tip", joints=["j9"])


def test_urdf_errors_are_one_line(tmp_path, capfd):
    bad = tmp_path / "bad.urdf"
    bad.write_text(URDF.replace('<limit lower="-2" upper="2" effort="1" velocity="1"/>', ""))
    with pytest.raises(ValueError, match="could not parse URDF.*does not specify limits") as exc:
        from_urdf(bad, "tip")
    assert "\n" not in str(exc.value)
    assert capfd.readouterr().err == ""  # the parser's report is folded into the error
    big = from_urdf(robot_models.robots_dir() / "baxter_description/urdf/baxter.urdf",
                    "left_gripper")
    assert big.m == 7
    with pytest.raises(ValueError, match="unknown end-effector frame 'hand'; the model has") as exc:
        from_urdf(robot_models.robots_dir() / "baxter_description/urdf/baxter.urdf", "hand")
    assert "and " in str(exc.value) and len(str(exc.value)) < 400


def test_require_joints():
    arm = dh_two()
    assert require_joints(arm, 2) is arm
    with pytest.raises(ValueError, match="m = 2 joints < n = 3"):
        require_joints(arm, 3)
    with pytest.raises(ValueError, match="m = 6 joints < n = 7"):
        require_joints(load_robot("ur5"), 7)
    require_joints(load_robot("ur5"), 6)


def dh_two():
    from bench.world.robots import dh_arm
    return dh_arm([(0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], [(-3.0, 3.0)] * 2)
