"""Every backend qpsolvers finds installed, as "qpsolvers:<name>": the common path users take.

One `qpsolvers.solve_problem` call per QP on the cached `CoopQP.stacked()` (sparse matrices
for the backends that take only sparse ones; the Problem is built before the clock), nothing
reused between calls: the timed region is qpsolvers' whole path, its conversions included, and
nothing else (the backend's warnings, read for its status, are recorded by a
`warnings.catch_warnings` entered before the clock and left after it).
qpsolvers' Solution already follows our dual convention (x + A^T y + z_box = 0, eq. 6a);
solve_time is qpsolvers' solve_time. A warm start passes the extrapolated x as `initvals` to
the backends that use it (`_WARM`).

Options are the backend's own settings, passed through qpsolvers; their names are checked at
construction against the backend's (`_settings`: OSQP's settings fields,
ProxQP's `dense.solve` keywords, Clarabel's and PIQP's settings, HiGHS' options, DAQP's and
quadprog's keywords). SCS's names cannot be listed: they pass through and SCS rejects a bad
one at solve time (an "error" Result).

HiGHS prints a banner to stdout when the first `highspy.Highs` of a process is made, whatever
its options (qpsolvers sets them after): "qpsolvers:highs" makes that first one at construction
with fd 1 pointed at /dev/null, since library code never prints.

Known finding, left as the backend reports it: "qpsolvers:daqp" reports "optimal" (found True)
on some infeasible QPs, e.g. v_d just outside the range of a rank-2 J ("rank2-infeasible" in
tests/test_robustness.py; DAQP 0.11, not on every such QP). The Result keeps that claim
(it IS the finding); the benchmark re-checks every answer from x and records found_disagrees.
"""

from __future__ import annotations

import ctypes
import functools
import inspect
import math
import os
import re
import warnings
from typing import Any

import numpy as np
import qpsolvers

from solvers import register
from solvers.base import (
    ABS,
    REL,
    Outcome,
    Solver,
    WarmStart,
    check_options,
    distribution_version,
    preset_options,
    settings_fields,
)
from solvers.problem import CoopQP

#: Words in a backend's status text (or qpsolvers' warnings) -> our status, first match wins.
_KEYWORDS = (("infeasib", "infeasible"), ("inconsistent", "infeasible"),
             ("iter", "max_iter"), ("time", "time_limit"))
#: The preset in each backend's own names; a backend without tolerance options (quadprog: an
#: exact active-set method) has none. ProxQP and PIQP also check the duality gap.
_TOLERANCE: dict[str, dict[str, Any]] = {
    "clarabel": {"tol_feas": ABS, "tol_gap_abs": ABS, "tol_gap_rel": REL},
    "daqp": {"primal_tol": ABS, "dual_tol": ABS},
    "highs": {"primal_feasibility_tolerance": ABS, "dual_feasibility_tolerance": ABS},
    "osqp": {"eps_abs": ABS, "eps_rel": REL},
    "piqp": {"eps_abs": ABS, "eps_rel": REL, "eps_duality_gap_abs": ABS,
             "eps_duality_gap_rel": REL},
    "proxqp": {"eps_abs": ABS, "eps_rel": REL, "check_duality_gap": True,
               "eps_duality_gap_abs": ABS, "eps_duality_gap_rel": REL},
    "scs": {"eps_abs": ABS, "eps_rel": REL},
}
#: Defaults beyond the tolerance, so that `high` is reachable at all (as for native "osqp").
_DEFAULTS: dict[str, dict[str, Any]] = {"osqp": {"max_iter": 100_000}}
#: Each backend's own time-limit setting (seconds) where it has one (PIQP, ProxQP 0.8 and
#: quadprog have none: there the harness notices an overrun after the solve).
_TIME_LIMIT_KEYS = {"clarabel": "time_limit", "daqp": "time_limit", "highs": "time_limit",
                    "osqp": "time_limit", "scs": "time_limit_secs"}
#: Names qpsolvers itself takes for a backend, beyond the backend's own settings.
_QPSOLVERS_KEYS: dict[str, tuple[str, ...]] = {"osqp": ("raise_error",), "piqp": ("backend",),
                                              "proxqp": ("backend",)}
