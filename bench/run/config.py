"""What a run measures: the grid scenario x k x m x solver x preset x mode, and its jobs."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import solvers
from bench.measure.timing import Repeats
from bench.names import set_label
from bench.scenarios import registry as scenarios
from bench.world import models
from solvers.base import PRESETS

MODES = ("cold", "warm")

#: The random-team sweeps of the default grid: k at m = SWEEP_M, m at k = SWEEP_K.
K_SWEEP = (1, 2, 4, 8, 16, 32, 64)
M_SWEEP = (4, 6, 7, 10, 15, 20, 30)
SWEEP_M, SWEEP_K = 6, 2

#: The default grid's infeasible sets (scenario, k, m): a random team and a pose task on
#: real arms with Remark 1's bounds, count problems each, every box shrunk past feasibility.
INFEASIBLE_SETS = (("random", SWEEP_K, SWEEP_M), ("pandas_tray", None, None))

#: Reference solvers skipped by default (their rows would compare the reference with itself).


def grid_scenarios() -> tuple[str, ...]:
    """The default grid's scenarios: the registry's, in order."""
    return scenarios.names(in_grid=True)


@dataclass(frozen=True)
class SetSpec:
    """One problem set of the grid: a scenario, and k and m for teams of any size;
    `infeasible`: the set's boxes shrunk past feasibility (GridConfig.infeasible); `robot`: a
    conditioning set of that shipped robot (scenario "conditioning")."""

    scenario: str
    k: int | None = None
    m: int | tuple[int, ...] | None = None
    infeasible: bool = False
    robot: str | None = None

    @property
    def label(self) -> str:
        if self.robot is not None:
            return f"{self.scenario}-{self.robot}"
        return set_label(self.scenario, self.k, self.m) + ("-infeasible" if self.infeasible
                                                          else "")


@dataclass(frozen=True)
class GridConfig:
    """What a run measures. `solvers=None`: every available solver but the exact reference.
    `ks`/`ms` set the sweeps of the scenarios that take any team (see `sets`).

    Repeats are calibrated per problem (`bench.measure.timing.timed_solve`): at least `repeats`
    timed calls, more until they add up to `target_time_s` of measured time, at most `max_repeats`
    calls or `max_repeat_wall_s` of wall time; a solver whose warm-up takes over
    `long_solve_s` is timed once per problem.
    """

    scenarios: tuple[str, ...] = field(default_factory=grid_scenarios)
    ks: tuple[int, ...] | None = None
    ms: tuple[int | tuple[int, ...], ...] | None = None
    solvers: tuple[str, ...] | None = None
    presets: tuple[str, ...] = tuple(PRESETS)
    modes: tuple[str, ...] = MODES
    #: problems per grid cell; a random team's spread over `seeds` seeds (seed, seed + 1, ...)
    count: int = 20
    seeds: int = 4
    #: solver name -> problems per cell it runs (`subset`): the slow ones, so that the default
    #: grid fits 10 minutes on 2 cores
    subsets: dict[str, int] = field(default_factory=lambda: slow_subsets())
    repeats: int = 3
    target_time_s: float = 1e-3
    max_repeats: int = 1000
    max_repeat_wall_s: float = 0.25
    time_limit_s: float = 1.0
    long_solve_s: float = 0.01
    #: sample period of the sets, s; None: each scenario's own (bench.scenarios.registry.Entry)
    period_s: float | None = None
    seed: int = 0
    #: True: every set at the paper's bounds (eta = 1 rad/s, items from t = 0); False: each
    #: scenario's own bounds (the benchmark sets tighten eta so that bounds are active)
    paper_bounds: bool = False
    #: the infeasible sets of the default grid (INFEASIBLE_SETS, where the grid keeps its
    #: scenario and default sweeps): each item's box shrunk to (1 - infeasible) times its least
    #: feasible scale (bench.problems.budget.infeasible_item); 0: none
    infeasible: float = 0.1
    #: shipped robots (bench.world.models) whose conditioning sets the grid holds
    #: (bench.problems.conditioning, `run --grid conditioning`)
    robots: tuple[str, ...] = ()
    #: keep built sets under bench.problems.cache.cache_dir() (keyed by recipe and generator code)
    cache: bool = True
    solver_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: solver name -> the largest k it runs at (a team size cap, e.g. for dense solvers)
    max_k: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_kinds(self)
        if not (isinstance(self.max_k, dict) and all(
                isinstance(v, int) and not isinstance(v, bool) for v in self.max_k.values())):
            raise ValueError(f"max_k must map solver names to arm counts, got {self.max_k!r}.")
        for name in ("count", "repeats", "max_repeats"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool)
                    and 1 <= value <= LIMITS[name]):
                raise ValueError(f"{name} must be an integer from 1 to {LIMITS[name]}, "
                                 f"got {value!r}.")
        for name in ("time_limit_s", "max_repeat_wall_s", "long_solve_s"):
            _check_time(name, getattr(self, name), zero=False)
        _check_time("target_time_s", self.target_time_s, zero=True)
        if self.period_s is not None:
            _check_time("period_s", self.period_s, zero=False)
        for name in self.scenarios:
            scenarios.entry(name)
        bad = [m for m in self.modes if m not in MODES]
        if bad:
            raise ValueError(f"unknown mode(s) {bad}; choose from {', '.join(MODES)}.")
        for p in self.presets:
            solvers.get_preset(p)
        # checked here, not when the set is built minutes into a run
        teams = [m if isinstance(m, tuple) else (m,) for m in self.ms or ()]
        for name, values, what in (("ks", [(k,) for k in self.ks or ()], "arm counts"),
                                   ("ms", teams, "joint counts or mixed teams like [4, 6, 7]")):
            if not all(isinstance(v, int) and 1 <= v <= LIMITS[name] for team in values
                       for v in team):
                raise ValueError(f"{name} must list positive {what} (at most "
                                 f"{LIMITS[name]}), got {getattr(self, name)!r}.")

    def sets(self) -> list[SetSpec]:
        """The problem sets: each fixed-team scenario once; for a scenario of any team, the k
        sweep at m = SWEEP_M and the m sweep at k = SWEEP_K by default, only the sweep given
        when one of ks/ms is given, and their cross product when both are."""
        out: list[SetSpec] = []
        for name in self.scenarios:
            entry = scenarios.entry(name)
            if not entry.any_team:
                out.append(SetSpec(name))
                continue
            if entry.ks and self.ms is None:  # real robots: the arms fix m, only k is swept
                out.extend(SetSpec(name, k, None) for k in (self.ks or entry.ks))
                continue
            if self.ks is None and self.ms is None:
                pairs = [(k, SWEEP_M) for k in K_SWEEP] + [(SWEEP_K, m) for m in M_SWEEP]
            else:
                pairs = [(k, m) for k in (self.ks or (SWEEP_K,)) for m in (self.ms or (SWEEP_M,))]
            out.extend(SetSpec(name, k, m) for k, m in dict.fromkeys(pairs))
        if self.infeasible and self.ks is None and self.ms is None:
            out.extend(SetSpec(name, k, m, infeasible=True) for name, k, m in INFEASIBLE_SETS
                       if name in self.scenarios)
        out.extend(SetSpec("conditioning", robot=robot) for robot in self.robots)
        return out

    def solver_names(self) -> list[str]:
        """The grid's solvers; each table of `solver_options` is checked by making its solver
        with it (an unknown solver or option is refused here, not as a grid of error rows)."""
        if self.solver_options:
            solvers.check_names(list(self.solver_options), include_harness=True)
            for name, options in self.solver_options.items():
                solvers.make(name, self.presets[0], **options)
        if self.solvers is not None:
            return solvers.check_names(self.solvers, include_harness=True)
        return [n for n in solvers.available() if not solvers.info(n).reference]

    def timing_repeats(self) -> Repeats:
        return Repeats(self.repeats, self.target_time_s, self.max_repeats,
                       self.max_repeat_wall_s)

    def planned_solves(self) -> int:
        """Solver calls at `repeats` timed calls per problem: warm-ups, timed calls and warm
        mode's two priming solves each, one peak-memory solve per problem (fewer near t = 0;
        calibration adds calls to fast solves)."""
        per_mode = sum(self.count * (self.repeats * (1 + 2 * (mode == "warm")) + 1) + 1
                       for mode in self.modes)
        return len(self.sets()) * len(self.solver_names()) * len(self.presets) * per_mode


#: Upper bounds of the grid's numbers (a larger value is a typo or would never finish).
LIMITS = {"count": 100_000, "repeats": 1_000_000, "max_repeats": 1_000_000, "ks": 16_384,
          "ms": 1_024, "seed": 2**63 - 1, "seeds": 1_000}
#: Longest time any time setting may name, s (one hour per solve is already a hung solver).
MAX_TIME_S = 3600.0


def _check_time(name: str, value: Any, zero: bool) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not (ok and (value >= 0 if zero else value > 0) and value <= MAX_TIME_S):
        kind = "non-negative" if zero else "positive"
        raise ValueError(f"{name} must be a {kind} time of at most {MAX_TIME_S:g} s, got "
                         f"{value!r}.")


def _check_kinds(cfg: GridConfig) -> None:
    """The type of every field, so that a TOML value of the wrong kind (a string for a number,
    a number or string for a list, a string for a flag) is one line, not a late crash."""
    for name in ("scenarios", "presets", "modes", "solvers", "ks", "ms"):
        value = getattr(cfg, name)
        if value is None and name in ("solvers", "ks", "ms"):
            continue
        if not isinstance(value, tuple):
            what = {"ks": "positive arm counts", "ms": "positive joint counts"}
            raise ValueError(f"{name} must list {what.get(name, 'names')}, got {value!r}.")
        if not value and not (name == "scenarios" and cfg.robots):
            raise ValueError(f"{name} is empty; name at least one.")
        twice = sorted({str(v) for v in value if value.count(v) > 1})
        if twice:  # each key would be written twice, and resume then refuses the folder
            raise ValueError(f"{name} lists {', '.join(twice)} more than once; name each once.")
        if name in ("scenarios", "presets", "modes", "solvers") and not all(
                isinstance(v, str) and v for v in value):
            raise ValueError(f"{name} must list names, got {value!r}.")
    for name in ("paper_bounds", "cache"):
        if not isinstance(getattr(cfg, name), bool):
            raise ValueError(f"{name} must be true or false, got {getattr(cfg, name)!r}.")
    shrink = cfg.infeasible
    if not (isinstance(shrink, int | float) and not isinstance(shrink, bool)
            and 0 <= shrink < 1):
        raise ValueError(f"infeasible must be a box shrink in [0, 1), got {shrink!r}.")
    if not (isinstance(cfg.robots, tuple) and all(isinstance(r, str) for r in cfg.robots)):
        raise ValueError(f"robots must list shipped robot names, got {cfg.robots!r}.")
    for robot in cfg.robots:
        models.spec(robot)
    seed = cfg.seed
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed <= LIMITS["seed"]):
        raise ValueError(f"seed must be an integer from 0 to 2**63 - 1, got {seed!r}.")
    options = cfg.solver_options
    if not (isinstance(options, dict) and all(isinstance(k, str) and isinstance(v, dict)
                                              for k, v in options.items())):
        raise ValueError("solver_options must map solver names to tables of options, e.g. "
                         f"[solver_options.dualnet] step = 0.5; got {options!r}.")
    seeds = cfg.seeds
    if not (isinstance(seeds, int) and not isinstance(seeds, bool)
            and 1 <= seeds <= LIMITS["seeds"]):
        raise ValueError(f"seeds must be an integer from 1 to {LIMITS['seeds']}, got {seeds!r}.")
    if not (isinstance(cfg.subsets, dict) and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 1
            for v in cfg.subsets.values())):
        raise ValueError("subsets must map solver names to positive problem counts, e.g. "
                         f"[subsets] cvxpy = 5; got {cfg.subsets!r}.")


#: Problems per cell of the solvers too slow for every problem of the default grid in its
#: 10 minutes on 2 cores. Measured on this machine (summed calls of the default grid's first
#: ten cells, all presets and modes): the ODE integration 25 s with 2 problems per cell, the
#: dense quadprog 35 s (26 s of them at k = 64), ProxSuite's batch and the parallel network
#: 25 s each (a thread team woken for each call: ~8 ms), dense ProxQP, HiGHS and SCS through
#: qpsolvers 12-16 s, the numpy network and cvxpy 2-30 ms per call; the others 4-9 s. On the
#: stiff singular and pandas_tray cells the RK4 network took 92 s with all 20 problems and the
#: numpy network 69 s with 4 (most of them at the 1 s time limit). Each count is its class's
#: `slow_subset` (dualnet-ode, dualnet-numpy, lvi-pdnn, lvi-pdnn-simple 2; cvxpy 4;
#: dualnet-parallel, proxsuite-batch, qpsolvers:quadprog, dualnet-rk4 5; qpsolvers:proxqp,
#: highs, scs, sdnn 8). The LVI networks reach their cap (~1 s a call) on every singular item.
def slow_subsets() -> dict[str, int]:
    """Problems per cell of each slow solver: the classes' `slow_subset` (solvers.info)."""
    return {n: v for n, v in solvers.traits("slow_subset").items() if v is not None}


