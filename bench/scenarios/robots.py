"""Real robots (example-robot-data, or a user's URDF) carrying a rigid payload: pose tasks.

A payload moves along a `bench.world.poses.PosePath` (a path plus a constant-rate turn); arm i holds
it at the grasp frame G_i (payload frame), so its task is that frame's twist (n = 6) or point
velocity (n = 3), eq. (5) per arm with v_i in place of v_d. The speed bounds are Remark 1's:
the URDF's velocity limits as eta (optionally capped by a uniform eta, as the benchmark sets
tighten it) with the URDF's joint-angle limits, c0 = 1. Each grasp keeps the orientation the
tool has at the arm's nominal pose, so the start poses are found by pose IK from there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from bench.names import m_label
from bench.scenarios.registry import (
    BENCHMARK_PERIOD_S,
    TEAM_CHECKS,
    Entry,
    Scenario,
    facing_base,
    register,
)
from bench.world.models import BIMANUAL, ROBOTS
from bench.world.poses import PosePath, grasp_offsets, grasp_poses
from bench.world.robots import Arm, inverse_kinematics, require_joints
from bench.world.trajectories import CirclePath, rot_y
from bench.world.urdf import from_urdf, load_robot

#: Arms real_random draws from.
RANDOM_POOL = ("panda", "ur5", "xarm7")
#: Samples of one lap at which every arm must reach its grasp pose (the reach check).
REACH_SAMPLES = 12
#: A user's URDF arm (`--urdf PATH --frame NAME`): registered as this scenario.
URDF_SCENARIO = "urdf"


@dataclass(frozen=True)
class Team:
    """A team's geometry, hashable so its start poses are found once.

    robots: a catalog name per arm, or ("urdf", path, frame); bases: each base as a flat
    4x4 placement; circle: (diameter_m, speed_mps, centre, flat rotation) of the payload's
    path; axis, rate_rps: its turn; points: grasp positions in the payload frame.
    """

    robots: tuple
    bases: tuple[tuple[float, ...], ...]
    circle: tuple
    axis: tuple[float, float, float]
    rate_rps: float
    points: tuple[tuple[float, float, float], ...]
    n: int = 6

    def arms(self) -> tuple[Arm, ...]:
        out = []
        for i, (robot, base) in enumerate(zip(self.robots, self.bases, strict=True)):
            placement = pin.SE3(np.array(base).reshape(4, 4))
            if isinstance(robot, tuple):
                arm = from_urdf(robot[1], robot[2], base=placement,
                                name=f"{Path(robot[1]).stem}-{i + 1}")
            else:
                arm = load_robot(robot, placement)
                arm.name = f"{robot}-{i + 1}"
            out.append(require_joints(arm, self.n))
        return tuple(out)

    def path(self, speed_scale: float = 1.0) -> PosePath:
        diameter, speed, centre, rotation = self.circle
        circle = CirclePath(diameter, speed, speed_scale, centre=centre,
                            rotation=np.array(rotation).reshape(3, 3))
        return PosePath(circle, axis=self.axis, rate_rps=self.rate_rps * speed_scale)


def _flat(M: pin.SE3) -> tuple[float, ...]:
    return tuple(float(v) for v in M.homogeneous.ravel())


def _circle(diameter: float, speed: float, centre, rotation=None) -> tuple:
    R = rot_y(np.pi / 6) if rotation is None else np.asarray(rotation, dtype=float)
    return (diameter, speed, tuple(map(float, centre)), tuple(map(float, R.ravel())))


def _grasp_frames(arms, path: PosePath, points) -> tuple[pin.SE3, ...]:
    """G_i: grasp point g_i, and the tool's orientation at the arm's nominal pose, both held
    in the payload frame at t = 0."""
    R0 = path.pose(0.0).rotation
    return tuple(pin.SE3(R0.T @ arm.pose(arm.nominal).rotation, np.asarray(p, dtype=float))
                 for arm, p in zip(arms, points, strict=True))


#: Extra IK starts for a team's first pose when the arm's nominal one fails (a URDF's zero
#: pose may lie outside its joint limits, as the Panda's does): the middle of the limits,
#: then seeded draws within them.
START_TRIES = 8


def _starts(arm: Arm, q_start) -> list:
    """The IK starts to try: `q_start` alone when given (tracking from the last pose), else
    the nominal pose (None), the middle of the joint limits and START_TRIES - 2 draws."""
    if q_start is not None:
        return [q_start]
    lo, hi = np.asarray(arm.lower_limits, float), np.asarray(arm.upper_limits, float)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    rng = np.random.default_rng(0)
    return [None, (lo + hi) / 2] + [rng.uniform(lo, hi) for _ in range(START_TRIES - 2)]


def _reach(arm: Arm, target: pin.SE3, n: int, q_start, when: float) -> np.ndarray:
    goal = target if n == 6 else target.translation
    for start in _starts(arm, q_start):
        try:
            return inverse_kinematics(arm, goal, q_start=start, tol_m=1e-11)
        except ValueError:
            continue
    raise ValueError(f"the task is out of reach of {arm.name} at t = {when:.2f} s "
                     f"(grasp at {np.round(target.translation, 3).tolist()} m, from "
                     f"{len(_starts(arm, q_start))} IK starts); move the bases or the path "
                     "(--urdf arms stand 0.6 m from the centre of a 0.2 m circle at z = 0.4 m; "
                     "an arm that cannot reach it needs a scenario of its own, as in "
                     "bench/scenarios/robots.py).")


@lru_cache(maxsize=64)
def _start(team: Team) -> tuple[tuple[np.ndarray, ...], tuple[pin.SE3, ...]]:
    """Start configurations on the grasp poses at t = 0, after checking that every arm
    reaches its grasp pose at REACH_SAMPLES instants of the lap (each IK from the last)."""
    arms, path = team.arms(), team.path()
    grasps = _grasp_frames(arms, path, team.points)
    q0 = [_reach(a, M, team.n, None, 0.0)
          for a, M in zip(arms, grasp_poses(path.pose(0.0), list(grasps)), strict=True)]
    q = list(q0)
    for t in np.linspace(0.0, path.path.duration_s, REACH_SAMPLES + 1)[1:]:
        targets = grasp_poses(path.pose(t), list(grasps))
        q = [_reach(a, M, team.n, qi, t) for a, M, qi in zip(arms, targets, q, strict=True)]
    for qi in q0:
        qi.setflags(write=False)
    return tuple(q0), grasps


def _eta(arms, eta: float | None) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Remark 1's eta per arm: the URDF's velocity limits, capped by a uniform eta if given."""
    hi = []
    for arm in arms:
        v = np.array(arm.velocity_limits, dtype=float)
        if eta is not None:
            if not (np.isfinite(eta) and eta > 0):
                raise ValueError(f"eta must be a positive finite speed in rad/s, got {eta}.")
            v = np.minimum(v, float(eta))
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValueError(f"arm {arm.name} has no finite joint-speed limits in its URDF "
                             f"({v.tolist()}); Remark 1 needs them.")
        hi.append(v)
    return tuple(-v for v in hi), tuple(hi)


