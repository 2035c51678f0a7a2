"""Closed-loop reproduction of Sections 5.1 and 5.2 (bench.simulate, bench.reproduce).

The continuous-time network runs both full tasks here (about 2 s each with Radau), so the
paper's bounds are asserted on the paper's horizons, not a shortened one.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.reproduce import (
    CLAIMS,
    NETWORK_OPTIONS,
    TRANSIENT_S,
    Run,
    claims_met,
    settled,
    summarize,
)
from bench.scenarios import paper_tracking, paper_transport
from bench.simulate import simulate_network, simulate_sampled
from solvers import available
from solvers.exact import exact_solve


@pytest.fixture(scope="module")
def transport():
    return paper_transport()


@pytest.fixture(scope="module")
def tracking():
    return paper_tracking()


@pytest.fixture(scope="module")
def full_runs(transport, tracking):
    return {"transport": simulate_network(transport), "tracking": simulate_network(tracking)}


def test_full_tasks_meet_the_papers_bounds(full_runs):
    """5.1: |e_p| < 1 mm after the transient; 5.2: |e_p| < 8e-4 m, |e_v| < 1e-4 m/s per axis."""
    for task, quantity, bound in CLAIMS:
        rec = full_runs[task]
        assert rec.t[-1] == pytest.approx(rec.meta["horizon_s"])
        mask = settled(rec, TRANSIENT_S, rec.meta["corners_s"])
        series = rec.position_error if quantity == "position" else rec.velocity_error
        assert np.all(np.abs(series[mask]) < bound), (task, quantity)
    assert full_runs["transport"].t[-1] == pytest.approx(48.0)
    assert full_runs["tracking"].t[-1] == pytest.approx(np.pi * 0.4 / 0.04)


def test_network_keeps_formation_and_bounds(full_runs):
    for rec in full_runs.values():
        assert np.max(rec.formation_error) < 1e-3
        assert np.max(rec.bound_violation) == 0.0  # g clips onto the bounds (eq. 8)
        assert rec.lam is not None and len(rec.lam) == rec.k


def test_velocity_error_jumps_at_corners_and_settles(full_runs):
    """v_d jumps at the square's corners (12, 24, 36 s); the network catches up within 0.1 s."""
    rec = full_runs["transport"]
    for c in (12.0, 24.0, 36.0):
        at = np.argmin(np.abs(rec.t - c))
        assert np.linalg.norm(rec.velocity_error[at]) > 0.03  # |delta v_d| = 0.05 sqrt(2)
        after = (rec.t > c + TRANSIENT_S) & (rec.t < c + 1)
        assert np.max(np.abs(rec.velocity_error[after])) < 1e-4


def test_network_output_is_the_qp_optimum(full_runs, tracking):
    """Theorem 2: once settled, theta_dot = g(-J^T lambda) is the solution of QP (5), up to the
    network's lag (speeds ~0.06 rad/s; lag ~ eps times their rate of change)."""
    rec = full_runs["tracking"]
    for idx in np.searchsorted(rec.t, [5.0, 17.0, 30.0]):
        q = [th[idx] for th in rec.theta]
        exact = exact_solve(tracking.qp(q, rec.t[idx]))
        ours = np.concatenate([td[idx] for td in rec.theta_dot])
        assert np.max(np.abs(ours - exact.x)) < 1e-4


def test_integration_is_converged(transport):
    """Tightening the tolerances by 1e3, or another stiff method, changes the errors by far less
    than the paper's bounds (13 s: the first side and the first corner)."""
    base = simulate_network(transport, duration_s=13.0)
    tight = simulate_network(transport, duration_s=13.0, rtol=1e-11, atol=1e-13)
    other = simulate_network(transport, duration_s=13.0, method="LSODA")
    for rec in (tight, other):
        np.testing.assert_array_equal(rec.t, base.t)
        assert np.max(np.abs(rec.position_error - base.position_error)) < 1e-7
        mask = settled(base, TRANSIENT_S, (12.0,))
        assert np.max(np.abs(rec.velocity_error - base.velocity_error)[mask]) < 1e-7


def test_eps_scales_the_tracking_error(transport):
    """The lag of the network, and with it e_p, shrinks in proportion to eps."""
    errs = [np.max(np.abs(simulate_network(transport, duration_s=1.0, eps=e).position_error))
            for e in (1e-2, 1e-3)]
    assert 5 < errs[0] / errs[1] < 20


@pytest.mark.parametrize("name", available())
def test_every_solvers_closed_loop_keeps_the_formation(tracking, name):
    opts = dict(NETWORK_OPTIONS) if name == "dualnet" else {}
    rec = simulate_sampled(tracking, name, 0.01, duration_s=0.3, options=opts)
    assert rec.meta["complete"] and rec.meta["failed_steps"] == 0
    assert len(rec.step_t) == 30 and len(rec.compute_s) == 30
    assert np.max(rec.formation_error) < 1e-4
    assert np.max(np.abs(rec.position_error)) < 1e-4
    assert np.max(rec.bound_violation) < 1e-5


def test_zero_order_hold_drift_is_first_order_in_the_period(transport):
    """With exact QP answers held over T_s the reference point drifts by O(T_s)."""
    errs = [np.max(np.abs(simulate_sampled(transport, "exact", T, duration_s=2.0)
                          .position_error)) for T in (0.02, 0.01)]
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_task_space_feedback_cuts_the_drift(transport):
    plain = simulate_sampled(transport, "exact", 0.02, duration_s=4.0)
    fed = simulate_sampled(transport, "exact", 0.02, duration_s=4.0, feedback_gain=5.0)
    assert np.max(np.abs(fed.position_error[fed.t > 2])) < \
        0.5 * np.max(np.abs(plain.position_error[plain.t > 2]))


def test_sampled_record_layout(transport):
    rec = simulate_sampled(transport, "pinv", 0.01, duration_s=0.05, substeps=4)
    assert rec.t.shape == (5 * 4 + 1,)
    np.testing.assert_allclose(np.diff(rec.t), 0.0025, atol=1e-12)
    assert rec.end_effectors.shape == (21, 2, 3)
    # theta moves linearly with the held speed inside a period
    th, td = rec.theta[0], rec.theta_dot[0]
    np.testing.assert_allclose(th[1] - th[0], 0.0025 * td[0], rtol=1e-12, atol=1e-15)


def test_summary_row_and_claims(full_runs):
    row = summarize(Run("tracking"), full_runs["tracking"])
    assert row["horizon_s"] == pytest.approx(row["full_s"])
    assert claims_met(row) == "pos yes, vel yes"


@pytest.mark.parametrize("kw", [{"period_s": 0.0}, {"period_s": -1e-3},
                                {"period_s": 1e-3, "duration_s": -1.0}])
def test_bad_input_is_refused(transport, kw):
    with pytest.raises(ValueError):
        simulate_sampled(transport, "exact", **kw)


def test_bad_eps_is_refused(transport):
    with pytest.raises(ValueError, match="eps"):
        simulate_network(transport, duration_s=0.1, eps=0.0)
