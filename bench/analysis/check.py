"""`dualnet-bench check`: every solver judged against the committed exact solutions.

The verdict is the harness's, at the preset's tolerance, never the solver's own settings or
certificate: the KKT residuals of eq. (6) are recomputed from the returned x (with the
solver's duals where it gives them and they fit, recovered duals where not: a wrong dual fails
even if x is right), and |x - x*|_inf is held to `distance.x_tolerance`, which takes the
multipliers from the reference x*, not from the solver.

Every solver runs at every preset, cold on every item and warm along each item's own earlier
QPs (a solver must give the same verdicts warm). Each solve gets a fresh copy of the QP and is
judged on another fresh copy, rebuilt from the committed bytes: what a solver writes into its
copy changes nothing it is judged on. The Result must also pass the harness's own checks
(`bench.measure.timing`: a runtime in (0, call time], `found` as its status says), and a
solver whose work lies outside its timed region (untimed `prepare`, `convert`) is flagged.

Only the solvers the project declares are gated (its own, and backends whose distribution is
among pyproject's dependencies and extras): another importable qpsolvers backend is checked
and reported, never a failure of the gate, so the verdict is the same on every machine.
"""

from __future__ import annotations

import math
import pickle
import re
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from functools import cache
from importlib import metadata

import numpy as np
from threadpoolctl import threadpool_limits

import solvers
from bench.measure import distance, metrics
from bench.measure.timing import checked, outside_the_clock, own_clock, prime, timed_checked
from solvers.base import PRESETS, Result, get_preset

MODES = ("cold", "warm")

#: Baselines that do not claim to solve QP (5) with active bounds (the paper's pseudo-inverse
#: method): checked for honesty only, found=False where they miss.
BASELINES = frozenset({"pinv"})

#: (solver, problem) -> why it fails there; must stay honest (found=False), and is reported.
#: At `high` cold a listed pair that agrees fails the check (a stale entry would hide the next
#: regression); at the other presets and warm it may agree.
KNOWN_FAILURES = {
    **{("qpsolvers:highs", f"real_random-k3-m7_6_6-seed0-n6-eta0.1328-jl-{t}"):
       "HiGHS 1.16: model status 'Solve error' (its QP optimum misses J x = v by ~5e-5 on "
       "these n = 6 pose QPs)" for t in ("0000", "0157")},
    ("dualnet-ode", "random-k2-m6-seed0-eta0.131-0351"):
        "scipy ODE run ends at max_iter short of tol",
    ("dualnet-ode", "random-k3-m4_6_7-seed0-eta0.1244-0000"):
        "scipy ODE run ends at max_iter short of tol",
    # first-order networks beside eq. 14 (linear rate): their 2e5-step cap ends short of tol
    # on the near-singular envelope items, where eq. 14 itself misses (3e6 steps do not reach
    # 1e-9 either); the momentum network and dual Newton pass them
    **{(solver, name): "the network's 2e5-step cap ends short of tol (linear rate on a "
       "near-singular J_F)" for solver in ("lvi-pdnn", "lvi-pdnn-simple", "sdnn")
       for name in ("envelope-singular5-k5-n3-0004", "envelope-pose64-k64-n6-0006")},
    **{("sdnn", name): "the network's 2e5-step cap ends short of tol at high" for name in (
        "envelope-pose6-k6-n6-0003", "envelope-k64-k64-n3-0005")},
    **{(f"dualnet{v}", "envelope-singular5-k5-n3-0004"): "eq. 14's max_iter is short of tol on "
       "an arm with sigma_n = 1e-2 sigma_1" for v in ("", "-parallel", "-rk4", "-numpy", "-ode")},
    **{(net, "envelope-pose64-k64-n6-0006"): "eq. 14's budget is short of tol at high on one "
       "of 64 n = 6 arms (the ODE network's at mid too)" for net in (
           "dualnet", "dualnet-parallel", "dualnet-rk4", "dualnet-numpy", "dualnet-ode")},
}

