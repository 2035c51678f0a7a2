"""Speed of the network against expertly called QP solvers, like for like. Prints, asserts nothing.

One run, BLAS at one thread, gc off while timing. Each case is a sequence of QPs; every
contender keeps its own state and answers, and the contenders take turns QP by QP (period by
period), so load changes hit them alike. Per-call times are perf_counter intervals around the
timed call only; medians with 95% bootstrap intervals (over QPs, paired for ratios).

- kernel against raw backend calls, both on arrays prepared before the clock: the network's
  compiled team call (`solvers._team_kernels`), `daqp.solve`, one OSQP workspace (update +
  warm_start + solve), one dense ProxQP (update + solve, from its own last state and from the
  extrapolated x, y), one Clarabel solver (update + solve). In warm mode every contender gets
  its own two previous answers: the network extrapolates 2 lambda_k - lambda_{k-1} (guarded),
  OSQP and ProxQP start from 2 a_k - a_{k-1}, DAQP from the bounds active in 2 z_k - z_{k-1};
  Clarabel (interior point) takes no warm start;
- full path against full path: `solvers.make(name, "high").solve(qp, warm)`.

Cases: (a) the 5.1 square (both Puma 560 as one team, k = 2) at T_s = 1 ms, warm, along the
trajectory; (b) 20 unrelated well-conditioned one-arm Puma 560 QPs, cold; (c) a random team of
k = 64 six-joint arms, warm along its path. --scale: the team call against k (serial, parallel
on 1 thread and on all cores) beside the measured per-module latency.

    .venv/bin/python benchmarks/speed.py [--periods 1500] [--repeats 20] [--scale]
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import time
from pathlib import Path

import clarabel
import daqp
import numpy as np
import osqp
import scipy.sparse as sp
from proxsuite import proxqp
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import solvers  # noqa: E402
from bench.world.robots import puma560  # noqa: E402
from bench.scenarios.registry import paper_transport, random_team  # noqa: E402
from solvers import _team_kernels as team  # noqa: E402
from solvers.base import WarmStart  # noqa: E402
from solvers.problem import CoopQP, speed_bounds  # noqa: E402

TOL = 1e-9
NATIVE = ("osqp", "proxsuite", "clarabel", "daqp")
RNG = np.random.default_rng(0)


def predict(now: np.ndarray | None, before: np.ndarray | None) -> np.ndarray | None:
    """2 a_k - a_{k-1} where both answers exist, else a_k (None: none yet)."""
    return now if now is None or before is None else 2.0 * now - before


class Contender:
    """One way of solving: `load` (untimed) puts a QP and the warm start from the contender's
    own two last answers into its input, `call` is the timed call, `keep` reads the answer."""

    raw = False

    def __init__(self, name: str) -> None:
        self.name, self.failed = name, 0
        self.reset()

    def reset(self) -> None:
        """Forget the answers (a new pass over the QPs starts cold)."""
        self.last: tuple = (None, None, None)  # x, y, z of the last answer
        self.before: tuple = (None, None, None)

    def remember(self, ok: bool, x, y, z) -> None:
        self.failed += not ok
        self.before, self.last = self.last, (x, y, z)

    def start(self, warm: bool) -> tuple:
        """The extrapolated (x, y, z) start, or Nones (cold)."""
        if not warm:
            return None, None, None
        return tuple(predict(a, b) for a, b in zip(self.last, self.before, strict=True))


class Kernel(Contender):
    """The network's compiled team call on its prepared workspace (`DualNet.run` alone)."""

    def __init__(self, name: str, threads: int | None = None) -> None:
        super().__init__(name)
        self.net = solvers.make("dualnet" if threads is None else "dualnet-parallel", "high",
                                **({} if threads is None else {"threads": threads}))
        self.latencies: list[float] = []

    def load(self, qp: CoopQP, warm: bool) -> None:
        y, y_prev = (self.last[1], self.before[1]) if warm else (None, None)
        self.job = self.net.prepare(qp, WarmStart(y=y, y_prev=y_prev))
        self.qp = qp

    def call(self) -> None:
        space, J, lo, hi, V = self.job
        space.call(J, lo, hi, V, space.B, space.W)

    def keep(self) -> None:
        space = self.job[0]
        B = space.B
        self.latencies.append(float(B[team.LATENCY]))
        self.remember(B[team.STATUS] == 0, None, B[space.y].copy(), None)


class Path_(Contender):
    """The full path: `solvers.make(name, "high").solve(qp, warm)`."""

    def __init__(self, name: str, solver: str) -> None:
        super().__init__(name)
        self.solver = solvers.make(solver, "high")

    def reset(self) -> None:
        super().reset()
        self.result = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.warm = qp, self.result if warm else None

    def call(self) -> None:
        self.out = self.solver.solve(self.qp, self.warm)

    def keep(self) -> None:
        self.result = self.out
        self.failed += not self.out.found