def pose_team(name: str, team: Team, eta: float | None = None, speed_scale: float = 1.0,
              eps: float = 1e-3, c0: float = 1.0) -> Scenario:
    """The Scenario of a Team: pose task (n = team.n), Remark 1 bounds from the URDF."""
    q0, grasps = _start(team)
    arms, path = team.arms(), team.path(speed_scale)
    lo, hi = _eta(arms, eta)
    offsets = grasp_offsets(path.pose(0.0), team.points)
    return Scenario(name, arms, q0, tuple(offsets), path.path, lo, hi, eps=eps,
                    joint_limits=True, c0=c0, n=team.n, pose_path=path, grasps=grasps)


def _ring(angles, radius: float, height: float = 0.0) -> tuple[tuple[float, ...], ...]:
    return tuple(_flat(facing_base((radius * np.cos(a), radius * np.sin(a), height)))
                 for a in angles)


def pandas_tray(eta: float | None = None, speed_scale: float = 1.0, eps: float = 1e-3,
                n: int = 6) -> Scenario:
    """Two Pandas at (-+0.65, 0, 0), facing each other, carry a tray by grasps 0.15 m either
    side of its centre round a level 0.2 m circle at z = 0.45 m (0.04 m/s), the tray turning
    at 0.05 rad/s about the vertical."""
    team = Team(("panda", "panda"), _ring((np.pi, 0.0), 0.65),
                _circle(0.2, 0.04, (0.0, 0.0, 0.45), rot_y(np.pi / 2)), (0.0, 0.0, 1.0), 0.05,
                ((-0.15, 0.0, 0.0), (0.15, 0.0, 0.0)), n)
    return pose_team("pandas_tray", team, eta, speed_scale, eps)


