"""Large teams: the stacked exact solve, the array rollout, the scale grid and its report."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bench.analysis import scale as report_scale
from bench.problems import generator
from bench.run import scale
from bench.run.config import GridConfig
from bench.scenarios import registry as scenarios
from solvers.exact import solve_module, solve_modules


def _team_qp(k: int = 24, m=7, seed: int = 0):
    sc = scenarios.random_team(k, m, seed=seed)
    return sc.qp(tuple(np.array(q) for q in sc.q0), 0.0)


@pytest.mark.parametrize("scale_v", [1.0, 12.0, 400.0])
def test_solve_modules_certifies_what_solve_module_does(scale_v):
    """Feasible, partly bound-active and infeasible teams (v scaled): every arm's answer
    is solve_module's (same status, iterations; x, lambda, mu to rounding)."""
    qp = _team_qp(24, (4, 6, 7) * 8)  # three shapes: three stacks
    targets = qp.targets * scale_v
    rng = np.random.default_rng(1)
    lam0 = 0.01 * rng.standard_normal(targets.shape)
    fast = solve_modules(qp.jacobians, targets, qp.lower, qp.upper, lam0)
    slow = [solve_module(J, v, lo, hi, l0) for J, v, lo, hi, l0 in
            zip(qp.jacobians, targets, qp.lower, qp.upper, lam0, strict=True)]
    assert [a.status for a in fast] == [b.status for b in slow]
    assert [a.iterations for a in fast] == [b.iterations for b in slow]
    for a, b in zip(fast, slow, strict=True):
        if b.feasible:
            np.testing.assert_allclose(a.theta_dot, b.theta_dot, atol=1e-12)
            np.testing.assert_allclose(a.lam, b.lam, atol=1e-10)
            np.testing.assert_allclose(a.mu, b.mu, atol=1e-10)
            assert a.kkt <= 1e-10
    expected = {1.0: {"optimal"}, 12.0: {"optimal", "infeasible"}, 400.0: {"infeasible"}}
    assert {b.status for b in slow} == expected[scale_v]  # each case is what it claims


def test_a_stack_that_trusts_unfinished_steps_is_caught(monkeypatch):
    """Near miss: stacked Newton that calls every module done after one step; the comparison
    with solve_module must see it."""
    from solvers import exact

    real = exact._stacked_newton

    def hasty(J, v, lo, hi, lam, max_iter):
        lam, x, iters, ok = real(J, v, lo, hi, lam, 1)
        s = -np.einsum("knm,kn->km", J, lam)
        return lam, np.minimum(np.maximum(s, lo), hi), iters, np.ones_like(ok)

    qp = _team_qp(8)
    monkeypatch.setattr(exact, "_stacked_newton", hasty)
    fast = solve_modules(qp.jacobians, qp.targets, qp.lower, qp.upper)
    slow = [solve_module(J, v, lo, hi) for J, v, lo, hi in
            zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True)]
    worst = max(np.max(np.abs(a.theta_dot - b.theta_dot)) for a, b in
                zip(fast, slow, strict=True))
    assert worst > 1e-6


class Proxy:
    """The same scenario seen only through its qp(q, t): the generic path of the rollout."""

    def __init__(self, scenario) -> None:
        self._sc = scenario

    def __getattr__(self, name):
        return getattr(self._sc, name)


def test_the_array_rollout_equals_the_scenarios_own_qps():
    """Fast path (arrays, QPs only where kept) = generic path (scenario.qp every step), item
    by item, history included; the near miss below shows the comparison can tell."""
    sc = scenarios.random_team(6, 7)
    fast = generator.problem_set(sc, period_s=0.05, count=3, stride=4)
    slow = generator.problem_set(Proxy(sc), period_s=0.05, count=3, stride=4)
    assert [it.name for it in fast] == [it.name for it in slow]

    def same(a, b) -> bool:
        return all(np.array_equal(x, y) for x, y in zip(a.jacobians, b.jacobians, strict=True)
                   ) and np.array_equal(a.targets, b.targets)

    for a, b in zip(fast, slow, strict=True):
        assert same(a.qp, b.qp) and len(a.history) == len(b.history)
        assert all(same(h, g) for h, g in zip(a.history, b.history, strict=True))
        np.testing.assert_array_equal(a.solution, b.solution)
    assert not same(fast[1].qp, fast[1].history[-1])  # a QP one period earlier differs


