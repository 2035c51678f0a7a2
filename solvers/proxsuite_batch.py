"""ProxSuite's BatchQP: one dense ProxQP per arm, all solved in one `solve_in_parallel` call.

The decentralised split of Remark 2 (as "proxsuite-modules"), but the k module QPs run in
ProxSuite's own OpenMP loop, so the arms are solved at once on the machine's cores: the
parallel counterpart of the network's modules (eq. 14). Module i is

    min 1/2 |theta_dot_i|^2  s.t.  J_i theta_dot_i = v_i,  eta_minus_i <= theta_dot_i <= eta_plus_i

with the bounds as ProxQP inequality rows C = I: ProxSuite 0.8's `BatchQP.init_qp_in_place`
takes (dim, n_eq, n_in) only, no box flag, and a box-constrained QP added by `insert` is not
counted by `size()`, so `solve_in_parallel` would skip it. ProxQP's duals
(H x + g + A^T y + C^T z = 0) are then our y (the lambda_i) and z_box (the mu_i), eq. 6a.

Warm start: ProxQP's WARM_START reads its start from the QP's results (what `QP.solve(x, y, z)`
writes there), so after the data update each module's results get the extrapolated x, y and
z_box of `WarmStart` (the box duals too: they are inequality duals here). A cold solve uses
ProxQP's default EQUALITY_CONSTRAINED_INITIAL_GUESS. Each module checks its duality gap against
eps/k, so the team's gap (the sum of the modules') meets the preset.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from proxsuite import proxqp

from solvers import register
from solvers.base import Outcome, Solver, WarmStart, check_options
from solvers.problem import CoopQP
from solvers.proxsuite_ import STATUS, WORST_FIRST, ProxSuiteSolver, proxqp_settings

_GUESS = proxqp.InitialGuess


def all_cores() -> int:
    """The cores this process may run on (the default number of threads)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _threads(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"proxsuite-batch threads must be a positive integer, got {value!r}.")
    return int(value)


class _Batch:
    """One BatchQP for one problem shape: module i is a dense ProxQP of (m_i, n, m_i)."""

    def __init__(self, n: int, ms: tuple[int, ...], settings: dict[str, Any]) -> None:
        # reserves len(ms) places: the references init_qp_in_place returns stay valid
        self.batch = proxqp.dense.BatchQP(len(ms))
        self.qps = [self.batch.init_qp_in_place(m, n, m) for m in ms]
        for q in self.qps:
            for key, value in settings.items():
                setattr(q.settings, key, value)
        self.eyes = {m: np.eye(m) for m in set(ms)}
        self.zeros = {m: np.zeros(m) for m in set(ms)}
        self.fresh = True
        self.warm: bool | None = None  # the initial guess the modules are set to


class ProxSuiteBatchSolver(Solver):
    """k dense ProxQPs (one per arm) in one ProxSuite `solve_in_parallel` call."""

    name = "proxsuite-batch"
    slow_subset = 5
    tolerance_names = ProxSuiteSolver.tolerance_names
    distributions = ProxSuiteSolver.distributions
    #: the fields of ProxQP's Settings, each set on every module
    option_names = staticmethod(ProxSuiteSolver.option_names)

    def __init__(self, preset="mid", **options: Any) -> None:
        check_options(self.name, options, self.option_names() + ("threads",))
        super().__init__(preset, **options)
        opts = dict(self.options)
        self.threads = _threads(opts.pop("threads", all_cores()))
        self.settings = proxqp_settings(self, opts)  # as "proxsuite", max_iter included
        self._cache: dict[tuple, _Batch] = {}

    def _batch(self, qp: CoopQP) -> _Batch:
        """The batch allocated for `qp.shape` (the first time: with eps/k duality gaps)."""
        if qp.shape not in self._cache:
            gap = self.settings.get("eps_duality_gap_abs", self.tolerance.eps_abs)
            self._cache[qp.shape] = _Batch(qp.n, qp.ms, {**self.settings,
                                                          "eps_duality_gap_abs": gap / qp.k})
        return self._cache[qp.shape]

    def prepare(self, qp: CoopQP, start: WarmStart) -> tuple:
        """Each module's (J_i, v_i, eta_minus_i, eta_plus_i) and its part of the warm start."""
        data = list(zip(qp.jacobians, qp.targets, qp.lower, qp.upper, strict=True))
        x0, y0, z0 = start.extrapolated()
        warm = None
        if x0 is not None:
            rows = [slice(i * qp.n, (i + 1) * qp.n) for i in range(qp.k)]
            warm = [(x0[c], None if y0 is None else y0[r], None if z0 is None else z0[c])
                    for c, r in zip(qp.slices, rows, strict=True)]
        return self._batch(qp), data, warm

    def run(self, job: tuple) -> Outcome:
        batch, data, warm = job
        _load(batch, data, warm is not None)
        if warm is not None:
            _warm(batch, warm)
        proxqp.dense.solve_in_parallel(qps=batch.batch, num_threads=self.threads)
        return batch  # its results stay valid until the next call: read out in convert

    def convert(self, out: _Batch) -> Outcome:
        """The modules' results read out (untimed), as `_read`."""
        return _read(out)


def _load(batch: _Batch, data: list[tuple], warm: bool) -> None:
    """Every module's new data (`init` the first time, then `update`), with its initial guess.

    The guess is set before the update: ProxQP clears the results there for a WARM_START."""
    if batch.warm is not warm:
        guess = _GUESS.WARM_START if warm else _GUESS.EQUALITY_CONSTRAINED_INITIAL_GUESS
        for q in batch.qps:
            q.settings.initial_guess = guess
        batch.warm = warm
    if batch.fresh:
        for q, (J, v, lo, hi) in zip(batch.qps, data, strict=True):
            m = J.shape[1]
            q.init(batch.eyes[m], batch.zeros[m], J, v, batch.eyes[m], lo, hi)
        batch.fresh = False
    else:
        for q, (J, v, lo, hi) in zip(batch.qps, data, strict=True):
            q.update(A=J, b=v, l=lo, u=hi)


def _warm(batch: _Batch, warm: list[tuple]) -> None:
    """Write each module's start into its results, where WARM_START reads it."""
    for q, (x, y, z) in zip(batch.qps, warm, strict=True):
        r = q.results
        r.x[:] = x
        if y is not None:
            r.y[:] = y
        if z is not None:
            r.z[:] = z


def _read(batch: _Batch) -> Outcome:
    """The team's answer in its own order; status = the worst module's."""
    results = [q.results for q in batch.qps]
    status = [STATUS.get(r.info.status, "error") for r in results]
    times = [r.info.solve_time * 1e-6 for r in results]  # ProxQP reports microseconds
    iters = [int(r.info.iter) for r in results]
    x = np.concatenate([r.x for r in results])
    y = np.concatenate([r.y for r in results])
    z = np.concatenate([r.z for r in results])
    return Outcome(min(status, key=WORST_FIRST.index), x, y, z, max(iters), float(sum(times)),
                   {"module_status": status, "module_iterations": iters,
                    "module_times": times, "latency": max(times),
                    "backend_status": ", ".join(sorted({r.info.status.name for r in results}))})


register("proxsuite-batch", ProxSuiteBatchSolver)