def ur5_trio(eta: float | None = None, speed_scale: float = 1.0, eps: float = 1e-3,
             n: int = 6) -> Scenario:
    """Three UR5s at 0.6 m from the centre (90, 210, 330 deg) carry a plate by grasps 0.12 m
    towards them round a 0.2 m circle tilted pi/3 (0.04 m/s, centre z = 0.35 m), the plate
    turning at 0.04 rad/s about (0, 0.3, 1)."""
    a = np.deg2rad((90.0, 210.0, 330.0))
    team = Team(("ur5",) * 3, _ring(a, 0.6),
                _circle(0.2, 0.04, (0.0, 0.0, 0.35), rot_y(np.pi / 3)), (0.0, 0.3, 1.0), 0.04,
                tuple((0.12 * np.cos(x), 0.12 * np.sin(x), 0.0) for x in a), n)
    return pose_team("ur5_trio", team, eta, speed_scale, eps)


def baxter_box(eta: float | None = None, speed_scale: float = 1.0, eps: float = 1e-3,
               n: int = 6) -> Scenario:
    """Baxter's two arms (one torso) carry a box by grasps at (0, +-0.2, 0) round a 0.15 m
    circle tilted pi/6 in front of it (centre (0.75, 0, 0.15), 0.03 m/s), the box turning at
    0.03 rad/s about the vertical."""
    left, right = BIMANUAL["baxter"]
    team = Team((left, right), (_flat(pin.SE3.Identity()),) * 2,
                _circle(0.15, 0.03, (0.75, 0.0, 0.15)), (0.0, 0.0, 1.0), 0.03,
                ((0.0, 0.2, 0.0), (0.0, -0.2, 0.0)), n)
    return pose_team("baxter_box", team, eta, speed_scale, eps)


def _centred(radius: float, angles) -> tuple[tuple[float, float, float], ...]:
    """Grasp points `radius` from the payload's centre towards each base."""
    pts = radius * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(len(angles))])
    return tuple(map(tuple, pts))


def _pool(m, k: int) -> list[tuple[str, ...]]:
    """Per arm, the arms of RANDOM_POOL it may be: all (m None), or those with m_i joints."""
    if m is None:
        return [RANDOM_POOL] * k
    ms = (m,) * k if isinstance(m, int | np.integer) else tuple(m)
    if len(ms) != k:
        raise ValueError(f"m lists {len(ms)} joint counts for k = {k} arms; give one or k.")
    out = []
    for mi in ms:
        fits = tuple(r for r in RANDOM_POOL if len(ROBOTS[r].joints) == mi)
        if not fits:
            counts = sorted({len(ROBOTS[r].joints) for r in RANDOM_POOL})
            raise ValueError(f"no arm of {', '.join(RANDOM_POOL)} has m = {mi} joints; "
                             f"choose m from {counts} or leave m out for a mixed team.")
        out.append(fits)
    return out


def real_random(k: int, m: int | tuple[int, ...] | None = None, seed: int = 0,
                eta: float | None = None, speed_scale: float = 1.0, eps: float = 1e-3,
                n: int = 6) -> Scenario:
    """k arms drawn (seeded) from Panda, UR5 and xArm7 (m: only those with m joints, or m[i]
    for arm i; None: any), bases at 0.6 m round the centre at angles 2 pi i / k +- 0.3 rad,
    facing it; grasps 0.15 m from the tray's centre towards each base; the tray runs a level
    0.2 m circle at z = 0.4 m (0.04 m/s), turning at 0.03 rad/s about the vertical."""
    if not isinstance(k, int | np.integer) or k < 1:
        raise ValueError(f"k must be an integer >= 1 (number of arms), got {k!r}.")
    k = int(k)
    rng = np.random.default_rng(seed)
    robots = tuple(str(rng.choice(choices)) for choices in _pool(m, k))
    angles = 2 * np.pi * np.arange(k) / k + rng.uniform(-0.3, 0.3, k)
    team = Team(robots, _ring(angles, 0.6),
                _circle(0.2, 0.04, (0.0, 0.0, 0.4), rot_y(np.pi / 2)), (0.0, 0.0, 1.0), 0.03,
                _centred(0.15, angles), n)
    return pose_team(f"real_random-k{k}-seed{seed}", team, eta, speed_scale, eps)