def subset(count: int, size: int | None) -> list[int]:
    """Indices of `size` problems of a cell of `count`, evenly spread over it (so every seed
    of a random team's cell is represented): all of them when size is None or >= count."""
    if size is None or size >= count:
        return list(range(count))
    return [int((j + 0.5) * count / size) for j in range(size)]


def outside_subset(pset: Any, size: int | None) -> frozenset[str]:
    """Names of the problems of `pset` that a solver limited to `size` per cell skips."""
    keep = set(subset(len(pset), size))
    return frozenset(item.name for j, item in enumerate(pset) if j not in keep)


def quick_config() -> GridConfig:
    """A small grid for CI: every grid scenario, k = 2 and 8 at m = 6, 2 problems, `mid`."""
    return GridConfig(ks=(2, 8), ms=(6,), count=2, repeats=1, presets=("mid",))


def conditioning_config() -> GridConfig:
    """The conditioning grid (`run --grid conditioning`): one conditioning set per shipped
    robot (bench.problems.conditioning: 2 tasks per configuration), every solver, cold, `mid`,
    one timed call per problem (what it measures is success and iterations, not time)."""
    return GridConfig(scenarios=(), robots=tuple(models.ROBOTS), presets=("mid",),
                      modes=("cold",), count=2, infeasible=0.0, repeats=1, target_time_s=0.0)


