"""The thin controller API (`solvers.team_api`): the network's answers are the registered
solver's bit for bit, DAQP's are the exact ones, and bad input is one ValueError before any
solve, leaving the state as it was."""

from __future__ import annotations

import copy
import gc
import pickle
import weakref

import numpy as np
import pytest

import solvers
from solvers.problem import CoopQP
from solvers.team_api import NetworkTeam
from solvers.team_peers import DaqpTeam


def team_qp(t: float, ms=(6, 7, 6), n: int = 3, seed: int = 0, eta: float = 0.6) -> CoopQP:
    """A team whose Jacobians and task drift smoothly with t (a path), some bounds active."""
    rng = np.random.default_rng(seed)
    jacs = [rng.standard_normal((n, m)) * 0.5 + 0.05 * t * rng.standard_normal((n, m))
            for m in ms]
    v = np.array([0.3 * np.cos(t), 0.3 * np.sin(t), 0.1][:n] + [0.0] * max(0, n - 3))
    return CoopQP(jacs, v, [np.full(m, -eta) for m in ms], [np.full(m, eta) for m in ms])


def path(steps: int = 12, **kw) -> list[CoopQP]:
    return [team_qp(0.02 * s, **kw) for s in range(steps)]


def data(qp: CoopQP) -> tuple:
    return list(qp.jacobians), qp.targets, list(qp.lower), list(qp.upper)


@pytest.mark.parametrize("threads", [None, 1])
def test_network_team_is_the_registered_solver_bit_for_bit(threads):
    qps = path()
    net = solvers.make("dualnet", "mid", latency=False)
    thin = NetworkTeam(qps[0].ms, tol=1e-6, threads=threads)
    warm = None
    for qp in qps:
        warm = net.solve(qp, warm)
        x = thin.solve(*data(qp))
        assert np.array_equal(x, warm.x) and np.array_equal(thin.lam, warm.y)
        assert thin.status == warm.status and thin.iterations == warm.iterations
    res = thin.result()
    assert np.array_equal(res.x, warm.x) and np.array_equal(res.mu, warm.z_box)
    assert res.module_status == warm.extras["module_status"]
    assert np.array_equal(res.module_iterations, warm.extras["module_iterations"])
    thin.solve(*data(team_qp(3.0)))  # the kept result does not move with the team
    assert np.array_equal(res.x, warm.x)


def test_reset_and_stacked_input_and_buffers():
    qps = path(4, ms=(7, 7))
    cold = solvers.make("dualnet", "mid").solve(qps[3])
    thin = NetworkTeam((7, 7))
    for qp in qps[:3]:
        thin.solve(*data(qp))
    thin.reset()
    J = np.stack(qps[3].jacobians)
    lo, hi = np.stack(qps[3].lower), np.stack(qps[3].upper)
    assert np.array_equal(thin.solve(J, qps[3].v_d, lo, hi), cold.x)
    assert thin.iterations == cold.iterations
    thin.reset()
    thin.J[...], thin.lower[...], thin.upper[...], thin.v[...] = J, lo, hi, qps[3].targets
    assert np.array_equal(thin.solve(), cold.x)


def test_warm_start_saves_steps_along_the_path():
    qps = path(10)
    warm, cold = NetworkTeam(qps[0].ms), NetworkTeam(qps[0].ms)
    steps_warm = steps_cold = 0
    for s, qp in enumerate(qps):
        warm.solve(*data(qp))
        cold.reset()
        cold.solve(*data(qp))
        steps_warm += warm.iterations * (s > 0)
        steps_cold += cold.iterations * (s > 0)
    assert steps_warm < 0.5 * steps_cold


def test_infeasible_team_then_a_cold_start():
    qp = team_qp(0.0, eta=1e-3)  # v out of reach: the Farkas certificate
    thin = NetworkTeam(qp.ms)
    thin.solve(*data(qp))
    assert thin.status == "infeasible" and thin.periods == 0


def bad(kind: str, qp: CoopQP) -> tuple:
    J, v, lo, hi = data(qp)
    if kind == "shape":
        J[1] = J[1][:, :-1]
    elif kind == "count":
        lo = lo[:-1]
    elif kind == "one array":
        v = np.zeros((2, 3))
    elif kind == "nan J":
        J[2] = J[2].copy()
        J[2][1, 3] = np.nan
    elif kind == "inf v":
        v = np.array([0.0, np.inf, 0.0])
    elif kind == "nan bound":
        hi[0] = hi[0].copy()
        hi[0][0] = np.nan
    elif kind == "crossed":
        lo[1] = lo[1].copy()
        lo[1][2] = np.nextafter(hi[1][2], np.inf)  # one ulp above the upper bound
    return J, v, lo, hi


