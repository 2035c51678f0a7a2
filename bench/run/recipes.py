"""The problem set of each grid point, as its scenario's registry entry asks, cached on disk."""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

from bench.problems import budget

from bench.problems import generator

from bench.scenarios import registry as scenarios
from bench.run.config import GridConfig, SetSpec


def set_params(spec: SetSpec, cfg: GridConfig) -> dict[str, Any]:
    """Everything that decides the problems of one grid point (the cache key): the entry's
    bounds ("benchmark": several seeds or laps, or "plain": from t = 0 or over its span) and
    period unless cfg overrides; each problem's box scaled by bench.problems.budget unless cfg asks for
    the paper's bounds."""
    entry = scenarios.entry(spec.scenario)
    plain = cfg.paper_bounds or entry.bounds == "paper"
    own = entry.period_s if entry.bounds == "paper" or not plain else scenarios.PAPER_PERIOD_S
    params: dict[str, Any] = {"scenario": spec.scenario, "k": spec.k,
                              "m": list(spec.m) if isinstance(spec.m, tuple) else spec.m,
                              "seed": cfg.seed, "count": cfg.count,
                              "period_s": cfg.period_s or own,
                              "kind": "plain" if plain else "benchmark"}
    if entry.span_s is not None:
        params["span_s"] = entry.span_s
    if not cfg.paper_bounds:
        params["budget"] = budget.BUDGET
    if not plain:
        params.update(seeds=cfg.seeds, laps=budget.FIXED_TEAM_LAPS)
    return params


def span_count(name: str, period_s: float | None = None) -> int | None:
    """Most items one period apart that fit the scenario's certified span (None: no span)."""
    entry = scenarios.entry(name)
    if entry.span_s is None:
        return None
    return int(entry.span_s / (period_s or entry.period_s) + 1e-9) + 1


#: Most control periods one set may simulate (a lap at a tiny period_s never ends).
MAX_STEPS = 100_000
#: Peak memory per joint per QP while a set is built (the lap's samples and the items with
#: their history, exact solutions included): measured as the growth of peak RSS building random
#: sets at k = 1024 and 2048, m = 6, count = 3 (about 205 kB per arm).
BYTES_PER_JOINT_QP = 320
#: Joints per arm assumed for a team whose arms fix their own (no m given): the real robots'.
MAX_ROBOT_JOINTS = 7


def check_size(spec: SetSpec, cfg: GridConfig) -> None:
    """Refuse, before any work, a set that would simulate over MAX_STEPS periods or whose
    estimated memory exceeds half of this machine's (the team itself is checked as it is made)."""
    p = set_params(spec, cfg)
    entry = scenarios.entry(spec.scenario)
    span = p.get("span_s") or (_duration_s(spec.scenario) if p["kind"] == "benchmark" else 0.0)
    steps = max(p["count"], span / p["period_s"])
    if steps > MAX_STEPS:
        raise ValueError(f"the {spec.label} set at period_s = {p['period_s']:g} s would "
                         f"simulate {steps:.3g} periods of its {span:g} s task (at most "
                         f"{MAX_STEPS}); choose a longer --period-s or a smaller --count.")
    arms = p["k"] or entry.k
    m = p["m"] if p["m"] is not None else entry.m
    if m is None:  # the arms fix their joints (real robots): the catalog's longest arm
        m = MAX_ROBOT_JOINTS
    joints = float(sum(m) / len(m)) if isinstance(m, list | tuple) else float(m)
    qps = 3 * p["count"] + (p.get("lap_count") or 0)
    need = BYTES_PER_JOINT_QP * arms * joints * qps
    have = _memory_bytes()
    if have and need > have / 2:
        raise ValueError(f"the {spec.label} set would need about {need / 1e9:.3g} GB to build "
                         f"({arms} arms x {joints:g} joints x {qps} QPs x "
                         f"{BYTES_PER_JOINT_QP} B), over half of this machine's "
                         f"{have / 1e9:.3g} GB; use fewer arms or problems.")


@functools.cache
def _duration_s(name: str) -> float:
    """Length of one lap of the scenario's task, s (its default team: the lap is the task's)."""
    return float(scenarios.make_scenario(name).trajectory.duration_s)


def _memory_bytes() -> float:
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0.0


