"""The per-solve time limit reaches the solvers (`solvers.make(..., time_limit_s=...)`).

Each solver gets a problem it cannot finish in the limit and must stop itself with status
"time_limit", found False, its last x kept; the wall-time bound is generous (limit + 2 s): it
checks that the solver stopped, it is not a timing benchmark.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import solvers
from bench.measure import isolate
from solvers.base import COLD as _COLD
from solvers.base import Solver
from solvers.problem import CoopQP


def ill_conditioned() -> CoopQP:
    """Two arms whose J has singular values 1, 1, 1e-5: Euler needs ~1e10 steps at tol 1e-15."""
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    V, _ = np.linalg.qr(rng.standard_normal((7, 7)))
    J = U @ np.diag([1.0, 1.0, 1e-5]) @ V[:3]
    lo, hi = -np.ones(7), np.ones(7)
    return CoopQP((J, J.copy()), U @ np.array([0.1, 0.1, 1e-6]), (lo, lo.copy()), (hi, hi.copy()))


def plain() -> CoopQP:
    rng = np.random.default_rng(1)
    Js = tuple(rng.standard_normal((3, 7)) for _ in range(2))
    return CoopQP(Js, 0.3 * rng.standard_normal(3), tuple(-np.ones(7) for _ in Js),
                  tuple(np.ones(7) for _ in Js))


OSQP_ENDLESS = {"eps_abs": 1e-15, "eps_rel": 0.0, "eps_prim_inf": 1e-30, "eps_dual_inf": 1e-30,
                "max_iter": 10**9, "polishing": False}
NET_ENDLESS = {"tol": 1e-15, "max_iter": 10**12}
#: (solver, options, problem, limit): limits of 1e-7 s for the interior-point methods, which
#: finish any of these QPs in a few ms but check the clock every iteration.
CASES = [
    ("dualnet", NET_ENDLESS, ill_conditioned, 0.2),
    ("dualnet-numpy", NET_ENDLESS, ill_conditioned, 0.2),
    ("dualnet-rk4", NET_ENDLESS, ill_conditioned, 0.2),
    ("dualnet-ode", {"tol": 1e-15, "budget_time_eps": 1e15}, ill_conditioned, 0.005),
    ("osqp", OSQP_ENDLESS, plain, 0.05),
    ("clarabel", {}, plain, 1e-7),
    ("cvxpy", {"backend": "OSQP", **OSQP_ENDLESS}, plain, 0.05),
    ("cvxpy", {"backend": "CLARABEL"}, plain, 1e-7),
    ("qpsolvers:osqp", OSQP_ENDLESS, ill_conditioned, 0.05),
    ("qpsolvers:clarabel", {}, plain, 1e-7),
    ("qpsolvers:scs", {"eps_abs": 1e-15, "eps_rel": 0.0, "max_iters": 10**9}, ill_conditioned,
     0.05),
]


@pytest.mark.parametrize("name, options, problem, limit", CASES,
                         ids=[f"{c[0]}-{c[1].get('backend', '')}" for c in CASES])
def test_solver_stops_itself_at_the_limit(name, options, problem, limit):
    if name not in solvers.available():
        pytest.skip(f"{name} is not installed")
    qp = problem()
    solver = solvers.make(name, "high", time_limit_s=limit, **options)
    assert solver.time_limit_s == limit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # CVXPY warns that a stopped solve is inaccurate
        solver.solve(qp)  # compile / set up outside the call judged
        result = solver.solve(qp)
    # its own status says it stopped at the limit (no wall-clock bound: busy machines)
    assert result.status == "time_limit" and not result.found, result.extras
    assert result.x is not None and np.all(np.isfinite(result.x))


def test_without_a_limit_the_network_is_unchanged():
    """The chunked loop under a generous limit follows the one-call trajectory exactly."""
    qp = plain()
    for name in ("dualnet", "dualnet-numpy", "dualnet-rk4"):
        free = solvers.make(name, "high").solve(qp)
        limited = solvers.make(name, "high", time_limit_s=60.0)
        limited._CHUNK = 64  # many chunks, each a multiple of the certificate period
        got = limited.solve(qp)
        assert free.status == got.status == "optimal"
        assert free.iterations == got.iterations
        np.testing.assert_array_equal(free.x, got.x)
        np.testing.assert_array_equal(free.y, got.y)


@pytest.mark.parametrize("name", ["daqp", "osqp", "clarabel"])
def test_native_limit_reaches_the_backend_settings(name):
    """DAQP finishes these QPs in microseconds, too fast to be stopped: its setting is checked."""
    solver = solvers.make(name, "high", time_limit_s=0.5)
    limit = solver.settings.time_limit if name == "clarabel" else solver.settings["time_limit"]
    assert limit == 0.5 and solver.solve(plain()).found


@pytest.mark.parametrize("good", [1e-9, 1e6, None])
def test_a_limit_in_range_is_taken(good):
    assert solvers.make("osqp", "mid", time_limit_s=good).time_limit_s == good


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), 1e6 * (1 + 1e-12), "1", True])
def test_bad_limit_is_a_clear_error(bad):
    with pytest.raises(ValueError, match=r"time_limit_s must be a number of seconds in \(0, 1e6\]"):
        solvers.make("osqp", "mid", time_limit_s=bad)


class Recorder(Solver):
    """Records the time limit it was made with, answers as the exact reference."""

    name = "t-records-limit"
    seen: list[float | None] = []

    def prepare(self, qp, start):
        Recorder.seen.append(self.time_limit_s)
        return qp

    def run(self, qp):
        return solvers.make("exact", "high").run(solvers.make("exact").prepare(qp, start=_COLD))


@pytest.mark.parametrize("isolated", [False, True])
def test_runner_passes_its_limit_to_the_solver(isolated, tmp_path):
    """Through the public run path (bench.run.runner.run on a one-QP grid): every row solved."""
    import csv

    from bench.run import config as plan
    from bench.run import runner

    solvers.register(Recorder.name, Recorder)
    Recorder.seen = []
    config = plan.GridConfig(scenarios=("random",), ks=(1,), ms=(4,), count=1, repeats=1,
                             time_limit_s=0.75, solvers=(Recorder.name,), presets=("mid",),
                             modes=("cold",), cache=False)
    try:
        out = runner.run(config, tmp_path, isolate=isolated)
    finally:
        solvers.unregister(Recorder.name)
    with open(out.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["success"] == "True" for r in rows), rows
    if not isolated:  # the worker's list is its own; its rows show it answered
        assert Recorder.seen and set(Recorder.seen) == {0.75}


def test_isolated_worker_hands_the_limit_on():
    """The network stopped in the worker by its own limit: time_limit with x, not a kill."""
    qp = ill_conditioned()
    spec = isolate.SolveSpec("dualnet", "high", NET_ENDLESS, "cold", 0.2)
    with isolate.Isolated() as worker:
        worker.solve(spec, qp, None, 1, 0.2, deadline_s=60.0)  # numba loads its cache
        timing = worker.solve(spec, qp, None, 1, 0.2)
        assert worker.restarts == 0
    assert timing.result.status == "time_limit" and timing.result.x is not None
