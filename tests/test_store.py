"""The results row (bench.run.store.make_row): its found/status agreement check sees the
solver's own status, so a found answer under any status but "optimal" is flagged."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bench.measure.timing import Timing
from bench.run import store
from solvers.base import Result
from solvers.problem import CoopQP

# One arm, n = 1, m = 2: J = [1 1], v_d = 1; min 1/2|x|^2 s.t. x1 + x2 = 1 (eq. 5) has
# x* = (0.5, 0.5), lambda = -0.5 (eq. 6a), the bounds inactive.
QP = CoopQP((np.array([[1.0, 1.0]]),), np.array([1.0]), (np.array([-1.0, -1.0]),),
            (np.array([1.0, 1.0]),))
ITEM = SimpleNamespace(qp=QP, solution=np.array([0.5, 0.5]))


def _row(status: str, found: bool) -> dict:
    result = Result(x=np.array([0.5, 0.5]), found=found, status=status, y=np.array([-0.5]),
                    z_box=np.zeros(2), runtime=1e-5)
    timing = Timing(result, [1e-5], [2e-5], [0.0], [1e-5])
    return store.make_row("p", "random", ITEM, "double", "high", "cold", timing)


@pytest.mark.parametrize("status", ["max_iter", "time_limit"])
def test_a_found_answer_under_another_status_disagrees(status):
    """The exact answer, claimed found while the status says the solve did not finish: the
    point passes the residual test, so only the status can reveal the contradiction."""
    row = _row(status, found=True)
    assert row["found_disagrees"] is True and row["success"] is False


def test_the_near_miss_an_optimal_found_answer_agrees():
    row = _row("optimal", found=True)
    assert row["found_disagrees"] is False and row["success"] is True


def test_an_unfinished_answer_not_claimed_found_agrees_with_its_status():
    """found False with status max_iter on a point that passes the residuals: the solver gave
    up on a good point, which disagrees by the residual test whatever the status."""
    row = _row("max_iter", found=False)
    assert row["found_disagrees"] is True and row["success"] is False
