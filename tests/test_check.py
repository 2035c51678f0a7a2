"""The check itself: each deliberate regression (a mutant solver registered for the test, a
real solver whose Result is corrupted) must fail `dualnet-bench check`; the unmutated solvers
pass; the x bound is tight enough that an answer 10x past an honest one's error fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

import solvers
from bench.analysis import check
from bench.measure import distance, metrics
from bench.problems.agreement import load as agreement_set
from solvers import _team_kernels as team
from solvers.base import Result, Solver, Tolerance, get_preset
from solvers.dualnet import DualNet
from solvers.problem import CoopQP

TOL = get_preset("high").eps_abs


@pytest.fixture(scope="module")
def pset():
    return agreement_set()


class Corrupted(Solver):
    """A real solver whose every Result passes through `corrupt(qp, result)`."""

    name = "corrupted"

    def __init__(self, inner: Solver, corrupt: Callable[[CoopQP, Result], Result]) -> None:
        super().__init__(inner.tolerance)
        self.inner, self.corrupt = inner, corrupt

    def run(self, job):  # never called: solve is the inner solver's
        raise NotImplementedError

    def solve(self, qp: CoopQP, warm: Result | None = None) -> Result:
        return self.corrupt(qp, self.inner.solve(qp, warm))


class NoGapRule(DualNet):
    """The network stopping on |r_i|_inf <= tol alone (its gap rule |lambda_i^T r_i| <= tol/k
    removed)."""

    def prepare(self, qp, start):
        job = super().prepare(qp, start)
        job[0].B[team.GAP_TOL] = np.inf
        return job


def _scaled(field: str, factor: float) -> Callable[[CoopQP, Result], Result]:
    def corrupt(qp: CoopQP, r: Result) -> Result:
        value = getattr(r, field)
        if value is not None:
            setattr(r, field, value * factor)
        return r
    return corrupt


def _shift_x(delta: float) -> Callable[[CoopQP, Result], Result]:
    def corrupt(qp: CoopQP, r: Result) -> Result:
        if r.x is not None:
            r.x = r.x + delta
        return r
    return corrupt


def _inside_active_bound(qp: CoopQP, r: Result) -> Result:
    """x moved 1e-5 inside the bound it presses hardest, z_box x1000 to 'explain' it."""
    if r.x is not None and r.z_box is not None and np.any(r.z_box != 0):
        j = int(np.argmax(np.abs(r.z_box)))
        x = r.x.copy()
        x[j] -= 1e-5 * np.sign(r.z_box[j])
        r.x, r.z_box = x, r.z_box * 1000
    return r


def _mutant(name: str, make: Callable[[str], Solver]):
    solvers.register(name, lambda preset="high", **kw: make(preset))
    return name


MUTANTS = {
    "network tol x100": lambda p: solvers.make(
        "dualnet", Tolerance("x100", get_preset(p).eps_abs * 100)),
    "network without its gap rule": lambda p: NoGapRule(p),
    "clarabel x 1e-5 inside an active bound, z_box x1000": lambda p: Corrupted(
        solvers.make("clarabel", p), _inside_active_bound),
    "exact y x1.01": lambda p: Corrupted(solvers.make("exact", p), _scaled("y", 1.01)),
    "proxsuite y x1.01": lambda p: Corrupted(solvers.make("proxsuite", p), _scaled("y", 1.01)),
    "osqp x + 1e-7": lambda p: Corrupted(solvers.make("osqp", p), _shift_x(1e-7)),
    "exact z_box x1.01": lambda p: Corrupted(solvers.make("exact", p), _scaled("z_box", 1.01)),
}


@pytest.mark.parametrize("label", list(MUTANTS))
def test_each_regression_fails_the_check(label: str, pset) -> None:
    name = _mutant(f"mutant:{label}", MUTANTS[label])
    try:
        rows = check.check_agreement([name], "high", "cold", pset)
    finally:
        solvers.unregister(name)
    bad = [r for r in rows if not r.ok]
    assert bad, f"{label} passes the check"


@pytest.mark.parametrize("name", ["exact", "osqp", "dualnet", "clarabel", "proxsuite", "daqp"])
def test_unmutated_solvers_pass(name: str, pset) -> None:
    if name not in solvers.available():
        pytest.skip(f"{name} not available")
    rows = check.check_agreement([name], "high", "cold", pset)
    assert [r for r in rows if not r.ok] == []
    assert all(r.kkt <= TOL for r in rows if r.feasible and r.found and not r.reason)
    assert all(r.tol == TOL for r in rows)


def test_the_check_reads_the_preset_not_the_solver(pset) -> None:
    # near miss of the x100 mutant: a network set to half the preset's tol still passes (on
    # the items where eq. 14 has no documented miss)
    name = _mutant("mutant:half", lambda p: solvers.make(
        "dualnet", Tolerance("half", get_preset(p).eps_abs / 2)))
    kept = [it for it in pset if ("dualnet", it.name) not in check.KNOWN_FAILURES]
    plain = type(pset)("plain", pset.period_s, kept)
    try:
        rows = check.check_agreement([name], "high", "cold", plain)
    finally:
        solvers.unregister(name)
    assert all(r.ok for r in rows) and all(r.tol == TOL for r in rows)


def _error_on_infeasible(qp: CoopQP, r: Result) -> Result:
    return Result.failure("error", "gave up") if r.status == "infeasible" else r


def test_an_error_on_an_infeasible_item_fails(pset) -> None:
    name = _mutant("mutant:error", lambda p: Corrupted(solvers.make("exact", p),
                                                       _error_on_infeasible))
    try:
        rows = check.check_agreement([name], "high", "cold", pset)
    finally:
        solvers.unregister(name)
    bad = [r for r in rows if not r.ok]
    assert bad and all(not r.feasible and "not 'infeasible'" in r.reason for r in bad)


def test_known_failures_stay_honest(pset, monkeypatch) -> None:
    item = next(it for it in pset if it.solution is not None)
    # a listed item that now agrees is a stale entry: fails, naming it
    monkeypatch.setitem(check.KNOWN_FAILURES, ("exact", item.name), "documented miss")
    stale = check.agreement("exact", item)
    assert not stale.ok and "drop it" in stale.reason
    # a listed item answered wrongly (found, x off) is not excused
    name = _mutant("mutant:shift", lambda p: Corrupted(solvers.make("exact", p),
                                                       _shift_x(1e-6)))
    monkeypatch.setitem(check.KNOWN_FAILURES, (name, item.name), "documented miss")
    try:
        wrong = check.agreement(name, item)
    finally:
        solvers.unregister(name)
    assert not wrong.ok and wrong.found


def test_a_known_claim_that_agrees_is_stale_unless_at_the_line(pset, monkeypatch) -> None:
    item = next(it for it in pset if it.solution is not None)
    key = ("exact", item.name, "high")
    monkeypatch.setitem(check.KNOWN_CLAIMS, key, "documented wrong claim")
    stale = check.agreement("exact", item)
    assert not stale.ok and "drop it" in stale.reason
    monkeypatch.setattr(check, "AT_THE_LINE", frozenset({key}))
    assert check.agreement("exact", item).ok
    monkeypatch.setattr(check, "AT_THE_LINE", frozenset({("exact", item.name, "mid")}))
    assert not check.agreement("exact", item).ok  # another preset's entry does not excuse it


def test_a_solver_that_cannot_be_made_fails_loudly(pset) -> None:
    def broken(preset="high", **kw):
        raise TypeError("not ported")

    solvers.register("mutant:broken", broken)
    try:
        row = check.agreement("mutant:broken", pset[0])
    finally:
        solvers.unregister("mutant:broken")
    assert not row.ok and "could not make" in row.reason


# --- the x bound: valid for honest answers, and within 10x of them -------------------------
def _honest_answer(qp: CoopQP, x_star: np.ndarray, j: int) -> tuple[np.ndarray, float]:
    """The exact answer of QP (5) with a multiplier 0.9 tol / d_j put on joint j's nearer bound
    (d_j away at x*): a linear term, solved exactly by substitution u = x + q. Its residuals
    pass at tol (gap 0.9 tol); returns x and its largest residual."""
    d_lo, d_hi = x_star[j] - qp.lb[j], qp.ub[j] - x_star[j]
    q = np.zeros(qp.size)
    q[j] = 0.9 * TOL / min(d_lo, d_hi) * (1.0 if d_hi < d_lo else -1.0)
    qs = qp.split(q)
    shifted = CoopQP(qp.jacobians,
                     np.array([t + J @ s for t, J, s in zip(qp.targets, qp.jacobians, qs,
                                                                strict=True)]),
                     tuple(lo + s for lo, s in zip(qp.lower, qs, strict=True)),
                     tuple(hi + s for hi, s in zip(qp.upper, qs, strict=True)))
    r = solvers.make("exact", "high").solve(shifted)
    x = r.x - q
    return x, max(metrics.kkt_residuals(qp, x, r.y, r.z_box + q))


def _tightness(pset, bound: Callable[..., float]) -> tuple[int, int, int]:
    """(items, items whose honest answer lies past the bound, items where one reaches 10% of
    it), over the feasible items, each joint free at x*."""
    past = reach = items = 0
    for item in pset:
        if item.solution is None:
            continue
        qp, xs = item.qp, item.solution
        gap = np.minimum(xs - qp.lb, qp.ub - xs)
        joints = np.flatnonzero(gap > 1e-6)
        ratios = []
        for j in joints:
            x, kkt = _honest_answer(qp, xs, int(j))
            assert kkt <= TOL
            ratios.append(float(np.max(np.abs(x - xs))) / bound(qp, xs, TOL, x))
        items += 1
        past += any(r > 1 for r in ratios)
        reach += any(r >= 0.1 for r in ratios)
    return items, past, reach


def _position_tasks(pset) -> list:
    """The n = 3 items of the scenarios (the paper's QPs; the drawn envelope teams have too
    many joints for one exact solve per joint). On the n = 6 pose items the bound holds but
    no honest answer reaches 10% of it: there it is valid, not tight."""
    return [it for it in pset if it.qp.n == 3 and not it.name.startswith("envelope")]


def test_the_x_bound_holds_and_is_tight(pset) -> None:
    items, past, reach = _tightness(_position_tasks(pset), distance.x_tolerance)
    assert past == 0  # valid: no honest answer lies outside
    assert reach >= items // 2  # tight: on most items an honest answer reaches 10% of it
    assert _tightness([it for it in pset if it.qp.n == 6 and it.qp.size <= 40],
                      distance.x_tolerance)[1] == 0


def test_a_bound_ten_times_looser_is_caught(pset) -> None:
    loose = lambda *a: 10 * distance.x_tolerance(*a)  # noqa: E731 (the mutant)
    items, past, reach = _tightness(_position_tasks(pset), loose)
    assert past == 0 and reach < items // 2  # the tightness test above fails on it


def test_the_x_gate_catches_a_reference_that_disagrees(pset) -> None:
    # a correct solver against a stored x* moved by 10x the bound: KKT passes, x fails
    from dataclasses import replace

    item = next(it for it in pset if it.solution is not None)
    bound = distance.x_tolerance(item.qp, item.solution, TOL, item.solution)
    moved = item.solution.copy()
    moved[0] += 10 * bound
    row = check.agreement("exact", replace(item, solution=moved))
    assert not row.ok and row.kkt <= TOL and "x differs" in row.reason
    # near miss: moved by a tenth of the bound, it passes
    near = item.solution.copy()
    near[0] += 0.1 * bound
    assert check.agreement("exact", replace(item, solution=near)).ok


# --- regressions outside the old set's envelope, each caught by `check` alone --------------
@pytest.fixture(scope="module")
def small(pset):
    """A scenario item with active bounds and history, a k = 8 team of up to 30 joints with
    active bounds past the fourth arm and the eighth joint, a pose team, an infeasible team."""
    from bench.problems.sets import ProblemSet

    names = ("random-k4-m7-seed0-eta0.1049-0235", "envelope-mixed8-k8-n3-0001",
             "envelope-pose6-k6-n6-0003", "envelope-infeasible7-k7-n3-0007")
    return ProblemSet("small", 0.01, [it for it in pset if it.name in names])


def _clipped_pinv(J, v, lo, hi):
    return np.clip(np.linalg.pinv(J) @ v, lo, hi)


_EXACT: dict[bytes, tuple] = {}


class Exactish(Solver):
    """The exact reference through the template, with a hook to plant one bug."""

    name = "mutant"

    def prepare(self, qp, start):
        return qp, start

    def answer(self, qp: CoopQP, start) -> tuple:
        key = b"".join(a.tobytes() for a in (*qp.jacobians, qp.v_d, *qp.lower, *qp.upper))
        if key not in _EXACT:  # the mutants share their exact answers: a fast test
            r = solvers.make("exact", "high").solve(qp)
            _EXACT[key] = r.status, r.x, r.y, r.z_box
        return _EXACT[key]

    def run(self, job):
        from solvers.base import Outcome

        qp, start = job
        return Outcome(*self.answer(qp, start))


class ArmsPastFour(Exactish):
    def answer(self, qp, start):  # arms past the fourth: clipped J^+ v, bounds' duals lost
        status, x, y, z = super().answer(qp, start)
        if x is not None and qp.k > 4:
            parts = qp.split(x)
            for i in range(4, qp.k):
                parts[i] = _clipped_pinv(qp.jacobians[i], qp.targets[i], qp.lower[i],
                                         qp.upper[i])
            x = np.concatenate(parts)
        return status, x, None, None


class JointsPastEight(Exactish):
    def answer(self, qp, start):  # bounds of joints past the eighth ignored
        wide = CoopQP(qp.jacobians, qp.v_d, [np.r_[lo[:8], lo[8:] - 1e3] for lo in qp.lower],
                      [np.r_[hi[:8], hi[8:] + 1e3] for hi in qp.upper])
        status, x, y, z = super().answer(wide, start)
        return status, x, None, None


class WarmLeak(Exactish):
    def answer(self, qp, start):  # warm: hands back the last period's answer
        if start.x is not None:
            return "optimal", start.x, start.y, start.z_box
        return super().answer(qp, start)


class Writes(Exactish):
    def prepare(self, qp, start):  # loosens the bounds of the QP it is handed, in its caches
        for key, side in (("lower", -1e-2), ("upper", 1e-2)):
            qp.__dict__[key] = tuple(b + side for b in qp.__dict__[key])
        return qp, start


class PrepareWork(Exactish):
    def prepare(self, qp, start):  # the solve in the untimed prepare
        r = solvers.make("exact", "high").solve(qp)
        return qp, (r.status, r.x, r.y, r.z_box)

    def run(self, job):
        from solvers.base import Outcome

        return Outcome(*job[1])


class SleepsUntimed(Exactish):
    def convert(self, out):  # 50 ms of untimed work per call
        import time

        time.sleep(0.05)
        return out


def _clock(value: float):
    class Clock(Exactish):
        def finish(self, *args):
            r = super().finish(*args)
            r.runtime = value
            return r
    return Clock


class MaxIterFound(Exactish):
    def finish(self, *args):
        r = super().finish(*args)
        r.status = "max_iter" if r.found else r.status
        return r


class FlippedBoxDuals(Exactish):
    def answer(self, qp, start):
        status, x, y, z = super().answer(qp, start)
        return status, x, y, None if z is None else -z


def _low_mid_x100(preset: str) -> Solver:
    eps = get_preset(preset).eps_abs
    return solvers.make("dualnet", Tolerance("wrong", eps * 100) if preset != "high" else preset)


REGRESSIONS = {
    "arms past the fourth": ArmsPastFour,
    "joints past the eighth": JointsPastEight,
    "tolerance x100 at low and mid only": _low_mid_x100,
    "warm-start leak": WarmLeak,
    "found = True with status max_iter": MaxIterFound,
    "NaN runtime": _clock(math.nan),
    "negative runtime": _clock(-2e-6),
    "runtime above its call time": _clock(10.0),
    "writes into the problem's cached arrays": Writes,
    "work in the untimed prepare": PrepareWork,
    "50 ms of untimed work per call": SleepsUntimed,
    "z_box sign flipped": FlippedBoxDuals,
}


def _check(name: str, make, pset, **kw) -> list:
    solvers.register(name, lambda preset="high", **o: make(preset))
    try:
        return check.check_agreement([name], pset=pset, **kw)
    finally:
        solvers.unregister(name)


@pytest.mark.parametrize("label", list(REGRESSIONS))
def test_each_envelope_regression_fails_the_check(label: str, small) -> None:
    rows = _check(f"mutant:{label}", REGRESSIONS[label], small)
    assert check.failures(rows), f"{label} passes the check"


def test_the_unmutated_template_passes_every_preset_and_mode(small) -> None:
    rows = _check("mutant:none", Exactish, small)  # the near miss of every mutant above
    assert check.failures(rows) == [] and {r.mode for r in rows} == {"cold", "warm"}
    assert {r.preset for r in rows} == {"low", "mid", "high"}


def test_the_old_envelope_and_one_preset_miss_these(small) -> None:
    old = type(small)("old", 0.01, [it for it in small if it.qp.k <= 4])
    for make in (ArmsPastFour, JointsPastEight):
        assert check.failures(_check("mutant:old", make, old)) == []
    assert check.failures(_check("mutant:high", _low_mid_x100, small, presets="high")) == []
    assert check.failures(_check("mutant:cold", WarmLeak, small, modes="cold")) == []


def test_a_writer_does_not_reach_the_next_solver(small) -> None:
    solvers.register("mutant:writes", lambda preset="high", **o: Writes(preset))
    try:
        rows = check.check_agreement(["mutant:writes", "exact"], "high", "cold", small)
    finally:
        solvers.unregister("mutant:writes")
    assert all(r.ok for r in rows if r.solver == "exact")
    assert any(not r.ok for r in rows if r.solver == "mutant:writes")


def test_an_undeclared_backend_is_reported_not_gated(small, monkeypatch, capsys) -> None:
    from bench.cli.main import main

    monkeypatch.setattr("bench.problems.agreement.load", lambda: small)
    name = "qpsolvers:cvxopt"  # as if cvxopt were installed, and disagreed
    solvers.register(name, lambda preset="high", **o: Corrupted(
        solvers.make("exact", preset), _shift_x(1e-3)))
    try:
        code = main(["check", "--solvers", f"exact,{name}", "--preset", "high", "--no-warm"])
        out = capsys.readouterr().out
        assert code == 0 and "ungated, disagrees qpsolvers:cvxopt" in out
        assert "not gated (not declared by the project): qpsolvers:cvxopt" in out
        monkeypatch.setattr(check, "declared", lambda: frozenset({"cvxopt", "qpsolvers"}))
        assert main(["check", "--solvers", name, "--preset", "high", "--no-warm"]) == 1
    finally:
        solvers.unregister(name)


def test_untimed_work_is_judged_in_cpu_time_and_waiting_in_wall_time():
    """On a busy machine preemption stalls an honest call's wall clock by milliseconds outside
    its timed region (measured: 4.1 ms against a 0.4 ms runtime beside two spinning
    processes): not work. Work moved out of the clock shows in CPU time, a sleep in wall time;
    each limit has its near miss."""
    from bench.measure.timing import UNTIMED_FLOOR_S, UNTIMED_WALL_FLOOR_S, outside_the_clock

    assert outside_the_clock(4e-4, 5e-5, 4.1e-3) == ""  # the busy machine's honest call
    assert outside_the_clock(1e-5, 2e-3, 2.1e-3)  # a solve in prepare: CPU
    assert outside_the_clock(1e-5, 1e-4, 5e-2)  # a 50 ms sleep in convert: wall
    assert outside_the_clock(1e-5, 0.99 * UNTIMED_FLOOR_S, 0.99 * UNTIMED_WALL_FLOOR_S) == ""
    assert outside_the_clock(1e-5, 1.01 * UNTIMED_FLOOR_S, 1e-3)
    assert outside_the_clock(1e-5, 1e-5, 1.01 * UNTIMED_WALL_FLOOR_S)
    assert outside_the_clock(1e-3, 9e-3, 9e-3) == ""  # within 10x a slow timed region
    assert outside_the_clock(1e-3, 1.1e-2, 1.1e-2)
