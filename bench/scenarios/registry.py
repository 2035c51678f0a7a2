"""The one registry of scenarios, and the builders of the paper's, random and singular teams.

A `Scenario` (bench.scenarios.scenario) knows the arms, their start configurations (every
end-effector on its target r_d(0) + offset_i, by `bench.world.robots.inverse_kinematics`), the
grasp offsets, the path r_d(t) with v_d(t) and the joint-speed bounds; `qp(q, t)` is QP (5) at
configurations q and time t. `REGISTRY` holds each scenario's builder and the data every
command reads (`Entry`): a new scenario is one builder and one `register(Entry(...))`.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from bench.names import m_label
from bench.scenarios.scenario import Scenario, Trajectory, facing_base, read_only
from bench.world.robots import Arm, inverse_kinematics, puma560, serial_arm
from bench.world.trajectories import CirclePath, SquarePath
from solvers.problem import speed_bounds

#: Paper Section 5.1: bases and handle offsets (payload centre to handle).
TRANSPORT_BASES = ((-0.7, 0.0, 0.0), (0.7, 0.0, 0.0))
TRANSPORT_OFFSETS = ((-0.1, 0.0, 0.0), (0.1, 0.0, 0.0))
#: Paper Section 5.2: bases; all end-effectors track the same point (zero offsets).
TRACKING_BASES = ((-0.5, 0.5, 0.0), (-0.5, -0.5, 0.0), (0.7, 0.0, 0.0))


def _start_configurations(arms: Sequence[Arm], targets: np.ndarray) -> tuple[np.ndarray, ...]:
    # 1e-11 m: a margin under the 1e-9 m the start poses promise.
    return tuple(read_only(inverse_kinematics(arm, p, face_target=True, tol_m=1e-11))
                 for arm, p in zip(arms, targets, strict=True))


def _eta(arms: Sequence[Arm], eta: float) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    pairs = [speed_bounds(arm.m, eta) for arm in arms]
    return tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)


def _paper_scenario(name: str, bases, offsets, trajectory: Trajectory, eta: float, eps: float,
                    **kw) -> Scenario:
    arms = tuple(puma560(facing_base(b), name=f"puma560-{i + 1}") for i, b in enumerate(bases))
    q0 = _paper_q0(name, tuple(map(tuple, bases)), tuple(map(tuple, offsets)),
                   tuple(trajectory.position(0.0)))
    lo, hi = _eta(arms, eta)
    return Scenario(name, arms, q0, tuple(np.array(o, float) for o in offsets), trajectory,
                    lo, hi, eps=eps, **kw)


@lru_cache(maxsize=16)
def _paper_q0(name, bases, offsets, start) -> tuple[np.ndarray, ...]:
    """IK of a paper scenario, cached: it depends only on the geometry, not on speed or eta."""
    arms = [puma560(facing_base(b)) for b in bases]
    return _start_configurations(arms, np.asarray(start) + np.asarray(offsets))


def paper_transport(speed_scale: float = 1.0, eta: float = 1.0, eps: float = 1e-3,
                    joint_limits: bool = False, c0: float = 1.0) -> Scenario:
    """Section 5.1: two Puma 560 at (-0.7, 0, 0) and (0.7, 0, 0) carry a payload by handles
    0.1 m either side of its centre (the reference point) around the square (SquarePath);
    the centre starts at the square's first corner (0, 0.3, -0.3)."""
    return _paper_scenario("transport", TRANSPORT_BASES, TRANSPORT_OFFSETS,
                           SquarePath(speed_scale=speed_scale), eta, eps,
                           joint_limits=joint_limits, c0=c0)


def paper_tracking(speed_scale: float = 1.0, eta: float = 1.0, eps: float = 1e-3,
                   joint_limits: bool = False, c0: float = 1.0) -> Scenario:
    """Section 5.2: three Puma 560 at (-0.5, 0.5, 0), (-0.5, -0.5, 0), (0.7, 0, 0), all
    end-effectors on the tilted circle (CirclePath), starting at its start point."""
    return _paper_scenario("tracking", TRACKING_BASES, ((0.0, 0.0, 0.0),) * 3,
                           CirclePath(speed_scale=speed_scale), eta, eps,
                           joint_limits=joint_limits, c0=c0)