MESSAGES = {"shape": r"J\[1\] must have shape \(3, 7\)", "count": "has 2 entries but the team "
            "has k = 3", "one array": r"v must have shape", "nan J": "J_2 has NaN",
            "inf v": "v for arm 0 has NaN or inf", "nan bound": "bounds of arm 0 have NaN",
            "crossed": "lower > upper for arm 1"}


@pytest.mark.parametrize("team_class", [NetworkTeam, DaqpTeam])
@pytest.mark.parametrize("kind", list(MESSAGES))
def test_bad_input_is_one_sentence_and_changes_nothing(team_class, kind):
    qps = path(3)
    ref, probe = team_class(qps[0].ms), team_class(qps[0].ms)
    for qp in qps[:2]:
        ref.solve(*data(qp))
        probe.solve(*data(qp))
    with pytest.raises(ValueError, match=MESSAGES[kind]) as err:
        probe.solve(*bad(kind, qps[2]))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")
    if kind in ("shape", "count", "one array"):  # nothing copied: the buffers are as before
        assert np.array_equal(probe.J, ref.J) and np.array_equal(probe.lower, ref.lower)
    assert np.array_equal(probe.solve(*data(qps[2])), ref.solve(*data(qps[2])))


def test_equal_bounds_are_accepted():
    qp = team_qp(0.0)
    J, v, lo, hi = data(qp)
    lo[0] = lo[0].copy()
    lo[0][2] = hi[0][2]  # lower == upper: a fixed joint, not an error
    for team_class in (NetworkTeam, DaqpTeam):
        net = team_class(qp.ms)
        x = net.solve(J, v, lo, hi)
        assert net.status == "optimal" and x[2] == hi[0][2]


def test_daqp_team_matches_the_exact_answer_and_resumes_its_working_set():
    from solvers.exact import exact_solve

    qps = path(6, eta=0.45)  # bounds active: more DAQP iterations cold than warm
    thin = DaqpTeam(qps[0].ms, tol=1e-9)
    its = []
    for qp in qps:
        x = thin.solve(*data(qp))
        ref = exact_solve(qp)
        assert thin.status == "optimal"
        assert np.max(np.abs(x - ref.x)) < 1e-7
        assert np.max(np.abs(thin.lam - ref.y)) < 1e-6
        its.append(thin.iterations)
    assert max(its[1:]) < its[0]  # warm: the last working set, fewer iterations than cold
    fresh = DaqpTeam(qps[0].ms, tol=1e-9)
    fresh.solve(*data(qps[-1]))
    thin.reset()
    thin.solve(*data(qps[-1]))
    assert thin.iterations == fresh.iterations > its[-1]  # reset: a cold start


def test_bad_team_shape_is_an_error():
    with pytest.raises(ValueError, match="m_i >= n"):
        NetworkTeam((2, 6), n=3)


def test_any_layout_and_any_number_type_give_the_same_answer():
    """Per-arm float64 arrays of any layout take the compiled copy-in; lists and integer
    arrays the Python one: the same bits either way, along the same path."""
    qps = path(4)
    ref, other = NetworkTeam(qps[0].ms), NetworkTeam(qps[0].ms)
    for s, qp in enumerate(qps):
        J, v, lo, hi = data(qp)
        lo = [np.round(b) for b in lo]  # integral values: an integer copy is the same bound
        x = ref.solve(J, v, lo, hi).copy()
        if s == 0:  # Fortran order and a strided view
            J = [np.asfortranarray(J[0]), np.repeat(J[1], 2, axis=1)[:, ::2], J[2]]
        elif s == 1:  # integer bounds
            lo = [b.astype(np.int64) for b in lo]
        elif s == 2:  # plain Python lists of numbers
            J, v, hi = [a.tolist() for a in J], v.tolist(), [b.tolist() for b in hi]
        assert np.array_equal(other.solve(J, v, lo, hi), x), s
        assert other.iterations == ref.iterations