def test_dense_solvers_are_capped_by_the_estimate():
    assert scale.dense_fits(64, 7, memory=1e12) and not scale.dense_fits(256, 7, memory=1e12)
    assert not scale.dense_fits(16, 7, memory=1e5)  # memory decides too
    cfg = scale.scale_config(memory=1e12)
    assert cfg.max_k == {"proxsuite": 64, "daqp": 64}
    assert [s.k for s in cfg.sets()] == list(scale.SCALE_KS) and cfg.ms == (7,)


def test_a_dense_grid_beyond_memory_is_refused_with_the_estimate():
    cfg = GridConfig(scenarios=("random",), ks=(4096,), ms=(7,), solvers=("proxsuite",))
    with pytest.raises(ValueError, match=r"proxsuite at k = 4096 would need about 2\d\.\d GB"):
        scale.check_dense(cfg, memory=16e9)
    scale.check_dense(cfg, memory=64e9)  # the near miss: it fits


def test_unknown_grid_is_one_sentence():
    with pytest.raises(ValueError, match="unknown grid 'huge'; choose one of scale"):
        scale.named_grid("huge")


def _frame(costs: dict[str, tuple[float, float]], ks=(1, 4, 16, 64)) -> pd.DataFrame:
    """Rows of a scale sweep with runtime = c k^p per solver."""
    rows = [{"scenario": "random", "success": True, "mode": "warm", "preset": "mid", "m": "7",
             "k": k, "solver": s, "runtime": c * k ** p, "call_time": 2 * c * k ** p}
            for s, (c, p) in costs.items() for k in ks]
    return pd.DataFrame(rows)


def test_fitted_exponents_and_crossover():
    med, what = report_scale.scale_frame(_frame({"dualnet": (1e-5, 1.0),
                                                 "osqp": (1e-3, 0.5)}))
    assert "7-joint" in what
    table = med.pivot(index="k", columns="solver", values="runtime")
    ks = table.index.to_numpy(float)
    assert report_scale.fit_exponent(ks, table["dualnet"].to_numpy()) == pytest.approx(1.0)
    assert report_scale.fit_exponent(ks, table["osqp"].to_numpy()) == pytest.approx(0.5)
    # 1e-5 k = 1e-3 sqrt(k)  <=>  k = 1e4: outside 1..64, no crossover
    assert report_scale.crossovers(med) == []


def test_crossover_is_interpolated_on_log_axes():
    med, _ = report_scale.scale_frame(_frame({"dualnet": (1e-4, 1.0),
                                              "osqp": (4e-4, 0.0)}))
    (peer, k, fast), = report_scale.crossovers(med)
    assert k == pytest.approx(4.0) and fast == "osqp"  # 1e-4 k = 4e-4 at k = 4
    near, _ = report_scale.scale_frame(_frame({"dualnet": (1e-4, 1.0), "osqp": (1e-5, 0.0)}))
    assert report_scale.crossovers(near) == []  # the near miss: osqp faster everywhere


def test_section_needs_three_sizes(tmp_path):
    few = _frame({"dualnet": (1e-5, 1.0)}, ks=(1, 4))
    assert report_scale.section([("host a", few)], tmp_path) == ""
    text = report_scale.section([("host a", _frame({"dualnet": (1e-5, 1.0),
                                                    "dualnet-parallel": (6e-6, 1.0),
                                                    "osqp": (1e-3, 0.5)}))], tmp_path)
    assert "| dualnet |" in text and "Parallel speed-up" in text and "1.67x" in text
    assert (tmp_path / "scale_runtime.png").is_file()
