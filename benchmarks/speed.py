"""Speed of the network against expertly called QP solvers, like for like. Prints, asserts nothing.

One run, BLAS at one thread, gc off while timing, OpenMP waiting passively. Each case is a
sequence of QPs; every contender keeps its own state and answers, and the contenders take turns
QP by QP (period by period, in a new random order each time), so load changes and the caches a
heavy solver leaves behind hit them alike. Per-call times are perf_counter
intervals around the timed call only; medians with 95% bootstrap intervals (over QPs, paired
for ratios). The contenders are in benchmarks/contenders.py:

- kernel against raw backend calls, both on arrays prepared before the clock: the network's
  compiled team call (`solvers._team_kernels`), one `daqp.Model` (update + solve, resuming its
  own working set), one OSQP workspace (update + warm_start + solve), one dense ProxQP (update
  + solve, from its own last state and from the extrapolated x, y), one Clarabel solver
  (update + solve). In warm mode the network extrapolates 2 lambda_k - lambda_{k-1}
  (guarded), OSQP and ProxQP start from 2 a_k - a_{k-1}; Clarabel (interior point) takes no
  warm start;
- the thin controller API (`solvers.team_api`, `solvers.team_peers`): the whole call a
  controller makes, its data copied in from per-arm arrays, checked, solved (NetworkTeam,
  DaqpTeam, OsqpTeam, ProxqpTeam, ClarabelTeam), and the network's on data already in its
  buffers (as the raw calls get theirs: `NetworkTeam.step()`); in cold cases also the network's
  whole call with cold_start="least-norm" (each module from the dual of the least-norm answer,
  as DAQP starts cold from its equalities; the default starts from lambda = 0);
- full path against full path: `solvers.make(name, preset).solve(qp, warm)`.

The thin API's goals are judged like for like: the network on its buffers against the raw
`daqp.Model` call (data written before the clock on both sides), and the network's whole call
against the fastest native library's through the same API (the caller's per-arm arrays copied
in inside the clock on both sides). Case (d) also runs the
serial kernel on two workspaces at once, one per thread: what this machine gives two threads
doing independent serial work, the ceiling of any parallel speed-up here.

Cases: (a) the 5.1 square (both Puma 560 as one team, k = 2) at T_s = 1 ms, warm, along the
trajectory, in the race and again in turns of 100 periods back to back (each contender's
caches warm: a control thread doing nothing else between solves); (b) 20 unrelated
well-conditioned one-arm Puma 560 QPs, cold; (c) a random team of
k = 64 six-joint arms, warm along its path; (d) k = 1024 random 7-joint arms, warm, preset mid,
against the peers that fit (sparse OSQP, Clarabel). --scale: the team call against k (serial,
parallel on 1 thread and on all cores, parallel efficiency) beside the measured latency.

    .venv/bin/python benchmarks/speed.py [--periods 1500] [--repeats 20] [--scale]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before anything loads OpenMP

import argparse  # noqa: E402
import gc  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import solvers  # noqa: E402
from bench.scenarios.registry import paper_transport, random_team  # noqa: E402
from bench.world.robots import puma560  # noqa: E402
from benchmarks.contenders import (  # noqa: E402
    LEAST_NORM,
    RAW,
    TOL,
    CodeWarmed,
    Contender,
    GivenCall,
    Kernel,
    Path_,
    RawClarabel,
    RawOSQP,
    SideBySide,
    thin,
)
from solvers.problem import CoopQP, speed_bounds  # noqa: E402

NATIVE = ("osqp", "proxsuite", "clarabel", "daqp")
RNG = np.random.default_rng(0)
#: Each goal's line with its verdict, printed again together at the end.
GOALS: list[str] = []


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


def row(name: str, ts: np.ndarray, failed: int) -> str:
    """Median with its interval, and the best call (under load, the nearest to an idle
    machine's median)."""
    return f"  {name:32s} {us(interval(ts))}   best {np.min(ts) * 1e6:9.2f} us   failed {failed}"


def x_ratio(stat: tuple) -> str:
    return f"{stat[0]:.2f} x [{stat[1]:.2f}, {stat[2]:.2f}]"


def goal(name: str, stat: tuple, bound: float, at_least: bool, text: str, shown: str,
         undecidable: str | None = None) -> None:
    """Print (and keep for the summary) a goal's figure with its 95% interval and a verdict:
    met when the whole interval meets the bound, missed when none of it does; `shown` is the
    bound as the goal states it; `undecidable`: why this machine cannot judge it (then the
    verdict)."""
    lo, hi = stat[1], stat[2]
    met, missed = (lo >= bound, hi < bound) if at_least else (hi <= bound, lo > bound)
    word = "met" if met else "missed" if missed else "inconclusive (the interval straddles it)"
    if undecidable and not met:
        word = f"not decidable here ({undecidable})"
    line = (f"  GOAL {name}: {text} (goal {'>=' if at_least else '<='} {shown}): {word}; "
            f"load {os.getloadavg()[0]:.2f}")
    GOALS.append(line)
    print(line)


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


def race(qps: list[CoopQP], contenders: list[Contender], rounds: int, warm: bool,
         block: int = 1) -> dict:
    """Per-call seconds of each contender, `rounds` passes over `qps`, taking turns block by
    block in a new random order for each block: with `block` 1, QP by QP (the call right after
    a heavy solver's pays for the caches it left: a loop with other work between solves);
    with more, each contender solves `block` consecutive QPs back to back in its turn (its
    code and data stay in the caches: a control thread doing nothing else between solves),
    while the turns still spread the machine's changes of speed over all of them."""
    times = {c.name: [] for c in contenders}
    for c in contenders:
        c.reset()
        c.load(qps[0], warm)
        c.call()  # first-call set-up (compilation, factorisation) out of the sample
        c.keep()
    order, shuffle = list(contenders), np.random.default_rng(1).shuffle
    for _ in range(rounds):
        for c in contenders:
            c.reset()
        for first in range(0, len(qps), block):
            shuffle(order)  # a new order per block: no contender always runs after a heavy one
            for c in order:
                for qp in qps[first:first + block]:
                    c.load(qp, warm)
                    t0 = time.perf_counter()
                    c.call()
                    times[c.name].append(time.perf_counter() - t0)
                    c.keep()
    return {name: np.array(ts) for name, ts in times.items()}


def contenders(cold: bool = False) -> list[Contender]:
    """The kernel, the raw calls, the thin API, and the full paths of dualnet and the natives
    (`cold`: the thin API's least-norm cold start too)."""
    out: list[Contender] = [Kernel("dualnet kernel")]
    out += [make() for make in RAW.values()] + thin(cold=cold)
    names = ["dualnet"] + [n for n in NATIVE if n in solvers.available()]
    return out + [Path_(f"{n} solve", n) for n in names]


def median(times: dict, name: str) -> float:
    return float(np.median(times[name]))


def report(title: str, times: dict, contenders: list[Contender],
           whole: tuple[str, float] | None = None) -> None:
    print(f"\n{title}   (load {os.getloadavg()[0]:.2f} at the end)")
    for c in contenders:
        print(row(c.name, times[c.name], c.failed))
    raw = {c.name: median(times, c.name) for c in contenders
           if c.raw and c.failed == 0 and " thin " not in c.name and
           not c.name.startswith("dualnet")}
    full = {c.name: median(times, c.name) for c in contenders
            if isinstance(c, Path_) and c.failed == 0 and not c.name.startswith("dualnet")}
    net = times["dualnet solve"]
    for group, cands in (("raw call", raw), ("full path", full)):
        if not cands:
            print(f"  no {group} solved every QP")
            continue
        best = min(cands, key=cands.get)
        print(f"  fastest native {group} ({best}) / dualnet full path: "
              f"{x_ratio(interval(times[best], net))}")
        if group == "raw call":
            for name in ("dualnet thin (whole call)", "dualnet thin (on buffers)"):
                print(f"  fastest native raw call ({best}) / {name}: "
                      f"{x_ratio(interval(times[best], times[name]))}")
    peer = fastest_peer(times, contenders)
    if peer is not None:
        if whole is not None:
            whole_goals(times, peer, *whole)
        else:
            print(f"  fastest native thin whole call ({peer}) / dualnet thin (whole call): "
                  f"{x_ratio(interval(times[peer], times['dualnet thin (whole call)']))}")
    print("  dualnet full path / dualnet kernel: "
          f"{x_ratio(interval(net, times['dualnet kernel']))}; dualnet full path in all "
          f"{np.median(net) * 1e6:.2f} us")


def fastest_peer(times: dict, contenders: list[Contender]) -> str | None:
    """The native library whose thin whole call has the lowest median (None: none solved
    every QP)."""
    peers = [c.name for c in contenders if c.name.endswith("thin (whole call)") and
             not c.name.startswith("dualnet") and c.failed == 0]
    return min(peers, key=lambda p: median(times, p)) if peers else None


#: Periods a contender solves back to back in its turn in the warm-cache protocol.
WARM_BLOCK = 100


def warm_caches(qps: list[CoopQP], passes: int, name: str, bound: float) -> None:
    """The thin API's goal with warm caches (`race` in blocks of `WARM_BLOCK` periods): the
    network's kernel, thin calls and the natives' (raw `daqp.Model`, thin whole calls)."""
    cs = [Kernel("dualnet kernel"), RAW["daqp"]()] + thin()
    times = race(qps, cs, passes, True, block=WARM_BLOCK)
    print(f"\n(a, warm caches) the same periods, {passes} passes, each contender solving "
          f"{WARM_BLOCK} periods back to back in its turn: its caches stay warm, as in a "
          f"control thread that does nothing else between solves   (load "
          f"{os.getloadavg()[0]:.2f} at the end)")
    for c in cs:
        print(row(c.name, times[c.name], c.failed))
    peer = fastest_peer(times, cs)
    if peer is None:
        GOALS.append(f"  GOAL {name}: no native thin whole call solved every QP: missed")
        print(GOALS[-1])
        return
    whole_goals(times, peer, name, bound)


def code_warmed(qps: list[CoopQP]) -> None:
    """A diagnostic of case (a)'s race: how much of the network's call on buffers is its code
    coming back into the caches (the same call after an untimed call of another team)."""
    cs = contenders() + [CodeWarmed("dualnet on buffers, code warm")]
    times = race(qps, cs, 1, True)
    print(f"\n(a, code warm) the race of (a) with the network's call on buffers also made right "
          f"after an untimed step() of another team of the same shape (its code in the "
          f"caches, its data not)   (load {os.getloadavg()[0]:.2f} at the end)")
    for c in cs:
        if c.name in ("daqp.Model raw", "dualnet thin (on buffers)",
                      "dualnet on buffers, code warm"):
            print(row(c.name, times[c.name], c.failed))
    stat = interval(times["dualnet thin (on buffers)"], times["dualnet on buffers, code warm"])
    print(f"  dualnet thin (on buffers) / the same, code warm: {x_ratio(stat)}")


def whole_parts(qps: list[CoopQP]) -> None:
    """A diagnostic of case (a) with warm caches: what the network's thin whole call is made
    of, from the medians of one race (`WARM_BLOCK` periods a turn): the Python around its
    compiled call, numba's dispatch on the caller's arrays, the copy-in; and the whole-call
    ratio against DAQP's if the network's call had no Python around it."""
    cs = [RAW["daqp"](), *thin()[:3], GivenCall("dualnet given call, no Python"),
          GivenCall("numba dispatch alone", dispatch=True)]
    times = race(qps, cs, 3, True, block=WARM_BLOCK)
    print(f"\n(a, whole call's parts) the periods of (a), 3 passes, {WARM_BLOCK} periods a "
          f"turn (warm caches)   (load {os.getloadavg()[0]:.2f} at the end)")
    for c in cs:
        print(row(c.name, times[c.name], c.failed))
    whole, given, alone, buffers = (median(times, name) * 1e6 for name in (
        "dualnet thin (whole call)", "dualnet given call, no Python", "numba dispatch alone",
        "dualnet thin (on buffers)"))
    print(f"  differences of medians: the whole call {whole:.2f} us = the Python around the "
          f"compiled call {whole - given:.2f} us + the compiled call {given:.2f} us; that call "
          f"takes {given - buffers:.2f} us more than the call on buffers ({buffers:.2f} us): "
          f"numba's dispatch on the caller's 7 arrays and the copy-in (numba's dispatch alone "
          f"on all the call's arguments: {alone:.2f} us)")
    stat = interval(times["daqp thin (whole call)"], times["dualnet given call, no Python"])
    print(f"  daqp thin (whole call) / dualnet given call, no Python: {x_ratio(stat)} (the "
          f"whole-call ratio with no Python around the network's call)")


def whole_goals(times: dict, peer: str, name: str, bound: float) -> None:
    """The thin API's goal, like for like: the data in preallocated buffers before the clock
    on both sides (the raw `daqp.Model` call's protocol, and the network's on its buffers), and
    the caller's per-arm arrays copied in inside the clock on both sides (`peer`: the fastest
    native library through the same thin API); the network's copy-in against the raw call,
    which copies nothing, beside them."""
    pairs = [("daqp.Model raw", "dualnet thin (on buffers)", "data in buffers before the "
              "clock, both"),
             (peer, "dualnet thin (whole call)", "per-arm copy-in in the clock, both")]
    if LEAST_NORM in times:
        pairs.append((peer, LEAST_NORM, "per-arm copy-in, both; the least-norm cold start"))
    for peer, ours, protocol in pairs:
        stat = interval(times[peer], times[ours])
        goal(f"{name} ({protocol})", stat, bound, True, f"{peer} / {ours} {x_ratio(stat)}",
             f"{bound:g} x")
    stat = interval(times["daqp.Model raw"], times["dualnet thin (whole call)"])
    print(f"  not like for like: daqp.Model raw (no copy-in) / dualnet thin (whole call, copy-in "
          f"in the clock) {x_ratio(stat)}")


def case(title: str, qps: list[CoopQP], rounds: int, warm: bool,
         whole: tuple[str, float] | None = None) -> dict:
    """One case's race and report; `whole`: the name and bound of its thin whole-call goal."""
    cs = contenders(cold=not warm)
    times = race(qps, cs, rounds, warm)
    report(title, times, cs, whole)
    return times


def big_team(periods: int, tol: float = 1e-6) -> None:
    """(d) k = 1024 random 7-joint arms, warm, mid: the kernel (serial, parallel) against the
    peers that fit at this size (the dense ones, DAQP and ProxQP, do not)."""
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    qps = roll_out(random_team(1024, 7, seed=0), periods, 1e-3)
    pair = f"{cores} serial kernels side by side"
    cs = [Kernel("serial kernel", tol=tol), Kernel("parallel kernel", threads=cores, tol=tol),
          RawOSQP(tol), RawClarabel(tol), Path_("dualnet solve", "dualnet", tol),
          SideBySide(pair, cores, tol=tol)]
    times = race(qps, cs, 2, True)
    print(f"\n(d) random team, k = 1024, m = 7, warm, preset mid, {periods} periods x 2   "
          f"(load {os.getloadavg()[0]:.2f} at the end; threading layer "
          f"{numba.threading_layer()}, OMP_WAIT_POLICY {os.environ.get('OMP_WAIT_POLICY')})")
    for c in cs:
        print(row(c.name, times[c.name], c.failed))
    serial = interval(times["serial kernel"])
    goal("k = 1024 serial", serial, 1.1e-3, False, f"serial kernel {serial[0] * 1e3:.3f} ms "
         f"[{serial[1] * 1e3:.3f}, {serial[2] * 1e3:.3f}]", "1.1 ms")
    peers = {c.name: median(times, c.name) for c in cs[2:4] if c.failed == 0}
    if peers:
        best = min(peers, key=peers.get)
        stat = interval(times[best], times["serial kernel"])
        goal("k = 1024 vs fastest peer", stat, 9.0, True,
             f"fastest peer ({best}) / serial kernel {x_ratio(stat)}", "9 x")
    else:
        GOALS.append("  GOAL k = 1024 vs fastest peer: no peer solved every QP: missed")
        print(GOALS[-1])
    stat = interval(times["serial kernel"], times["parallel kernel"])
    ceiling = interval(cores * times["serial kernel"], times[pair])
    print(f"  this machine's ceiling for {cores} threads: {cores} x serial kernel / {pair} "
          f"{x_ratio(ceiling)} ({cores} x with an idle core per thread); the parallel kernel "
          f"reaches {stat[0] / ceiling[0]:.2f} of it")
    below = (f"this machine's ceiling for {cores} threads, {x_ratio(ceiling)}, is below the "
             f"goal" if ceiling[2] < 1.7 else None)
    goal("k = 1024 parallel / serial", stat, 1.7, True, f"serial / parallel kernel on {cores} "
         f"threads {x_ratio(stat)} (the goal is for an idle second core: this machine's "
         f"ceiling above)", "1.7 x", below)


def template_k2() -> None:
    """Goal: the template's solve() on the network at k = 2 <= 8 us in all (warm, mid)."""
    qps = roll_out(random_team(2, 7, seed=0), 400, 1e-3)
    cs = [Kernel("dualnet kernel", tol=1e-6), Path_("dualnet solve", "dualnet", 1e-6)]
    times = race(qps, cs, 3, True)
    print(f"\nk = 2 random 7-joint team, warm, mid, 400 periods x 3   "
          f"(load {os.getloadavg()[0]:.2f})")
    for c in cs:
        print(row(c.name, times[c.name], c.failed))
    stat = interval(times["dualnet solve"])
    goal("template solve() at k = 2", stat, 8e-6, False, f"dualnet solve {us(stat).strip()}",
         "8 us")


def scale(ks: list[int], periods: int) -> None:
    """Per-call time of the team call vs k: serial, parallel on 1 thread and on all cores."""
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    print(f"\nscale: random teams of 7-joint arms, warm along the path ({periods} periods at "
          f"1 ms), per call, preset high; latency = the slowest module's measured wall time; "
          f"efficiency = (serial / parallel) / {cores} threads")
    print(f"  {'k':>5s} {'serial kernel':>30s} {'parallel 1 thread':>30s} "
          f"{f'parallel {cores} threads':>30s} {'speed-up':>20s} {'efficiency':>10s} "
          f"{'ceiling':>20s} {'latency serial':>16s} {'dualnet solve':>16s} {'load':>6s}")
    for k in ks:
        qps = roll_out(random_team(k, 7, seed=0), periods, 1e-3)
        cs = [Kernel("serial"), Kernel("parallel1", threads=1),
              Kernel("parallel", threads=cores), Path_("solve", "dualnet"),
              SideBySide("side by side", cores)]
        times = race(qps, cs, max(1, 64 // periods), True)
        lat = np.median(cs[0].latencies)
        up = interval(times["serial"], times["parallel"])
        ceiling = interval(cores * times["serial"], times["side by side"])
        print(f"  {k:5d} {us(interval(times['serial'])):>30s} "
              f"{us(interval(times['parallel1'])):>30s} {us(interval(times['parallel'])):>30s} "
              f"{x_ratio(up):>20s} {up[0] / cores:10.2f} {x_ratio(ceiling):>20s} "
              f"{lat * 1e6:13.2f} us {np.median(times['solve']) * 1e6:13.2f} us "
              f"{os.getloadavg()[0]:6.2f}")
    print(f"  threading layer {numba.threading_layer()}, OMP_WAIT_POLICY "
          f"{os.environ.get('OMP_WAIT_POLICY')}; goals: k = 1024 serial <= 1.1 ms per call "
          "(mid: case d); parallel speed-up >= 1.7 x with an idle core at k >= 64; ceiling: "
          f"{cores} x serial / {cores} serial kernels side by side, one per thread (what this "
          "machine gives threads doing independent serial work)")


def compiled_here() -> list[str]:
    """The network's calls that numba compiled in this process rather than loaded from its
    cache: in (a)'s race between two copies of the same call on buffers, the copy compiled in
    that process ran 0.75-0.79x as fast as the copy loaded from the cache (two rounds), 0.99x
    once both came from the cache."""
    from solvers import _team_calls as calls

    return [f.__name__ for f in (calls.step_at, calls.solve_packed, calls.solve_given)
            if sum(f.stats.cache_misses.values())]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=1500, help="periods of case (a)")
    ap.add_argument("--start-s", type=float, default=11.5,
                    help="where case (a) starts on the square (default: across a corner)")
    ap.add_argument("--repeats", type=int, default=20, help="passes over case (b)'s QPs")
    ap.add_argument("--team-periods", type=int, default=200, help="periods of case (c)")
    ap.add_argument("--big-periods", type=int, default=32, help="periods of case (d)")
    ap.add_argument("--scale", action="store_true", help="only the scale table")
    ap.add_argument("--ks", type=int, nargs="*", default=[1, 4, 16, 64, 256, 1024])
    ap.add_argument("--only", choices=("a", "b", "c", "d", "k2", "code", "whole"), nargs="*",
                    help="only these cases (code, whole: diagnostics of (a), not in the "
                         "default run)")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}; python {platform.python_version()}; "
          f"tolerance {TOL:g} unless said")
    only = set(args.only or ("a", "b", "c", "d", "k2"))
    began = time.perf_counter()
    with threadpool_limits(1):
        gc.disable()
        try:
            if args.scale:
                scale(args.ks, 16)
                return
            start = int(round(args.start_s / 1e-3))
            if only & {"a", "code", "whole"}:
                square = roll_out(paper_transport(), args.periods, 1e-3, start)
            if "code" in only:
                code_warmed(square)
            if "whole" in only:
                whole_parts(square)
            if "a" in only:
                case(f"(a) 5.1 square, k = 2, T_s = 1 ms, warm, {args.periods} periods from "
                     f"{args.start_s:g} s", square, 1, True, ("5.1 whole call, warm", 3.0))
                warm_caches(square, 3, "5.1 whole call, warm, warm caches", 3.0)
            if "b" in only:
                case(f"(b) 20 unrelated Puma 560 QPs, k = 1, cold, {args.repeats} passes",
                     unrelated_puma(20), args.repeats, False, ("unrelated, cold", 1.0))
            if "c" in only:
                case(f"(c) random team, k = 64, m = 6, warm, {args.team_periods} periods",
                     roll_out(random_team(64, 6, seed=0), args.team_periods, 1e-3), 1, True)
            if "d" in only:
                big_team(args.big_periods)
            if "k2" in only:
                template_k2()
        finally:
            gc.enable()
    print(f"\ngoals of the run ({time.perf_counter() - began:.0f} s in all, load "
          f"{os.getloadavg()[0]:.2f} at the end):")
    print("\n".join(GOALS) or "  none measured")
    fresh = compiled_here()
    if fresh:
        print(f"  note: compiled in this run, not loaded from numba's cache: {', '.join(fresh)}; "
              "their timings can be slow by up to 25%: run again")


if __name__ == "__main__":
    main()