def generate(params: dict[str, Any]) -> generator.ProblemSet:
    """The set `params` (from `set_params`) describes, built afresh."""
    p = params
    m = tuple(p["m"]) if isinstance(p["m"], list) else p["m"]
    if p["kind"] == "benchmark":
        return budget.budget_set(p["scenario"], p["k"], m, seed=p["seed"], count=p["count"],
                                 seeds=p["seeds"], period_s=p["period_s"], budget=p["budget"],
                                 laps=p["laps"])
    stride = 1
    span = p.get("span_s")
    if span is not None:  # spread the items over the certified part of the task
        if (p["count"] - 1) * p["period_s"] > span + 1e-12:
            raise ValueError(f"the {p['scenario']} set spans at most {span} s (the exact "
                             f"reference fails later): count x period_s = {p['count']} x "
                             f"{p['period_s']} s is too long; lower --count or --period-s.")
        stride = max(1, int(span / p["period_s"] + 1e-9) // max(1, p["count"] - 1))
    scenario = scenarios.make_scenario(p["scenario"], k=p["k"], m=m, seed=p["seed"])
    ps = generator.problem_set(scenario, period_s=p["period_s"], count=p["count"],
                               seed=p["seed"], stride=stride)
    return budget.apply_budget(ps, p.get("budget"))


def cache_dir() -> Path:
    """$DUALNET_BENCH_CACHE, else $XDG_CACHE_HOME/dualnet-bench (~/.cache/dualnet-bench)."""
    if os.environ.get("DUALNET_BENCH_CACHE"):
        return Path(os.environ["DUALNET_BENCH_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dualnet-bench"


#: Modules whose code decides a set's problems: their source is part of the cache key.
SET_SOURCES = ("bench.problems.generator", "bench.problems.budget", "bench.scenarios.registry", "bench.world.robots",
               "bench.scenarios.robots", "bench.world.models", "bench.world.poses",
               "bench.world.trajectories", "bench.run.recipes", "solvers.problem", "solvers.exact")


def cache_key(params: dict[str, Any]) -> str:
    """SHA-256 of the parameters and of the source of every module that builds the set, so an
    edit to the generator (or its inputs) never serves a stale set."""
    import hashlib
    import importlib

    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode())
    for module in SET_SOURCES:
        digest.update(Path(importlib.import_module(module).__file__).read_bytes())
    return digest.hexdigest()[:24]


def build_set(spec: SetSpec, cfg: GridConfig) -> generator.ProblemSet:
    """The problem set of one grid point (`set_params`), loaded from the cache when it was
    built before and the cached copy passes `load_cached`; rebuilt on any failure."""
    check_size(spec, cfg)
    params = set_params(spec, cfg)
    if not cfg.cache:
        return generate(params)
    path = cache_dir() / f"{spec.label}-{cache_key(params)}.npz"
    if path.is_file():
        try:
            return load_cached(path, params)
        except Exception:  # a damaged, edited or oversized file (or no memory): rebuild
            pass
    pset = generate(params)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        pset.save(tmp)
        digest = tmp.with_suffix(".sha256")
        digest.write_text(_sha256(tmp) + "\n")
        os.replace(digest, _digest_path(path))  # a reader of the old file sees a mismatch
        os.replace(tmp, path)  # atomic: a parallel run never reads half a file
    except OSError:
        pass  # an unwritable cache costs time, never the run
    return pset


def _digest_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def expected_bytes(params: dict[str, Any]) -> int:
    """An upper bound on the arrays of a set of `params` (count items, each with two earlier
    QPs, of k arms with J (n x m), n <= 6, and bounds, solution, duals, configurations), plus
    16 MB for names and metadata: a cached file that declares more is not ours."""
    entry = scenarios.entry(params["scenario"])
    k = params["k"] or entry.k
    m = params["m"] if params["m"] is not None else entry.m
    joints = k * (max(m) if isinstance(m, list | tuple) else m)
    return 8 * 3 * params["count"] * joints * (6 + 8) + 16 * 2**20


def load_cached(path: Path, params: dict[str, Any]) -> generator.ProblemSet:
    """A cached set, verified before it is trusted: the SHA-256 beside it must match (an edited
    file is rebuilt), the sizes its zip directory and array headers declare must stay under
    `expected_bytes` (checked before anything is read into memory), and every stored solution
    must satisfy its QP's equality and bounds (eq. 5)."""
    import zipfile

    import numpy as np

    stored = _digest_path(path).read_text(encoding="utf-8").strip()
    if stored != _sha256(path):
        raise ValueError(f"{path} does not match its checksum.")
    cap = expected_bytes(params)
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
    pset = generator.ProblemSet.load(path)
    for item in pset:
        if item.solution is None:
            continue
        qp, x = item.qp, np.asarray(item.solution)
        parts = np.split(x, np.cumsum(qp.ms)[:-1])
        residual = max(float(np.abs(J @ xi - v).max()) for J, xi, v in
                       zip(qp.jacobians, parts, qp.targets, strict=True))
        if residual > 1e-6 * (1 + float(np.abs(qp.targets).max())) or \
                qp.bound_violation(x) > 1e-9:
            raise ValueError(f"{path}: the stored solution of {item.name} does not solve it.")
    return pset
