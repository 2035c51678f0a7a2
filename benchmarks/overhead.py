"""What the project's wrappers cost on top of the backend calls an expert would write by hand.

On the same QPs in one run (random teams of m = 6 arms at k = 1, 8, 64, along their paths), for
each native wrapper (osqp, proxsuite, proxsuite-modules, proxsuite-batch, clarabel, daqp, cvxpy),
the network (dualnet: its raw call is its compiled team kernel on the wrapper's own prepared
buffers) and the qpsolvers paths (raw: `qpsolvers.solve_problem` on the wrapper's Problem),
next to the raw backend calls of benchmarks/raw_calls.py with the same settings, cold and
warm: the median per-call time of the raw call, of the wrapper's timed region
(`Result.runtime`) and of the whole `solver.solve()` call. gc is off, BLAS at one thread.

Like for like: raw and wrapper calls alternate call by call (the order flips every repeat), so
drift and load on a shared machine hit both alike, and each raw call is paired with the
wrapper call beside it. Before every timed call, on both sides, the same untimed stand-in for
the controller's work between two periods runs (`between`: a pass over 2 MiB and a hundred
small numpy calls), then each side puts the QP into its backend's input (the raw `load`, the
wrapper's `prepare`). Without it the raw call runs in a loop that leaves the backend's code
and data hot in the caches and branch predictors, which no controller sees: after a few
microseconds of any other Python, the same `daqp.Model` update + solve takes 2-3 us more at
k = 1 (`--between none` measures that tight loop). Warm: each timed solve follows an untimed
solve of the QP one period earlier, which both sides start from. Each side reads its answers
untimed: the wrapper in its `convert`, a raw call where its wrapper's timed region is the
same call (the qpsolvers paths) with that same read-out (`Raw.read`), so that only the timed
call differs.

Goal per wrapper: its timed region within max(2 us, 10%) of the raw call, judged on the ratio:
the median of the paired ratios timed/raw with a 95% bootstrap interval over the problems (each
problem's repeats resampled together), against 1 + max(2 us / raw median, 0.1): "met" when the
interval's upper end is within it, "MISSED" when its lower end is past it, "unclear" otherwise.
Fewer than 5 problems decide nothing ("unclear"). The repeats of a cell fill `--cell-seconds`
(at least --min-repeats, at most --max-repeats), so fast wrappers get many; a cell whose fewest
repeats would take over 4 x --cell-seconds uses fewer QPs (at least 8), so the run stays
within minutes. The 1-minute load average is printed
beside every cell, the full load at the start and the end.

    .venv/bin/python benchmarks/overhead.py [--k 1 8 64] [--count 20] [--cell-seconds 1.5]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import solvers  # noqa: E402
from bench.scenarios.registry import random_team  # noqa: E402
from benchmarks.raw_calls import QPSOLVERS_PATHS, RAW  # noqa: E402
from solvers.exact import exact_solve  # noqa: E402
from solvers.problem import CoopQP  # noqa: E402

WRAPPERS = ("osqp", "proxsuite", "proxsuite-modules", "proxsuite-batch", "clarabel", "daqp",
            "cvxpy", "dualnet", *QPSOLVERS_PATHS)
PERIOD_S, STRIDE_S = 1e-3, 0.05  # a warm pair's period; spacing of the pairs along the path
ALLOWED_S, ALLOWED_FRACTION = 2e-6, 0.10  # the goal: within max(2 us, 10%) of the raw call
MIN_PROBLEMS = 5  # fewer problems than this: a bootstrap over problems decides nothing
PLAN_PROBLEMS = 8  # the fewest problems a slow cell is cut down to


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


# --- the controller's work between two periods -------------------------------------------------
_SCRATCH = np.zeros(1 << 18)  # 2 MiB
_SMALL = [np.full(8, float(i)) for i in range(50)]


def between() -> None:
    """The untimed stand-in for a controller's work between two periods (kinematics, the next
    QP): a pass over 2 MiB of memory and a hundred small numpy calls, about 0.2 ms."""
    np.add(_SCRATCH, 1.0, out=_SCRATCH)
    for a in _SMALL:
        float(a @ a)
        a.sum()


def idle() -> None:
    """`--between none`: back to back, the backend's code and data hot (a tight loop)."""


