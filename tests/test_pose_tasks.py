"""Real robots carrying a turning payload: pose tasks (n = 6, per-arm grasp twists) through the
scenarios, every solver, the generator's files, the closed loop and the command line."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import solvers
from bench.cli import main as cli
from bench.paper.robots import STATED, meets
from bench.paper.sampled import simulate_sampled
from bench.problems import agreement, generator, sets
from bench.run.config import GridConfig, SetSpec
from bench.scenarios import robots as robot_scenarios
from bench.scenarios.registry import make_scenario
from bench.world.models import robots_dir
from solvers.exact import exact_solve
from solvers.problem import CoopQP

REAL = ("pandas_tray", "ur5_trio", "baxter_box", "real_random")


@pytest.fixture(scope="module", params=REAL)
def real(request):
    return make_scenario(request.param)


def test_start_poses_sit_on_the_grasp_frames_inside_the_limits(real):
    assert real.n == 6 and real.joint_limits
    for arm, q, M in zip(real.arms, real.q0, real.grasp_poses(0.0), strict=True):
        assert np.linalg.norm(pin.log6(arm.pose(q).actInv(M)).vector) <= 1e-9
        assert np.all(q > arm.lower_limits) and np.all(q < arm.upper_limits)
        assert np.linalg.svd(arm.jacobian6(q), compute_uv=False)[-1] > 0.05  # full rank
    np.testing.assert_allclose(real.reference_point(real.q0), real.trajectory.position(0.0),
                               atol=1e-9)


def test_each_arms_task_is_its_grasp_frames_twist(real):
    """v_i of QP (5) = the world twist of M_o(t) G_i, by central differences of the poses."""
    t, h = 3.3, 1e-5
    qp = real.qp(real.q0, t)
    assert qp.n == 6 and qp.targets.shape == (real.k, 6) and not qp.shared_task
    before, after = real.grasp_poses(t - h), real.grasp_poses(t + h)
    for v, a, b in zip(qp.targets, before, after, strict=True):
        fd = np.concatenate([(b.translation - a.translation) / (2 * h),
                             pin.log3(b.rotation @ a.rotation.T) / (2 * h)])
        np.testing.assert_allclose(v, fd, atol=1e-8)
    for J, arm, q in zip(qp.jacobians, real.arms, real.q0, strict=True):
        np.testing.assert_array_equal(J, arm.jacobian6(q))


def test_bounds_are_remark_1_with_the_urdf_limits(real):
    q = [np.clip(qi + 0.3, a.lower_limits, a.upper_limits) for qi, a in
         zip(real.q0, real.arms, strict=True)]
    qp = real.qp(q, 0.0)
    for arm, qi, lo, hi in zip(real.arms, q, qp.lower, qp.upper, strict=True):
        want = arm.speed_bounds(qi)
        np.testing.assert_array_equal(lo, want[0])
        np.testing.assert_array_equal(hi, want[1])
        stiff = arm.speed_bounds(qi, c0=50.0)  # a near miss: another c0 gives other bounds
        assert not np.array_equal(hi, stiff[1]) or not np.array_equal(lo, stiff[0])


def test_real_random_draws_arms_by_joint_count():
    assert all(a.m == 6 for a in make_scenario("real_random", k=3, m=6).arms)
    mixed = make_scenario("real_random", k=3, m=(7, 6, 7))
    assert mixed.ms == (7, 6, 7)
    again = make_scenario("real_random", k=4, seed=5)
    assert [a.name for a in again.arms] == [a.name for a in
                                            make_scenario("real_random", k=4, seed=5).arms]
    with pytest.raises(ValueError, match=r"no arm of panda, ur5, xarm7 has m = 4 joints"):
        make_scenario("real_random", k=2, m=4)


def test_a_pose_task_needs_a_path_and_enough_joints():
    from dataclasses import replace

    tray = make_scenario("pandas_tray")
    with pytest.raises(ValueError, match="needs a pose_path"):
        replace(tray, pose_path=None)
    with pytest.raises(ValueError, match="one grasp frame per arm"):
        replace(tray, grasps=tray.grasps[:1])
    with pytest.raises(ValueError, match="n must be 3"):
        replace(tray, n=4)


def _pose_items():
    """Two feasible pose QPs and one whose eta is too tight (infeasible), with exact answers."""
    tray = make_scenario("real_random", k=3)
    out = []
    for t, eta in ((1.0, None), (7.0, None), (2.0, 0.05)):
        sc = tray if eta is None else make_scenario("real_random", k=3, eta=eta)
        out.append((sc.qp(sc.q0, t), exact_solve(sc.qp(sc.q0, t))))
    return out


ITEMS = _pose_items()


#: Measured: HiGHS's QP solver stops with model status 'Solve error' on these n = 6 QPs on
#: some machines (its own optimum misses J x = v by ~5e-5) and solves them on others (an AMD
#: EPYC VM): there it may miss, honestly (found False), never claim a wrong answer.
MAY_MISS = ("qpsolvers:highs",)


@pytest.mark.parametrize("name", [n for n in solvers.available() if n != "exact"])
def test_every_solver_solves_pose_tasks_with_per_arm_targets(name):
    solver = solvers.make(name, "high")
    (qp1, ref1), (qp2, ref2), (bad, ref_bad) = ITEMS
    assert ref1.status == ref2.status == "optimal" and ref_bad.status == "infeasible"
    for qp, ref in ((qp1, ref1), (qp2, ref2)):
        res = solver.solve(qp)
        if name in MAY_MISS and not res.found:
            assert res.status != "optimal", f"{name}: not found yet 'optimal'"
            continue
        assert res.found, f"{name}: {res.status} {res.extras.get('reason')}"
        assert np.max(np.abs(res.x - ref.x)) <= 1e-5
        assert np.max(qp.equality_residuals(res.x)) <= 1e-5
    res = solver.solve(bad)
    assert not (res.found and res.status == "optimal")


def test_a_solver_that_shares_one_target_fails_the_per_arm_check():
    """The near miss the test above must catch: every arm given arm 1's twist."""
    qp, ref = ITEMS[0]
    shared = exact_solve(CoopQP(qp.jacobians, qp.targets[0], qp.lower, qp.upper))
    assert np.max(np.abs(shared.x - ref.x)) > 1e-3