class RawDAQP(Contender):
    """`daqp.solve` on writable copies; warm: the bounds active in 2 z_k - z_{k-1}."""

    raw = True

    def __init__(self) -> None:
        super().__init__("daqp.solve raw")

    def load(self, qp: CoopQP, warm: bool) -> None:
        N, kn = qp.size, qp.k * qp.n
        self.H, self.f, self.A = np.eye(N), np.zeros(N), np.array(qp.A_dense)
        self.bu = np.concatenate([qp.ub, qp.b])
        self.bl = np.concatenate([qp.lb, qp.b])
        self.sense = np.zeros(N + kn, dtype=np.int32)
        self.sense[N:] = 5  # equalities
        z = self.start(warm)[2]
        if z is not None:
            self.sense[:N] = np.where(z > 0, 1, np.where(z < 0, 3, 0))
        self.N = N

    def call(self) -> None:
        self.out = daqp.solve(self.H, self.f, self.A, self.bu, self.bl, self.sense,
                              primal_tol=TOL, dual_tol=TOL)

    def keep(self) -> None:
        x, _, flag, info = self.out
        self.remember(flag in (1, 2), x, None, np.array(info["lam"][:self.N]))


class RawOSQP(Contender):
    """One OSQP workspace: update(Ax, l, u) + warm_start(x, y) + solve."""

    raw = True

    def __init__(self) -> None:
        super().__init__("osqp raw")
        self.solver = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.A = qp.csc((1.0,))
        self.l, self.u = np.concatenate([qp.b, qp.lb]), np.concatenate([qp.b, qp.ub])
        x, y, z = self.start(warm)
        self.x0 = np.zeros(qp.size) if x is None else x
        self.y0 = np.zeros(self.A.shape[0]) if y is None else np.concatenate([y, z])
        self.qp = qp

    def call(self) -> None:
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(sp.identity(self.qp.size, format="csc"), np.zeros(self.qp.size),
                              self.A, self.l, self.u, verbose=False, polishing=True,
                              max_iter=100_000, eps_abs=TOL, eps_rel=0.0)
        else:
            self.solver.update(Ax=self.A.data, l=self.l, u=self.u)
        self.solver.warm_start(x=self.x0, y=self.y0)
        self.out = self.solver.solve(raise_error=False)

    def keep(self) -> None:
        res, kn = self.out, self.qp.k * self.qp.n
        self.remember(res.info.status_val == 1, np.array(res.x), np.array(res.y[:kn]),
                      np.array(res.y[kn:]))


class RawProxQP(Contender):
    """One dense ProxQP: update + solve, from its own last state (resume) or from the
    extrapolated x, y (ProxQP 0.8 takes no box duals as a start)."""

    raw = True

    def __init__(self, resume: bool) -> None:
        super().__init__(f"proxsuite raw ({'resume' if resume else 'extrapolated'})")
        self.resume, self.solver = resume, None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.x0, self.y0 = qp, *self.start(warm)[:2]
        self.warm = warm and self.x0 is not None

    def call(self) -> None:
        qp, G = self.qp, proxqp.InitialGuess
        s = self.solver
        if s is None:
            s = self.solver = proxqp.dense.QP(qp.size, qp.k * qp.n, 0, True)
            for key, value in {"verbose": False, "eps_abs": TOL, "eps_rel": 0.0,
                               "check_duality_gap": True, "eps_duality_gap_abs": TOL,
                               "eps_duality_gap_rel": 0.0, "max_iter": 1000}.items():
                setattr(s.settings, key, value)
            s.init(np.eye(qp.size), np.zeros(qp.size), qp.A_dense, qp.b, None, None, None,
                   qp.lb, qp.ub)
        else:
            s.update(A=qp.A_dense, b=qp.b, l_box=qp.lb, u_box=qp.ub)
        if not self.warm:
            s.settings.initial_guess = G.EQUALITY_CONSTRAINED_INITIAL_GUESS
            s.solve()
        elif self.resume:
            s.settings.initial_guess = G.WARM_START_WITH_PREVIOUS_RESULT
            s.solve()
        else:
            s.settings.initial_guess = G.WARM_START
            s.solve(self.x0, self.y0, None)

    def keep(self) -> None:
        r = self.solver.results
        self.remember(r.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED, np.array(r.x),
                      np.array(r.y), np.array(r.z))


