"""The real-time measurement: tail statistics, the early-stop rule, the tick loop, the
resumable cell CSV, the allocation audit, the conditions, the verdict and the commands."""

from __future__ import annotations

import csv
import json
import os

import numba
import numpy as np
import pandas as pd
import pytest

from bench.analysis.realtime import closest, tails_table, verdict_cells
from bench.analysis.verdict import verdict_table
from bench.cli.main import main
from bench.measure.conditions import conditions, conditions_line, contention
from bench.realtime import alloc, loop, stats
from bench.realtime import run as rt_run
from bench.realtime.cells import Cell, check_budget_frac, check_period, plan
from bench.realtime.loop import run_ticks, summarize
from bench.realtime.teams import Plant, TeamSpec, parse_team
from bench.world.models import robots_dir

TRANSPORT = TeamSpec("transport")


# --- statistics ------------------------------------------------------------------------------
def test_wilson_matches_the_textbook_interval():
    lo, hi = stats.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = stats.wilson(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)


def test_early_stop_needs_the_lower_bound_above_one_percent():
    n = stats.STOP_AFTER
    # the smallest miss count whose Wilson lower bound passes 1%, and one fewer
    first = next(m for m in range(n) if stats.wilson(m, n)[0] > stats.STOP_RATE)
    assert stats.should_stop(first, n) and not stats.should_stop(first - 1, n)
    assert not stats.should_stop(n - 1, n - 1)  # too few ticks seen, however many misses


def test_longest_run_of_misses():
    assert stats.longest_run(np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)) == 3
    assert stats.longest_run(np.array([1, 1, 0, 1], bool)) == 2
    assert stats.longest_run(np.zeros(5, bool)) == 0


def test_quantiles_hold_their_estimates_and_see_a_tail():
    rng = np.random.default_rng(1)
    x = rng.exponential(1e-5, 20_000)
    x[::1000] = 1e-2  # 0.1% of ticks are spikes: the p99.9 sits at their edge, the p99 not
    q = stats.quantiles(x)
    assert q["block_len"] == stats.block_length(x.size) == 141
    for name in stats.NAMES:
        assert q[f"{name}_lo"] <= q[name] <= q[f"{name}_hi"]
    assert q["max"] == 1e-2 and q["p99"] < 1e-3 < q["p999_hi"]


def test_histogram_names_the_common_values_and_the_range():
    assert stats.histogram(np.array([3, 3, 3, 4, 17])) == "3:3 4:1 17:1 [3, 17]"


# --- cells and bad input -------------------------------------------------------------------
@pytest.mark.parametrize("period", [0.99e-4, 1.001, 0.0, float("nan")])
def test_a_period_outside_the_range_is_refused(period):
    with pytest.raises(ValueError, match="0.1 to 1000 ms"):
        check_period(period)


def test_the_range_ends_are_accepted():
    assert check_period(1e-4) == 1e-4 and check_period(1.0) == 1.0
    assert check_budget_frac(1.0) == 1.0


@pytest.mark.parametrize("frac", [0.0, 1.0001, -0.5])
def test_a_budget_fraction_outside_0_1_is_refused(frac):
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        check_budget_frac(frac)


def test_a_fixed_cell_needs_its_iterations():
    with pytest.raises(ValueError, match="iterations"):
        Cell(TRANSPORT, "dualnet", 1e-3, mode="fixed")
    assert Cell(TRANSPORT, "dualnet", 1e-3, mode="fixed", iterations=5).options() == \
        {"max_iter": 5, "tol": 1e-300}


def test_the_plan_holds_fixed_and_capped_cells_at_the_first_period():
    cells = plan([TRANSPORT], ["dualnet", "daqp"], [1e-3, 2e-3])
    assert {c.label for c in cells if c.mode != "tol"} >= {"dualnet x1", "dualnet x100",
                                                           "daqp (capped)"}
    assert {c.period_s for c in cells if c.mode != "tol"} == {1e-3}
    assert len({c.key for c in cells}) == len(cells)