#: Largest grid config read, bytes (a grid fits in a few hundred).
MAX_CONFIG_BYTES = 1 << 20


def load_config(path: str | os.PathLike, base: GridConfig | None = None) -> GridConfig:
    """A GridConfig from a TOML file whose keys are GridConfig's fields (e.g. `ks = [1, 2]`,
    `ms = [6, [4, 6, 7]]`, `solvers = ["osqp"]`, `[solver_options.dualnet] step = 0.5`)."""
    import tomllib

    with open(path, "rb") as f:  # capped: /dev/zero or a huge file is refused, not read
        raw = f.read(MAX_CONFIG_BYTES + 1)
    if len(raw) > MAX_CONFIG_BYTES:
        raise ValueError(f"{path} is over {MAX_CONFIG_BYTES // 1024} kB: not a grid config.")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid TOML: {exc}.") from None
    except RecursionError:
        raise ValueError(f"{path} is nested too deeply to be a grid config.") from None
    allowed = set(GridConfig.__dataclass_fields__)
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {path}; accepted: {sorted(allowed)}.")
    conv = {key: (tuple(tuple(v) if isinstance(v, list) else v for v in val)
                  if isinstance(val, list) else val) for key, val in data.items()}
    return replace(base or GridConfig(), **conv)


@dataclass(frozen=True, eq=False)
class Job:
    """One unit of work: a problem set, one solver at one preset in one mode -> its rows.

    Everything the job needs travels with it (the set itself, the solver's options, the
    timing rules), so an executor may run it in another process or on another machine.
    `skip` names the problems whose rows are already written.
    """

    spec: SetSpec
    pset: Any
    solver: str
    preset: str
    mode: str
    options: dict[str, Any]
    repeats: Repeats
    time_limit_s: float
    long_solve_s: float
    skip: frozenset[str] = frozenset()


def jobs(cfg: GridConfig, psets: Iterable[tuple[SetSpec, Any]], names: Sequence[str],
         done: set[tuple[str, ...]]) -> Iterator[Job]:
    """The jobs of the grid, set by set: every solver x preset x mode on each (spec, set);
    `done` holds the (problem, solver, preset, mode) keys already written."""
    for spec, pset in psets:
        for name in names:
            if spec.k is not None and spec.k > cfg.max_k.get(name, spec.k):
                continue  # beyond the solver's team size cap
            for preset in cfg.presets:
                for mode in cfg.modes:
                    skip = frozenset(item.name for item in pset
                                     if (item.name, name, preset, mode) in done) | \
                        outside_subset(pset, cfg.subsets.get(name))
                    yield Job(spec, pset, name, preset, mode,
                              dict(cfg.solver_options.get(name, {})), cfg.timing_repeats(),
                              cfg.time_limit_s, cfg.long_solve_s, skip)
