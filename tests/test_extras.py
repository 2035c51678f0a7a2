"""`LazyExtras` (Result.extras made on first use) acts as the dict of its entries, and the team
kernels' header entry X_SUM that the network's short path checks x by."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from solvers import _team_kernels as team
from solvers.dualnet import DualNet, DualNetParallel
from solvers.dualnet_accel import DualNetAccel
from solvers.extras import LazyExtras
from tests.test_dualnet import random_qp

ENTRIES = {"a": 1, "b": [2, 3]}
OPERATIONS = {
    "unpack": lambda d: {**d}, "dict": dict, "len": len, "bool": bool, "list": list,
    "items": lambda d: list(d.items()), "keys": lambda d: list(d.keys()),
    "values": lambda d: list(d.values()), "get": lambda d: d.get("a"),
    "getitem": lambda d: d["b"], "in": lambda d: "a" in d, "repr": repr,
    "eq": lambda d: d == dict(ENTRIES), "req": lambda d: dict(ENTRIES) == d,
    "ne": lambda d: d != {"a": 1}, "or": lambda d: d | {"c": 4}, "ror": lambda d: {"c": 4} | d,
    "pickle": lambda d: pickle.loads(pickle.dumps(d)), "copy": copy.copy,
    "deepcopy": copy.deepcopy, "method copy": lambda d: d.copy(),
    "update into": lambda d: (g := {"z": 0}, g.update(d), g)[2],
    "setdefault": lambda d: (d.setdefault("reason", "r"), dict(d)),
    "pop": lambda d: (d.pop("a"), dict(d)),
}


def lazy(calls: list | None = None) -> LazyExtras:
    def make(a: int, b: list) -> dict:
        if calls is not None:
            calls.append(1)
        return {"a": a, "b": b}
    return LazyExtras(make, 1, [2, 3])


@pytest.mark.parametrize("name", OPERATIONS)
def test_lazy_extras_answer_every_dict_operation_as_their_dict(name):
    op = OPERATIONS[name]
    assert op(lazy()) == op(dict(ENTRIES))


def test_lazy_extras_are_made_once_and_only_when_used():
    calls: list = []
    d = lazy(calls)
    assert isinstance(d, dict) and calls == []
    assert d["a"] == 1 and d.get("b") == [2, 3] and len(d) == 2
    assert calls == [1]
    assert type(pickle.loads(pickle.dumps(d))) is dict  # a plain dict once it leaves


def test_two_unmade_lazy_extras_compare_by_their_entries():
    """dict's own compare reads both dicts' storage: the other side must be made too."""
    assert lazy() == lazy()
    other = LazyExtras(lambda: {"a": 2})
    assert lazy() != other and not lazy() == LazyExtras(lambda: {"a": 2})


@pytest.mark.parametrize("cls", [DualNet, DualNetParallel, DualNetAccel])
def test_the_header_sums_x_in_order(cls):
    """B[X_SUM] is the sum of x's entries in order (Python's float sum): the short path's
    finiteness test of x reads it instead of summing x itself."""
    net, qp = cls("mid"), random_qp(5, k=3)
    res = net.solve(qp)
    space = next(iter((getattr(net, "_teams", None) or net._spaces).values()))
    B = space.B
    x0, z0 = space.at[1:3] if hasattr(space, "at") else (space.x.start, space.x.stop)
    assert B[team.X_SUM] == sum(B[x0:z0].tolist()) and np.isfinite(B[team.X_SUM])
    assert B[team.X_SUM] != sum(B[x0:z0 - 1].tolist())  # one entry short: another sum
    assert res.found and np.array_equal(res.x, B[x0:z0])


def test_the_short_path_hands_its_extras_unmade():
    net, qp = DualNet("mid"), random_qp(2, k=2)
    first = net.solve(qp)
    second = net.solve(qp, first)  # the short path
    assert isinstance(second.extras, LazyExtras) and second.extras._make is not None
    assert second.extras["module_status"] == ["optimal", "optimal"]
    assert second.iterations == max(second.extras["module_iterations"])