#: Distribution that provides each qpsolvers backend, for versions().
_DISTRIBUTIONS = {"highs": "highspy", "proxqp": "proxsuite", "gurobi": "gurobipy",
                  "qpoases": "qpoases", "hpipm": "hpipm_python", "qpalm": "qpalm",
                  "kvxopt": "kvxopt", "jaxopt_osqp": "jaxopt", "qpax": "qpax",
                  "sip": "sip-python", "mosek": "mosek", "ecos": "ecos", "cvxopt": "cvxopt",
                  "nppro": "nppro", "pdhcg": "pdhcg", "gurobipy": "gurobipy"}
#: Backends whose qpsolvers interface uses `initvals` (the others warn that they ignore it).
_WARM = ("daqp", "osqp", "proxqp", "scs")
#: Backends whose Python bindings refuse read-only arrays: they get writable copies, made
#: before the clock, so the QP's own arrays stay read-only.
_WRITABLE = ("daqp", "quadprog")


@functools.cache
def _settings(backend: str) -> tuple[str, ...] | None:
    """The option names a backend's own API takes, by introspection; None where they cannot
    be listed (scs: its C extension checks them at solve time)."""
    if backend == "osqp":
        from solvers.osqp_ import OSQPSolver

        return OSQPSolver.option_names()
    if backend == "proxqp":
        from proxsuite import proxqp  # pybind11: the signature is only in the docstring

        keywords = re.findall(r"(\w+):", proxqp.dense.solve.__doc__.splitlines()[0])
        return tuple(keywords[keywords.index("eps_abs"):])  # after the data H g A b C l u x y z
    if backend == "clarabel":
        import clarabel

        return settings_fields(clarabel.DefaultSettings())
    if backend == "piqp":
        import piqp

        return settings_fields(piqp.DenseSolver().settings)
    if backend == "highs":
        import highspy  # HighsOptions, not Highs(): constructing a Highs prints a banner

        return settings_fields(highspy.HighsOptions())
    if backend == "daqp":
        import daqp

        return tuple(inspect.signature(daqp.solve).parameters)[6:]  # after H f A bu bl sense
    if backend == "quadprog":
        import quadprog

        return tuple(inspect.signature(quadprog.solve_qp).parameters)[5:]  # after G a C b meq
    return None


def distribution(backend: str) -> str:
    """The distribution (pip name) that provides qpsolvers' backend `backend`."""
    return _DISTRIBUTIONS.get(backend, backend)


def tolerance_options(backend: str, tol) -> dict[str, Any]:
    """The preset `tol` in `backend`'s own option names (qpsolvers' backend names)."""
    return preset_options(_TOLERANCE.get(backend, {}), tol)


def _silence_highs_banner() -> None:
    """Make the process's first highspy.Highs (the one that prints the banner) with fd 1 muted."""
    global _highs_quiet
    if _highs_quiet:
        return
    import sys

    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
            ctypes.CDLL(None).fflush(None)  # C stdio may hold the banner in its buffer
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _highs_quiet = True


_highs_quiet = False


def _status_text(solution: qpsolvers.Solution, caught: list[warnings.WarningMessage]) -> str:
    """The backend's own status, wherever qpsolvers put it, plus its warnings."""
    info = solution.extras.get("info")
    parts = [solution.extras.get("status"), getattr(info, "status", None)]
    parts += [str(w.message) for w in caught]
    return " ".join(str(p) for p in parts if p is not None).lower()


def _status(solution: qpsolvers.Solution, text: str) -> str:
    if solution.found:
        return "optimal"
    for word, status in _KEYWORDS:
        if word in text:
            return status
    return "error"  # not found and the backend gave no reason through qpsolvers