def _joint_counts(k: int, m) -> tuple[int, ...]:
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an integer >= 1 (number of arms), got {k!r}.")
    ms = (m,) * int(k) if isinstance(m, (int, np.integer)) else tuple(m)
    if len(ms) != k:
        raise ValueError(f"m lists {len(ms)} joint counts for k = {k} arms; give one or k.")
    for mi in ms:
        if not isinstance(mi, (int, np.integer)) or not 4 <= mi <= 64:
            raise ValueError(f"each m must be an integer from 4 to 64 (redundant in 3-D), "
                             f"got {mi!r}.")
    return tuple(int(mi) for mi in ms)


#: Random teams: base ring radius, handle distance, path diameter and speed (m, m, m, m/s).
RANDOM_BASE_RADIUS, RANDOM_HANDLE, RANDOM_DIAMETER, RANDOM_SPEED = 0.45, 0.1, 0.3, 0.04


@lru_cache(maxsize=64)
def _random_geometry(k: int, ms: tuple[int, ...], seed: int):
    """Bases, offsets, path rotation and start configurations of a random team (cached)."""
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * (np.arange(k) + rng.uniform(-0.25, 0.25, k)) / k
    radii = RANDOM_BASE_RADIUS + rng.uniform(-0.05, 0.05, k)
    heights = rng.uniform(-0.1, 0.1, k)
    bases = np.column_stack([radii * np.cos(angles), radii * np.sin(angles), heights])
    toward = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(k)])
    offsets = RANDOM_HANDLE * toward + rng.uniform(-0.02, 0.02, (k, 3))
    offsets -= offsets.mean(axis=0)  # reference point = mean of the end-effectors
    rotation = Rotation.random(random_state=rng).as_matrix()
    path = CirclePath(RANDOM_DIAMETER, RANDOM_SPEED, rotation=rotation)
    arms = [serial_arm(mi, base=facing_base(b)) for mi, b in zip(ms, bases, strict=True)]
    _check_reach(arms, path, offsets)
    q0 = _start_configurations(arms, path.position(0.0) + offsets)
    return bases, offsets, rotation, q0


def _check_reach(arms: Sequence[Arm], path: CirclePath, offsets: np.ndarray) -> None:
    """Every target along the path lies 0.1 m to 80% of the reach (0.86 m) from the base."""
    pts = np.array([path.position(t) for t in np.linspace(0, path.duration_s, 32)])
    for arm, o in zip(arms, offsets, strict=True):
        dist = np.linalg.norm(pts + o - arm.base.translation, axis=1)
        if dist.max() > 0.8 * 0.86 or dist.min() < 0.1:
            raise ValueError(f"{arm.name}'s targets lie {dist.min():.2f}-{dist.max():.2f} m "
                             "from its base, outside 0.10-0.69 m; choose another seed.")


def random_team(k: int, m: int | Sequence[int] = 6, seed: int = 0, speed_scale: float = 1.0,
                eta: float = 1.0, eps: float = 1e-3, joint_limits: bool = False,
                c0: float = 1.0) -> Scenario:
    """k serial arms (bench.world.robots.serial_arm, m joints each, or m[i] for arm i) around a
    shared workspace, for sweeps over k and m.

    Bases lie on a ring of radius 0.45 +- 0.05 m around the payload centre (origin), evenly
    spread in angle with a seeded jitter, at heights +-0.1 m, each facing the centre. Arm i
    grasps 0.1 m from the centre towards its base (+- 0.02 m jitter; offsets shifted to sum to
    zero). The reference point runs a circle of diameter 0.3 m about the centre in a seeded
    random plane at 0.04 m/s (times speed_scale), like the paper's 5.2.
    """
    ms = _joint_counts(k, m)
    bases, offsets, rotation, q0 = _random_geometry(int(k), ms, int(seed))
    arms = tuple(serial_arm(mi, base=facing_base(b), name=f"serial{mi}-{i + 1}")
                 for i, (mi, b) in enumerate(zip(ms, bases, strict=True)))
    path = CirclePath(RANDOM_DIAMETER, RANDOM_SPEED, speed_scale, rotation=rotation)
    lo, hi = _eta(arms, eta)
    return Scenario(f"random-k{k}-seed{seed}", arms, q0, tuple(offsets), path, lo, hi,
                    eps=eps, joint_limits=joint_limits, c0=c0)


