"""The QPs (5) a scenario produces along its trajectory, each with its exact solution.

`problem_set` samples the task at t_j = j period_s and rolls the arms forward with the exact
solution, theta <- theta + period_s theta_dot* (explicit Euler on eq. 2; the clipped step
g(J_i^+ v_d) of eq. 8 where a QP is infeasible). Each item keeps its `history`: the QPs at
t - 2 period_s and t - period_s of the same rollout, which warm mode solves before the timed
solve. A set is saved as one schema-checked .npz of flattened arrays.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from bench.names import problem_name, problem_prefix
from bench.scenarios.registry import BENCHMARK_PERIOD_S, Scenario, make_scenario
from solvers.exact import solve_modules
from solvers.problem import CoopQP

SCHEMA = "dualnet-bench/problem-set/5"
#: Older schemas still read: /4 had no margin or kappa per item, /3 one shared v_d per QP,
#: /2 kept one earlier QP (a history of one), /1 none.
OLD_SCHEMAS = ("dualnet-bench/problem-set/4", "dualnet-bench/problem-set/3",
               "dualnet-bench/problem-set/2", "dualnet-bench/problem-set/1")
#: Earlier QPs of the rollout each item keeps (t - 2 period_s, t - period_s).
HISTORY = 2
#: A joint counts as at its bound when within this (rad/s) of it.
ACTIVE_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class ProblemItem:
    """One QP (5) with its exact answer. solution/y/z_box are None where infeasible;
    `history` holds the QPs one and two periods earlier on the same rollout, oldest first
    (fewer near t = 0); `margin` and `kappa_free` say how far the QP is from infeasible and
    how well conditioned its free-joint block is (bench.problems.margin; NaN: not measured).
    """

    name: str
    qp: CoopQP
    solution: np.ndarray | None
    configurations: tuple[np.ndarray, ...]
    t: float
    y: np.ndarray | None = None
    z_box: np.ndarray | None = None
    history: tuple[CoopQP, ...] = ()
    margin: float = np.nan
    kappa_free: float = np.nan

    @property
    def previous(self) -> CoopQP | None:
        """The QP one period earlier (the last of `history`), None at t = 0."""
        return self.history[-1] if self.history else None

    @property
    def feasible(self) -> bool:
        return self.solution is not None

    def active(self) -> np.ndarray:
        """Per joint: is the exact solution at a bound (empty when infeasible)."""
        if self.solution is None:
            return np.zeros(0, dtype=bool)
        x, qp = self.solution, self.qp
        return (x <= qp.lb + ACTIVE_TOL) | (x >= qp.ub - ACTIVE_TOL)


@dataclass(eq=False)
class ProblemSet:
    """An ordered list of ProblemItems with where they came from (`meta`)."""

    scenario: str
    period_s: float
    items: list[ProblemItem]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[ProblemItem]:
        return iter(self.items)

    def __getitem__(self, index: int) -> ProblemItem:
        return self.items[index]

    def summary(self) -> dict[str, Any]:
        """Counts, sizes, singular-value range of the J_i, share with an active bound."""
        ks = sorted({it.qp.k for it in self.items})
        ms = sorted({it.qp.ms for it in self.items})
        sv = np.concatenate([np.linalg.svd(J, compute_uv=False)
                             for it in self.items for J in it.qp.jacobians]) if self.items \
            else np.zeros(1)
        feasible = [it for it in self.items if it.feasible]
        n_active = sum(bool(it.active().any()) for it in feasible)
        joints = np.concatenate([it.active() for it in feasible]) if feasible else np.zeros(0)
        return {
            "scenario": self.scenario,
            "count": len(self.items),
            "k": ks[0] if len(ks) == 1 else ks,
            "m": ms[0] if len(ms) == 1 else ms,
            "period_s": self.period_s,
            "t_range_s": (min((it.t for it in self.items), default=0.0),
                          max((it.t for it in self.items), default=0.0)),
            "sigma_min": float(sv.min()),
            "sigma_max": float(sv.max()),
            "active_share": n_active / len(self.items) if self.items else 0.0,
            "active_joint_share": float(joints.mean()) if joints.size else 0.0,
            "infeasible": len(self.items) - len(feasible),
            "margin_min": _extreme(min, [it.margin for it in feasible]),
            "kappa_free_max": _extreme(max, [it.kappa_free for it in feasible]),
        }

    # --- files -------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the set as .npz (no pickles: per-item arrays flattened, shapes alongside)."""
        items = self.items
        feas = np.array([it.feasible for it in items], dtype=bool)
        prev = [qp for it in items for qp in it.history]
        cat = _concat
        np.savez_compressed(
            Path(path),
            schema=np.array(SCHEMA),
            scenario=np.array(self.scenario),
            period_s=np.array(float(self.period_s)),
            meta=np.array(json.dumps(self.meta)),
            names=np.array([it.name for it in items], dtype=str),
            t=np.array([it.t for it in items], dtype=float),
            margin=np.array([it.margin for it in items], dtype=float),
            kappa_free=np.array([it.kappa_free for it in items], dtype=float),
            k=np.array([it.qp.k for it in items], dtype=np.int64),
            n=np.array([it.qp.n for it in items], dtype=np.int64),
            m=np.array([m for it in items for m in it.qp.ms], dtype=np.int64),
            feasible=feas,
            J=cat(J.ravel() for it in items for J in it.qp.jacobians),
            v_d=cat(it.qp.v_d for it in items),
            per_arm=np.array([it.qp.v_d.ndim == 2 for it in items], dtype=bool),
            lower=cat(it.qp.lb for it in items),
            upper=cat(it.qp.ub for it in items),
            q=cat(q for it in items for q in it.configurations),
            x=cat(it.solution for it in items if it.feasible),
            y=cat(it.y for it in items if it.feasible),
            z_box=cat(it.z_box for it in items if it.feasible),
            history_len=np.array([len(it.history) for it in items], dtype=np.int64),
            prev_J=cat(J.ravel() for p in prev for J in p.jacobians),
            prev_v_d=cat(p.v_d for p in prev),
            prev_per_arm=np.array([p.v_d.ndim == 2 for p in prev], dtype=bool),
            prev_lower=cat(p.lb for p in prev),
            prev_upper=cat(p.ub for p in prev),
        )

    @classmethod
    def load(cls, path: str | Path) -> ProblemSet:
        """Read a set written by `save`; a wrong or damaged file is a ValueError."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no problem-set file at {path}.")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path} is not a readable .npz problem set ({exc}).") from None
        schema = str(arrays.get("schema", ""))
        if schema != SCHEMA and schema not in OLD_SCHEMAS:
            raise ValueError(f"{path} is not a problem set of schema {SCHEMA!r} (or of "
                             f"{', '.join(map(repr, OLD_SCHEMAS))}), but of {schema!r}.")
        try:
            return _unpack(arrays)
        except (KeyError, ValueError, IndexError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path} has schema {schema!r} but inconsistent contents: "
                             f"{exc}") from None


def _extreme(pick, values: list[float]) -> float | None:
    """min or max of the measured (non-NaN) values; None where none was measured."""
    measured = [v for v in values if not np.isnan(v)]
    return float(pick(measured)) if measured else None


def _concat(parts) -> np.ndarray:
    parts = [np.asarray(p, dtype=float).ravel() for p in parts]
    return np.concatenate(parts) if parts else np.zeros(0)


class _Reader:
    """Takes consecutive chunks off a flat array, checking nothing is left over."""

    def __init__(self, name: str, flat: np.ndarray) -> None:
        self.name, self.flat, self.pos = name, flat, 0

    def take(self, size: int) -> np.ndarray:
        if self.pos + size > self.flat.size:
            raise ValueError(f"array {self.name!r} is too short")
        chunk = self.flat[self.pos:self.pos + size]
        self.pos += size
        return chunk

    def done(self) -> None:
        if self.pos != self.flat.size:
            raise ValueError(f"array {self.name!r} has {self.flat.size - self.pos} values too many")


_PREV_KEYS = ("prev_J", "prev_v_d", "prev_lower", "prev_upper")


def _unpack(a: dict[str, np.ndarray]) -> ProblemSet:
    count = a["names"].shape[0]
    if "has_previous" in a:  # schema /2: at most one earlier QP
        a = {**a, "history_len": a["has_previous"].astype(np.int64)}
    if "history_len" not in a:  # schema /1: none
        a = {**a, "history_len": np.zeros(count, dtype=np.int64),
             **{key: np.zeros(0) for key in _PREV_KEYS}}
    if "per_arm" not in a:  # schema /3 and older: one v_d (n,) per QP
        a = {**a, "per_arm": np.zeros(count, dtype=bool)}
    if "margin" not in a:  # schema /4 and older: not measured
        a = {**a, "margin": np.full(count, np.nan), "kappa_free": np.full(count, np.nan)}
    if "prev_per_arm" not in a:
        a = {**a, "prev_per_arm": np.zeros(int(np.sum(a["history_len"])), dtype=bool)}
    shared = {"": iter(a["per_arm"].tolist()), "prev_": iter(a["prev_per_arm"].tolist())}
    readers = {key: _Reader(key, a[key]) for key in
               ("J", "v_d", "lower", "upper", "q", "x", "y", "z_box", *_PREV_KEYS)}
    arm_m = _Reader("m", a["m"])
    for key in ("t", "k", "n", "feasible", "history_len", "per_arm", "margin", "kappa_free"):
        if a[key].shape != (count,):
            raise ValueError(f"array {key!r} has shape {a[key].shape}, expected ({count},)")
    if a["prev_per_arm"].shape != (int(np.sum(a["history_len"])),):
        raise ValueError("array 'prev_per_arm' does not match history_len")
    items = []
    for j in range(count):
        k, n = int(a["k"][j]), int(a["n"][j])
        ms = [int(m) for m in arm_m.take(k)]
        take = {key: r.take for key, r in readers.items()} | {"per_arm": shared}
        qp = _read_qp(take, "", n, ms)
        history = tuple(_read_qp(take, "prev_", n, ms) for _ in range(int(a["history_len"][j])))
        configs = tuple(take["q"](m).copy() for m in ms)
        x = y = z = None
        if bool(a["feasible"][j]):
            x, y, z = (take["x"](qp.size).copy(), take["y"](k * n).copy(),
                       take["z_box"](qp.size).copy())
        items.append(ProblemItem(str(a["names"][j]), qp, x, configs, float(a["t"][j]), y, z,
                                 history, float(a["margin"][j]), float(a["kappa_free"][j])))
    for r in (*readers.values(), arm_m):
        r.done()
    return ProblemSet(str(a["scenario"]), float(a["period_s"]), items,
                      json.loads(str(a["meta"])))


def _read_qp(take, prefix: str, n: int, ms: list[int]) -> CoopQP:
    """The next QP (5) off the readers whose keys start with `prefix` (v_d (n,), or (k, n)
    per-arm tasks where its `per_arm` flag says so)."""
    jacs = tuple(take[prefix + "J"](n * m).copy().reshape(n, m) for m in ms)
    rows = len(ms) if next(take["per_arm"][prefix]) else 0
    v_d = take[prefix + "v_d"](max(rows, 1) * n).copy()
    return CoopQP(jacs, v_d.reshape(rows, n) if rows else v_d,
                  tuple(take[prefix + "lower"](m).copy() for m in ms),
                  tuple(take[prefix + "upper"](m).copy() for m in ms))


# --- generation ------------------------------------------------------------------------------
def _fallback_step(jacobians, targets, lower, upper) -> list[np.ndarray]:
    """Clipped least-squares joint speeds g(J_i^+ v_i) for an infeasible item (eq. 8)."""
    return [np.clip(np.linalg.pinv(J) @ v, lo, hi)
            for J, v, lo, hi in zip(jacobians, targets, lower, upper, strict=True)]


def _step_arrays(scenario, q: list[np.ndarray], t: float, need_qp: bool):
    """(qp or None, J_i, v_i (k, n), lower, upper) of QP (5) at (q, t). A plain `Scenario`
    is read array by array (Pinocchio's Jacobians, no CoopQP unless `need_qp`), so a large
    team's rollout costs only its kinematics and solves; any other scenario through its qp."""
    if type(scenario) is not Scenario:
        qp = scenario.qp(tuple(q), t)
        return qp, qp.jacobians, qp.targets, qp.lower, qp.upper
    # the rollout's own float (m,) arrays: Arm.task_jacobian without its input check
    n = scenario.n
    jacs = tuple(pin.computeFrameJacobian(a.model, a.data, qi, a.frame_id,
                                          pin.LOCAL_WORLD_ALIGNED)[:n]
                 for a, qi in zip(scenario.arms, q, strict=True))
    lower, upper = (scenario.bounds(q) if scenario.joint_limits
                    else (scenario.eta_minus, scenario.eta_plus))
    v = scenario.task(t)
    qp = CoopQP(jacs, v, lower, upper) if need_qp else None
    return qp, jacs, np.broadcast_to(v, (len(jacs), n)), lower, upper


def _rollout(scenario, period_s: float, steps: int, need_qp, label: str) -> Iterator[tuple]:
    """(step, t, configurations, qp or None, (x, y, z_box) or None) along the task: the arms
    move by the exact solution (`solve_modules`, warm from the last lambda), by the clipped
    least-squares step where the QP is infeasible. `need_qp(step)` says where a CoopQP is kept."""
    q = [np.array(qi, dtype=float) for qi in scenario.q0]
    lam = None
    for step in range(steps):
        t = step * period_s
        qp, jacs, targets, lower, upper = _step_arrays(scenario, q, t, need_qp(step))
        sols = solve_modules(jacs, targets, lower, upper, lam)
        configs = tuple(qi.copy() for qi in q)
        if all(s.feasible for s in sols):
            moves = [s.theta_dot for s in sols]
            lam = np.array([s.lam for s in sols])
            answer = (np.concatenate(moves), lam.ravel(), np.concatenate([s.mu for s in sols]))
        elif any(s.status == "infeasible" for s in sols):
            moves, lam, answer = _fallback_step(jacs, targets, lower, upper), None, None
        else:  # the reference failed to certify a feasible QP: no honest item to record
            bad = [i for i, s in enumerate(sols) if not s.feasible]
            raise RuntimeError(f"exact reference failed at {label} t = {t}: arm(s) {bad}: "
                               "Newton on eq. (12) did not reach the KKT tolerance")
        yield step, t, configs, qp, answer
        q = [qi + period_s * si for qi, si in zip(q, moves, strict=True)]


def problem_set(scenario, period_s: float = 0.01, count: int = 100, seed: int = 0,
                stride: int = 1, **scenario_kw: Any) -> ProblemSet:
    """The QPs (5) along the scenario's trajectory at t_j = j stride period_s, j < count.

    Args:
        scenario: a Scenario, or a name for `bench.scenarios.registry.make_scenario` (with `seed` and
            `scenario_kw`, e.g. k, m, speed_scale, eta).
        period_s: control period; the arms move theta += period_s * theta_dot* every period.
        count: number of items.
        stride: keep every stride-th sample (to span a long task with few items while the arms
            still move at the fine period).

    Items are named "<scenario>-k<k>-m<m>[-seed<s>][-eta<eta>][-x<speed>][-jl]-<step:04d>"
    (`_name_tag`; built by `bench.names`): the scenario's options that change the QPs
    and the step number at period_s (t = step period_s, not the item's index), so a name
    identifies one problem among all sets sampled at one period, whatever their count or stride:
    "random-k4-m6-seed0-eta1-0007", "transport-k2-m6-eta0.07132-0480".
    """
    if not (_is_number(period_s) and np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be a positive finite time in s, got {period_s!r}.")
    for what, value in (("count", count), ("stride", stride)):
        if not (_is_number(value) and np.isfinite(value) and int(value) == value and value >= 1):
            raise ValueError(f"{what} must be a positive integer, got {value!r}.")
    if isinstance(scenario, str):
        scenario = make_scenario(scenario, seed=seed, **scenario_kw)
    elif scenario_kw:
        raise ValueError("scenario options (" + ", ".join(scenario_kw) + ") apply only when "
                         "the scenario is given by name.")
    q = [np.array(qi, dtype=float) for qi in scenario.q0]
    ms = [qi.size for qi in q]
    prefix = problem_prefix(scenario.name, ms, _name_tag(scenario))
    stride, last = int(stride), int(count) * int(stride) - int(stride)

    def need_qp(step: int) -> bool:  # kept items and the HISTORY steps before each
        return any((step + j) % stride == 0 and step + j <= last for j in range(HISTORY + 1))

    items, history = [], ()
    for step, t, configs, qp, answer in _rollout(scenario, period_s, last + 1, need_qp, prefix):
        if step % stride == 0:
            x, y, z = answer or (None, None, None)
            items.append(ProblemItem(problem_name(prefix, step), qp, x, configs, t, y, z, history))
        if qp is not None:
            history = (*history, qp)[-HISTORY:]
    meta = {"scenario": scenario.name, "seed": seed, "count": int(count),
            "period_s": float(period_s), "stride": int(stride), "ms": ms,
            **_jsonable(scenario_kw)}
    return ProblemSet(scenario.name, float(period_s), items, meta)


def _name_tag(scenario) -> list[str]:
    """Name tokens for what sets a scenario's QPs apart beyond its name, k and m: a uniform
    eta (4 significant digits), a speed_scale other than 1, Remark 1's joint limits."""
    tokens = [f"n{scenario.n}"] if getattr(scenario, "n", 3) != 3 else []
    eta = np.concatenate(getattr(scenario, "eta_plus", ()) or [np.zeros(0)])
    eta_minus = np.concatenate(getattr(scenario, "eta_minus", ()) or [np.zeros(0)])
    if eta.size and np.all(eta == eta[0]) and np.all(eta_minus == -eta[0]):
        tokens.append(f"eta{eta[0]:.4g}")
    speed = getattr(getattr(scenario, "trajectory", None), "speed_scale", 1.0)
    if speed != 1.0:
        tokens.append(f"x{speed:.4g}")
    if getattr(scenario, "joint_limits", False):
        tokens.append("jl")
    return tokens


def _is_number(value: Any) -> bool:
    """A real number (not a bool, string or None)."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _jsonable(kw: dict[str, Any]) -> dict[str, Any]:
    return {key: (list(v) if isinstance(v, tuple | list) else v) for key, v in kw.items()}


def concat_sets(name: str, sets: Sequence[ProblemSet]) -> ProblemSet:
    """One set from several (period_s of the first; each part's meta kept under "parts")."""
    items = [it for s in sets for it in s.items]
    period = sets[0].period_s if sets else 0.0
    return ProblemSet(name, period, items, {"parts": [s.meta for s in sets]})


# --- the benchmark's default sets ------------------------------------------------------------
#: At the paper's eta = 1 rad/s no bound is ever active on its tasks (their joint speeds peak
#: near 0.07 rad/s), which would make a weak benchmark. The default sets therefore keep the
#: paper's paths and speeds and tighten eta to the BENCHMARK_QUANTILE quantile of the samples'
#: largest exact joint speed over one lap at eta = 1: the samples above it then have active
#: bounds, while the task mostly stays feasible.
BENCHMARK_QUANTILE = 0.6
#: Samples of the lap whose speeds set eta: fixed, so a set's eta does not hang on its count.
BENCHMARK_LAP_COUNT = 100


def _lap_stride(scenario, count: int, period_s: float) -> int:
    return max(1, int(scenario.trajectory.duration_s / period_s) // count)


def lap_speeds(scenario, count: int = 100, period_s: float = BENCHMARK_PERIOD_S) -> np.ndarray:
    """Per sample over one lap: the largest |theta_dot*| (rad/s) of the exact solution."""
    stride = _lap_stride(scenario, count, period_s)
    rollout = _rollout(scenario, period_s, (count - 1) * stride + 1, lambda step: False,
                       scenario.name)
    speeds = np.array([np.max(np.abs(answer[0])) for step, _, _, _, answer in rollout
                       if step % stride == 0 and answer is not None])
    if speeds.size == 0:
        raise ValueError(f"scenario {scenario.name} is infeasible along its whole lap.")
    return speeds


def benchmark_scenario(name: str, k: int | None = None, m=None, seed: int = 0,
                       quantile: float = BENCHMARK_QUANTILE, count: int = 100,
                       period_s: float = BENCHMARK_PERIOD_S):
    """The scenario `name` at the paper's speed with eta = the quantile of lap_speeds at eta 1."""
    if not 0 < quantile <= 1:
        raise ValueError(f"quantile must lie in (0, 1], got {quantile}.")
    base = make_scenario(name, k=k, m=m, seed=seed)
    eta = quantile_eta(lap_speeds(base, count, period_s), quantile)
    return make_scenario(name, k=k, m=m, seed=seed, eta=eta)


#: Samples closer than this (relative) count as one when the quantile's gap is chosen.
SAMPLE_GAP = 1e-6


def quantile_eta(speeds: np.ndarray, quantile: float) -> float:
    """The quantile of the lap's peak speeds moved to the middle of the gap between the two
    distinct samples around it (above the largest: 1% above it). An eta equal to a sample
    would put that sample's fastest joint exactly on its bound with a zero multiplier: a
    degenerate QP by construction."""
    s = np.sort(np.asarray(speeds, dtype=float))
    s = s[np.r_[True, np.diff(s) > SAMPLE_GAP * s[1:]]]
    q = float(np.quantile(speeds, quantile))
    j = int(np.searchsorted(s, q, side="right"))  # s[j - 1] <= q < s[j]
    return float(1.01 * s[-1] if j >= s.size else 0.5 * (s[j - 1] + s[j]))


def benchmark_set(name: str, k: int | None = None, m=None, seed: int = 0, count: int = 100,
                  quantile: float = BENCHMARK_QUANTILE, period_s: float = BENCHMARK_PERIOD_S,
                  lap_count: int = BENCHMARK_LAP_COUNT) -> ProblemSet:
    """A default benchmark set: `count` items spread over one lap of benchmark_scenario (eta
    from `lap_count` samples of the lap), the arms moving at period_s in between."""
    scenario = benchmark_scenario(name, k, m, seed, quantile, lap_count, period_s)
    ps = problem_set(scenario, period_s=period_s, count=count, seed=seed,
                     stride=_lap_stride(scenario, count, period_s))
    ps.meta.update(eta=float(np.max(scenario.eta_plus[0])), quantile=quantile, k=k,
                   m=list(m) if isinstance(m, tuple | list) else m, lap_count=int(lap_count))
    return ps