class RawClarabel(Contender):
    """One Clarabel solver (presolve off): update(A, b) + solve; no warm start (IPM)."""

    raw = True

    def __init__(self) -> None:
        super().__init__("clarabel raw")
        self.solver = None

    def load(self, qp: CoopQP, warm: bool) -> None:
        self.qp, self.A = qp, qp.csc((1.0, -1.0))
        self.b = np.concatenate([qp.b, qp.ub, -qp.lb])

    def call(self) -> None:
        qp = self.qp
        if self.solver is None:
            settings = clarabel.DefaultSettings()
            for key, value in {"verbose": False, "presolve_enable": False,
                               "input_sparse_dropzeros": False, "tol_feas": TOL,
                               "tol_gap_abs": TOL, "tol_gap_rel": 0.0}.items():
                setattr(settings, key, value)
            cones = [clarabel.ZeroConeT(qp.k * qp.n), clarabel.NonnegativeConeT(2 * qp.size)]
            self.solver = clarabel.DefaultSolver(sp.identity(qp.size, format="csc"),
                                                 np.zeros(qp.size), self.A, self.b, cones,
                                                 settings)
        else:
            self.solver.update(A=self.A.data, b=self.b)
        self.out = self.solver.solve()

    def keep(self) -> None:
        self.remember(self.out.status == clarabel.SolverStatus.Solved, np.array(self.out.x),
                      None, None)


RAW = {"daqp": RawDAQP, "osqp": RawOSQP, "proxsuite resume": lambda: RawProxQP(True),
       "proxsuite extrapolated": lambda: RawProxQP(False), "clarabel": RawClarabel}


def interval(ts: np.ndarray, other: np.ndarray | None = None, n: int = 1000) -> tuple:
    """(median, lo, hi) of ts, or of median(ts) / median(other) paired by index; 95%."""
    ts = np.asarray(ts)
    idx = RNG.integers(0, ts.size, (n, ts.size))
    if other is None:
        boot = np.median(ts[idx], axis=1)
        return float(np.median(ts)), *np.percentile(boot, (2.5, 97.5))
    other = np.asarray(other)
    boot = np.median(ts[idx], axis=1) / np.median(other[idx], axis=1)
    return float(np.median(ts) / np.median(other)), *np.percentile(boot, (2.5, 97.5))


def us(stat: tuple) -> str:
    return f"{stat[0] * 1e6:8.2f} us [{stat[1] * 1e6:.2f}, {stat[2] * 1e6:.2f}]"


def x_ratio(stat: tuple) -> str:
    return f"{stat[0]:.2f} x [{stat[1]:.2f}, {stat[2]:.2f}]"


def roll_out(sc, periods: int, period_s: float, start: int = 0) -> list[CoopQP]:
    """The scenario's QPs, the team moved by the network's own output each period."""
    q = [np.array(qi, dtype=float) for qi in sc.q0]
    net, warm, out = solvers.make("dualnet", "high"), None, []
    for s in range(start + periods):
        qp = sc.qp(q, s * period_s)
        warm = net.solve(qp, warm)
        if not warm.found:
            raise RuntimeError(f"the network failed at t = {s * period_s:g} s ({warm.status}).")
        q = [qi + period_s * x for qi, x in zip(q, qp.split(warm.x), strict=True)]
        if s >= start:
            out.append(qp)
    return out


def unrelated_puma(count: int) -> list[CoopQP]:
    """`count` one-arm Puma 560 QPs at random poses with sigma_min(J) >= 0.1 (well
    conditioned), |v_d| = 0.1 m/s in a random direction, the paper's bounds |theta_dot| <= 1."""
    arm, out = puma560(), []
    lo, hi = speed_bounds(6)
    while len(out) < count:
        q = RNG.uniform(-np.pi, np.pi, 6)
        J = arm.jacobian(q)
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.1:
            continue
        v = RNG.standard_normal(3)
        out.append(CoopQP((J,), 0.1 * v / np.linalg.norm(v), (lo,), (hi,)))
    return out


def race(qps: list[CoopQP], contenders: list[Contender], rounds: int, warm: bool) -> dict:
    """Per-call seconds of each contender, QP by QP in turn, `rounds` passes over `qps`."""
    times = {c.name: [] for c in contenders}
    for c in contenders:
        c.reset()
        c.load(qps[0], warm)
        c.call()  # first-call set-up (compilation, factorisation) out of the sample
        c.keep()
    for _ in range(rounds):
        for c in contenders:
            c.reset()
        for qp in qps:
            for c in contenders:
                c.load(qp, warm)
                t0 = time.perf_counter()
                c.call()
                times[c.name].append(time.perf_counter() - t0)
                c.keep()
    return {name: np.array(ts) for name, ts in times.items()}


def contenders() -> list[Contender]:
    """The kernel, the raw calls, and the full paths of dualnet and the native wrappers."""
    out: list[Contender] = [Kernel("dualnet kernel")]
    out += [make() for make in RAW.values()]
    names = ["dualnet"] + [n for n in NATIVE if n in solvers.available()]
    return out + [Path_(f"{n} solve", n) for n in names]