#: The singular team: two Puma 560 facing each other, one stretched straight up, one stretched
#: out horizontally: both position Jacobians nearly lose rank (sigma_3 ~ 9e-3).
SINGULAR_BASES = ((-0.5, 0.0, 0.0), (0.5, 0.0, 0.0))
SINGULAR_Q = ((0.0, np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0), (0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0))
#: 0.25 x 0.04 m/s: at this speed the exact reference certifies every item of a lap; at 0.5 the
#: first QP needs 0.99 rad/s of the 1 rad/s allowed and the following ones are infeasible.
SINGULAR_SPEED_SCALE = 0.25
#: The part of the singular task the exact reference certifies (it fails from t = 0.22 s on);
#: sigma_3(J_i) stays between 4e-3 and 1.1e-2 there.
SINGULAR_SPAN_S = 0.2


def singular_team(speed_scale: float = SINGULAR_SPEED_SCALE, eta: float = 1.0, eps: float = 1e-3,
                  joint_limits: bool = False, c0: float = 1.0) -> Scenario:
    """A hard case, not a paper task: two Puma 560 starting at near-singular poses, where J_i
    (eq. 2) nearly loses rank and QP (5) needs large joint speeds.

    Arm 1 stands at (-0.5, 0, 0) stretched straight up, q = (0, pi/2, -pi/2, 0, 0, 0); arm 2 at
    (0.5, 0, 0) stretched out horizontally, q = (0, 0, -pi/2, 0, 0, 0); both face the origin.
    sigma_3(J_i) is about 9e-3 for both (the d3 offset keeps them off exact rank 2). The grasp
    offsets are where the end-effectors are; the reference point runs a 0.3 m circle in the
    plane x = const at 0.04 m/s times speed_scale, starting along +y and turning down.
    """
    arms = tuple(puma560(facing_base(b), name=f"puma560-stretched-{i + 1}")
                 for i, b in enumerate(SINGULAR_BASES))
    q0 = tuple(read_only(q) for q in SINGULAR_Q)
    ee = np.array([arm.fk(q) for arm, q in zip(arms, q0, strict=True)])
    start = ee.mean(axis=0)
    path = CirclePath(RANDOM_DIAMETER, RANDOM_SPEED, speed_scale, rotation=np.eye(3),
                      centre=tuple(start - np.array([0.0, 0.0, RANDOM_DIAMETER / 2])))
    lo, hi = _eta(arms, eta)
    return Scenario("singular", arms, q0, tuple(ee - start), path, lo, hi, eps=eps,
                    joint_limits=joint_limits, c0=c0)


# --- the registry -----------------------------------------------------------------------------
#: Sample period of the benchmark sets (eta tightened, items over one lap), s.
BENCHMARK_PERIOD_S = 0.05
#: Sample period of the sets at the paper's bounds (items from t = 0), s.
PAPER_PERIOD_S = 0.01
BOUNDS = ("benchmark", "paper")


@dataclass(frozen=True)
class Entry:
    """A registered scenario: its builder and the data of its problem sets.

    Attributes:
        name: the scenario's name on the command line and in problem names.
        build: makes the Scenario; a builder with a `k` parameter builds any team (k, m,
            seed), any other builds the one team (k, m) below.
        k, m: the team (the default one where the builder takes k).
        bounds: "benchmark" (eta tightened until bounds are active over a lap,
            bench.problems.generator.benchmark_set) or "paper" (eta as built, items from t = 0).
        period_s: sample period of its sets, s.
        span_s: items spread over [0, span_s] (the part the exact reference certifies); None:
            over one lap (benchmark bounds), one per period (paper bounds).
        paper: a task of the paper's Section 5. hard: a hard case of the grid.
        in_grid: part of the default grid.
        about: one line for the command-line help.
        ks: for a team whose arms fix their joints (real robots: m follows the draw), the k
            sweep of the grid, m left to the builder.
    """

    name: str
    build: Callable[..., Scenario]
    k: int
    m: int | tuple[int, ...]
    bounds: str = "benchmark"
    period_s: float = BENCHMARK_PERIOD_S
    span_s: float | None = None
    paper: bool = False
    hard: bool = False
    in_grid: bool = True
    about: str = ""
    ks: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or "-" in self.name:
            raise ValueError(f"a scenario name must be non-empty without '-', got {self.name!r}.")
        if self.bounds not in BOUNDS:
            raise ValueError(f"bounds must be one of {', '.join(BOUNDS)}, got {self.bounds!r}.")
        for what in ("period_s", "span_s"):
            value = getattr(self, what)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{what} must be a positive time in s, got {value!r}.")

    @property
    def any_team(self) -> bool:
        """Whether the builder makes any team (k, m, seed): k and m are then grid dimensions."""
        return "k" in inspect.signature(self.build).parameters


