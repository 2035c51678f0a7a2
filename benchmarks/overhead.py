"""What the project's wrappers cost on top of the backend calls an expert would write by hand.

On the same QPs in one run (random teams of m = 6 arms at k = 1, 8, 64, along their paths), for
each native wrapper (osqp, proxsuite, proxsuite-modules, proxsuite-batch, clarabel, daqp, cvxpy),
the network (dualnet: its raw call is its compiled team kernel on the wrapper's own prepared
buffers) and the qpsolvers paths (raw: `qpsolvers.solve_problem` on the prepared Problem) next to the raw
backend calls with the same settings (matrices prepared before the clock, one workspace reused,
only update + solve timed), cold and warm: the median per-call time of the raw call, of the
wrapper's timed region (`Result.runtime`) and of the whole `solver.solve()` call, each with a
95% bootstrap interval. Raw and wrapper calls alternate problem by problem, so load on this
shared machine hits both alike; gc is off, BLAS at one thread. Warm: each timed solve follows an
untimed solve of the QP one period earlier, which both sides start from. Prints, asserts nothing.

Goal per wrapper: its timed region within max(2 us, 10%) of the raw call, judged on a 95%
bootstrap interval of the difference of medians: "met" when its upper end is within the
allowance, "MISSED" when its lower end is past it, "unclear" otherwise.

    .venv/bin/python benchmarks/overhead.py [--k 1 8 64] [--count 20] [--repeats 5]
"""

from __future__ import annotations

import argparse
import gc
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

import solvers
from bench.scenarios.registry import random_team
from solvers.exact import exact_solve
from solvers.problem import CoopQP

WRAPPERS = ("osqp", "proxsuite", "proxsuite-modules", "proxsuite-batch", "clarabel", "daqp",
            "cvxpy", "dualnet", "qpsolvers:osqp", "qpsolvers:proxqp", "qpsolvers:clarabel",
            "qpsolvers:daqp", "qpsolvers:piqp", "qpsolvers:quadprog", "qpsolvers:highs",
            "qpsolvers:scs")
PERIOD_S, STRIDE_S = 1e-3, 0.05  # a warm pair's period; spacing of the pairs along the path


def pairs(k: int, count: int, seed: int = 0) -> list[tuple[CoopQP, CoopQP]]:
    """`count` (previous, current) QP pairs one period apart, spread along random_team's path,
    the team moved by the exact answer (eq. 5) in between."""
    sc = random_team(k, 6, seed=seed)
    q = [np.array(qi) for qi in sc.q0]
    out = []
    for j in range(count):
        t = j * STRIDE_S
        before = sc.qp(q, t)
        x = exact_solve(before).x
        if x is None:
            raise RuntimeError(f"the exact reference found no answer at t = {t:g} s (k = {k}).")
        now = sc.qp([qi + PERIOD_S * xi for qi, xi in zip(q, before.split(x), strict=True)],
                    t + PERIOD_S)
        out.append((before, now))
        q = [qi + STRIDE_S * xi for qi, xi in zip(q, before.split(x), strict=True)]
    return out


# --- the raw calls, written out as an expert would -------------------------------------------
class Raw:
    """One backend workspace: `load(qp)` untimed, then `call(data, warm)` timed (update + solve;
    warm resumes from the backend's own last answer)."""

    def load(self, qp: CoopQP) -> Any:
        raise NotImplementedError

    def call(self, data: Any, warm: bool) -> None:
        raise NotImplementedError

    def keep(self) -> None:
        """Untimed, after the priming solve of a warm pair (default: nothing to keep)."""