# --- measurement -----------------------------------------------------------------------------
def measure(name: str, preset: str, problems: Sequence[tuple[CoopQP, CoopQP]], warm: bool,
            repeats: int | None, cell_s: float = 1.5, bounds: tuple[int, int] = (5, 60),
            gap: Callable[[], None] = between) -> dict[str, np.ndarray]:
    """Per-call seconds of the raw calls, the wrapper's timed region and its whole solve(),
    each (problems, repeats), raw and wrapper paired by position. `repeats` None: as many as
    fill `cell_s` (within `bounds`; a slow cell uses fewer problems, `plan`), from the median
    time of one calibration pass over each of the first three problems (a load spike in one
    does not set the plan)."""
    solver = solvers.make(name, preset)
    raw = RAW[name](solver, problems[0][1])
    solver.solve(problems[0][1])  # the wrapper's set-up, outside the measurement
    if repeats is None:
        spent = []
        for pair in problems[:3]:
            t0 = time.perf_counter()
            _cell(solver, raw, [pair], warm, 1, gap)
            spent.append(time.perf_counter() - t0)
        repeats, used = plan(float(np.median(spent)), len(problems), cell_s, bounds)
        problems = problems[:used]
    return _cell(solver, raw, problems, warm, repeats, gap)


def plan(per_problem_s: float, count: int, cell_s: float, bounds: tuple[int, int],
         cap: float = 4.0) -> tuple[int, int]:
    """(repeats, problems) for a cell: repeats that fill `cell_s` at `per_problem_s` per
    problem and repeat, within `bounds`; where even the fewest repeats over all `count`
    problems would take over `cap` x `cell_s`, only as many problems as fit in that (at least
    PLAN_PROBLEMS, never more than `count`)."""
    lo, hi = bounds
    if not per_problem_s > 0:
        return hi, count
    repeats = int(min(hi, max(lo, math.floor(cell_s / (per_problem_s * count)))))
    fit = math.floor(cap * cell_s / (repeats * per_problem_s))
    return repeats, min(count, max(PLAN_PROBLEMS, fit))


def _cell(solver, raw, problems, warm: bool, repeats: int,
          gap: Callable[[], None]) -> dict[str, np.ndarray]:
    times = {key: np.empty((len(problems), repeats)) for key in ("raw", "runtime", "call")}
    for i, (before, now) in enumerate(problems):
        for rep in range(repeats):
            for side in (("raw", "wrap") if rep % 2 == 0 else ("wrap", "raw")):
                if side == "raw":
                    if warm:
                        raw.ready(False)
                        raw.call(raw.load(before), False)
                        raw.read()
                        raw.keep()
                    gap()
                    data = raw.load(now)
                    raw.ready(warm)
                    t0 = time.perf_counter()
                    raw.call(data, warm)
                    times["raw"][i, rep] = time.perf_counter() - t0
                    raw.read()
                else:
                    start = solver.solve(before) if warm else None
                    gap()
                    t0 = time.perf_counter()
                    result = solver.solve(now, start)
                    times["call"][i, rep] = time.perf_counter() - t0
                    times["runtime"][i, rep] = result.runtime
    return times


# --- statistics ------------------------------------------------------------------------------
def median_ci(values: np.ndarray, rng: np.random.Generator,
              draws: int = 2000) -> tuple[float, float, float]:
    """Median of a (problems, repeats) array and its 95% bootstrap interval over problems."""
    return _cluster(np.asarray(values, dtype=float), rng, draws)


def _cluster(a: np.ndarray, rng: np.random.Generator, draws: int) -> tuple[float, float, float]:
    """Median of all entries, 95% interval of it with whole rows (problems) resampled."""
    a = a.reshape(a.shape[0], -1)
    rows = rng.integers(0, a.shape[0], size=(draws, a.shape[0]))
    boot = np.median(a[rows].reshape(draws, -1), axis=1)
    return float(np.median(a)), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def allowed_ratio(raw_median_s: float) -> float:
    """The goal as a ratio: 1 + max(2 us / raw median, 10%)."""
    return 1.0 + max(ALLOWED_S / raw_median_s, ALLOWED_FRACTION)


