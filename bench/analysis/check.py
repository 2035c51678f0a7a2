"""`dualnet-bench check`: every solver judged against the committed exact solutions.

The verdict is the harness's, at the preset's tolerance, never the solver's own settings or
certificate: the KKT residuals of eq. (6) are recomputed from the returned x (with the
solver's duals where it gives them and they fit, recovered duals where not: a wrong dual fails
even if x is right), and |x - x*|_inf is held to `metrics.x_tolerance`, which takes the
multipliers from the reference x*, not from the solver.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from threadpoolctl import threadpool_limits

import solvers
from bench.measure import metrics
from solvers.base import Result, get_preset
from solvers.problem import CoopQP


@dataclass(frozen=True)
class Agreement:
    """One solver on one committed problem: does its answer pass at the preset's tolerance?

    `kkt` is the largest recomputed residual (eq. 6; NaN on an infeasible item), `tol` the
    preset's eps_abs, `duals` whose duals the residuals used ("solver" or "recovered").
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


#: Baselines that do not claim to solve QP (5) with active bounds (the paper's pseudo-inverse
#: method): checked for honesty only, found=False where they miss.
BASELINES = frozenset({"pinv"})


#: (solver, problem) -> why it fails there; must stay honest (found=False), and is reported.
KNOWN_FAILURES = {
    ("qpsolvers:highs", "transport-k2-m6-eta0.06759-0477"):
        "HiGHS 1.16: model status 'Solve error'",
    **{("qpsolvers:highs", name): "HiGHS 1.16: model status 'Solve error' (its QP optimum "
       "misses J x = v by ~5e-5 on these n = 6 pose QPs)" for name in (
        "pandas_tray-k2-m7-n6-eta0.14-jl-0156", "real_random-k3-m7_6_6-seed0-n6-eta0.132-jl-0000",
        "real_random-k3-m7_6_6-seed0-n6-eta0.132-jl-0156")},
    ("dualnet-ode", "random-k2-m6-seed0-eta0.131-0351"):
        "scipy ODE run ends at max_iter short of tol",
    ("dualnet-ode", "random-k3-m4_6_7-seed0-eta0.1244-0000"):
        "scipy ODE run ends at max_iter short of tol",
}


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


def solve_cold(solver: solvers.Solver, qp: CoopQP) -> Result:
    """One cold solve; an exception or a non-Result is a failure Result, never a crash."""
    try:
        result = solver.solve(qp, None)
    except Exception as exc:
        return Result.failure("error", f"{type(exc).__name__}: {exc}")
    if not isinstance(result, Result):
        return Result.failure("error", f"solve returned a {type(result).__name__}, not a Result")
    return result


def _infeasible(name: str, item, result: Result, tol: float) -> Agreement:
    """An infeasible item passes when infeasibility is reported (status "infeasible"), or
    as a documented, honest miss (nothing claimed) of a baseline or a certificate-less path."""
    ok = result.status == "infeasible" and not result.found
    reason = ""
    if not ok and result.found:
        reason = "claims a solution of an infeasible QP"
    elif not ok and (name in BASELINES or name in NO_CERTIFICATE):
        ok, reason = True, NO_CERTIFICATE.get(name, "baseline: no infeasibility detection")
    elif not ok:
        reason = f"status {result.status!r} on an infeasible QP, not 'infeasible'"
    return Agreement(name, item.name, ok, bool(result.found), False, math.nan, math.nan,
                     result.status, reason, math.nan, tol)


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


def agreement(name: str, item, preset: str = "high") -> Agreement:
    """Solve one item cold and judge it at the preset's tolerance.

    Feasible item: found, max KKT residual (eq. 6, recomputed) <= eps_abs, and
    |x - x*|_inf <= metrics.x_tolerance(x*, eps_abs, x). Infeasible item: see `_infeasible`.
    """
    tol = get_preset(preset).eps_abs
    try:
        solver = solvers.make(name, preset)
    except Exception as exc:  # a solver that cannot be made fails every item, loudly
        reason = f"could not make {name!r}: {type(exc).__name__}: {exc}"
        return Agreement(name, item.name, False, False, item.solution is not None, math.inf,
                         math.nan, "error", reason, math.inf, tol)
    result = solve_cold(solver, item.qp)
    if item.solution is None:
        return _infeasible(name, item, result, tol)
    m = metrics.evaluate(item.qp, result, item.solution, preset)
    x = metrics.usable_x(item.qp, result.x)
    bound = metrics.x_tolerance(item.qp, item.solution, tol, x)
    err, kkt = m.x_error, metrics.max_kkt(m)
    reason = _verdict(result, kkt, tol, err, bound, m.duals)
    if reason and name in DUALS_OFF and m.duals == "solver" and err <= bound:
        own = kkt
        m = metrics.evaluate(item.qp, replace(result, y=None, z_box=None), item.solution, preset)
        kkt = metrics.max_kkt(m)
        if _verdict(result, kkt, tol, err, bound, m.duals) == "":
            reason = f"{DUALS_OFF[name]}; its own duals give {own:.3g}"
            return Agreement(name, item.name, True, True, True, err, bound, result.status,
                             reason, kkt, tol, m.duals)
    ok = reason == ""
    known = KNOWN_FAILURES.get((name, item.name))
    if ok and known:  # strict: a stale entry would hide this item's next regression
        ok, reason = False, f"listed as a known failure ({known}) but agrees now: drop it"
    elif not result.found and (name in BASELINES or known):
        ok, reason = True, known or reason  # an honest, documented miss
    return Agreement(name, item.name, ok, bool(result.found), True, err, bound, result.status,
                     reason, kkt, tol, m.duals)


def check_agreement(names: Sequence[str] | None = None, preset: str = "high",
                    pset=None) -> list[Agreement]:
    """Every solver (default: all available but the harness-only ones) on every item of the
    committed agreement set (bench.problems.generator.agreement_set)."""
    if pset is None:
        from bench.problems.generator import agreement_set

        pset = agreement_set()
    chosen = solvers.available() if names is None else solvers.check_names(names, True)
    with threadpool_limits(1):
        return [agreement(name, item, preset) for name in chosen for item in pset]
