"""What a controller calls every tick: the thin team API where a solver has one, else
`Solver.solve`.

The network (eq. 14), DAQP, OSQP, ProxQP and Clarabel have a thin controller API
(`solvers.team_api`, `solvers.team_peers`: one object per team shape, J, v and bounds copied
into its own buffers and the library's arrays in one compiled call, then one compiled team
call or the library's update + solve, warm from its own history); the whole call of a tick is
then that call. Every other solver, and a cell that fixes the iterations, is called as
`Solver.solve(qp, warm)` (the full Python path), warm from the last Result. Each `step`
returns (x or None, the timed region in s, iterations, status); its caller times the whole
step.
"""

from __future__ import annotations

import math
from typing import Any

from bench.realtime.cells import Cell
from solvers import make
from solvers._team_kernels import SOLVE_TIME
from solvers.base import get_preset
from solvers.problem import CoopQP

#: Solvers stepped through the thin team API (the peers' classes: `solvers.team_peers`).
PEERS = {"osqp": "OsqpTeam", "proxsuite": "ProxqpTeam", "clarabel": "ClarabelTeam"}
THIN = ("dualnet", "daqp", *PEERS)


class ViaSolver:
    """`Solver.solve(qp, warm)`, the last Result as the warm start."""

    api = "Solver.solve"

    def __init__(self, cell: Cell) -> None:
        opts = cell.options()
        limit = opts.pop("time_limit_s", None)
        self.solver = make(cell.solver, cell.preset, time_limit_s=limit, **opts)
        self.warm = None

    def step(self, qp: CoopQP) -> tuple[Any, float, int, str]:
        res = self.solver.solve(qp, self.warm)
        if res.x is not None:
            self.warm = res
        return res.x, res.runtime, res.iterations, res.status


class ViaNetworkTeam:
    """`NetworkTeam.solve(J, v, lower, upper)`; the timed region is the compiled call's own
    clock (solve_time of the team kernel)."""

    api = "NetworkTeam.solve"

    def __init__(self, cell: Cell, qp: CoopQP) -> None:
        from solvers.team_api import NetworkTeam

        tol = get_preset(cell.preset).eps_abs
        kw: dict[str, Any] = {"tol": tol}
        if cell.mode == "fixed":
            kw = {"tol": 1e-300, "max_iter": cell.iterations}
        elif cell.mode == "capped":
            kw["time_limit_s"] = cell.budget_s
        self.team = NetworkTeam(qp.ms, qp.n, **kw)

    def step(self, qp: CoopQP) -> tuple[Any, float, int, str]:
        t = self.team
        x = t.solve(qp.jacobians, qp.targets, qp.lower, qp.upper)
        return x.copy(), float(t.B[SOLVE_TIME]), t.iterations, t.status


class _Reporting:
    """A daqp.Model's stand-in that keeps the solve_time DAQP reports for each solve."""

    def __init__(self, model: Any) -> None:
        self.model, self.solve_time = model, math.nan

    def __getattr__(self, name: str) -> Any:
        return getattr(self.model, name)

    def solve(self) -> Any:
        out = self.model.solve()
        self.solve_time = float(out[3].get("solve_time", math.nan))
        return out


class ViaDaqpTeam:
    """`DaqpTeam.solve(J, v, lower, upper)`; the timed region is DAQP's own solve_time."""

    api = "DaqpTeam.solve"

    def __init__(self, cell: Cell, qp: CoopQP) -> None:
        from solvers.team_peers import DaqpTeam

        kw: dict[str, Any] = {}
        if cell.mode == "capped":
            kw["time_limit"] = cell.budget_s
        self.team = DaqpTeam(qp.ms, qp.n, tol=get_preset(cell.preset).eps_abs, **kw)
        self.team.model = self.model = _Reporting(self.team.model)

    def step(self, qp: CoopQP) -> tuple[Any, float, int, str]:
        t = self.team
        x = t.solve(qp.jacobians, qp.targets, qp.lower, qp.upper)
        ok = t.status in ("optimal", "max_iter", "time_limit") and x is not None
        return (x.copy() if ok else None), self.model.solve_time, int(t.iterations), t.status


class ViaPeerTeam:
    """`OsqpTeam`, `ProxqpTeam` or `ClarabelTeam.solve(J, v, lower, upper)`; the timed region
    is the library's update + solve (the wrapper's timed region)."""

    def __init__(self, cell: Cell, qp: CoopQP) -> None:
        from solvers import team_peers

        cls = getattr(team_peers, PEERS[cell.solver])
        self.api = f"{cls.__name__}.solve"
        self.team = cls(qp.ms, qp.n, tol=get_preset(cell.preset).eps_abs, **cell.options())

    def step(self, qp: CoopQP) -> tuple[Any, float, int, str]:
        t = self.team
        x = t.solve(qp.jacobians, qp.targets, qp.lower, qp.upper)
        ok = t.status in ("optimal", "max_iter", "time_limit") and x is not None
        return (x.copy() if ok else None), t.runtime, t.iterations, t.status


def controller(cell: Cell, qp: CoopQP, thin: bool = True):
    """The tick's call for `cell` (`qp` fixes the team's shape)."""
    if thin and cell.solver == "dualnet":
        return ViaNetworkTeam(cell, qp)
    if thin and cell.solver == "daqp":
        return ViaDaqpTeam(cell, qp)
    if thin and cell.solver in PEERS and cell.mode != "fixed":
        return ViaPeerTeam(cell, qp)
    return ViaSolver(cell)
