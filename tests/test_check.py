"""The check itself: each deliberate regression (a mutant solver registered for the test, a
real solver whose Result is corrupted) must fail `dualnet-bench check`; the unmutated solvers
pass; the x bound is tight enough that an answer 10x past an honest one's error fails.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

import solvers
from bench.analysis import check
from bench.measure import metrics
from bench.problems.generator import agreement_set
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
        rows = check.check_agreement([name], "high", pset)
    finally:
        solvers.unregister(name)
    bad = [r for r in rows if not r.ok]
    assert bad, f"{label} passes the check"


@pytest.mark.parametrize("name", ["exact", "osqp", "dualnet", "clarabel", "proxsuite", "daqp"])
def test_unmutated_solvers_pass(name: str, pset) -> None:
    if name not in solvers.available():
        pytest.skip(f"{name} not available")
    rows = check.check_agreement([name], "high", pset)
    assert [r for r in rows if not r.ok] == []
    assert all(r.kkt <= TOL for r in rows if r.feasible and r.found)
    assert all(r.tol == TOL for r in rows)


def test_the_check_reads_the_preset_not_the_solver(pset) -> None:
    # near miss of the x100 mutant: a network set to half the preset's tol still passes
    name = _mutant("mutant:half", lambda p: solvers.make(
        "dualnet", Tolerance("half", get_preset(p).eps_abs / 2)))
    try:
        rows = check.check_agreement([name], "high", pset)
    finally:
        solvers.unregister(name)
    assert all(r.ok for r in rows) and all(r.tol == TOL for r in rows)


def _error_on_infeasible(qp: CoopQP, r: Result) -> Result:
    return Result.failure("error", "gave up") if r.status == "infeasible" else r


def test_an_error_on_an_infeasible_item_fails(pset) -> None:
    name = _mutant("mutant:error", lambda p: Corrupted(solvers.make("exact", p),
                                                       _error_on_infeasible))
    try:
        rows = check.check_agreement([name], "high", pset)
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
    """The n = 3 items (the paper's QPs). On the n = 6 pose items the bound holds but no
    honest answer reaches 10% of it: there it is valid, not tight."""
    return [it for it in pset if it.qp.n == 3]


def test_the_x_bound_holds_and_is_tight(pset) -> None:
    items, past, reach = _tightness(_position_tasks(pset), metrics.x_tolerance)
    assert past == 0  # valid: no honest answer lies outside
    assert reach >= items // 2  # tight: on most items an honest answer reaches 10% of it
    assert _tightness([it for it in pset if it.qp.n == 6], metrics.x_tolerance)[1] == 0


def test_a_bound_ten_times_looser_is_caught(pset) -> None:
    loose = lambda *a: 10 * metrics.x_tolerance(*a)  # noqa: E731 (the mutant)
    items, past, reach = _tightness(_position_tasks(pset), loose)
    assert past == 0 and reach < items // 2  # the tightness test above fails on it


def test_the_x_gate_catches_a_reference_that_disagrees(pset) -> None:
    # a correct solver against a stored x* moved by 10x the bound: KKT passes, x fails
    from dataclasses import replace

    item = next(it for it in pset if it.solution is not None)
    bound = metrics.x_tolerance(item.qp, item.solution, TOL, item.solution)
    moved = item.solution.copy()
    moved[0] += 10 * bound
    row = check.agreement("exact", replace(item, solution=moved))
    assert not row.ok and row.kkt <= TOL and "x differs" in row.reason
    # near miss: moved by a tenth of the bound, it passes
    near = item.solution.copy()
    near[0] += 0.1 * bound
    assert check.agreement("exact", replace(item, solution=near)).ok
