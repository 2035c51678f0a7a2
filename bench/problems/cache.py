"""A problem set from its recipe, built once and kept on disk, verified before it is trusted.

A `SetRecipe` holds everything that decides the problems of one set: it is resolved once from
the scenario's registry entry (bench.run.recipes) and is the cache key, with the source of
every module that builds a set. The bound policy has one word, `bounds`:

- "benchmark": items from several seeds (a team of any size) or laps (a fixed team), each
  problem's box scaled by the speed budget (bench.problems.budget);
- "paper": the scenario's bounds as built, items from t = 0 (spread over `span_s` where the
  entry certifies only a span), boxes scaled by the budget unless `budget` is None.

`infeasible` > 0 makes the set's problems infeasible on purpose: each item's box shrunk to
(1 - infeasible) times the least feasible scale (bench.problems.budget.infeasible_item).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.names import set_label
from bench.problems import budget, conditioning, generator, sets
from bench.scenarios import registry as scenarios

BOUNDS = ("benchmark", "paper")
#: Joints per arm assumed for a team whose arms fix their own (no m given): the real robots'.
MAX_ROBOT_JOINTS = 7


@dataclass(frozen=True)
class SetRecipe:
    """What decides one problem set (see the module docstring). k, m: the team (those of
    the entry where it fixes them); seeds: the seeds a benchmark set of a team of any size
    draws, laps: the laps a fixed team's is spread over; robot: a conditioning set
    (bench.problems.conditioning) of that shipped robot instead of a scenario's."""

    scenario: str
    k: int
    m: int | tuple[int, ...] | None
    seed: int
    count: int
    period_s: float
    bounds: str
    span_s: float | None = None
    budget: float | None = None
    seeds: int = 1
    laps: int = 1
    infeasible: float = 0.0
    robot: str | None = None

    def __post_init__(self) -> None:
        if self.bounds not in BOUNDS:
            raise ValueError(f"bounds must be one of {', '.join(BOUNDS)}, got {self.bounds!r}.")
        if not 0 <= self.infeasible < 1:
            raise ValueError(f"infeasible must lie in [0, 1), got {self.infeasible!r}.")

    @property
    def label(self) -> str:
        """The set's file label: `<scenario>[-k<k>-m<m>]`, `-infeasible` for an infeasible
        set, `conditioning-<robot>` for a conditioning set."""
        if self.robot is not None:
            return f"conditioning-{self.robot}"
        return set_label(self.scenario, self.k, self.m) + ("-infeasible" if self.infeasible
                                                          else "")

    def key_params(self) -> dict[str, Any]:
        """The recipe as plain JSON values (tuples as lists)."""
        return json.loads(json.dumps(asdict(self)))


def generate(recipe: SetRecipe) -> sets.ProblemSet:
    """The set `recipe` describes, built afresh, every item with its margin and kappa."""
    r = recipe
    if r.robot is not None:
        return budget.annotate(conditioning.conditioning_set(r.robot, count=r.count,
                                                             seed=r.seed), stress=True)
    if r.bounds == "benchmark":
        pset = budget.budget_set(r.scenario, r.k, r.m, seed=r.seed, count=r.count,
                                 seeds=r.seeds, period_s=r.period_s, budget=r.budget,
                                 laps=r.laps)
    else:
        pset = budget.apply_budget(_plain_set(r), r.budget)
    if r.infeasible:
        pset = budget.make_infeasible(pset, r.infeasible)
    return budget.annotate(pset)