def test_parse_team():
    assert parse_team("random-k64") == TeamSpec("random", 64)
    assert parse_team("transport").label == "transport"
    with pytest.raises(ValueError):
        parse_team("random-kx")


def _ur5() -> str:
    return str(robots_dir() / "ur_description/urdf/ur5_robot.urdf")


MISTAKES = [
    (["realtime", "--period-ms", "0.05"], "0.1 to 1000 ms"),
    (["realtime", "--period-ms", "2000"], "0.1 to 1000 ms"),
    (["realtime", "--budget-frac", "0"], "(0, 1]"),
    (["realtime", "--budget-frac", "1.5"], "(0, 1]"),
    (["realtime", "--ticks", "0"], "at least 1"),
    (["realtime", "--teams", "nowhere"], "unknown scenario"),
    (["recommend", "--robot", "r2d2"], "unknown robot"),
    (["recommend", "--robot", "panda", "--hz", "20000"], "0.1 to 1000 ms"),
    (["recommend", "--robot", "panda", "--ticks", "0"], "at least 1"),
    (["recommend", "--urdf", "{ur5}", "--frame", "no_such_link"], "no_such_link"),
]


@pytest.mark.parametrize("argv,words", MISTAKES)
def test_a_mistake_is_one_line_before_any_work(argv, words, capsys, tmp_path):
    argv = [a.replace("{ur5}", _ur5()) for a in argv]
    if argv[0] == "realtime":
        argv += ["--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"dualnet-bench {argv[0]}: error:")
    assert words in err and not (tmp_path / "out").exists()


# --- the tick loop ------------------------------------------------------------------------------
def test_the_closed_loop_tracks_and_counts_every_tick():
    cell = Cell(TRANSPORT, "daqp", 1e-3)
    t = run_ticks(cell, 60, warmup=5, stop_early=False)
    assert t.n == 60 and t.call_s.shape == (60,) and np.all(t.call_s >= t.runtime_s)
    assert t.accurate.all() and np.max(t.position_error) < 1e-5
    row = summarize(cell, t)
    assert row["k"] == 2 and row["n_task"] == 3 and row["n"] == 60
    assert row["miss_lo"] <= row["miss_rate"] <= row["miss_hi"]


def test_an_inaccurate_tick_is_not_met():
    """One step of eq. 14 per tick cannot meet the preset: its ticks count as inaccurate."""
    cell = Cell(TRANSPORT, "dualnet", 1e-3, mode="fixed", iterations=1)
    t = run_ticks(cell, 40, warmup=5, stop_early=False)
    assert not t.accurate.all()
    assert summarize(cell, t)["meet_rate"] < 1.0


def test_the_pre_run_cuts_a_cell_that_cannot_meet_the_deadline():
    cell = Cell(TRANSPORT, "daqp", 1e-4, budget_frac=1e-3)  # a 0.1 us budget: no solver fits
    t = run_ticks(cell, 50, warmup=2, stop_early=False, fewer=(10, 20))
    assert not t.can_meet and t.n == 20
    roomy = Cell(TRANSPORT, "daqp", 1.0)  # a 0.5 s budget: every call fits
    t = run_ticks(roomy, 30, warmup=2, stop_early=False, fewer=(10, 20))
    assert t.can_meet and t.n == 30


class _Spy(loop.TickRun):
    """A TickRun that records its turns in `log` (its index, ticks run before the turn)."""

    def __init__(self, log: list, index: int, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.log, self.index = log, index

    def advance(self, count: int, settle: int = 0) -> bool:
        self.log.append((self.index, self.i, settle))
        return super().advance(count, settle)


def _spies(cells, ticks: int, log: list) -> list:
    return [_Spy(log, i, c, ticks, warmup=5, stop_early=False) for i, c in enumerate(cells)]


def test_the_cells_of_a_group_take_turns_and_keep_every_tick():
    """Turns of 10 ticks in a shuffled order: every cell runs before any cell ends, each keeps
    all its ticks (the settling ones are run on top, not kept), and ends with its own loop's
    statistics. Near misses: cells run one after another, settling ticks that were kept."""
    cells = [Cell(TRANSPORT, "daqp", 1e-3), Cell(TRANSPORT, "dualnet", 1e-3)]
    log: list = []
    runs = _spies(cells, 40, log)
    ended = list(loop.interleave(runs, turn=10, settle=3))
    assert sorted(i for i, _ in ended) == [0, 1]
    seq = [i for i, _, _ in log]
    first = {i: seq.index(i) for i in (0, 1)}
    last = {i: len(seq) - 1 - seq[::-1].index(i) for i in (0, 1)}
    assert first[1] < last[0] and first[0] < last[1]  # both began before either ended
    assert sum(a != b for a, b in zip(seq, seq[1:], strict=False)) >= 3  # turns
    assert log[0][2] == 0 and all(cur[2] == (3 if cur[0] != prev[0] else 0)
                                  for prev, cur in zip(log, log[1:], strict=False))
    for run in runs:
        t = run.ticks()
        assert t.n == 40 and t.accurate.all() and np.all(t.call_s > 0)
        # settling ticks after the 5 warm-up ones ran on top of the kept ones
        settled = sum(max(0, at + s - max(at, 5)) for i, at, s in log if i == run.index)
        assert run.i == 5 + 40 + settled and settled > 0


def test_a_cell_that_raises_mid_turn_is_named_and_the_others_end():
    cells = [Cell(TRANSPORT, "daqp", 1e-3), Cell(TRANSPORT, "daqp", 1e-3, budget_frac=0.4)]
    runs = _spies(cells, 30, [])
    real = runs[0]._tick

    def breaks(keep: bool) -> None:
        if runs[0].kept == 12:
            raise RuntimeError("the solver fell over")
        real(keep)

    runs[0]._tick = breaks
    ended = dict(loop.interleave(runs, turn=10, settle=0))
    assert isinstance(ended[0], RuntimeError) and ended[1].ticks().n == 30


def test_groups_are_a_team_and_period_and_threaded_cells_alone():
    other = TeamSpec("tracking")
    cells = [Cell(TRANSPORT, "daqp", 1e-3), Cell(TRANSPORT, "dualnet", 2e-3),
             Cell(TRANSPORT, "dualnet-parallel", 1e-3), Cell(other, "daqp", 1e-3),
             Cell(TRANSPORT, "dualnet", 1e-3, mode="fixed", iterations=2)]
    assert rt_run.groups(cells) == [[cells[0], cells[4]], [cells[1]], [cells[2]], [cells[3]]]


def test_the_trusted_qp_is_the_checked_one():
    from solvers.problem import CoopQP

    for spec in (TRANSPORT, TeamSpec("baxter_box")):
        plant = Plant(spec.build())
        qp, _, _ = plant.tick(0.3)
        ref = CoopQP(qp.jacobians, qp.v_d, qp.lower, qp.upper)
        x = np.linspace(-0.1, 0.1, qp.size)
        slow = max(float(np.max(np.abs(J @ x[s] - v)))
                   for J, s, v in zip(ref.jacobians, ref.slices, ref.targets, strict=True))
        assert plant.residual(qp, x) == pytest.approx(slow, abs=1e-15)
        assert np.array_equal(ref.lb, qp.lb) and np.array_equal(ref.team.J, qp.team.J)
        assert not qp.jacobians[0].flags.writeable


def test_the_plant_holds_speeds_for_one_period():
    plant = Plant(TRANSPORT.build())
    qp, pos, rot = plant.tick(0.0)
    x = np.full(qp.size, 0.01)
    q0 = [q.copy() for q in plant.q]
    assert plant.apply(qp, x, 1e-3) == 0.0
    assert np.allclose(plant.q[0], q0[0] + 1e-5) and np.isnan(rot) and pos < 1e-8
    big = np.full(qp.size, 100.0)
    assert plant.apply(qp, big, 1e-3) == pytest.approx(100.0 - float(np.min(qp.ub)))


# --- the run: CSV, resume, meta ----------------------------------------------------------------
def test_a_run_resumes_cell_by_cell(tmp_path, monkeypatch):
    monkeypatch.setattr(rt_run, "PRERUN", 10)
    monkeypatch.setattr(rt_run, "AUDIT_QPS", 5)
    first = [Cell(TRANSPORT, "daqp", 1e-3)]
    path = rt_run.run(tmp_path, first, 30, 10)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 1 and tuple(rows[0]) == rt_run.COLUMNS
    seen = []
    both = first + [Cell(TRANSPORT, "daqp", 2e-3)]
    rt_run.run(tmp_path, both, 30, 10, resume=True, progress=seen.append)
    assert [r["period_s"] for r in seen] == ["0.002"]  # only the missing cell ran
    assert len(list(csv.DictReader(path.open()))) == 2
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["status"] == "finished" and meta["config"]["resumed_with"] == 1
    assert {"cpu", "cores", "load_before", "load_after", "threads", "gc"} <= \
        set(meta["conditions"])


def test_groups_run_on_dask_workers_give_every_row(tmp_path, monkeypatch):
    """--workers 2: each group is one job on a local Dask cluster, all its cells' rows come
    back."""
    monkeypatch.setattr(rt_run, "PRERUN", 10)
    monkeypatch.setattr(rt_run, "AUDIT_QPS", 5)
    cells = [Cell(TRANSPORT, "daqp", 1e-3), Cell(TRANSPORT, "dualnet", 1e-3),
             Cell(TRANSPORT, "daqp", 2e-3)]
    path = rt_run.run(tmp_path, cells, 20, 10, workers=2)
    got = {(r["solver"], r["period_s"]) for r in csv.DictReader(path.open())}
    assert got == {("daqp", "0.001"), ("dualnet", "0.001"), ("daqp", "0.002")}


def test_a_failing_cell_is_named_and_left_for_a_resume(tmp_path, monkeypatch):
    """A group that raises (a worker that fell over) and a cell of a group that cannot start
    are each named in meta.json and have no row; the group's other cells are measured."""
    real = rt_run.group_rows

    def flaky(cells, *args, **kw):
        if cells[0].period_s == 2e-3:
            raise RuntimeError("a worker fell over")
        return real(cells, *args, **kw)

    monkeypatch.setattr(rt_run, "PRERUN", 10)
    monkeypatch.setattr(rt_run, "AUDIT_QPS", 5)
    monkeypatch.setattr(rt_run, "group_rows", flaky)
    cells = [Cell(TRANSPORT, "daqp", 1e-3), Cell(TRANSPORT, "no-such-solver", 1e-3),
             Cell(TRANSPORT, "daqp", 2e-3)]
    path = rt_run.run(tmp_path, cells, 20, 10)
    assert [(r["solver"], r["period_s"]) for r in csv.DictReader(path.open())] == \
        [("daqp", "0.001")]
    failed = json.loads((tmp_path / "meta.json").read_text())["failed_cells"]
    assert len(failed) == 2 and failed[0].startswith("transport/no-such-solver/0.001")
    assert "a worker fell over" in failed[1]


# --- allocations ----------------------------------------------------------------------------
@numba.njit
def _allocating(J, lo, hi, V, B, W):
    scratch = np.empty(3)
    scratch[0] = 0.0
    B[0] += scratch[0]
    return 0


def test_the_audit_sees_a_kernel_that_allocates():
    qp, _, _ = Plant(TRANSPORT.build()).tick(0.0)
    assert alloc.compiled_allocations(qp, kernel=_allocating)["nrt_allocations_per_call"] == 1


def test_the_pose_path_allocates_no_more_than_today():
    """n = 3 teams allocate nothing (below); an n = 6 module still takes six scratch arrays per
    call on numba's heap (the Gram matrix and eigvalsh for its step, the Euler field): a test
    that fails as soon as it takes more (2 arms here)."""
    qp, _, _ = Plant(TeamSpec("pandas_tray").build()).tick(0.0)
    assert qp.n == 6 and alloc.compiled_allocations(qp)["nrt_allocations_per_call"] <= 12


def test_the_network_compiled_path_allocates_nothing():
    for spec in (TRANSPORT, TeamSpec("tracking")):  # n = 3: the step's spectrum in registers
        qp, _, _ = Plant(spec.build()).tick(0.0)
        assert alloc.compiled_allocations(qp)["nrt_allocations_per_call"] == 0


def test_per_call_audit_counts_python_allocations():
    plant = Plant(TRANSPORT.build())
    qps = [plant.tick(i * 1e-3)[0] for i in range(5)]

    class Hoarder:
        kept: list = []

        def step(self, qp):
            self.kept.append(bytearray(10_000))

    audit = alloc.per_call(Hoarder(), qps)
    assert audit["alloc_peak_b"] >= 10_000 and audit["alloc_retained_b"] >= 10_000


# --- conditions -------------------------------------------------------------------------------
def test_contention_is_one_line_only_when_busy():
    assert contention(share=0.95, load=(0.1, 0, 0)) is None
    line = contention(share=0.85, load=(0.1, 0, 0))
    assert line and "\n" not in line and "measured under contention" in line
    assert contention(share=0.95, load=(50.0, 0, 0))
    # right after a run its own busy process is still in the load average: `own` leaves it
    # out, and only it (the busy line is half a core's load per core)
    at_line = 1.0 + 0.5 * (os.cpu_count() or 1)
    assert contention(share=0.95, load=(at_line, 0, 0), own=1.0) is None
    assert contention(share=0.95, load=(at_line + 0.01, 0, 0), own=1.0)
    assert contention(share=0.95, load=(at_line, 0, 0))


def test_conditions_line_names_threads_and_load():
    c = conditions()
    c["load_after"] = c["load_before"]
    line = conditions_line(c)
    assert "OMP_WAIT_POLICY" in line and "cores" in line and "GC" in line


# --- the verdict from the cells -----------------------------------------------------------------
def _cells_frame() -> pd.DataFrame:
    base = dict(mode="tol", family="paper 5.1", k=2, period_s=1e-3, n=10_000,
                call_p50=5e-6, call_p999=2e-5, call_p999_lo=1e-5, call_p999_hi=3e-5,
                accurate_share=1.0)
    return pd.DataFrame([{**base, "solver": "dualnet", "meet_rate": 1.0},
                         {**base, "solver": "daqp", "meet_rate": 1.0, "call_p999": 1e-5}])


def test_the_verdict_follows_the_cells():
    df = _cells_frame()
    assert list(verdict_table(verdict_cells(df))["solver"]) == ["daqp", "dualnet"]
    df.loc[df["solver"] == "daqp", "meet_rate"] = 0.998  # misses 0.2% of its deadlines
    assert list(verdict_table(verdict_cells(df))["solver"]) == ["dualnet"]
    df.loc[df["solver"] == "dualnet", "accurate_share"] = 0.998
    table = verdict_table(verdict_cells(df))
    assert table.empty
    assert list(closest(verdict_cells(df), table)["closest"]) == ["daqp"]  # 0.998 beats 0.0


# --- the command ------------------------------------------------------------------------------
def test_realtime_quick_writes_its_structure(tmp_path, capsys):
    assert main(["realtime", "--quick", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader((tmp_path / "cells.csv").open()))
    assert {r["label"] for r in rows} == {"dualnet", "daqp", "dualnet x1", "dualnet x10",
                                          "daqp (capped)"}
    assert all(int(r["n"]) >= 1 and r["call_p999_lo"] for r in rows)
    report = (tmp_path / "report.md").read_text()
    assert report.startswith("# Real-time verdict") and "Conditions:" in report
    assert report.index("Recommendation") < report.index("## Tails")
    assert (tmp_path / "cdf_transport.png").is_file()
    assert (tmp_path / "report.html").is_file()
    df = pd.read_csv(tmp_path / "cells.csv")  # the tails in one order, however cells ended
    table = tails_table(df)
    assert table.equals(tails_table(df.iloc[::-1].reset_index(drop=True)))
    assert list(table["solver"]) == sorted(table["solver"]) and len(table) == 2