#: (solver, problem, preset) -> why a claimed solution misses there: reported, and excused
#: at that preset only (cold and warm); stale at `high` cold like KNOWN_FAILURES.
KNOWN_CLAIMS = {
    ("osqp", "envelope-singular5-k5-n3-0004", "high"):
        "OSQP 1.1 reports solved at eps 1e-9 on its scaled problem; unscaled KKT ~7e-7",
    ("qpsolvers:scs", "envelope-singular5-k5-n3-0004", "high"):
        "SCS 3.3 reports solved; KKT 0.74-1.02e-9 (by machine) against 1e-9, sigma_n = 1e-2",
    ("osqp", "envelope-pose64-k64-n6-0006", "high"):
        "OSQP 1.1 reports solved at eps 1e-9 on its scaled problem; unscaled KKT ~1.4e-8",
}

#: Entries above that a machine's floating point decides (SCS, HiGHS): excused, never stale.
AT_THE_LINE = frozenset({("qpsolvers:scs", "envelope-singular5-k5-n3-0004", "high"),
                         *(k for k in KNOWN_FAILURES if k[0] == "qpsolvers:highs")})

#: Solvers whose path reports no infeasibility (only found=False) on an infeasible QP: an
#: honest miss there, reported, and a failure in the benchmark's success column.
NO_CERTIFICATE = {
    "qpsolvers:daqp": "qpsolvers gives no infeasibility status for DAQP, only found=False",
    "qpsolvers:highs": "qpsolvers gives no infeasibility status for HiGHS, only found=False",
    "qpsolvers:quadprog": "quadprog raises on an infeasible QP: no certificate",
}

#: Solvers whose reported duals are known to miss the preset while x agrees: judged on
#: recovered duals instead (x alone), the solver-dual residual reported. Any other solver's
#: wrong duals fail.
DUALS_OFF = {
    "qpsolvers:highs": "HiGHS's reported duals miss stationarity by 5e-9 to 1.4e-8 at high "
                       "(x agrees; with recovered duals the KKT residuals are ~1e-16)",
}

@dataclass(frozen=True)
class Agreement:
    """One solver on one committed problem at one preset and mode: does its answer pass?

    `kkt` is the largest recomputed residual (eq. 6; NaN on an infeasible item), `tol` the
    preset's eps_abs, `duals` whose duals the residuals used ("solver" or "recovered");
    `gated` False for a backend the project does not declare (reported, never failing).
    `runtime`, `untimed` (the call's wall time outside the timed region) and `untimed_cpu`
    (the calling thread's CPU time outside it, at least), s.
    """

    solver: str
    problem: str
    ok: bool
    found: bool
    feasible: bool
    x_error: float
    bound: float
    status: str
    reason: str
    kkt: float = math.nan
    tol: float = math.nan
    duals: str = "none"
    preset: str = "high"
    mode: str = "cold"
    gated: bool = True
    runtime: float = math.nan
    untimed: float = math.nan
    untimed_cpu: float = math.nan


class Pristine:
    """An item's QP and history as bytes taken before any solver ran: `qp()` and `history()`
    rebuild fresh copies (through CoopQP's checks), so no solve can touch another's data."""

    def __init__(self, item) -> None:
        self.item = item
        self._qp = pickle.dumps(item.qp)
        self._history = pickle.dumps(tuple(item.history))

    def qp(self):
        return pickle.loads(self._qp)

    def history(self):
        return pickle.loads(self._history)


# --- which solvers gate --------------------------------------------------------------------
@cache
def declared() -> frozenset[str]:
    """Distribution names the project declares (dependencies and every extra), normalised."""
    try:
        lines = metadata.requires("dualnet-bench") or []
    except metadata.PackageNotFoundError:
        lines = []
    return frozenset(_normal(re.split(r"[\s;<>=!~\[(]", line, maxsplit=1)[0]) for line in lines)