def urdf_team(k: int, m=None, seed: int = 0, urdf: str = "", frame: str = "",
              eta: float | None = None, speed_scale: float = 1.0, eps: float = 1e-3,
              n: int = 6) -> Scenario:
    """k copies of a user's URDF arm placed as real_random places its arms (m must be the
    arm's joint count or None)."""
    arm = from_urdf(urdf, frame)
    if m is not None and m_label(m) != str(arm.m):
        raise ValueError(f"the URDF arm has m = {arm.m} joints, got m = {m_label(m)}.")
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * np.arange(k) / k + rng.uniform(-0.3, 0.3, k)
    team = Team((("urdf", str(urdf), frame),) * k, _ring(angles, 0.6),
                _circle(0.2, 0.04, (0.0, 0.0, 0.4), rot_y(np.pi / 2)), (0.0, 0.0, 1.0), 0.03,
                _centred(0.15, angles), n)
    return pose_team(f"{URDF_SCENARIO}-k{k}-seed{seed}", team, eta, speed_scale, eps)


def register_urdf(path: str, frame: str, k: int = 2) -> Entry:
    """Register (or replace) the `urdf` scenario: k copies of the URDF arm at `path` with
    end-effector `frame`; the URDF, the frame and n <= m are checked here, in one line."""
    from functools import partial

    from bench.scenarios import registry as scenarios

    arm = require_joints(from_urdf(path, frame), 6)
    scenarios.unregister(URDF_SCENARIO)
    build = partial(urdf_team, urdf=str(path), frame=frame)
    return register(Entry(URDF_SCENARIO, build, k, arm.m, in_grid=False, **_REAL,
                          about=f"k copies of {path} ({frame}) carrying a turning tray"))


#: Items of the real robots' sets spread over this much of the lap (15.7 s for every one).
LAP_SPAN_S = 15.0
#: URDF bounds: at these speeds Remark 1 rarely binds, and with n = 6 on 6 or 7 joints a
#: uniformly tightened eta makes the task infeasible before it makes a bound active.
_REAL = dict(bounds="paper", period_s=BENCHMARK_PERIOD_S, span_s=LAP_SPAN_S)

register(Entry("pandas_tray", pandas_tray, 2, 7, **_REAL,
               about="two Franka Pandas carry a turning tray round a circle (pose task, n = 6)"))
register(Entry("ur5_trio", ur5_trio, 3, 6, in_grid=False, **_REAL,
               about="three UR5s carry a turning plate round a tilted circle (pose task)"))
register(Entry("baxter_box", baxter_box, 2, 7, in_grid=False, **_REAL,
               about="Baxter's two arms carry a turning box (pose task, one torso)"))
register(Entry("real_random", real_random, 4, None, in_grid=False,  # type: ignore[arg-type]
               ks=(1, 2, 4, 8), **_REAL,
               about="k arms drawn from Panda, UR5, xArm7 carry a turning tray (pose task)"))
TEAM_CHECKS["real_random"] = lambda k, m: _pool(m, k)  # the pool decides which m exist


def pandas_points(eta: float | None = None, speed_scale: float = 1.0,
                  eps: float = 1e-3) -> Scenario:
    """`pandas_tray` with position tasks (n = 3): each grasp point's velocity v_o + omega_o x
    r_i, the hands' orientation left free (four redundant joints per arm)."""
    return replace(pandas_tray(eta, speed_scale, eps, n=3), name="pandas_points")


register(Entry("pandas_points", pandas_points, 2, 7, in_grid=False, **_REAL,
               about="pandas_tray with point grasps (n = 3, per-arm targets of a turning tray)"))
