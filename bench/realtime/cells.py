"""Cells of the real-time measurement: (team, solver, period, mode) and the plan of a run.

Modes: "tol", the solver at its preset (the network runs until its stopping rule, eq. 14
with the certificate of solvers.dualnet); "fixed", the network with a fixed number of steps of
eq. 14 per tick and no convergence test, as it runs on hardware; "capped", a QP solver under
its own time limit set to the tick's budget.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from bench.realtime.teams import TeamSpec

#: Control periods of the full run, s.
PERIODS_S = (1e-3, 2e-3)
#: The solver's share of the period (the rest is the controller's own work).
BUDGET_FRAC = 0.5
#: Solvers of the full run (the threaded ones run in their own process, passive waiting).
SOLVERS = ("dualnet", "daqp", "osqp", "proxsuite", "clarabel", "dualnet-parallel",
           "proxsuite-batch")
#: Solvers whose threads would spin on the cores the others are timed on.
THREADED = frozenset({"dualnet-parallel", "proxsuite-batch"})
#: Steps of eq. 14 per tick of the fixed-budget network.
FIXED_ITERS = (1, 2, 5, 10, 20, 50, 100)
#: Solvers run under a time limit equal to the budget in the fixed-budget mode.
CAPPED = ("daqp", "osqp", "proxsuite", "clarabel")
#: The network's family: solvers that take a fixed number of steps.
NETWORKS = frozenset({"dualnet", "dualnet-parallel", "dualnet-rk4"})
MODES = ("tol", "fixed", "capped")


@dataclass(frozen=True)
class Cell:
    """One measurement: `solver` drives `team` in closed loop every `period_s`, with
    `budget_frac` of the period as its budget; `iterations` for the "fixed" mode."""

    team: TeamSpec
    solver: str
    period_s: float
    budget_frac: float = BUDGET_FRAC
    mode: str = "tol"
    iterations: int = 0
    preset: str = "mid"

    def __post_init__(self) -> None:
        check_period(self.period_s)
        check_budget_frac(self.budget_frac)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}.")
        if (self.mode == "fixed") != (self.iterations > 0):
            raise ValueError("a fixed-budget cell needs iterations >= 1, and only it has them.")

    @property
    def budget_s(self) -> float:
        return self.period_s * self.budget_frac

    @property
    def label(self) -> str:
        """The solver as the tables name it: 'dualnet x10' (fixed), 'daqp (capped)'."""
        if self.mode == "fixed":
            return f"{self.solver} x{self.iterations}"
        return f"{self.solver} (capped)" if self.mode == "capped" else self.solver

    @property
    def key(self) -> tuple[str, ...]:
        """What identifies the cell's row in the CSV (written and read back as text)."""
        return (self.team.label, self.solver, f"{self.period_s:g}", self.mode,
                str(self.iterations))

    def options(self) -> dict:
        """What `solvers.make` gets besides the name and preset."""
        if self.mode == "fixed":  # a tolerance no iterate meets: exactly `iterations` steps
            return {"max_iter": self.iterations, "tol": 1e-300}
        if self.mode == "capped":
            return {"time_limit_s": self.budget_s}
        return {}


#: Key columns of the CSV, in the order of `Cell.key`.
KEY = ("team", "solver", "period_s", "mode", "iterations")


def check_period(period_s: float) -> float:
    """A control period from 0.1 ms to 1000 ms, in seconds."""
    if not (isinstance(period_s, (int, float)) and 1e-4 <= period_s <= 1.0):
        raise ValueError(f"the control period must be from 0.1 to 1000 ms, got "
                         f"{period_s * 1e3 if isinstance(period_s, (int, float)) else period_s}"
                         " ms.")
    return float(period_s)


def check_budget_frac(frac: float) -> float:
    """The solver's share of the period, in (0, 1]."""
    if not (isinstance(frac, (int, float)) and 0.0 < frac <= 1.0):
        raise ValueError(f"the budget fraction must be in (0, 1], got {frac}.")
    return float(frac)


def plan(teams: Sequence[TeamSpec], solvers: Sequence[str], periods: Sequence[float],
         budget_frac: float = BUDGET_FRAC, fixed: bool = True) -> list[Cell]:
    """Every solver on every team at every period; with `fixed`, at the first period also the
    network at each of FIXED_ITERS steps and each CAPPED solver under the budget."""
    cells = []
    for t in teams:  # team by team, so an interrupted run has whole teams
        cells += [Cell(t, s, p, budget_frac) for p in periods for s in solvers]
        if fixed and periods:
            p = periods[0]
            cells += [Cell(t, "dualnet", p, budget_frac, "fixed", n) for n in FIXED_ITERS]
            cells += [Cell(t, s, p, budget_frac, "capped") for s in CAPPED if s in solvers]
    return cells