def test_pose_sets_keep_their_per_arm_targets_on_disk(tmp_path):
    ps = generator.problem_set("ur5_trio", period_s=0.05, count=3)
    assert [it.name for it in ps][0].startswith("ur5_trio-k3-m6-n6-")
    ps.save(tmp_path / "pose.npz")
    back = sets.ProblemSet.load(tmp_path / "pose.npz")
    for a, b in zip(ps, back, strict=True):
        assert b.qp.v_d.shape == (3, 6)
        np.testing.assert_array_equal(a.qp.targets, b.qp.targets)
        for ha, hb in zip(a.history, b.history, strict=True):
            np.testing.assert_array_equal(ha.v_d, hb.v_d)
    data = dict(np.load(tmp_path / "pose.npz"))
    data["prev_per_arm"] = data["prev_per_arm"][:-1]
    np.savez(tmp_path / "cut.npz", **data)
    with pytest.raises(ValueError, match="prev_per_arm"):
        sets.ProblemSet.load(tmp_path / "cut.npz")


def test_the_agreement_set_holds_pose_tasks():
    pose = [it for it in agreement.load() if it.qp.n == 6]
    scenario_parts = {it.name.split("-")[0] for it in pose} - {"envelope"}  # drawn teams beside
    assert scenario_parts == set(REAL)
    assert any(it.feasible for it in pose) and any(not it.feasible for it in pose)
    assert all(not it.qp.shared_task for it in pose)
    points = [it for it in agreement.load() if it.name.startswith("pandas_points")]
    # n = 3 on real arms; under the margin floor these two keep no active bound (the drawn
    # envelope teams carry the active-bound cases)
    assert points and all(it.feasible and it.qp.n == 3 for it in points)


def test_a_real_robot_is_in_the_default_grid():
    assert SetSpec("pandas_tray") in GridConfig().sets()


def test_closed_loop_tracks_the_pose_within_our_bounds():
    sc = make_scenario("pandas_tray")
    rec = simulate_sampled(sc, "exact", 1e-2, duration_s=1.0, substeps=1, feedback_gain=10.0)
    row = {"kind": "sampled", "position_error_m": np.max(np.abs(rec.position_error)),
           "orientation_error_rad": np.max(rec.orientation_error),
           "formation_error_m": np.max(rec.formation_error),
           "bound_violation": np.max(rec.bound_violation)}
    assert meets(row) == "yes"
    # the near miss: position tasks (n = 3) leave the hands' orientation free
    loose = simulate_sampled(make_scenario("pandas_points"), "exact", 1e-2, duration_s=1.0,
                             substeps=1, feedback_gain=10.0)
    bound = dict((q, b) for q, kind, b in STATED if kind == "sampled")["orientation_error_rad"]
    assert np.max(loose.orientation_error) > 100 * bound
    assert np.max(np.abs(loose.position_error)) < 1e-4  # positions still tracked


