"""The QPs (5) a scenario produces along its trajectory, each with its exact solution.

`problem_set` samples the task at t_j = j period_s and rolls the arms forward with the exact
solution, theta <- theta + period_s theta_dot* (explicit Euler on eq. 2; the clipped step
g(J_i^+ v_d) of eq. 8 where a QP is infeasible). Each item keeps its `history`: the QPs at
t - 2 period_s and t - period_s of the same rollout, which warm mode solves before the timed
solve. The set and its file: `bench.problems.sets`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from bench.names import problem_name, problem_prefix
from bench.problems.sets import ProblemItem, ProblemSet
from bench.scenarios.registry import BENCHMARK_PERIOD_S, Scenario, make_scenario
from solvers.exact import solve_modules
from solvers.problem import CoopQP

#: Earlier QPs of the rollout each item keeps (t - 2 period_s, t - period_s).
HISTORY = 2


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
        scenario: a Scenario, or a name for `bench.scenarios.registry.make_scenario` (with
            `seed` and `scenario_kw`, e.g. k, m, speed_scale, eta).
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
