"""Closed-loop reproduction of Sections 5.1 and 5.2 (bench.paper.simulate, bench.paper.reproduce).

The continuous-time network (eq. 14) runs both full tasks here (about 2 s each with Radau), so
the paper's bounds are asserted on the paper's horizons, not a shortened one.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.paper import reproduce
from bench.paper.reproduce import (
    CLAIMS,
    EPS_SWEEP,
    NETWORK_OPTIONS,
    SHORT_HORIZON_S,
    TRANSIENT_S,
    Run,
    claims_met,
    plan,
    settled,
    summarize,
)
from bench.paper.sampled import simulate_sampled
from bench.paper.simulate import simulate_network
from bench.scenarios.registry import paper_tracking, paper_transport
from solvers import available, register, unregister
from solvers.base import Outcome, Solver
from solvers.exact import exact_solve

ROOT = Path(__file__).resolve().parents[1]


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
    for task, quantity, bound, _ in CLAIMS:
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
    assert len(rec.step_t) == 30 and len(rec.call_s) == 30 and len(rec.runtime_s) == 30
    # the timed region lies inside the solve call
    assert np.all(rec.runtime_s > 0) and np.all(rec.runtime_s <= rec.call_s)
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


def test_per_arm_targets_drive_each_arm(transport):
    """Eq. 14a with v_i per arm: equal rows give the shared-v_d run; rows that differ by
    +-d along x pull the two grasps apart at 2 d (the formation error grows as 2 d t)."""
    from dataclasses import replace

    class PerArm:
        def __init__(self, path, spread):
            self.path, self.spread = path, np.array([[-spread, 0, 0], [spread, 0, 0]])
            self.duration_s, self.corners_s = path.duration_s, path.corners_s

        def position(self, t):
            return self.path.position(t)

        def velocity(self, t):
            return np.asarray(self.path.velocity(t)) + self.spread

    shared = simulate_network(transport, duration_s=0.5)
    same = simulate_network(replace(transport, trajectory=PerArm(transport.trajectory, 0.0)),
                            duration_s=0.5)
    np.testing.assert_allclose(same.end_effectors, shared.end_effectors, atol=1e-12)
    d = 0.01
    apart = simulate_network(replace(transport, trajectory=PerArm(transport.trajectory, d)),
                             duration_s=0.5)
    assert apart.formation_error[-1] == pytest.approx(2 * d * 0.5, rel=0.05)
    assert np.max(shared.formation_error) < 0.05 * apart.formation_error[-1]


class _Toy(Solver):
    """A stand-in for a registered solver: only its class attribute `realtime` matters."""

    name = "toy"

    def run(self, job):
        qp, _ = job
        return Outcome("optimal", np.zeros(qp.size))


@pytest.fixture
def toy_solvers():
    slow = type("_Slow", (_Toy,), {"realtime": False})
    fast = type("_Fast", (_Toy,), {"realtime": True})
    register("toy-slow", slow)
    register("toy-fast", fast)
    yield
    unregister("toy-slow")
    unregister("toy-fast")


def test_realtime_attribute_sets_the_horizon_at_1ms(toy_solvers):
    """At 1 ms a solver whose class is not `realtime` covers SHORT_HORIZON_S, a realtime one
    the full task; at 10 ms both run the full task."""
    runs = plan(["toy-slow", "toy-fast"], periods=(1e-3, 1e-2)).table
    horizon = {(r.task, r.solver, r.period_s): r.duration_s for r in runs if r.solver}
    for task in ("transport", "tracking"):
        assert horizon[(task, "toy-slow", 1e-3)] == SHORT_HORIZON_S
        assert horizon[(task, "toy-fast", 1e-3)] is None
        assert horizon[(task, "toy-slow", 1e-2)] is None
    quick = plan(["toy-slow"], periods=(1e-3,), quick=True).table
    assert {r.duration_s for r in quick} == {reproduce.QUICK_HORIZON_S}


def test_the_eps_sweep_is_in_the_same_plan(toy_solvers):
    """The sweep's runs are Runs of the same plan, mapped with the rest; its run at the
    paper's eps over the full task is the table's continuous run, run once."""
    p = plan(["toy-fast"], periods=(1e-2,))
    assert len(p.sweep) == 2 * len(EPS_SWEEP)
    assert set(p.sweep) <= set(p.runs) and set(p.table) <= set(p.runs)
    assert len(p.runs) == len(p.table) + len(p.sweep) - 2
    quick = plan(["toy-fast"], periods=(1e-2,), quick=True)
    assert len(quick.runs) == len(quick.table) + len(quick.sweep)  # other horizons: no overlap


def test_table_shows_the_call_and_the_timed_region(tracking):
    run = Run("tracking", "exact", 0.01, 0.2)
    rec = simulate_sampled(tracking, "exact", 0.01, duration_s=0.2)
    row = summarize(run, rec)
    assert row["runtime_median_us"] <= row["call_median_us"]
    md = reproduce.table_markdown(pd.DataFrame([row]))
    assert "solve() call; timed region" in md
    cost = md.splitlines()[2].split(" | ")[-2]
    call, timed = cost.split("; ")
    assert call == f"{row['call_median_us']:.0f}, {row['call_p99_us']:.0f}"
    assert timed == f"{row['runtime_median_us']:.0f}, {row['runtime_p99_us']:.0f}"


def test_reproduce_quick_writes_tables_and_figures(tmp_path):
    out = reproduce.reproduce(tmp_path, ["exact"], periods=(0.01,), quick=True)
    assert out.files[1].name == "table.md"
    assert all(f.exists() and f.stat().st_size > 0 for f in out.files)
    assert len(out.table) == 2 * 3 and len(out.sweep) == 2 * len(EPS_SWEEP)
    assert {f.name for f in out.files} >= {"fig1_transport_motion.png", "eps_sweep.png",
                                           "fig6_tracking_errors.png", "runs.csv"}
    assert np.all(out.sweep.position_error_m < 2e-3)
    robots = pd.read_csv(tmp_path / "robots.csv")  # the real-robot closed loop beside it
    assert set(robots.task) == {"pandas_tray", "ur5_trio", "baxter_box", "real_random"}
    assert set(robots.controller) == {"exact", "network (continuous)"}
    assert (robots.meets_stated == "yes").all()


def test_network_on_a_pose_task_tracks_position_and_orientation():
    """Eq. 14 with n = 6 modules: the hands follow their grasp frames; per-grasp feedback
    (d e_i / d theta_i = -J_i in the integrator's Jacobian) cuts the lag."""
    from bench.scenarios.registry import make_scenario

    sc = make_scenario("pandas_tray")
    plain = simulate_network(sc, duration_s=1.0)
    fed = simulate_network(sc, duration_s=1.0, feedback_gain=10.0)
    assert plain.orientation_error.shape == plain.t.shape and plain.lam[0].shape[1] == 6
    assert np.max(plain.orientation_error) < 2e-3 and np.max(np.abs(plain.position_error)) < 2e-3
    assert np.max(fed.orientation_error[fed.t > 0.5]) < 0.5 * np.max(
        plain.orientation_error[plain.t > 0.5])


def test_bad_jobs_are_refused():
    with pytest.raises(ValueError, match="jobs"):
        reproduce.run_all([Run("tracking")], jobs=0)


# --- worker processes die with the parent ------------------------------------------------------


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := _stat(int(entry))) is not None:
            children.setdefault(int(stat[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def _wait_for_children(proc: subprocess.Popen, count: int, timeout_s: float = 60) -> set[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        kids = {p for p in _descendants(proc.pid) if _alive(p)}
        if len(kids) >= count:
            return kids
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError(f"fewer than {count} worker processes after {timeout_s} s")


def _survivors(kids: set[int], wait_s: float = 5.0) -> set[int]:
    time.sleep(wait_s)
    left = {p for p in kids if _alive(p)}
    for pid in left:  # ours: leave nothing behind whatever the verdict
        os.kill(pid, signal.SIGKILL)
    return left


pytestmark_linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                      reason="PR_SET_PDEATHSIG and /proc are Linux's")

POOL_SCRIPT = """
import multiprocessing, os, sys, time
from pathlib import Path
from bench.measure.isolate import die_with_parent

def nap(started):
    Path(started, str(os.getpid())).touch()  # inside its task: no longer waiting on the pipe
    time.sleep(120)

if __name__ == "__main__":
    guarded = sys.argv[1] == "guarded"
    pool = multiprocessing.Pool(2, initializer=die_with_parent if guarded else None,
                                initargs=(os.getpid(),) if guarded else ())
    pool.map_async(nap, [sys.argv[2]] * 2, chunksize=1)
    time.sleep(120)
"""


def _wait_for_tasks(proc: subprocess.Popen, started: Path, count: int,
                    timeout_s: float = 60) -> set[int]:
    """The pids of `count` pool workers that have begun their task. A worker still waiting
    for one would end with its parent anyway (the task pipe reaches end of file), so killing
    the parent before would make the unguarded near miss pass for the wrong reason."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pids = {int(f.name) for f in started.iterdir()}
        if len(pids) >= count:
            return pids
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError(f"fewer than {count} pool workers in their task after {timeout_s} s")


@pytestmark_linux
@pytest.mark.parametrize("guarded", [True, False])
def test_pool_workers_die_with_their_parent(tmp_path, guarded):
    """With the initializer the workers die with a SIGKILLed parent; without it (the
    near miss) they stay, which shows the check can tell."""
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    started = tmp_path / "started"
    started.mkdir()
    proc = subprocess.Popen([sys.executable, str(script), "guarded" if guarded else "bare",
                             str(started)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    kids = _wait_for_tasks(proc, started, 2)
    proc.kill()
    proc.wait()
    left = _survivors(kids)
    assert (not left) if guarded else left


@pytestmark_linux
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_reproduce_leaves_no_worker_behind(tmp_path, sig):
    """`dualnet-bench reproduce --quick` killed (SIGKILL) or terminated (SIGTERM, handled as
    Ctrl-C) mid-run: 5 s later none of its processes remains."""
    cmd = [sys.executable, "-m", "bench.cli.main", "reproduce", "--quick", "--solvers", "exact",
           "--jobs", "2", "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    kids = _wait_for_children(proc, 2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 130), err
    assert not _survivors(kids)