def verdict(raw: np.ndarray, run: np.ndarray, rng: np.random.Generator,
            draws: int = 2000) -> tuple[str, float, float, float, float]:
    """("met" | "MISSED" | "unclear", median ratio, lower, upper, allowed ratio): the paired
    ratios run/raw (same shape: problems x repeats, paired by position), their median with a
    95% interval resampling whole problems, against `allowed_ratio`."""
    raw, run = np.asarray(raw, dtype=float), np.asarray(run, dtype=float)
    if raw.shape != run.shape or raw.ndim != 2 or raw.size == 0:
        raise ValueError(f"verdict needs two equal (problems, repeats) arrays, got shapes "
                         f"{raw.shape} and {run.shape}.")
    if not (np.all(np.isfinite(raw)) and np.all(np.isfinite(run)) and np.all(raw > 0)):
        return "unclear", math.nan, math.nan, math.nan, math.nan
    mid, lo, hi = _cluster(run / raw, rng, draws)
    limit = allowed_ratio(float(np.median(raw)))
    if raw.shape[0] < MIN_PROBLEMS:
        return "unclear", mid, lo, hi, limit
    return ("met" if hi <= limit else "MISSED" if lo > limit else "unclear"), mid, lo, hi, limit


def fmt(stat: tuple[float, float, float]) -> str:
    m, lo, hi = (1e6 * s for s in stat)
    return f"{m:.1f} [{lo:.1f}, {hi:.1f}]"


def load() -> str:
    """/proc/loadavg as it reads (the 1, 5, 15-minute load averages and runnable tasks)."""
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())


# --- the table -------------------------------------------------------------------------------
HEADER = ("| k | mode | solver | QPs x repeats | raw call | timed region | whole solve() | "
          "timed/raw [95% CI] | allowed | goal max(2 us, 10%) | load 1 min |")


def row(k: int, mode: str, name: str, t: dict[str, np.ndarray], rng: np.random.Generator) -> str:
    """One table line: medians [95% CI] in us, the paired ratio and its verdict, the load."""
    raw, run, call = (median_ci(t[key], rng) for key in ("raw", "runtime", "call"))
    goal, mid, lo, hi, limit = verdict(t["raw"], t["runtime"], rng)
    shape = t["raw"].shape
    return (f"| {k} | {mode} | {name} | {shape[0]} x {shape[1]} | {fmt(raw)} | {fmt(run)} | "
            f"{fmt(call)} | {mid:.3f} [{lo:.3f}, {hi:.3f}] | {limit:.3f} | {goal} | "
            f"{os.getloadavg()[0]:.2f} |")


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, nargs="+", default=[1, 8, 64])
    parser.add_argument("--count", type=int, default=20, help="QPs (warm pairs) per k")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed calls per QP and side (default: as many as fill "
                             "--cell-seconds)")
    parser.add_argument("--cell-seconds", type=float, default=1.5,
                        help="wall seconds per cell when --repeats is not given (default 1.5)")
    parser.add_argument("--min-repeats", type=int, default=5)
    parser.add_argument("--max-repeats", type=int, default=60)
    parser.add_argument("--between", choices=("controller", "none"), default="controller",
                        help="untimed work before each timed call, both sides alike "
                             "(default: the controller's stand-in; none: a tight loop)")
    parser.add_argument("--preset", default="high")
    parser.add_argument("--solvers", nargs="+", default=list(WRAPPERS), choices=WRAPPERS)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse(argv)
    names = [n for n in args.solvers if n in solvers.available()]
    gap = between if args.between == "controller" else idle
    rng = np.random.default_rng(0)
    t_start = time.perf_counter()
    print(f"# wrapper overhead, preset {args.preset}, {args.count} QPs per k, repeats "
          f"{args.repeats or f'filling {args.cell_seconds:g} s per cell'}, between calls: "
          f"{args.between}; {platform.processor() or platform.machine()}, median us [95% CI "
          f"over QPs]\n# command: {' '.join(sys.argv)}\n# load at start: {load()}")
    print(HEADER)
    print("|" + "---|" * HEADER.count(" | ") + "---|")
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in args.k:
            problems = pairs(k, args.count)
            for mode in ("cold", "warm"):
                for name in names:
                    gc.disable()
                    try:
                        t = measure(name, args.preset, problems, mode == "warm", args.repeats,
                                    args.cell_seconds, (args.min_repeats, args.max_repeats),
                                    gap)
                    finally:
                        gc.enable()
                    print(row(k, mode, name, t, rng), flush=True)
    print(f"# load at end: {load()}; {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