class RawOSQP(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import osqp

        self.s = osqp.OSQP()
        _, lo, hi = self.load(qp)
        self.s.setup(sp.identity(qp.size, format="csc"), np.zeros(qp.size), qp.csc((1.0,)).copy(),
                     lo, hi, **solver.settings)  # a copy: OSQP rebinds its matrix's .data
        self.x0, self.y0 = np.zeros(qp.size), np.zeros(qp.k * qp.n + qp.size)
        self.last = None

    def load(self, qp):
        return (qp.csc((1.0,)).data, np.concatenate([qp.b, qp.lb]), np.concatenate([qp.b, qp.ub]))

    def call(self, data, warm):
        A, lo, hi = data
        self.s.update(Ax=A, l=lo, u=hi)
        if warm:
            self.s.warm_start(x=self.last.x, y=self.last.y)
        else:
            self.s.warm_start(x=self.x0, y=self.y0)
        self.last = self.s.solve(raise_error=False)


class RawProxQP(Raw):
    """Warm as the wrapper's warm_mode: "previous" resumes ProxQP's own state, "extrapolate"
    (with one answer known: that answer) passes the last x and y (copied before the clock)."""

    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        self.guess = proxqp.InitialGuess
        self.resume = solver.warm_mode == "previous"
        self.s = self._make(qp, solver.settings)

    @staticmethod
    def _make(qp: CoopQP, settings: dict):
        from proxsuite import proxqp

        s = proxqp.dense.QP(qp.size, qp.k * qp.n, 0, True)
        for key, value in settings.items():
            setattr(s.settings, key, value)
        s.init(np.eye(qp.size), np.zeros(qp.size), qp.A_dense, qp.b, None, None, None, qp.lb,
               qp.ub)
        return s

    def load(self, qp):
        return qp.A_dense, qp.b, qp.lb, qp.ub

    def keep(self) -> None:
        """Untimed, after the priming solve: the start vectors for an "extrapolate" warm call."""
        self.x0, self.y0 = np.array(self.s.results.x), np.array(self.s.results.y)

    def call(self, data, warm):
        A, b, lo, hi = data
        s = self.s
        s.update(A=A, b=b, l_box=lo, u_box=hi)
        if not warm:
            s.settings.initial_guess = self.guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            s.solve()
        elif self.resume:
            s.settings.initial_guess = self.guess.WARM_START_WITH_PREVIOUS_RESULT
            s.solve()
        else:
            s.settings.initial_guess = self.guess.WARM_START
            s.solve(self.x0, self.y0, None)


class RawProxQPModules(RawProxQP):
    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        self.guess = proxqp.InitialGuess
        self.resume = solver.warm_mode == "previous"
        settings = solver._module_settings(qp.k)
        self.s = [self._make(sub, settings) for sub in qp.modules()]

    def load(self, qp):
        return list(zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))

    def keep(self) -> None:
        self.x0 = [(np.array(s.results.x), np.array(s.results.y)) for s in self.s]

    def call(self, data, warm):
        g = self.guess
        if not warm:
            for s, (J, v, lo, hi) in zip(self.s, data, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.EQUALITY_CONSTRAINED_INITIAL_GUESS
                s.solve()
        elif self.resume:
            for s, (J, v, lo, hi) in zip(self.s, data, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.WARM_START_WITH_PREVIOUS_RESULT
                s.solve()
        else:
            for s, (J, v, lo, hi), (x0, y0) in zip(self.s, data, self.x0, strict=True):
                s.update(A=J, b=v, l_box=lo, u_box=hi)
                s.settings.initial_guess = g.WARM_START
                s.solve(x0, y0, None)


class RawClarabel(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import clarabel

        cones = [clarabel.ZeroConeT(qp.k * qp.n), clarabel.NonnegativeConeT(2 * qp.size)]
        self.s = clarabel.DefaultSolver(sp.identity(qp.size, format="csc"), np.zeros(qp.size),
                                        qp.csc((1.0, -1.0)), self.load(qp)[1], cones,
                                        solver.settings)

    def load(self, qp):
        return qp.csc((1.0, -1.0)).data, np.concatenate([qp.b, qp.ub, -qp.lb])

    def call(self, data, warm):
        self.s.update(A=data[0], b=data[1])
        self.s.solve()


class RawDAQP(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import daqp

        N, kn = qp.size, qp.k * qp.n
        self.sense = np.zeros(N + kn, dtype=np.int32)
        self.sense[N:] = 5
        self.m = daqp.Model()
        self.m.settings = solver.settings
        self.m.setup(np.eye(N), np.zeros(N), *self.load(qp), self.sense)

    def load(self, qp):  # DAQP takes writable arrays only
        return (np.array(qp.A_dense), np.concatenate([qp.ub, qp.b]),
                np.concatenate([qp.lb, qp.b]))

    def call(self, data, warm):
        A, bu, bl = data
        if warm:  # DAQP keeps its last working set
            self.m.update(A=A, bupper=bu, blower=bl)
        else:
            self.m.update(A=A, bupper=bu, blower=bl, sense=self.sense)
        self.m.solve()


class RawCVXPY(Raw):
    def __init__(self, solver, qp: CoopQP) -> None:
        import cvxpy as cp

        N = qp.size
        self.backend, self.settings = solver.backend, solver.settings
        self.x = cp.Variable(N)
        self.J, self.b = cp.Parameter((qp.n, N)), cp.Parameter(qp.k * qp.n)
        self.lo, self.hi = cp.Parameter(N), cp.Parameter(N)
        rows = cp.hstack([self.J[:, s] @ self.x[s] for s in qp.slices])
        self.prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(self.x)),
                               [rows == self.b, self.x <= self.hi, self.x >= self.lo])
        self.call(self.load(qp), False)  # compile

    def load(self, qp):
        return np.hstack(qp.jacobians), qp.b, qp.lb, qp.ub

    def call(self, data, warm):
        self.J.value, self.b.value, self.lo.value, self.hi.value = data
        self.prob.solve(solver=self.backend, warm_start=True, **self.settings)


class RawDualNet(Raw):
    """The compiled team kernel on the wrapper's workspace (cold: lambda 0; warm: its own)."""
    def __init__(self, solver, qp: CoopQP) -> None:
        from solvers import _team_kernels as team
        from solvers.dualnet import _entry

        solver.solve(qp)  # makes the shape's workspace
        t = qp.team
        self.net = solver._teams[(t.J.shape, t.ms.data.tobytes())]
        self.kernel, self.predict = _entry(solver.kernel, qp), team.PREDICT

    def load(self, qp):
        t = qp.team
        return t.J, t.lower, t.upper, t.targets

    def call(self, data, warm):
        net = self.net
        if not warm:
            net.lam[:] = 0.0
            net.B[self.predict] = 0.0
        self.kernel(*data, net.B, net.W)


class RawBatch(Raw):
    """solve_in_parallel on the wrapper's batch of per-arm ProxQPs (warm: their own state)."""
    def __init__(self, solver, qp: CoopQP) -> None:
        from proxsuite import proxqp

        from solvers import proxsuite_batch as pb

        self.pb, self.solve_all, self.threads = pb, proxqp.dense.solve_in_parallel, solver.threads
        self.batch = solver._batch(qp)

    def load(self, qp):
        return list(zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))

    def call(self, data, warm):
        self.pb._load(self.batch, data, warm)
        self.solve_all(qps=self.batch.batch, num_threads=self.threads)


class RawQpsolvers(Raw):
    """qpsolvers.solve_problem on the wrapper's prepared Problem; warm: the last x."""
    def __init__(self, solver, qp: CoopQP) -> None:
        import qpsolvers

        self.solver, self.solve = solver, qpsolvers.solve_problem
        self.last = None

    def load(self, qp):
        return self.solver.problem(qp)

    def call(self, data, warm):
        x0 = self.last.x if warm and self.solver.warm_starts and self.last is not None else None
        self.last = self.solve(data, solver=self.solver.backend, initvals=x0,
                               **self.solver.settings)


RAW: dict[str, Callable[..., Raw]] = {
    "osqp": RawOSQP, "proxsuite": RawProxQP, "proxsuite-modules": RawProxQPModules,
    "proxsuite-batch": RawBatch, "clarabel": RawClarabel, "daqp": RawDAQP, "cvxpy": RawCVXPY,
    "dualnet": RawDualNet, **{name: RawQpsolvers for name in WRAPPERS if ":" in name},
}


# --- measurement -----------------------------------------------------------------------------
def measure(name: str, preset: str, problems: Sequence[tuple[CoopQP, CoopQP]], warm: bool,
            repeats: int) -> dict[str, list[float]]:
    """Per-call seconds of the raw calls, the wrapper's timed region and its whole solve()."""
    solver = solvers.make(name, preset)
    raw = RAW[name](solver, problems[0][1])
    times: dict[str, list[float]] = {"raw": [], "runtime": [], "call": []}
    loaded = [(raw.load(a), raw.load(b)) for a, b in problems]
    solver.solve(problems[0][1])  # the wrapper's set-up, outside the measurement
    for (before, now), (raw_before, raw_now) in zip(problems, loaded, strict=True):
        for rep in range(repeats):
            for side in (("raw", "wrap") if rep % 2 == 0 else ("wrap", "raw")):
                if side == "raw":
                    if warm:
                        raw.call(raw_before, False)
                        raw.keep()
                    t0 = time.perf_counter()
                    raw.call(raw_now, warm)
                    times["raw"].append(time.perf_counter() - t0)
                else:
                    start = solver.solve(before) if warm else None
                    t0 = time.perf_counter()
                    result = solver.solve(now, start)
                    times["call"].append(time.perf_counter() - t0)
                    times["runtime"].append(result.runtime)
    return times


def median_ci(values: Sequence[float], rng: np.random.Generator,
              draws: int = 2000) -> tuple[float, float, float]:
    """Median and its 95% bootstrap interval."""
    a = np.asarray(values)
    boot = np.median(rng.choice(a, size=(draws, a.size)), axis=1)
    return float(np.median(a)), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def verdict(raw: Sequence[float], run: Sequence[float], rng: np.random.Generator,
            draws: int = 2000) -> tuple[str, float, float]:
    """("met" | "MISSED" | "unclear", lower, upper) of the 95% bootstrap interval of
    median(run) - median(raw) against the allowance max(2 us, 10% of the raw median)."""
    a, b = np.asarray(raw), np.asarray(run)
    diff = (np.median(rng.choice(b, size=(draws, b.size)), axis=1)
            - np.median(rng.choice(a, size=(draws, a.size)), axis=1))
    lo, hi = (float(np.percentile(diff, q)) for q in (2.5, 97.5))
    allowed = max(2e-6, 0.1 * float(np.median(a)))
    return ("met" if hi <= allowed else "MISSED" if lo > allowed else "unclear"), lo, hi


def fmt(stat: tuple[float, float, float]) -> str:
    m, lo, hi = (1e6 * s for s in stat)
    return f"{m:.1f} [{lo:.1f}, {hi:.1f}]"


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, nargs="+", default=[1, 8, 64])
    parser.add_argument("--count", type=int, default=20, help="QPs (warm pairs) per k")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per QP and side")
    parser.add_argument("--preset", default="high")
    parser.add_argument("--solvers", nargs="+", default=list(WRAPPERS), choices=WRAPPERS)
    args = parser.parse_args(argv)
    names = [n for n in args.solvers if n in solvers.available()]
    rng = np.random.default_rng(0)
    print(f"# wrapper overhead, preset {args.preset}, {args.count} QPs x {args.repeats} repeats "
          f"per cell; {platform.processor() or platform.machine()}, median us [95% CI]")
    print("| k | mode | solver | raw call | timed region | whole solve() | timed/raw | "
          "timed - raw [95% CI] | goal max(2 us, 10%) |")
    print("|---|---|---|---|---|---|---|---|---|")
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in args.k:
            problems = pairs(k, args.count)
            for mode in ("cold", "warm"):
                for name in names:
                    gc.disable()
                    try:
                        t = measure(name, args.preset, problems, mode == "warm", args.repeats)
                    finally:
                        gc.enable()
                    raw, run, call = (median_ci(t[key], rng) for key in ("raw", "runtime", "call"))
                    goal, lo, hi = verdict(t["raw"], t["runtime"], rng)
                    print(f"| {k} | {mode} | {name} | {fmt(raw)} | {fmt(run)} | {fmt(call)} | "
                          f"{run[0] / raw[0]:.3f} | [{1e6 * lo:.2f}, {1e6 * hi:.2f}] | {goal} |",
                          flush=True)


if __name__ == "__main__":
    main()