def report(title: str, times: dict, contenders: list[Contender]) -> None:
    print(f"\n{title}")
    for c in contenders:
        print(f"  {c.name:32s} {us(interval(times[c.name]))}   failed {c.failed}")
    raw = {c.name: float(np.median(times[c.name])) for c in contenders
           if c.raw and c.failed == 0}
    full = {c.name: float(np.median(times[c.name])) for c in contenders
            if isinstance(c, Path_) and c.failed == 0 and not c.name.startswith("dualnet")}
    net = times["dualnet solve"]
    for group, cands in (("raw call", raw), ("full path", full)):
        if not cands:
            print(f"  no {group} solved every QP")
            continue
        best = min(cands, key=cands.get)
        print(f"  fastest native {group} ({best}) / dualnet full path: "
              f"{x_ratio(interval(times[best], net))}")
    print("  dualnet full path / dualnet kernel: "
          f"{x_ratio(interval(net, times['dualnet kernel']))}")


def case(title: str, qps: list[CoopQP], rounds: int, warm: bool) -> dict:
    cs = contenders()
    times = race(qps, cs, rounds, warm)
    report(title, times, cs)
    return times


def converged_k1() -> None:
    """Goal: at k = 1 on a converged start, solve within 3 us of the kernel, <= 4 us in all."""
    qp = unrelated_puma(1)[0]
    kernel, full = Kernel("dualnet kernel"), Path_("dualnet solve", "dualnet")
    times = race([qp] * 2000, [kernel, full], 1, True)
    k, f = times["dualnet kernel"], times["dualnet solve"]
    print("\nk = 1, converged start (the same QP again, warm from its own answer)")
    print(f"  dualnet kernel {us(interval(k))}   dualnet solve {us(interval(f))}")
    print(f"  solve - kernel {(np.median(f) - np.median(k)) * 1e6:.2f} us (goal <= 3 us); "
          f"solve in all {np.median(f) * 1e6:.2f} us (goal <= 4 us)")


def scale(ks: list[int], periods: int) -> None:
    """Per-call time of the team call vs k: serial, parallel on 1 thread and on all cores."""
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    print(f"\nscale: random teams of 7-joint arms, warm along the path ({periods} periods at "
          f"1 ms), per call; latency = the slowest module's measured wall time")
    print(f"  {'k':>5s} {'serial kernel':>30s} {'parallel 1 thread':>30s} "
          f"{f'parallel {cores} threads':>30s} {'speed-up':>20s} {'latency serial':>16s} "
          f"{'dualnet solve':>16s}")
    for k in ks:
        qps = roll_out(random_team(k, 7, seed=0), periods, 1e-3)
        cs = [Kernel("serial"), Kernel("parallel1", threads=1),
              Kernel("parallel", threads=cores), Path_("solve", "dualnet")]
        times = race(qps, cs, max(1, 64 // periods), True)
        lat = np.median(cs[0].latencies)
        print(f"  {k:5d} {us(interval(times['serial'])):>30s} "
              f"{us(interval(times['parallel1'])):>30s} {us(interval(times['parallel'])):>30s} "
              f"{x_ratio(interval(times['serial'], times['parallel'])):>20s} "
              f"{lat * 1e6:13.2f} us {np.median(times['solve']) * 1e6:13.2f} us")
    print("  goals: k = 1024 warm <= 1 ms per call; parallel speed-up >= 1.7 x on 2 cores at "
          "k >= 64")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=1500, help="periods of case (a)")
    ap.add_argument("--start-s", type=float, default=11.5,
                    help="where case (a) starts on the square (default: across a corner)")
    ap.add_argument("--repeats", type=int, default=20, help="passes over case (b)'s QPs")
    ap.add_argument("--team-periods", type=int, default=200, help="periods of case (c)")
    ap.add_argument("--scale", action="store_true", help="only the scale table")
    ap.add_argument("--ks", type=int, nargs="*", default=[1, 4, 16, 64, 256, 1024])
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}; python {platform.python_version()}; "
          f"tolerance {TOL:g}")
    with threadpool_limits(1):
        gc.disable()
        try:
            if args.scale:
                scale(args.ks, 16)
                return
            start = int(round(args.start_s / 1e-3))
            square = roll_out(paper_transport(), args.periods, 1e-3, start)
            case(f"(a) 5.1 square, k = 2, T_s = 1 ms, warm, {args.periods} periods from "
                 f"{args.start_s:g} s", square, 1, True)
            case(f"(b) 20 unrelated Puma 560 QPs, k = 1, cold, {args.repeats} passes",
                 unrelated_puma(20), args.repeats, False)
            case(f"(c) random team, k = 64, m = 6, warm, {args.team_periods} periods",
                 roll_out(random_team(64, 6, seed=0), args.team_periods, 1e-3), 1, True)
            converged_k1()
        finally:
            gc.enable()


if __name__ == "__main__":
    main()