def _normal(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def is_gated(name: str, known: frozenset[str] | None = None) -> bool:
    """Whether `name` is one of the solvers the project declares: each distribution it needs
    beyond the project itself is a declared dependency or extra."""
    known = declared() if known is None else known
    if name.startswith("qpsolvers:"):
        from solvers.qpsolvers_ import distribution

        dists: tuple[str, ...] = ("qpsolvers", distribution(name.split(":", 1)[1]))
    else:
        try:
            dists = tuple(type(solvers.make(name, "high")).distributions)
        except Exception:  # a solver that cannot be made fails its rows: gate it
            dists = ()
    return all(_normal(d) in known for d in dists)


# --- one judgement -------------------------------------------------------------------------
def solve_checked(solver: solvers.Solver, qp, warm: Result | None = None
                  ) -> tuple[Result, float, float]:
    """One solve, its wall time and the calling thread's CPU time, the Result passed through the
    harness's checks (an exception, a non-Result, bad fields or a runtime outside (0, call
    time] is a failure Result)."""
    c0, t0 = time.thread_time(), time.perf_counter()
    try:
        result = solver.solve(qp, warm)
    except Exception as exc:
        result = Result.failure("error", f"{type(exc).__name__}: {exc}")
    elapsed, cpu = time.perf_counter() - t0, time.thread_time() - c0
    if not isinstance(result, Result):
        return Result.failure("error", f"solve returned a {type(result).__name__}, "
                              "not a Result"), elapsed, cpu
    return timed_checked(checked(result), elapsed, own_clock(solver)), elapsed, cpu


def _infeasible(name: str, item, result: Result, tol: float) -> tuple[bool, str]:
    """An infeasible item passes when infeasibility is reported (status "infeasible"), or
    as a documented, honest miss (nothing claimed) of a baseline or a certificate-less path."""
    ok = result.status == "infeasible" and not result.found
    reason = ""
    if not ok and result.found:
        reason = "claims a solution of an infeasible QP"
    elif not ok and rejected(result):
        reason = str(result.extras["reason"])
    elif not ok and (name in BASELINES or name in NO_CERTIFICATE):
        ok, reason = True, NO_CERTIFICATE.get(name, "baseline: no infeasibility detection")
    elif not ok:
        reason = f"status {result.status!r} on an infeasible QP, not 'infeasible'"
    return ok, reason


def rejected(result: Result) -> bool:
    """Whether the harness itself turned the Result into an error (bad fields, a runtime
    outside its call): never excused as a documented miss."""
    return str(result.extras.get("reason", "")).startswith(("the solver returned",
                                                             "the solver reported"))


def _verdict(result: Result, kkt: float, tol: float, err: float, bound: float,
             duals: str) -> str:
    """Why a feasible item fails ('' when it passes)."""
    if not result.found:
        return str(result.extras.get("reason", "")) or f"not found (status {result.status})"
    if not kkt <= tol:
        return f"KKT residual {kkt:.3g} above the preset's {tol:g} ({duals} duals)"
    if not err <= bound:
        return f"x differs from the exact solution by {err:.3g} (allowed {bound:.3g})"
    return ""


def judge(name: str, item, judged_qp, result: Result, preset: str, mode: str = "cold"
          ) -> Agreement:
    """The verdict on `result` for `item`, computed on `judged_qp` (a fresh copy)."""
    tol = get_preset(preset).eps_abs
    common = {"tol": tol, "preset": preset, "mode": mode, "runtime": float(result.runtime)}
    if item.solution is None:
        ok, reason = _infeasible(name, item, result, tol)
        return Agreement(name, item.name, ok, bool(result.found), False, math.nan, math.nan,
                         result.status, reason, **common)
    m = metrics.evaluate(judged_qp, result, item.solution, preset)
    x = metrics.usable_x(judged_qp, result.x)
    bound = distance.x_tolerance(judged_qp, item.solution, tol, x)
    err, kkt = m.x_error, max(metrics.max_kkt(m), m.bound_violation)
    reason = _verdict(result, kkt, tol, err, bound, m.duals)
    if reason and name in DUALS_OFF and m.duals == "solver" and err <= bound:
        own = kkt
        m = metrics.evaluate(judged_qp, replace(result, y=None, z_box=None), item.solution,
                             preset)
        kkt = max(metrics.max_kkt(m), m.bound_violation)
        if _verdict(result, kkt, tol, err, bound, m.duals) == "":
            reason = f"{DUALS_OFF[name]}; its own duals give {own:.3g}"
            return Agreement(name, item.name, True, True, True, err, bound, result.status,
                             reason, kkt, duals=m.duals, **common)
    ok = reason == ""
    claim = KNOWN_CLAIMS.get((name, item.name, preset))
    if claim and ok and mode == "cold" and (name, item.name, preset) not in AT_THE_LINE:
        ok, reason = False, f"listed as a known wrong claim ({claim}) but agrees now: drop it"
    elif claim and result.found and not rejected(result):
        ok, reason = True, f"{claim}; here {reason}"
    known = KNOWN_FAILURES.get((name, item.name))
    stale = known and (name, item.name) not in AT_THE_LINE  # it would hide the next regression
    if ok and stale and preset == "high" and mode == "cold":
        ok, reason = False, f"listed as a known failure ({known}) but agrees now: drop it"
    elif not result.found and not rejected(result) and (name in BASELINES or known):
        ok, reason = True, known or reason  # an honest, documented miss
    return Agreement(name, item.name, ok, bool(result.found), True, err, bound, result.status,
                     reason, kkt, duals=m.duals, **common)


def agreement(name: str, item, preset: str = "high", mode: str = "cold",
              pristine: Pristine | None = None) -> Agreement:
    """Solve one item (cold, or warm after its history on the same instance) on a fresh copy
    and judge it on another at the preset's tolerance (`judge`)."""
    pristine = pristine or Pristine(item)
    try:
        solver = solvers.make(name, preset)
    except Exception as exc:  # a solver that cannot be made fails every item, loudly
        reason = f"could not make {name!r}: {type(exc).__name__}: {exc}"
        return Agreement(name, item.name, False, False, item.solution is not None, math.inf,
                         math.nan, "error", reason, math.inf, get_preset(preset).eps_abs,
                         preset=preset, mode=mode)
    warm = prime(solver, pristine.history()) if mode == "warm" else None
    result, elapsed, cpu = solve_checked(solver, pristine.qp(), warm)
    row = judge(name, item, pristine.qp(), result, preset, mode)
    timed = math.isfinite(row.runtime)  # the thread's CPU in the timed region <= its wall time
    return replace(row, untimed=elapsed - row.runtime if timed else math.nan,
                   untimed_cpu=max(cpu - row.runtime, 0.0) if timed else math.nan)


def untimed_work(rows: Sequence[Agreement]) -> Agreement | None:
    """A failing row when a solver's median untimed part of a call (outside the timed region:
    `prepare`, `convert`), in CPU or in wall time, is more than `outside_the_clock` allows
    beside its median runtime: work or waiting moved out of the clock. None when it is not."""
    spent = [(r.runtime, r.untimed_cpu, r.untimed) for r in rows
             if math.isfinite(r.runtime) and math.isfinite(r.untimed)]
    if not spent:
        return None
    run, cpu, out = (float(np.median(v)) for v in zip(*spent, strict=True))
    reason = outside_the_clock(run, cpu, out)
    if not reason:
        return None
    r = rows[0]
    return Agreement(r.solver, "(timing)", False, False, True, math.nan, math.nan, "error",
                     reason, preset=r.preset, mode=r.mode, gated=r.gated, runtime=run,
                     untimed=out, untimed_cpu=cpu)


def check_solver(name: str, pset, presets: Sequence[str] = tuple(PRESETS),
                 modes: Sequence[str] = MODES) -> list[Agreement]:
    """Every item of `pset` for one solver, at each preset and mode, plus its timing row."""
    gated = is_gated(name)
    pristine = [Pristine(item) for item in pset]
    rows: list[Agreement] = []
    with threadpool_limits(1):
        for preset in presets:
            for mode in modes:
                chosen = [p for p in pristine if mode == "cold" or p.item.history]
                part = [replace(agreement(name, p.item, preset, mode, p), gated=gated)
                        for p in chosen]
                flag = untimed_work(part)
                rows += part + ([flag] if flag else [])
    return rows


def _worker(name: str, presets: tuple[str, ...], modes: tuple[str, ...]) -> list[Agreement]:
    from bench.problems.agreement import load

    return check_solver(name, load(), presets, modes)


def check_agreement(names: Sequence[str] | None = None,
                    presets: str | Sequence[str] = tuple(PRESETS),
                    modes: str | Sequence[str] = MODES, pset=None, jobs: int = 1
                    ) -> list[Agreement]:
    """Every solver (default: all available but the harness-only ones) on every item of the
    committed agreement set (bench.problems.agreement), at each preset and mode; `jobs`
    worker processes share the solvers (the committed set only)."""
    chosen = solvers.available() if names is None else solvers.check_names(names, True)
    presets = (presets,) if isinstance(presets, str) else tuple(presets)
    presets = tuple(get_preset(p).name for p in presets)
    modes = (modes,) if isinstance(modes, str) else tuple(modes)
    for mode in modes:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose from {', '.join(MODES)}.")
    if jobs > 1 and pset is None and len(chosen) > 1:
        with ProcessPoolExecutor(min(jobs, len(chosen))) as pool:
            parts = pool.map(_worker, chosen, [presets] * len(chosen),
                             [tuple(modes)] * len(chosen))
            return [row for part in parts for row in part]
    if pset is None:
        from bench.problems.agreement import load

        pset = load()
    return [row for name in chosen for row in check_solver(name, pset, presets, modes)]


def failures(rows: Sequence[Agreement]) -> list[Agreement]:
    """The rows that fail the gate: a gated solver's disagreements."""
    return [r for r in rows if not r.ok and r.gated]


def summary_lines(rows: Sequence[Agreement]) -> list[str]:
    """The check's report: one line per solver (agreeing rows over all presets and modes),
    the documented misses, the ungated solvers' disagreements, then every failure."""
    by_solver: dict[str, list[Agreement]] = {}
    for r in rows:
        by_solver.setdefault(r.solver, []).append(r)
    lines = [f"{'solver':<24} {'agree':>9} {'known misses':>12} {'max KKT/tol':>12} "
             f"{'max error/allowed':>18}  gated"]
    for name, rs in by_solver.items():
        claimed = [r for r in rs if r.feasible and r.found]
        ratios = [r.x_error / r.bound for r in claimed if r.bound > 0]
        lines.append(f"{name:<24} {sum(r.ok for r in rs):>4}/{len(rs):<4} "
                     f"{sum(r.ok and bool(r.reason) for r in rs):>12} "
                     f"{max((r.kkt / r.tol for r in claimed), default=math.nan):>12.2e} "
                     f"{max(ratios, default=math.nan):>18.2e}  "
                     f"{'yes' if rs[0].gated else 'no (not declared by the project)'}")
    seen = set()
    for r in rows:
        if r.ok and r.reason and (r.solver, r.problem, r.reason) not in seen:
            seen.add((r.solver, r.problem, r.reason))
            lines.append(f"known miss: {r.solver} on {r.problem} (found={r.found}, status "
                         f"{r.status}): {r.reason}")
    for r in rows:
        if not r.ok:
            word = "DISAGREE" if r.gated else "ungated, disagrees"
            lines.append(f"{word} {r.solver} on {r.problem} at {r.preset} {r.mode}: max KKT "
                         f"residual {r.kkt:.3e} (tol {r.tol:g}, {r.duals} duals), x error "
                         f"{r.x_error:.3e} (allowed {r.bound:.3e}), found={r.found}, status "
                         f"{r.status}: {r.reason}")
    bad = failures(rows)
    ungated = sorted({r.solver for r in rows if not r.gated})
    lines.append(f"{len(rows) - len(bad)}/{len(rows)} agree"
                 + (f"; not gated (not declared by the project): {', '.join(ungated)}"
                    if ungated else ""))
    return lines