class QpsolversSolver(Solver):
    """`qpsolvers.solve_problem(problem, solver=backend, **tolerance)`, nothing reused."""

    realtime = False

    def __init__(self, backend: str, preset="mid", **options: Any) -> None:
        super().__init__(preset, **options)
        self.backend = backend
        self.name = f"qpsolvers:{backend}"  # type: ignore[misc]
        self.warm_starts = backend in _WARM  # type: ignore[misc]
        names = _settings(backend)
        check_options(self.name, options, None if names is None else
                      ("verbose", *names, *_QPSOLVERS_KEYS.get(backend, ())))
        self.sparse = backend not in qpsolvers.dense_solvers
        if backend == "highs":
            _silence_highs_banner()
        self.settings = {**_DEFAULTS.get(backend, {}), **tolerance_options(backend, self.tolerance),
                         **self.options}

    def versions(self) -> dict[str, str]:
        return {"qpsolvers": qpsolvers.__version__,
                self.backend: distribution_version(distribution(self.backend))}

    def _time_limit_changed(self) -> None:
        key = _TIME_LIMIT_KEYS.get(self.backend)
        if key is not None and self.time_limit_s is not None:
            self.settings[key] = self.time_limit_s

    def problem(self, qp: CoopQP) -> qpsolvers.Problem:
        """The QP as the Problem this backend takes: the cached `CoopQP.stacked()`, or writable
        copies of it for the backends that refuse read-only arrays (`_WRITABLE`)."""
        problem = qp.stacked(sparse=self.sparse)
        if self.backend in _WRITABLE:
            problem = qpsolvers.Problem(*(None if a is None else a.copy()
                                          for a in problem.unpack()))
        return problem

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """Untimed: the Problem, the warm x, and the recording of warnings entered (left in
        `convert`, or in `run` if the call raises), so that the clock holds the call alone."""
        x0 = start.extrapolated()[0] if self.warm_starts else None
        problem = self.problem(qp)
        catcher = warnings.catch_warnings(record=True)
        caught = catcher.__enter__()  # last: nothing after it can fail before `run`
        warnings.simplefilter("always")
        return problem, x0, catcher, caught

    def run(self, job: tuple) -> tuple:
        """Timed: the one `qpsolvers.solve_problem` call, nothing else."""
        problem, x0, catcher, caught = job
        try:
            sol = qpsolvers.solve_problem(problem, solver=self.backend, initvals=x0,
                                          **self.settings)
        except BaseException:
            catcher.__exit__(None, None, None)
            raise
        return sol, catcher, caught  # qpsolvers' Solution, read out in convert (untimed)

    def convert(self, out: tuple) -> Outcome:
        """Untimed: the recording of warnings left first, then qpsolvers' Solution in our
        statuses (its own flag, the backend's status text and warnings), the duals as float
        arrays."""
        sol, catcher, caught = out
        catcher.__exit__(None, None, None)
        text = _status_text(sol, caught)
        seconds = math.nan if sol.solve_time is None else float(sol.solve_time)
        return Outcome(_status(sol, text), sol.x, _array(sol.y), _array(sol.z_box),
                       _iterations(sol), seconds, {"backend_status": text} if text else {})


def _array(value) -> np.ndarray | None:
    """A dual as a float array (some backends hand over lists), None if absent."""
    return None if value is None else np.asarray(value, dtype=float)


def _iterations(sol: qpsolvers.Solution) -> int:
    """Iteration count where the backend reports one through qpsolvers, else 0."""
    info = sol.extras.get("info")
    for value in (getattr(info, "iter", None), sol.extras.get("iter"),
                  sol.extras.get("iterations")):
        if value is not None:
            return int(np.ravel(value)[0])
    return 0


#: Traits of backends that differ from QpsolversSolver's (solvers.base.Solver): the slow ones'
#: problems per grid cell, and those that give no infeasibility status through qpsolvers.
_TRAITS: dict[str, dict[str, Any]] = {
    "quadprog": {"slow_subset": 5, "certifies_infeasible": False},
    "highs": {"slow_subset": 8, "certifies_infeasible": False},
    "daqp": {"certifies_infeasible": False},
    "proxqp": {"slow_subset": 8}, "scs": {"slow_subset": 8},
}


def backend_class(backend: str) -> type[QpsolversSolver]:
    """The class of "qpsolvers:<backend>", its traits as class attributes (solvers.info)."""
    def __init__(self, preset="mid", **options: Any) -> None:
        QpsolversSolver.__init__(self, backend, preset, **options)

    name = f"Qpsolvers_{backend}"
    cls = type(name, (QpsolversSolver,), {
        "__init__": __init__, "__module__": __name__, "__qualname__": name,
        "name": f"qpsolvers:{backend}", "warm_starts": backend in _WARM,
        **_TRAITS.get(backend, {})})
    globals()[name] = cls  # found by name, as pickle looks a class up
    return cls


for _backend in qpsolvers.available_solvers:
    register(f"qpsolvers:{_backend}", backend_class(_backend))