@pytest.mark.parametrize("team_class", [NetworkTeam, DaqpTeam])
def test_every_kind_of_call_after_the_compiled_one_is_the_same_solve(team_class):
    """From its second call on per-arm arrays a team takes its short path
    (`TeamBuffers._quick`, `NetworkTeam._quick_solve`): mixing that with the buffers (no
    arguments), stacked arrays and lists of numbers along a path gives the bits of one kind
    alone."""
    qps = path(6, ms=(7, 7))
    ref, mixed = team_class((7, 7)), team_class((7, 7))
    for s, qp in enumerate(qps):
        x = ref.solve(*data(qp)).copy()
        J, v, lo, hi = data(qp)
        if s == 2:
            mixed.copy_in(J, v, lo, hi)
            got = mixed.solve()
        elif s == 3:
            got = mixed.solve(np.stack(J), v, np.stack(lo), np.stack(hi))
        elif s == 4:
            got = mixed.solve([a.tolist() for a in J], v, lo, hi)
        else:
            got = mixed.solve(J, v, lo, hi)
        assert np.array_equal(got, x), s
        assert mixed.iterations == ref.iterations, s


def test_a_team_beyond_the_compiled_sizes_copies_in_python():
    """Beyond `MAX_ARMS` arms per-arm arrays take the Python copy-in (numba would compile one
    call per team size, for minutes at k = 128, and refuses k >= 1000): nothing compiled, the
    bits of data written into the arm views by hand, and every bad part still named."""
    from solvers import _dispatch
    from solvers import _team_calls as calls

    k, rng = _dispatch.MAX_ARMS + 1, np.random.default_rng(3)
    v = np.array([0.05, -0.02, 0.01])
    for ms in ((4,) * k, tuple(4 + i % 2 for i in range(k))):  # equal arms, and not
        J = [rng.standard_normal((3, m)) * 0.5 for m in ms]
        lo, hi = [np.full(m, -1.0) for m in ms], [np.full(m, 1.0) for m in ms]
        before = len(calls.solve_given.overloads)
        net, ref = NetworkTeam(ms, tol=1e-9), NetworkTeam(ms, tol=1e-9)
        x = net.solve(J, v, lo, hi).copy()
        for i in range(k):
            ref.arm_J[i][...], ref.arm_lower[i][...], ref.arm_upper[i][...] = J[i], lo[i], hi[i]
        ref.v[...] = v
        assert ref.step() == 0 and np.array_equal(ref.x, x) and net.status == "optimal"
        assert len(calls.solve_given.overloads) == before
        wrong = list(J)
        wrong[40] = wrong[40][:, :-1]
        with pytest.raises(ValueError, match=r"J\[40\] must have shape"):
            net.solve(wrong, v, lo, hi)
        with pytest.raises(ValueError, match=r"J\[0\] must have shape"):
            net.solve([a[:, :-1] for a in J], v, lo, hi)  # every part one column short
        wrong = [a.copy() for a in J]
        wrong[50][1, 2] = np.nan
        with pytest.raises(ValueError, match="J_50 has NaN"):
            net.solve(wrong, v, lo, hi)


class Spy:
    """A daqp.Model's stand-in that records which parts each update hands over."""

    def __init__(self, model) -> None:
        self.model, self.updates = model, []

    def __getattr__(self, name):
        return getattr(self.model, name)

    def update(self, **parts):
        self.updates.append({key for key, value in parts.items() if value is not None})
        return self.model.update(**parts)


def test_daqp_team_hands_over_only_what_changed():
    from solvers.exact import exact_solve

    qps = path(3, eta=0.45)
    thin = DaqpTeam(qps[0].ms, tol=1e-9)
    thin.model = spy = Spy(thin.model)
    J, v, lo, hi = data(qps[0])
    thin.solve(J, v, lo, hi)  # the set-up
    wider = [b + 0.05 for b in hi]
    for case in (qps[0], CoopQP(J, v, lo, wider), qps[1]):
        x = thin.solve(*data(case))
        assert thin.status == "optimal" and np.max(np.abs(x - exact_solve(case).x)) < 1e-7
    # the same data again: no update; wider bounds: the bounds alone; a new J: A and bounds
    assert spy.updates == [{"bupper", "blower"}, {"A", "bupper", "blower"}]


def test_writing_into_the_arm_views_is_the_same_solve():
    qps = path(2)
    given, views = NetworkTeam(qps[0].ms), NetworkTeam(qps[0].ms)
    for qp in qps:
        x = given.solve(*data(qp)).copy()
        for i, (J, lo, hi) in enumerate(zip(qp.jacobians, qp.lower, qp.upper, strict=True)):
            np.copyto(views.arm_J[i], J)
            np.copyto(views.arm_lower[i], lo)
            np.copyto(views.arm_upper[i], hi)
        views.v[...] = qp.targets
        assert np.array_equal(views.solve(), x) and views.iterations == given.iterations