# --- the command line --------------------------------------------------------------------------

def _chain_urdf(path, joints: int, link_m: float) -> str:
    """A chain of `joints` revolute joints (axes z, y, z, ...) with links of link_m."""
    links = "".join(f'<link name="l{i}"/>' for i in range(joints + 1))
    js = "".join(
        f'<joint name="j{i + 1}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="0 0 {link_m}"/><axis xyz="0 {i % 2} {1 - i % 2}"/>'
        f'<limit lower="-3" upper="3" velocity="2" effort="10"/></joint>'
        for i in range(joints))
    path.write_text(f'<robot name="chain">{links}{js}</robot>')
    return str(path)


def _fails(capsys, argv, words) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err


def test_robots_lists_the_catalog_and_refuses_an_unknown_name(capsys):
    assert cli.main(["robots"]) == 0
    out = capsys.readouterr().out
    assert "| panda | Franka Emika Panda | 7 | panda_hand_tcp |" in out
    assert "bimanual: baxter = baxter_left + baxter_right" in out
    _fails(capsys, ["robots", "kuka"], "unknown robot 'kuka'; choose one of panda, ur5, xarm7")


def test_a_users_urdf_reaches_problems(capsys):
    ur5 = robots_dir() / "ur_description/urdf/ur5_robot.urdf"
    try:
        assert cli.main(["problems", "--urdf", str(ur5), "--frame", "tool0", "--count", "2"]) == 0
        assert "urdf-k2-seed0: 2 problems, k = 2, m = (6, 6)" in capsys.readouterr().out
    finally:
        from bench.scenarios import registry as scenarios

        scenarios.unregister(robot_scenarios.URDF_SCENARIO)


@pytest.mark.parametrize("case, words", [
    ("unparsable", "could not parse URDF"),
    ("no_frame", "unknown end-effector frame 'hand'"),
    ("few_joints", "has m = 4 joints < n = 6"),
    ("out_of_reach", "the task is out of reach of"),
    ("frame_alone", "--urdf PATH and --frame NAME go together"),
])
@pytest.mark.parametrize("command", ["problems", "run", "reproduce"])
def test_bad_urdf_input_is_one_line_and_exit_2(tmp_path, capsys, case, words, command):
    urdf = {"unparsable": lambda p: (p.write_text("<robot"), str(p))[1],
            "few_joints": lambda p: _chain_urdf(p, 4, 0.3),
            "out_of_reach": lambda p: _chain_urdf(p, 6, 0.02)}.get(
        case, lambda p: _chain_urdf(p, 6, 0.3))(tmp_path / "arm.urdf")
    frame = "hand" if case == "no_frame" else "l6" if case != "few_joints" else "l4"
    argv = [command, "--frame", frame] + ([] if case == "frame_alone" else ["--urdf", urdf])
    if command != "problems":
        argv += ["--out", str(tmp_path / "out")]
    _fails(capsys, argv, words)
    from bench.scenarios import registry as scenarios

    assert robot_scenarios.URDF_SCENARIO not in scenarios.names()  # nothing half-registered


# --- the task classes -----------------------------------------------------------------------
def test_a_scenario_carries_its_task_class():
    from bench.scenarios.tasks import PoseTask, PositionTask

    plain, posed = make_scenario("transport"), make_scenario("pandas_tray")
    assert isinstance(plain.motion, PositionTask) and isinstance(posed.motion, PoseTask)
    t = 0.37
    # position task: r_d(t) + o_i, and one v_d = dr_d/dt for every arm (eq. 5)
    want = plain.trajectory.position(t) + np.array(plain.grasp_offsets)
    np.testing.assert_allclose(plain.motion.targets(t), want)
    np.testing.assert_allclose(plain.task(t), plain.trajectory.velocity(t))
    # pose task: the grasp frames M_o(t) G_i, and v_i = (v_o + omega_o x R_o g_i, omega_o)
    M = posed.pose_path.pose(t)
    v_o, w = posed.pose_path.twist(t)[:3], posed.pose_path.twist(t)[3:]
    for i, g in enumerate(posed.grasps):
        np.testing.assert_allclose(posed.motion.targets(t)[i], (M * g).translation)
        r = M.rotation @ g.translation
        np.testing.assert_allclose(posed.task(t)[i], np.concatenate([v_o + np.cross(w, r), w]),
                                   atol=1e-12)
    with pytest.raises(ValueError, match="no pose path"):
        plain.grasp_poses(t)

