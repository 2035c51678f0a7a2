"""The generator: rolled-forward problem sets, their exact solutions, .npz round trip."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from bench.problems.agreement import load as agreement_set
from bench.problems.generator import problem_set
from bench.problems.sets import ProblemSet
from bench.world.robots import puma560, serial_arm
from solvers.problem import CoopQP, speed_bounds


@dataclass(frozen=True, eq=False)
class LineTeam:
    """A minimal Scenario: arms moving every end-effector at a constant v_d (eq. 3)."""

    name: str
    arms: tuple
    v: np.ndarray
    eta: float = 1.0

    @property
    def q0(self):
        return tuple(a.nominal.copy() for a in self.arms)

    @property
    def k(self) -> int:
        return len(self.arms)

    def qp(self, q, t, v_d=None):
        bounds = [speed_bounds(a.m, self.eta) for a in self.arms]
        return CoopQP(tuple(a.jacobian(qi) for a, qi in zip(self.arms, q, strict=True)),
                      self.v if v_d is None else v_d,
                      tuple(b[0] for b in bounds), tuple(b[1] for b in bounds))


def _team(v=(0.0, 0.3, 0.1), eta=1.0) -> LineTeam:
    arms = (puma560(base=(-0.7, 0, 0)), serial_arm(5, base=(0.7, 0, 0)))
    return LineTeam("line", arms, np.array(v), eta)


def test_rolls_forward_with_the_exact_solution():
    period = 0.02
    ps = problem_set(_team(), period_s=period, count=6)
    assert len(ps) == 6 and [it.name for it in ps][:2] == ["line-k2-m6_5-0000", "line-k2-m6_5-0001"]
    team = _team()
    for a, b in zip(ps.items[:-1], ps.items[1:], strict=True):
        assert b.t == pytest.approx(a.t + period)
        for qa, qb, xa in zip(a.configurations, b.configurations, a.qp.split(a.solution),
                              strict=True):
            np.testing.assert_allclose(qb, qa + period * xa, atol=1e-15)
        # the QP is the scenario's QP at the item's configurations
        again = team.qp(b.configurations, b.t)
        for J1, J2 in zip(again.jacobians, b.qp.jacobians, strict=True):
            np.testing.assert_array_equal(J1, J2)
    for it in ps:
        assert np.max(it.qp.equality_residuals(it.solution)) < 1e-10
        assert it.qp.bound_violation(it.solution) == 0.0
        np.testing.assert_allclose(it.solution + it.qp.A().T @ it.y + it.z_box, 0, atol=1e-12)


def test_deterministic_and_active_bounds_counted():
    a = problem_set(_team(eta=0.48), period_s=0.05, count=5)
    b = problem_set(_team(eta=0.48), period_s=0.05, count=5)
    for ia, ib in zip(a, b, strict=True):
        np.testing.assert_array_equal(ia.solution, ib.solution)
    s = a.summary()
    assert s["count"] == 5 and s["k"] == 2 and s["m"] == (6, 5)
    assert s["infeasible"] == 0
    assert s["active_share"] > 0  # eta = 0.48 rad/s is tight enough for this speed
    assert 0 < s["sigma_min"] <= s["sigma_max"]
    loose = problem_set(_team(v=(0, 0.01, 0)), period_s=0.05, count=3).summary()
    assert loose["active_share"] == 0.0


def test_infeasible_items_recorded_and_rolled_with_clipped_step():
    ps = problem_set(_team(v=(0, 5.0, 0)), period_s=0.01, count=3)  # 5 m/s: out of reach
    assert all(it.solution is None and it.y is None for it in ps)
    assert ps.summary()["infeasible"] == 3
    first, second = ps.items[0], ps.items[1]
    for J, lo, hi, qa, qb in zip(first.qp.jacobians, first.qp.lower, first.qp.upper,
                                 first.configurations, second.configurations, strict=True):
        step = np.clip(np.linalg.pinv(J) @ first.qp.v_d, lo, hi)
        np.testing.assert_allclose(qb, qa + 0.01 * step, atol=1e-15)


def _qp_arrays(qp: CoopQP) -> tuple[np.ndarray, ...]:
    return (*qp.jacobians, qp.v_d, *qp.lower, *qp.upper)


def test_history_is_the_two_qps_before_on_the_rollout():
    team = _team(eta=0.48)
    dense = problem_set(team, period_s=0.02, count=7)
    strided = problem_set(team, period_s=0.02, count=3, stride=3)  # steps 0, 3, 6
    assert dense[0].history == () and strided[0].history == () and dense[0].previous is None
    assert dense[1].history == (dense[0].qp,)
    for j in range(2, 7):
        assert dense[j].history == (dense[j - 2].qp, dense[j - 1].qp)
        assert dense[j].previous is dense[j - 1].qp
    for j, item in zip((3, 6), strided.items[1:], strict=True):
        assert len(item.history) == 2  # steps j - 2 and j - 1, not the kept items before
        for qp, step in zip(item.history, (j - 2, j - 1), strict=True):
            for u, v in zip(_qp_arrays(qp), _qp_arrays(dense[step].qp), strict=True):
                np.testing.assert_array_equal(u, v)


def test_save_load_round_trip(tmp_path):
    ps = problem_set(_team(v=(0, 0.3, 0.1), eta=0.4), period_s=0.05, count=3)
    bad = problem_set(_team(v=(0, 5.0, 0)), period_s=0.05, count=2)
    mixed = ProblemSet("mixed", 0.05, ps.items + bad.items, {"note": "x"})
    path = tmp_path / "set.npz"
    mixed.save(path)
    back = ProblemSet.load(path)
    assert back.scenario == "mixed" and back.meta == {"note": "x"} and len(back) == 5
    for a, b in zip(mixed, back, strict=True):
        assert a.name == b.name and a.t == b.t
        for name in ("solution", "y", "z_box"):
            va, vb = getattr(a, name), getattr(b, name)
            assert (va is None) == (vb is None)
            if va is not None:
                np.testing.assert_array_equal(va, vb)
        for pa, pb in zip((*a.qp.jacobians, *a.qp.lower, *a.qp.upper, *a.configurations),
                          (*b.qp.jacobians, *b.qp.lower, *b.qp.upper, *b.configurations),
                          strict=True):
            np.testing.assert_array_equal(pa, pb)
        assert len(a.history) == len(b.history)
        for qa, qb in zip(a.history, b.history, strict=True):
            for pa, pb in zip(_qp_arrays(qa), _qp_arrays(qb), strict=True):
                np.testing.assert_array_equal(pa, pb)
    assert [len(it.history) for it in back] == [0, 1, 2, 0, 1]  # each part starts at t = 0
    assert back.summary() == mixed.summary()


def test_older_schemas_load_with_a_shorter_history(tmp_path):
    path = tmp_path / "new.npz"
    new = problem_set(_team(), period_s=0.05, count=2)  # histories of 0 and 1 QPs
    new.save(path)
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    two = tmp_path / "two.npz"  # schema /2: a flag per item for its one earlier QP
    np.savez(two, **{**{key: v for key, v in arrays.items() if key != "history_len"},
                     "has_previous": arrays["history_len"] > 0,
                     "schema": np.array("dualnet-bench/problem-set/2")})
    back = ProblemSet.load(two)
    assert [len(it.history) for it in back] == [0, 1]
    np.testing.assert_array_equal(back[1].previous.jacobians[0], new[0].qp.jacobians[0])
    one = tmp_path / "one.npz"  # schema /1: no earlier QPs
    np.savez(one, **{**{key: v for key, v in arrays.items()
                        if key != "history_len" and not key.startswith("prev_")},
                     "schema": np.array("dualnet-bench/problem-set/1")})
    assert [it.history for it in ProblemSet.load(one)] == [(), ()]
    np.savez(one, **{**arrays, "schema": np.array("dualnet-bench/problem-set/9")})
    with pytest.raises(ValueError, match="problem-set/9"):
        ProblemSet.load(one)


def test_load_refuses_bad_files(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        ProblemSet.load(junk)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match="schema"):
        ProblemSet.load(other)
    good = tmp_path / "good.npz"
    problem_set(_team(), period_s=0.05, count=2).save(good)
    with np.load(good) as data:
        arrays = dict(data)
    arrays["x"] = arrays["x"][:-1]
    broken = tmp_path / "broken.npz"
    np.savez(broken, **arrays)
    with pytest.raises(ValueError, match="inconsistent"):
        ProblemSet.load(broken)
    with pytest.raises(FileNotFoundError):
        ProblemSet.load(tmp_path / "missing.npz")


def test_bad_arguments():
    with pytest.raises(ValueError, match="period_s"):
        problem_set(_team(), period_s=0.0)
    with pytest.raises(ValueError, match="count"):
        problem_set(_team(), count=0)
    with pytest.raises(ValueError, match="by name"):
        problem_set(_team(), speed_scale=2.0)


def test_agreement_set_is_exact_and_varied():
    ps = agreement_set()
    s = ps.summary()
    assert 20 <= s["count"] <= 80
    assert {1, 2, 4} <= set(s["k"])
    assert any(len(set(ms)) > 1 for ms in s["m"])  # a heterogeneous team
    # pose tasks (n = 6 on 6 or 7 joints) turn infeasible before a tightened bound is active
    assert 2 <= s["infeasible"] <= 16
    paper_like = ProblemSet("shared", ps.period_s, [it for it in ps if it.qp.shared_task])
    assert paper_like.summary()["active_share"] >= 0.3
    assert sum(it.qp.n == 6 for it in ps) >= 10
    assert {it.name.split("-")[0] for it in ps} >= {"transport", "tracking", "random"}
    for it in ps:
        if it.feasible:  # the committed answers still satisfy KKT (6)
            assert np.max(it.qp.equality_residuals(it.solution)) < 1e-10
            assert it.qp.bound_violation(it.solution) == 0.0
            np.testing.assert_allclose(it.solution + it.qp.A().T @ it.y + it.z_box, 0,
                                       atol=1e-12)


def test_cli_problems(capsys, tmp_path, monkeypatch):
    from bench.cli.main import main

    monkeypatch.setenv("DUALNET_BENCH_CACHE", str(tmp_path / "cache"))

    out = tmp_path / "one.npz"
    assert main(["problems", "--scenario", "random", "--k", "2", "--m", "4-5", "--count", "3",
                 "--eta", "0.5", "--save", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 problems, k = 2, m = (4, 5)" in text and "active bound" in text
    assert len(ProblemSet.load(out)) == 3
    assert main(["problems", "--count", "2", "--eta", "1", "--save", str(out)]) == 2
    assert "--save writes one set" in capsys.readouterr().err
    assert main(["problems", "--scenario", "singular", "--count", "3", "--save", str(out)]) == 0
    assert "3 problems, k = 2" in capsys.readouterr().out
    assert ProblemSet.load(out).summary()["sigma_min"] < 1e-2
    assert main(["problems", "--paper-bounds"]) == 2
    assert "--paper-bounds applies to --grid" in capsys.readouterr().err


def test_names_are_unique_and_carry_the_options():
    sets = [agreement_set(), problem_set("random", k=1, m=4, count=3, eta=0.5),
            problem_set("random", k=1, m=4, count=3)]
    for ps in sets:
        names = [it.name for it in ps]
        assert len(set(names)) == len(names), ps.scenario
    assert sets[1][2].name == "random-k1-m4-seed0-eta0.5-0002"
    assert sets[2][2].name == "random-k1-m4-seed0-eta1-0002"  # same j, other eta: other name
    strided = problem_set("random", k=1, m=4, count=2, stride=5)
    assert [it.name for it in strided] == ["random-k1-m4-seed0-eta1-0000",
                                           "random-k1-m4-seed0-eta1-0005"]
    np.testing.assert_array_equal(strided[1].qp.jacobians[0],  # same name, same QP
                                  problem_set("random", k=1, m=4, count=6)[5].qp.jacobians[0])