REGISTRY: dict[str, Entry] = {}


def register(entry: Entry) -> Entry:
    """Add a scenario to the registry (the grid, the command line and the generator read it)."""
    if entry.name in REGISTRY:
        raise ValueError(f"scenario {entry.name!r} is already registered.")
    REGISTRY[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    REGISTRY.pop(name, None)


#: Modules whose import registers more scenarios; they import this one, so they are read on
#: first use of the registry, not at import (no import circle).
EXTENSIONS = ("bench.scenarios.robots",)
_extended = False


def _extend() -> None:
    global _extended
    if not _extended:
        _extended = True
        for module in EXTENSIONS:
            importlib.import_module(module)


def names(**where: bool) -> tuple[str, ...]:
    """Registered names in order, those whose Entry fields equal `where` (e.g. paper=True)."""
    _extend()
    return tuple(e.name for e in REGISTRY.values()
                 if all(getattr(e, key) == value for key, value in where.items()))


def entry(name: str) -> Entry:
    """The registry entry of `name`, with an error that lists the registered ones."""
    _extend()
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(names())}.") \
            from None


#: Scenario name -> a cheap check of a team (k, m) it would build, for builders that do not
#: take any m the plain rule (`_joint_counts`) allows (the real robots' pool).
TEAM_CHECKS: dict[str, Callable[[int, object], object]] = {}


def check_team(name: str, k: int | None = None, m: int | Sequence[int] | None = None) -> None:
    """Refuse, without building it, a team the scenario could not make: each mistake is the
    ValueError sentence `make_scenario` would raise minutes into a run."""
    e = entry(name)
    if not e.any_team:
        return
    k = e.k if k is None else k
    if name in TEAM_CHECKS:
        TEAM_CHECKS[name](k, m)
    elif e.m is not None or m is not None:
        _joint_counts(k, e.m if m is None else m)


def make_scenario(name: str, k: int | None = None, m: int | Sequence[int] | None = None,
                  seed: int = 0, **kw) -> Scenario:
    """A scenario by name (see `REGISTRY`); further keywords go to the builder (speed_scale,
    eta, ...). A fixed team refuses another k or m."""
    e = entry(name)
    accepted = inspect.signature(e.build).parameters
    unknown = sorted(set(kw) - set(accepted) - {"k", "m", "seed"})
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for scenario {name!r}; "
                         f"accepted: {', '.join(p for p in accepted if p not in ('k', 'm'))}.")
    if e.any_team:
        return e.build(e.k if k is None else k, e.m if m is None else m, seed=seed, **kw)
    if k not in (None, e.k):
        raise ValueError(f"the {name} task has k = {e.k} arms, got k = {k}.")
    if m is not None and m_label(m) != m_label(e.m):
        raise ValueError(f"the {name} task has m = {m_label(e.m)} joints per arm, got m = {m}.")
    return e.build(**kw)


register(Entry("transport", paper_transport, 2, 6, paper=True,
               about="Section 5.1: two Puma 560 carry a payload around a square"))
register(Entry("tracking", paper_tracking, 3, 6, paper=True,
               about="Section 5.2: three Puma 560 track a tilted circle"))
register(Entry("random", random_team, 4, 6,
               about="k serial arms of m joints around a shared workspace (the k and m sweeps)"))
register(Entry("singular", singular_team, 2, 6, bounds="paper", period_s=PAPER_PERIOD_S,
               span_s=SINGULAR_SPAN_S, hard=True,
               about="two Puma 560 at near-singular poses (the certified start of the task)"))