def _plain_set(r: SetRecipe) -> sets.ProblemSet:
    """Items one period (or, over a certified span, one stride) apart from t = 0."""
    stride = 1
    if r.span_s is not None:  # spread the items over the certified part of the task
        if (r.count - 1) * r.period_s > r.span_s + 1e-12:
            raise ValueError(f"the {r.scenario} set spans at most {r.span_s} s (the exact "
                             f"reference fails later): count x period_s = {r.count} x "
                             f"{r.period_s} s is too long; lower --count or --period-s.")
        stride = max(1, int(r.span_s / r.period_s + 1e-9) // max(1, r.count - 1))
    scenario = scenarios.make_scenario(r.scenario, k=r.k, m=r.m, seed=r.seed)
    return generator.problem_set(scenario, period_s=r.period_s, count=r.count, seed=r.seed,
                                 stride=stride)


def cache_dir() -> Path:
    """$DUALNET_BENCH_CACHE, else $XDG_CACHE_HOME/dualnet-bench (~/.cache/dualnet-bench)."""
    if os.environ.get("DUALNET_BENCH_CACHE"):
        return Path(os.environ["DUALNET_BENCH_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dualnet-bench"


#: Modules whose code decides a set's problems: their source is part of the cache key.
SET_SOURCES = ("bench.problems.generator", "bench.problems.sets", "bench.problems.budget",
               "bench.problems.margin", "bench.problems.conditioning", "bench.problems.cache",
               "bench.scenarios.registry", "bench.world.robots", "bench.scenarios.robots",
               "bench.world.models", "bench.world.poses", "bench.world.trajectories",
               "solvers.problem", "solvers.exact")


def cache_key(recipe: SetRecipe) -> str:
    """SHA-256 of the recipe and of the source of every module that builds the set, so an
    edit to the generator (or its inputs) never serves a stale set."""
    digest = hashlib.sha256(json.dumps(recipe.key_params(), sort_keys=True).encode())
    for module in SET_SOURCES:
        digest.update(Path(importlib.import_module(module).__file__).read_bytes())
    return digest.hexdigest()[:24]


def cache_path(recipe: SetRecipe) -> Path:
    return cache_dir() / f"{recipe.label}-{cache_key(recipe)}.npz"


def build(recipe: SetRecipe, use_cache: bool = True) -> sets.ProblemSet:
    """The set of `recipe`, loaded from the cache when it was built before and the cached
    copy passes `load_cached`; rebuilt on any failure (an unwritable cache costs time only)."""
    if not use_cache:
        return generate(recipe)
    path = cache_path(recipe)
    if path.is_file():
        try:
            return load_cached(path, recipe)
        except Exception:  # a damaged, edited or oversized file (or no memory): rebuild
            pass
    pset = generate(recipe)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        pset.save(tmp)
        digest = tmp.with_suffix(".sha256")
        digest.write_text(sha256(tmp) + "\n")
        os.replace(digest, digest_path(path))  # a reader of the old file sees a mismatch
        os.replace(tmp, path)  # atomic: a parallel run never reads half a file
    except OSError:
        pass
    return pset


def digest_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def expected_bytes(recipe: SetRecipe) -> int:
    """An upper bound on the arrays of a set of `recipe` (count items, each with two earlier
    QPs, of k arms with J (n x m), n <= 6, and bounds, solution, duals, configurations), plus
    16 MB for names and metadata: a cached file that declares more is not ours."""
    m = recipe.m if recipe.m is not None else MAX_ROBOT_JOINTS
    joints = recipe.k * (max(m) if isinstance(m, tuple) else m)
    return 8 * 3 * recipe.count * joints * (6 + 8) + 16 * 2**20


def load_cached(path: Path, recipe: SetRecipe) -> sets.ProblemSet:
    """A cached set, verified before it is trusted: the SHA-256 beside it must match (an edited
    file is rebuilt), the sizes its zip directory and array headers declare must stay under
    `expected_bytes` (checked before anything is read into memory), and every stored solution
    must satisfy its QP's equality and bounds (eq. 5)."""
    stored = digest_path(path).read_text(encoding="utf-8").strip()
    if stored != sha256(path):
        raise ValueError(f"{path} does not match its checksum.")
    cap = expected_bytes(recipe)
    with zipfile.ZipFile(path) as zf:
        declared = 0
        for info in zf.infolist():
            with zf.open(info) as member:
                fmt = np.lib.format
                read = (fmt.read_array_header_1_0 if fmt.read_magic(member) == (1, 0)
                        else fmt.read_array_header_2_0)
                shape, _, dtype = read(member)
            declared += max(info.file_size, int(np.prod(shape)) * dtype.itemsize)
            if declared > cap:
                raise ValueError(f"{path} declares over {cap} bytes of arrays.")
    pset = sets.ProblemSet.load(path)
    for item in pset:
        if item.solution is not None and not _solves(item):
            raise ValueError(f"{path}: the stored solution of {item.name} does not solve it.")
    return pset


def _solves(item: sets.ProblemItem) -> bool:
    qp, x = item.qp, np.asarray(item.solution)
    parts = np.split(x, np.cumsum(qp.ms)[:-1])
    residual = max(float(np.abs(J @ xi - v).max()) for J, xi, v in
                   zip(qp.jacobians, parts, qp.targets, strict=True))
    return residual <= 1e-6 * (1 + float(np.abs(qp.targets).max())) and \
        qp.bound_violation(x) <= 1e-9
