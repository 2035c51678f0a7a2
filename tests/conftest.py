"""Shared test doubles (solvers that misbehave on purpose) and tiny QPs (5) built by hand.

Import the builders and doubles with `from conftest import ...`; the `doubles` fixture
registers every double under its `name` for one test.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import replace

import numpy as np
import pytest

import solvers
from bench.problems.sets import ProblemItem, ProblemSet
from solvers.base import Outcome, Result, Solver
from solvers.problem import CoopQP, speed_bounds


# --- tiny QPs -------------------------------------------------------------------------------
def tiny_qp(scale: float = 0.2, v: float = 1.0, k: int = 1) -> CoopQP:
    """k identical arms of m = 3 joints, n = 2, bounds +-10 (no bound active for v <~ 10)."""
    J = np.array([[1.0, scale, 0.5], [0.0, 1.0, -scale]])
    return CoopQP((J,) * k, np.array([v, 0.5 * v]), (np.full(3, -10.0),) * k,
                  (np.full(3, 10.0),) * k)


def random_qp(rng: np.random.Generator, ms=(6,), eta: float = 1.0, n: int = 3) -> CoopQP:
    """Random J_i (n x m_i), a small v_d and bounds +-eta."""
    bounds = [speed_bounds(m, eta=eta) for m in ms]
    return CoopQP([rng.standard_normal((n, m)) for m in ms], 0.1 * rng.standard_normal(n),
                  [b[0] for b in bounds], [b[1] for b in bounds])


def two_arm_qp(scale: float = 0.5, seed: int = 0, ms: tuple[int, ...] = (6, 7)) -> CoopQP:
    """Random J_i (3 x m_i) of two arms, v_d = scale (1, -0.5, 0.2), bounds +-1."""
    rng = np.random.default_rng(seed)
    J = [rng.standard_normal((3, m)) for m in ms]
    return CoopQP(J, scale * np.array([1.0, -0.5, 0.2]), [-np.ones(m) for m in ms],
                  [np.ones(m) for m in ms])


def unbounded(qp: CoopQP) -> tuple[np.ndarray, np.ndarray]:
    """Min-norm x = J^T (J J^T)^-1 v per arm and lam = -(J J^T)^-1 v (eq. 6a, no bound active)."""
    lams = [-np.linalg.solve(J @ J.T, v) for J, v in zip(qp.jacobians, qp.targets, strict=True)]
    xs = [-J.T @ lam for J, lam in zip(qp.jacobians, lams, strict=True)]
    return np.concatenate(xs), np.concatenate(lams)


def tiny_set(label: str, count: int = 3, k: int = 1, infeasible_last: bool = False) -> ProblemSet:
    """`count` tiny QPs with exact answers (the last one infeasible on request); item j keeps
    the QPs of steps j - 2 and j - 1 as its history, as bench.problems.generator does."""
    qps = [tiny_qp(0.2 + 0.1 * j, v=100.0 if infeasible_last and j == count - 1 else 1.0, k=k)
           for j in range(count)]
    items = []
    for j, qp in enumerate(qps):
        x, lam = unbounded(qp)
        feasible = qp.bound_violation(x) == 0
        items.append(ProblemItem(f"{label}-{j:04d}", qp, x if feasible else None,
                                 tuple(np.zeros(3) for _ in range(k)), 0.01 * j,
                                 lam if feasible else None, np.zeros(qp.size) if feasible
                                 else None, tuple(qps[max(0, j - 2):j])))
    return ProblemSet(label, 0.01, items, {})


def same(a: CoopQP, b: CoopQP) -> bool:
    """Same QP (5) by value (CoopQP compares by identity)."""
    return all(np.array_equal(u, v) for u, v in zip(
        (a.A_dense, a.b, a.lb, a.ub), (b.A_dense, b.b, b.lb, b.ub), strict=True))


# --- doubles ----------------------------------------------------------------------------------
def exact_answer(qp: CoopQP) -> Result:
    """The exact reference's answer (solvers.exact) with a network-like time_eps and latency,
    and no clock of its own (runtime NaN), as from a double that overrides `solve`."""
    result = solvers.make("exact", "high").solve(qp)
    return replace(result, runtime=math.nan, solve_time=math.nan, prepare_time=0.0,
                   extras={**result.extras, "time_eps": 2.0, "latency": 1e-7})


class Exact(Solver):
    """Exact answers; records each call as (instance, qp, warm) in `Exact.calls`."""

    name = "t-exact"
    calls: list = []

    def solve(self, qp, warm=None):
        Exact.calls.append((self, qp, warm))
        return exact_answer(qp)

    def run(self, job):  # solve is overridden: the template's hooks are never called
        raise NotImplementedError


class MinNorm(Solver):
    """The min-norm answer (`unbounded`) through the Solver template (untimed prepare, timed
    run, finish), so Result.runtime and Result.previous are the protocol's; "infeasible" where
    that answer breaks a bound; records each call as (instance, qp, warm) in `MinNorm.calls`."""

    name = "t-minnorm"
    calls: list = []

    def solve(self, qp, warm=None):
        MinNorm.calls.append((self, qp, warm))
        return super().solve(qp, warm)

    def run(self, job):
        qp, start = job
        x, lam = unbounded(qp)
        status = "optimal" if qp.bound_violation(x) == 0 else "infeasible"
        return Outcome(status, x, lam, np.zeros(qp.size), 2 if start.cold else 1, 1e-6,
                       {"time_eps": 2.0, "latency": 1e-7})


class Raises(Exact):
    name = "t-raises"

    def solve(self, qp, warm=None):
        raise RuntimeError("backend exploded")


class NaNs(Exact):
    name = "t-nan"

    def solve(self, qp, warm=None):
        return Result(x=np.full(qp.size, np.nan), found=True, status="optimal")


class WrongSize(Exact):
    name = "t-size"

    def solve(self, qp, warm=None):
        return Result(x=np.zeros(qp.size + 1), found=True, status="optimal")


class NotAResult(Exact):
    name = "t-none"

    def solve(self, qp, warm=None):
        return None


class Sleeps(Exact):
    """Sleeps `seconds`, then answers exactly."""

    name = "t-sleeps"
    seconds = 0.3

    def solve(self, qp, warm=None):
        time.sleep(self.seconds)
        return exact_answer(qp)


class Aborts(Exact):
    name = "t-abort"

    def solve(self, qp, warm=None):
        os.abort()


class Interrupts(Exact):
    """Raises KeyboardInterrupt (as Ctrl-C would) on its `after`-th solve (class-wide count)."""

    name = "t-ctrlc"
    count = 0
    after = 4

    def solve(self, qp, warm=None):
        Interrupts.count += 1
        if Interrupts.count == Interrupts.after:
            raise KeyboardInterrupt
        return exact_answer(qp)


class Remembers(Exact):
    """Exact answers; iterations 1 when warm is (by identity) its own last Result, as a stateful
    backend resumes its own state, 2 when given another warm Result, 3 from nothing."""

    name = "t-remembers"

    def __init__(self, preset="mid", **options):
        super().__init__(preset, **options)
        self._last = None

    def solve(self, qp, warm=None):
        result = exact_answer(qp)
        result.iterations = 3 if warm is None else 1 if warm is self._last else 2
        self._last = result
        return result


def cannot_construct(preset="mid", **options):
    raise RuntimeError("cannot construct")


DOUBLES = {cls.name: cls for cls in (Exact, MinNorm, Raises, NaNs, WrongSize, NotAResult,
                                     Sleeps, Aborts, Interrupts, Remembers)}
DOUBLES["t-ctor"] = cannot_construct


@pytest.fixture
def doubles():
    """Every double registered for the test (and unregistered after), counters reset."""
    for name, factory in DOUBLES.items():
        solvers.register(name, factory)
    Exact.calls, MinNorm.calls = [], []
    Interrupts.count, Interrupts.after, Sleeps.seconds = 0, 4, 0.3
    yield DOUBLES
    for name in DOUBLES:
        solvers.unregister(name)


@pytest.fixture(scope="module")
def small_set() -> ProblemSet:
    """Three QPs of a one-arm random team (m = 4) along its path, with exact answers."""
    from bench.problems import generator

    return generator.problem_set("random", k=1, m=4, count=3, period_s=0.01)


#: The CLI flags of a grid that runs in seconds on `small_grid`: one arm, the exact double.
TINY_GRID = ["--scenario", "random", "--k", "1", "--m", "4", "--solvers", "t-exact",
             "--presets", "mid", "--modes", "cold", "--count", "3", "--repeats", "1",
             "--target-time-s", "0"]


def cli_call(argv: list[str], capsys) -> tuple[int, str]:
    """Exit code and stderr of one CLI call (argparse's own exits included)."""
    from bench.cli import main as cli

    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture
def small_grid(monkeypatch, small_set, doubles):
    """Every grid cell is `small_set`, and the test doubles are registered."""
    from bench.run import recipes as sets

    monkeypatch.setattr(sets, "build_set", lambda spec, cfg: small_set)
    yield