def test_input_of_no_accepted_kind_compiles_nothing():
    """The compiled call is closed to what it was not made for: lists of numbers, integer
    arrays and wrong shapes go the Python way without a new compilation."""
    from solvers import _team_calls as calls

    qp = team_qp(0.0)
    net = NetworkTeam(qp.ms)
    net.solve(*data(qp))
    before = len(calls.solve_given.overloads)
    J, v, lo, hi = data(qp)
    net.solve([a.tolist() for a in J], v, lo, hi)
    net.solve(J, v, [b.astype(np.int64) for b in lo], hi)
    with pytest.raises(ValueError, match="has 2 entries"):
        net.solve(J[:2], v, lo, hi)
    assert len(calls.solve_given.overloads) == before


def test_least_norm_cold_start_through_the_thin_api():
    rng = np.random.default_rng(5)
    J = [rng.standard_normal((3, 7)) * 0.5 for _ in range(2)]
    lo, hi, v = [np.full(7, -10.0)] * 2, [np.full(7, 10.0)] * 2, np.array([0.1, -0.2, 0.05])
    zero, least = NetworkTeam((7, 7), tol=1e-9), NetworkTeam((7, 7), tol=1e-9,
                                                              cold_start="least-norm")
    x0 = zero.solve(J, v, lo, hi).copy()
    assert zero.iterations > 0
    for _ in range(2):  # the first solve, then again cold after reset()
        np.testing.assert_allclose(least.solve(J, v, lo, hi), x0, atol=1e-8)
        assert least.iterations == 0 and least.status == "optimal"
        least.reset()
    with pytest.raises(ValueError, match="NetworkTeam cold_start must be one of"):
        NetworkTeam((7, 7), cold_start="lstsq")


def _span(a: np.ndarray) -> tuple[int, int]:
    """The byte range [start, end) of a contiguous array's data."""
    start = a.__array_interface__["data"][0]
    return start, start + a.nbytes


@pytest.mark.parametrize("team_class", ["network", "daqp", "osqp", "proxsuite", "clarabel"])
def test_a_teams_buffers_are_disjoint_parts_of_one_array(team_class):
    """Every array a team's compiled call reads or writes (its input buffers, the network's
    answer block and scratch, a peer library's data) is a part of one float64 array, and no
    two overlap: the call unboxes that array and W alone (input buffers placed one entry
    early, over the network's scratch, fail here)."""
    from solvers import _team_kernels as team
    from solvers.team_peers import ClarabelTeam, OsqpTeam, ProxqpTeam

    make = {"network": NetworkTeam, "daqp": DaqpTeam, "osqp": OsqpTeam,
            "proxsuite": ProxqpTeam, "clarabel": ClarabelTeam}[team_class]
    t = make((6, 7, 6))
    parts = [t.J, t.v, t.lower, t.upper]
    if team_class == "network":
        whole = t.B
        parts.append(t.B[:team.layout(t.k, t.n, sum(t.ms), max(t.ms))[-1]])
    else:
        whole = t.store
        parts += [t.A, t.bu, t.bl] if hasattr(t, "A") else [t.Ax, t.rhs]
    assert all(p.base is whole or p.base is whole.base for p in parts)
    lo, hi = _span(whole)
    spans = sorted(_span(p) for p in parts)
    assert spans[0][0] == lo and spans[-1][1] == hi  # the parts fill it from end to end
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))  # no gap, no overlap
    assert t._rest[0] is whole and sum(isinstance(a, np.ndarray) for a in t._rest) == 2
    if team_class == "network":  # W right after B in the same memory, B's header naming
        B, W = t.B, t.W            # its length and k: B's address alone locates both
        assert W.ctypes.data == B.ctypes.data + B.nbytes and B.base is W.base
        assert (B[team.SIZE], B[team.ARMS]) == (B.size, t.k) and t.address == B.ctypes.data


@pytest.mark.parametrize("threads", [None, 2])
def test_step_is_the_solve_on_the_buffers(threads):
    """`step()` along a path: the whole call's answers bit for bit in `x`, its status code;
    bad data in the buffers the same sentence with the history kept, then solved again."""
    qps = path(4)
    given = NetworkTeam(qps[0].ms, threads=threads)
    stepped = NetworkTeam(qps[0].ms, threads=threads)
    for qp in qps[:3]:
        x = given.solve(*data(qp)).copy()
        stepped.copy_in(*data(qp))
        assert stepped.step() == 0 and stepped.status == "optimal"
        assert np.array_equal(stepped.x, x) and stepped.iterations == given.iterations
    periods = stepped.periods
    stepped.J[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"^J_2 has NaN or inf entries; the team was not "
                                         r"solved\.$"):
        stepped.step()
    stepped.lower[1, 0] = stepped.upper[1, 0] + 1.0
    stepped.J[2, 1, 0] = 0.0
    with pytest.raises(ValueError, match=r"^lower > upper for arm 1; the team was not "):
        stepped.step()
    assert stepped.periods == periods
    stepped.copy_in(*data(qps[3]))
    assert stepped.step() == 0 and stepped.solve() is stepped.x


