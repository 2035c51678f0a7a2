"""Scenarios: start poses on target, inside limits; QP (5) built from the task; the registry
that the grid, the command line and the generator read; bad input."""

from __future__ import annotations

import numpy as np
import pytest

from bench import names
from bench.cli import main as cli
from bench.run import recipes as sets
from bench.run.config import GridConfig, SetSpec
from bench.scenarios import registry as scenarios
from bench.scenarios.registry import (
    Entry,
    Scenario,
    make_scenario,
    paper_tracking,
    paper_transport,
    random_team,
)
from bench.world.robots import inverse_kinematics, puma560
from bench.world.trajectories import CirclePath
from solvers.problem import CoopQP, speed_bounds

CASES = [lambda: paper_transport(), lambda: paper_tracking(),
         lambda: random_team(3, 6, seed=0), lambda: random_team(5, [4, 7, 12, 30, 5], seed=4),
         lambda: random_team(64, 8, seed=2)]


@pytest.mark.parametrize("make", CASES)
def test_start_on_target_inside_limits(make):
    sc = make()
    assert np.max(np.linalg.norm(sc.end_effectors(sc.q0) - sc.targets(0.0), axis=1)) <= 1e-9
    np.testing.assert_allclose(sc.reference_point(sc.q0), sc.trajectory.position(0.0), atol=1e-9)
    for arm, q in zip(sc.arms, sc.q0, strict=True):
        assert q.shape == (arm.m,)
        assert np.all(q > -np.pi) and np.all(q <= np.pi)
        assert np.all(q > arm.lower_limits) and np.all(q < arm.upper_limits)
        # Away from singularities: the start Jacobian has full row rank.
        assert np.linalg.svd(arm.jacobian(q), compute_uv=False)[-1] > 0.05


def test_paper_geometry():
    tr = paper_transport()
    assert tr.k == 2 and tr.ms == (6, 6)
    np.testing.assert_allclose([a.base.translation for a in tr.arms], [(-0.7, 0, 0), (0.7, 0, 0)])
    np.testing.assert_allclose(tr.targets(0.0), [(-0.1, 0.3, -0.3), (0.1, 0.3, -0.3)], atol=1e-15)
    tk = paper_tracking()
    np.testing.assert_allclose([a.base.translation for a in tk.arms],
                               [(-0.5, 0.5, 0), (-0.5, -0.5, 0), (0.7, 0, 0)])
    assert np.allclose(tk.targets(5.0), tk.trajectory.position(5.0))
    assert tr.eps == 1e-3 and np.all(tr.eta_plus[0] == 1.0) and np.all(tr.eta_minus[1] == -1.0)


def test_heterogeneous_team():
    sc = random_team(3, [4, 9, 17], seed=7)
    assert sc.ms == (4, 9, 17)
    qp = sc.qp(sc.q0, 1.0)
    assert qp.ms == (4, 9, 17)
    # Offsets sum to zero, so the reference point is the mean of the end-effectors.
    np.testing.assert_allclose(np.sum(sc.grasp_offsets, axis=0), 0.0, atol=1e-15)


def test_random_team_deterministic_and_seeded():
    a, b, c = random_team(4, 6, seed=3), random_team(4, 6, seed=3), random_team(4, 6, seed=4)
    np.testing.assert_array_equal(np.concatenate(a.q0), np.concatenate(b.q0))
    assert not np.allclose(a.arms[0].base.translation, c.arms[0].base.translation)


@pytest.mark.parametrize("make", CASES[:3])
def test_qp_is_the_task(make):
    sc = make()
    t = 3.7
    qp = sc.qp(sc.q0, t)
    assert isinstance(qp, CoopQP) and qp.k == sc.k and qp.n == 3
    np.testing.assert_array_equal(qp.v_d, sc.trajectory.velocity(t))
    for J, arm, q in zip(qp.jacobians, sc.arms, sc.q0, strict=True):
        np.testing.assert_array_equal(J, arm.jacobian(q))
    np.testing.assert_array_equal(qp.lb, -1.0)
    np.testing.assert_array_equal(qp.ub, 1.0)
    v = np.array([0.01, -0.02, 0.03])
    np.testing.assert_array_equal(sc.qp(sc.q0, t, v_d=v).v_d, v)


def test_speed_scale_and_eta():
    sc = paper_transport(speed_scale=4.0, eta=0.3)
    np.testing.assert_allclose(np.linalg.norm(sc.qp(sc.q0, 1.0).v_d), 0.2)
    np.testing.assert_array_equal(sc.qp(sc.q0, 1.0).ub, 0.3)


def test_joint_limits_tighten_bounds():
    sc = paper_transport(joint_limits=True, c0=2.0)
    arm = sc.arms[0]
    q = np.array(sc.q0[0])
    q[4] = arm.lower_limits[4] + 0.1  # 0.1 rad above joint 5's lower limit
    lower, upper = sc.bounds((q, sc.q0[1]))
    assert lower[0][4] == pytest.approx(-0.2)  # c0 (theta_min - theta) = -0.2 > -eta
    assert upper[0][4] == 1.0
    qp = sc.qp((q, sc.q0[1]), 0.0)
    for i, (arm, qi) in enumerate(zip(sc.arms, (q, sc.q0[1]), strict=True)):
        np.testing.assert_allclose(qp.lower[i], np.maximum(-1.0, 2.0 * (arm.lower_limits - qi)))
        np.testing.assert_allclose(qp.upper[i], np.minimum(1.0, 2.0 * (arm.upper_limits - qi)))
    assert np.all(paper_transport().bounds(sc.q0)[0][0] == -1.0)  # off by default


