"""ProxSuite's dense ProxQP with box constraints: `init` once per shape, then `update`.

QP (5) as ProxQP sees it: H = I, g = 0, A = blockdiag(J_i), b = [v_1; ..; v_k], box
eta_minus <= x <= eta_plus (`box_constraints=True`, so no inequality rows). ProxQP's duals
(H x + g + A^T y + z_box = 0) are our y (the lambda_i, eq. 6a) and z_box (the mu_i).

"proxsuite" solves the stacked team QP; "proxsuite-modules" keeps one ProxQP per arm, the
decentralised split of Remark 2 that the network (eq. 14) also uses.

Warm start (option warm_mode): "extrapolate" (default) starts from 2 a_k - a_{k-1} of the last
two answers (WARM_START; ProxQP 0.8 takes no box duals there); "previous" resumes ProxQP's own
last state (WARM_START_WITH_PREVIOUS_RESULT, penalty parameters included) when the warm Result
is, by value, the answer this workspace gave last (a pickled copy from a worker process counts
as the object itself), and otherwise starts from the warm answer's x and y. Along random teams'
paths at 1 ms (preset high) extrapolating took 1 ProxQP iteration per period and resuming 2:
13 against 17 us at k = 1, 66 against 76 us at k = 8; at k = 64 resuming was faster all the
same (9.3 against 11.0 ms): a WARM_START solve redoes more of ProxQP's set-up. A cold solve
uses EQUALITY_CONSTRAINED_INITIAL_GUESS.

Iterations are capped at max_iter = MAX_ITER outer (augmented-Lagrangian) iterations (an
option): resumed from the state of a QP far away along the trajectory, ProxQP 0.8 can stall at
a small mu_eq, at its own default of 10_000 outer iterations for over 100 s; solves that
succeed on the benchmark and agreement sets need at most ~100. ProxQP has no time-limit
setting: the harness applies the per-solve limit. solve_time is ProxQP's own (compute_timings).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from proxsuite import proxqp

from solvers import register
from solvers.base import (
    ABS,
    REL,
    Outcome,
    Solver,
    WarmStart,
    check_choice,
    check_options,
    same_answer,
    settings_fields,
)
from solvers.problem import CoopQP

_OUT = proxqp.QPSolverOutput
#: ProxQP's outcome -> ours (bench.measure.metrics STATUSES); shared by every ProxQP solver here.
STATUS = {
    _OUT.PROXQP_SOLVED: "optimal",
    _OUT.PROXQP_MAX_ITER_REACHED: "max_iter",
    _OUT.PROXQP_PRIMAL_INFEASIBLE: "infeasible",
    _OUT.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "infeasible",
    _OUT.PROXQP_DUAL_INFEASIBLE: "infeasible",
}
_GUESS = proxqp.InitialGuess
_COLD, _RESUME, _VECTORS = (_GUESS.EQUALITY_CONSTRAINED_INITIAL_GUESS,
                            _GUESS.WARM_START_WITH_PREVIOUS_RESULT, _GUESS.WARM_START)
#: Default cap on ProxQP's outer iterations (see the module docstring); option max_iter.
MAX_ITER = 1_000
WARM_MODES = ("extrapolate", "previous")
#: Worst first: a team's status is its worst module's.
WORST_FIRST = ("error", "infeasible", "max_iter", "optimal")


def proxqp_settings(solver: Solver, options: dict[str, Any]) -> dict[str, Any]:
    """ProxQP's settings for `solver`: quiet, at most MAX_ITER outer iterations, ProxQP's own
    timings (solve_time, the modules' latency), the preset's tolerances, then `options`."""
    return {"verbose": False, "max_iter": MAX_ITER, "compute_timings": True,
            **solver.tolerance_options(solver.tolerance), **options}


class _Workspace:
    """One ProxQP object (made and `init`-ed by the first solve); for a team of modules, the
    answer they gave last."""

    def __init__(self) -> None:
        self.qp: Any = None
        self.team: tuple[np.ndarray | None, np.ndarray | None] = (None, None)

    @property
    def last(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(x, y) this workspace gave last: ProxQP's own Results, or the team's answer."""
        if self.qp is None:
            return self.team
        return self.qp.results.x, self.qp.results.y


class ProxSuiteSolver(Solver):
    """Dense ProxQP (proximal augmented Lagrangian), one workspace per shape."""

    name = "proxsuite"
    dense = True
    tolerance_names = {"eps_abs": ABS, "eps_rel": REL, "check_duality_gap": True,
                       "eps_duality_gap_abs": ABS, "eps_duality_gap_rel": REL}
    distributions = ("proxsuite",)

    @staticmethod
    def option_names() -> tuple[str, ...]:
        return settings_fields(proxqp.Settings())

    def __init__(self, preset="mid", **options: Any) -> None:
        check_options(self.name, options, self.option_names() + ("warm_mode",))
        super().__init__(preset, **options)
        opts = dict(self.options)
        self.warm_mode = check_choice(self.name, "warm_mode", opts.pop("warm_mode", WARM_MODES[0]),
                                      WARM_MODES)
        self.settings = proxqp_settings(self, opts)
        self._cache: dict[Any, _Workspace] = {}

    def _start(self, ws: _Workspace, start: WarmStart) -> tuple:
        """(initial guess, x0, y0) for one workspace by `warm_mode` (see the module docstring)."""
        if self.warm_mode == "previous" and same_answer(start.result, *ws.last):
            return _RESUME, None, None
        x0, y0, _ = start.extrapolated() if self.warm_mode == "extrapolate" else (
            start.x, start.y, None)
        return (_COLD, None, None) if x0 is None else (_VECTORS, x0, y0)

    def _workspace(self, key: Any) -> _Workspace:
        ws = self._cache.get(key)
        if ws is None:
            ws = self._cache[key] = _Workspace()
        return ws

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        ws = self._workspace(qp.shape)
        return (ws, qp.size, qp.k * qp.n, qp.A_dense, qp.b, qp.lb, qp.ub, *self._start(ws, start))

    def run(self, job: tuple) -> Any:
        return _solve(job, self.settings)

    def convert(self, res: Any) -> Outcome:
        """Copies of ProxQP's answer (it overwrites its Results at the next solve); its
        status in ours, its solve time from microseconds to seconds."""
        info = res.info
        return Outcome(STATUS.get(info.status, "error"), np.array(res.x), np.array(res.y),
                       np.array(res.z), info.iter, info.solve_time * 1e-6,
                       {"backend_status": info.status.name})


def _solve(job: tuple, settings: dict[str, Any]):
    """Timed: `init` (first solve of the workspace) or `update`, then ProxQP's solve."""
    ws, size, rows, A, b, lb, ub, guess, x0, y0 = job
    s = ws.qp
    if s is None:
        s = ws.qp = proxqp.dense.QP(size, rows, 0, True)
        for key, value in settings.items():
            setattr(s.settings, key, value)
        s.init(np.eye(size), np.zeros(size), A, b, None, None, None, lb, ub)
    else:
        s.update(A=A, b=b, l_box=lb, u_box=ub)
    s.settings.initial_guess = guess
    if guess is _VECTORS:
        s.solve(x0, y0, None)  # ProxQP 0.8 takes only inequality-row duals here: None
    else:
        s.solve()
    return s.results


class ProxSuiteModulesSolver(ProxSuiteSolver):
    """One ProxQP per arm (Remark 2); extras carry each module's time and the slowest."""

    name = "proxsuite-modules"
    dense = False  # one small dense QP per arm

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        n, team = qp.n, self._workspace(qp.shape)
        guess = self._start(team, start)
        jobs = []
        for i, (J, v, lo, hi, cols) in enumerate(zip(qp.jacobians, qp.targets, qp.lower,
                                                     qp.upper, qp.slices, strict=True)):
            x0, y0 = guess[1], guess[2]
            part = (guess[0], None if x0 is None else x0[cols],
                    None if y0 is None else y0[i * n:(i + 1) * n])
            jobs.append((self._workspace((qp.shape, i)), J.shape[1], n, J, v, lo, hi, *part))
        return team, jobs, self._module_settings(qp.k)

    def _module_settings(self, k: int) -> dict[str, Any]:
        """The team's duality gap is the sum of the modules' gaps, so each module checks its
        own against eps/k: the team then meets the preset, as the network's modules do."""
        gap = self.settings.get("eps_duality_gap_abs", self.tolerance.eps_abs)
        return {**self.settings, "eps_duality_gap_abs": gap / k}

    def run(self, job: tuple) -> Any:
        team, jobs, settings = job
        results, times = [], []
        for part in jobs:
            t0 = time.perf_counter()
            results.append(_solve(part, settings))
            times.append(time.perf_counter() - t0)
        return team, results, times

    def convert(self, out: tuple) -> Outcome:
        """The team from copies of its modules' answers: the worst status, the most iterations,
        the summed solve time; extras: each module's time, the slowest (the decentralised
        latency) and the statuses."""
        team, results, times = out
        infos = [r.info for r in results]
        statuses = [STATUS.get(i.status, "error") for i in infos]
        x, y = np.concatenate([r.x for r in results]), np.concatenate([r.y for r in results])
        team.team = (x, y)
        return Outcome(min(statuses, key=WORST_FIRST.index), x, y,
                       np.concatenate([r.z for r in results]), max(i.iter for i in infos),
                       sum(i.solve_time for i in infos) * 1e-6,
                       {"module_times": times, "latency": max(times),
                        "module_status": [i.status.name for i in infos]})


register("proxsuite", ProxSuiteSolver)
register("proxsuite-modules", ProxSuiteModulesSolver)