def test_a_copied_team_solves_on_its_own_memory():
    """A pickled or deep-copied team (fresh, or after a step) solves on its own workspace, with
    the original's options and history, and leaves the original's memory alone."""
    qps = path(2)
    fresh = NetworkTeam(qps[0].ms, tol=1e-9, cold_start="least-norm")
    used = NetworkTeam(qps[0].ms, tol=1e-9, cold_start="least-norm")
    used.copy_in(*data(qps[0]))
    used.step()
    quick = NetworkTeam(qps[0].ms, tol=1e-9, cold_start="least-norm")
    for _ in range(2):  # its short path in place (`NetworkTeam._quick_solve`)
        quick.solve(*data(qps[0]))
    for original in (fresh, used, quick):
        before = original.B.copy()
        twins = [pickle.loads(pickle.dumps(original)), copy.deepcopy(original)]
        for twin in twins:
            assert twin.address != original.address and not np.shares_memory(twin.B, before)
            if twin is twins[0]:  # the call on its buffers, and the whole call
                twin.copy_in(*data(qps[1]))
                assert twin.step() == 0
            else:
                assert twin.solve(*data(qps[1])) is twin.x
            assert twin.x.any()
            np.testing.assert_array_equal(original.B, before)
        original.solve(*data(qps[1]))
        for twin in twins:  # the same answer from the same history
            np.testing.assert_array_equal(twin.x, original.x)
            np.testing.assert_array_equal(twin.lam, original.lam)
            assert (twin.iterations, twin.periods) == (original.iterations, original.periods)


def test_the_step_call_keeps_the_memory_it_works_on():
    """A serial team's `step` is a compiled call on the addresses of its workspace: the call
    keeps that memory alive after the team itself is gone, and keeps solving on it."""
    qps = path(2)
    team = NetworkTeam(qps[0].ms)
    team.copy_in(*data(qps[0]))
    team.step()
    step, B, x = team.step, weakref.ref(team.B), team.x.copy()
    team.copy_in(*data(qps[1]))
    del team
    gc.collect()
    assert B() is not None and step() == 0
    other = NetworkTeam(qps[0].ms)
    for qp in qps:
        other.solve(*data(qp))
    assert not np.array_equal(other.x, x)  # the second period's answer, in the kept memory
    y, x_at = other.at[:2]
    np.testing.assert_array_equal(B()[y:x_at], other.lam)


TEAMS = {"network": NetworkTeam, "network threaded": lambda ms: NetworkTeam(ms, threads=1),
         "daqp": DaqpTeam}


@pytest.mark.parametrize("make", TEAMS.values(), ids=TEAMS.keys())
def test_a_dropped_team_is_freed_with_the_collector_off(make):
    """A team on its short paths (`load`'s and `solve`'s closures, the compiled `step` and
    start writer) holds no reference back to itself: dropped in a loop that runs with the
    garbage collector off, as real-time loops often do, it is freed at once."""
    qps = path(3)
    team = make(qps[0].ms)
    for qp in qps:
        team.solve(*data(qp))
    team.solve()
    assert team.quick  # `load` is the closure
    if isinstance(team, NetworkTeam):
        team.step()
        team.start_from(None, None, True)
    gone = weakref.ref(team)
    gc.collect()
    gc.disable()
    try:
        del team
        assert gone() is None
    finally:
        gc.enable()


def test_a_dropped_solver_of_the_network_is_freed_with_the_collector_off():
    """The registered network keeps its last Result for the next period's start; that
    Result's lazy extras hold no solver, so no cycle keeps a dropped solver (and its teams'
    workspaces) alive while the collector is off. The extras still fill after the solver is
    gone."""
    qps = path(3)
    for name in ("dualnet", "dualnet-parallel", "dualnet-numpy"):
        solver, res = solvers.make(name, "mid"), None
        for qp in qps:
            res = solver.solve(qp, res)
        gone = weakref.ref(solver)
        gc.collect()
        gc.disable()
        try:
            del solver
            assert gone() is None, name
        finally:
            gc.enable()
        assert res.extras["module_status"] == ["optimal"] * 3 and res.extras["time_s"] > 0