def test_make_scenario_dispatch_and_errors():
    shipped = tuple(n for n in scenarios.names() if n != "urdf")  # urdf: on a --urdf's first use
    assert shipped == ("transport", "tracking", "random", "singular", "pandas_tray",
                       "ur5_trio", "baxter_box", "real_random", "pandas_points")
    assert scenarios.names(paper=True) == ("transport", "tracking")
    assert scenarios.names(hard=True) == ("singular",)
    assert make_scenario("transport").k == 2
    assert make_scenario("tracking", k=3, m=6).k == 3
    assert make_scenario("random", k=5, m=4, seed=1).ms == (4,) * 5
    with pytest.raises(ValueError, match="choose one of transport, tracking, random, singular, "
                       "pandas_tray"):
        make_scenario("orbit")
    with pytest.raises(ValueError, match="k = 2"):
        make_scenario("transport", k=3)
    with pytest.raises(ValueError, match="m = 6"):
        make_scenario("tracking", m=7)


@pytest.mark.parametrize("kw", [dict(k=0), dict(k=2.5), dict(k=3, m=3), dict(k=3, m=[4, 5]),
                                dict(k=2, m=6, eta=-1.0), dict(k=2, speed_scale=0.0)])
def test_random_team_bad_input(kw):
    with pytest.raises(ValueError):
        random_team(**kw)


def test_bad_configurations():
    sc = paper_transport()
    with pytest.raises(ValueError, match="k = 2"):
        sc.qp(sc.q0[:1], 0.0)
    with pytest.raises(ValueError, match="shape"):
        sc.qp((np.zeros(5), sc.q0[1]), 0.0)
    with pytest.raises(ValueError, match="NaN"):
        sc.end_effectors((np.full(6, np.nan), sc.q0[1]))
    with pytest.raises(ValueError, match="eps"):
        paper_tracking(eps=0.0)


def solo_arm(speed_scale: float = 1.0, eta: float = 1.0) -> Scenario:
    """One Puma 560 whose end-effector runs a 0.1 m circle: a scenario made for this test."""
    arm = puma560(scenarios.facing_base((-0.5, 0.0, 0.0)), name="puma560-solo")
    path = CirclePath(0.1, 0.02, speed_scale)
    q0 = (inverse_kinematics(arm, path.position(0.0), face_target=True),)
    lo, hi = speed_bounds(arm.m, eta)
    return Scenario("solo", (arm,), q0, (np.zeros(3),), path, (lo,), (hi,))


@pytest.fixture
def solo():
    yield scenarios.register(Entry("solo", solo_arm, 1, 6, bounds="paper", period_s=0.02,
                                   about="one arm on a small circle"))
    scenarios.unregister("solo")


def _choices(command: str) -> list[str]:
    sub = cli.build_parser()._subparsers._group_actions[0].choices[command]
    return list(sub._option_string_actions["--scenario"].choices)


def test_a_registered_scenario_reaches_the_cli_the_grid_and_the_generator(solo, capsys,
                                                                          tmp_path):
    assert scenarios.names()[-1] == "solo" and "solo" not in scenarios.names(hard=True)
    assert "solo" in _choices("problems") and "solo" in _choices("export")
    assert SetSpec("solo") in GridConfig().sets()  # the default grid
    recipe = sets.recipe(SetSpec("solo"), GridConfig())
    assert recipe.bounds == "paper" and recipe.period_s == 0.02  # the entry's data
    pset = sets.build_set(SetSpec("solo"), GridConfig(count=3, cache=False))
    # the grid's sets: every item with its speed budget (bench.problems.budget), named by it
    from bench.problems.budget import BUDGET

    assert [it.name.rsplit("-", 1)[0] for it in pset] == [f"solo-k1-m6-b{BUDGET:g}"] * 3
    assert all(it.feasible for it in pset) and len(pset[2].history) == 2
    with pytest.raises(ValueError, match="the solo task has k = 1 arms"):
        make_scenario("solo", k=2)
    assert cli.main(["problems", "--scenario", "solo", "--count", "2", "--eta", "0.5",
                     "--save", str(tmp_path / "solo.npz")]) == 0
    assert "solo: 2 problems, k = 1, m = (6,), eta = 0.5 rad/s" in capsys.readouterr().out


def test_an_unregistered_scenario_is_gone(solo):
    scenarios.unregister("solo")
    assert "solo" not in scenarios.names() and "solo" not in _choices("problems")
    assert SetSpec("solo") not in GridConfig().sets()
    with pytest.raises(ValueError, match="unknown scenario 'solo'; choose one of transport"):
        GridConfig(scenarios=("solo",))


@pytest.mark.parametrize("change, words", [
    (dict(name="so-lo"), "without '-'"),
    (dict(bounds="tight"), "bounds must be one of benchmark, paper"),
    (dict(period_s=0.0), "period_s must be a positive time"),
    (dict(span_s=np.nan), "span_s must be a positive time"),
])
def test_registry_entries_reject_bad_data(change, words):
    with pytest.raises(ValueError, match=words):
        Entry(**{**dict(name="x", build=solo_arm, k=1, m=6), **change})


def test_a_name_is_registered_once(solo):
    with pytest.raises(ValueError, match="already registered"):
        scenarios.register(Entry("solo", solo_arm, 1, 6))


def test_one_m_label_and_its_parser():
    assert names.m_label(6) == "6" and names.m_label((6, 6)) == "6"
    assert names.m_label((4, 6, 7)) == "4_6_7"
    for text, m in (("6", 6), ("4_6_7", (4, 6, 7)), ("4-6-7", (4, 6, 7))):
        assert names.parse_m(text) == m
        assert names.parse_m(names.m_label(m)) == m
    for bad in ("x", "4__6", "0", "4_-1"):
        with pytest.raises(ValueError, match="joints per arm"):
            names.parse_m(bad)
