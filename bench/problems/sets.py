"""A problem set: the QPs (5) of one scenario's rollout, each with its exact solution, and its
file.

A `ProblemItem` is one QP with its exact answer, its history (the QPs one and two periods
earlier, which warm mode solves before the timed solve) and how far it is from infeasible; a
`ProblemSet` is an ordered list of them with where they came from. A set is saved as one
schema-checked .npz of flattened arrays (no pickles). `bench.problems.generator` builds them.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from solvers.problem import CoopQP

SCHEMA = "dualnet-bench/problem-set/5"
#: Older schemas still read: /4 had no margin or kappa per item, /3 one shared v_d per QP,
#: /2 kept one earlier QP (a history of one), /1 none.
OLD_SCHEMAS = ("dualnet-bench/problem-set/4", "dualnet-bench/problem-set/3",
               "dualnet-bench/problem-set/2", "dualnet-bench/problem-set/1")
#: A joint counts as at its bound when within this (rad/s) of it.
ACTIVE_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class ProblemItem:
    """One QP (5) with its exact answer. solution/y/z_box are None where infeasible;
    `history` holds the QPs one and two periods earlier on the same rollout, oldest first
    (fewer near t = 0); `margin` and `kappa_free` say how far the QP is from infeasible and
    how well conditioned its free-joint block is (bench.problems.margin; NaN: not measured).
    """

    name: str
    qp: CoopQP
    solution: np.ndarray | None
    configurations: tuple[np.ndarray, ...]
    t: float
    y: np.ndarray | None = None
    z_box: np.ndarray | None = None
    history: tuple[CoopQP, ...] = ()
    margin: float = np.nan
    kappa_free: float = np.nan

    @property
    def previous(self) -> CoopQP | None:
        """The QP one period earlier (the last of `history`), None at t = 0."""
        return self.history[-1] if self.history else None

    @property
    def feasible(self) -> bool:
        return self.solution is not None

    def active(self) -> np.ndarray:
        """Per joint: is the exact solution at a bound (empty when infeasible)."""
        if self.solution is None:
            return np.zeros(0, dtype=bool)
        x, qp = self.solution, self.qp
        return (x <= qp.lb + ACTIVE_TOL) | (x >= qp.ub - ACTIVE_TOL)


@dataclass(eq=False)
class ProblemSet:
    """An ordered list of ProblemItems with where they came from (`meta`)."""

    scenario: str
    period_s: float
    items: list[ProblemItem]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[ProblemItem]:
        return iter(self.items)

    def __getitem__(self, index: int) -> ProblemItem:
        return self.items[index]

    def summary(self) -> dict[str, Any]:
        """Counts, sizes, singular-value range of the J_i, share with an active bound."""
        ks = sorted({it.qp.k for it in self.items})
        ms = sorted({it.qp.ms for it in self.items})
        sv = np.concatenate([np.linalg.svd(J, compute_uv=False)
                             for it in self.items for J in it.qp.jacobians]) if self.items \
            else np.zeros(1)
        feasible = [it for it in self.items if it.feasible]
        n_active = sum(bool(it.active().any()) for it in feasible)
        joints = np.concatenate([it.active() for it in feasible]) if feasible else np.zeros(0)
        return {
            "scenario": self.scenario,
            "count": len(self.items),
            "k": ks[0] if len(ks) == 1 else ks,
            "m": ms[0] if len(ms) == 1 else ms,
            "period_s": self.period_s,
            "t_range_s": (min((it.t for it in self.items), default=0.0),
                          max((it.t for it in self.items), default=0.0)),
            "sigma_min": float(sv.min()),
            "sigma_max": float(sv.max()),
            "active_share": n_active / len(self.items) if self.items else 0.0,
            "active_joint_share": float(joints.mean()) if joints.size else 0.0,
            "infeasible": len(self.items) - len(feasible),
            "margin_min": _extreme(min, [it.margin for it in feasible]),
            "kappa_free_max": _extreme(max, [it.kappa_free for it in feasible]),
        }

    # --- files -------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the set as .npz (no pickles: per-item arrays flattened, shapes alongside)."""
        items = self.items
        feas = np.array([it.feasible for it in items], dtype=bool)
        prev = [qp for it in items for qp in it.history]
        cat = _concat
        np.savez_compressed(
            Path(path),
            schema=np.array(SCHEMA),
            scenario=np.array(self.scenario),
            period_s=np.array(float(self.period_s)),
            meta=np.array(json.dumps(self.meta)),
            names=np.array([it.name for it in items], dtype=str),
            t=np.array([it.t for it in items], dtype=float),
            margin=np.array([it.margin for it in items], dtype=float),
            kappa_free=np.array([it.kappa_free for it in items], dtype=float),
            k=np.array([it.qp.k for it in items], dtype=np.int64),
            n=np.array([it.qp.n for it in items], dtype=np.int64),
            m=np.array([m for it in items for m in it.qp.ms], dtype=np.int64),
            feasible=feas,
            J=cat(J.ravel() for it in items for J in it.qp.jacobians),
            v_d=cat(it.qp.v_d for it in items),
            per_arm=np.array([it.qp.v_d.ndim == 2 for it in items], dtype=bool),
            lower=cat(it.qp.lb for it in items),
            upper=cat(it.qp.ub for it in items),
            q=cat(q for it in items for q in it.configurations),
            x=cat(it.solution for it in items if it.feasible),
            y=cat(it.y for it in items if it.feasible),
            z_box=cat(it.z_box for it in items if it.feasible),
            history_len=np.array([len(it.history) for it in items], dtype=np.int64),
            prev_J=cat(J.ravel() for p in prev for J in p.jacobians),
            prev_v_d=cat(p.v_d for p in prev),
            prev_per_arm=np.array([p.v_d.ndim == 2 for p in prev], dtype=bool),
            prev_lower=cat(p.lb for p in prev),
            prev_upper=cat(p.ub for p in prev),
        )

    @classmethod
    def load(cls, path: str | Path) -> ProblemSet:
        """Read a set written by `save`; a wrong or damaged file is a ValueError."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no problem-set file at {path}.")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path} is not a readable .npz problem set ({exc}).") from None
        schema = str(arrays.get("schema", ""))
        if schema != SCHEMA and schema not in OLD_SCHEMAS:
            raise ValueError(f"{path} is not a problem set of schema {SCHEMA!r} (or of "
                             f"{', '.join(map(repr, OLD_SCHEMAS))}), but of {schema!r}.")
        try:
            return _unpack(arrays)
        except (KeyError, ValueError, IndexError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path} has schema {schema!r} but inconsistent contents: "
                             f"{exc}") from None


def _extreme(pick, values: list[float]) -> float | None:
    """min or max of the measured (non-NaN) values; None where none was measured."""
    measured = [v for v in values if not np.isnan(v)]
    return float(pick(measured)) if measured else None


def _concat(parts) -> np.ndarray:
    parts = [np.asarray(p, dtype=float).ravel() for p in parts]
    return np.concatenate(parts) if parts else np.zeros(0)


class _Reader:
    """Takes consecutive chunks off a flat array, checking nothing is left over."""

    def __init__(self, name: str, flat: np.ndarray) -> None:
        self.name, self.flat, self.pos = name, flat, 0

    def take(self, size: int) -> np.ndarray:
        if self.pos + size > self.flat.size:
            raise ValueError(f"array {self.name!r} is too short")
        chunk = self.flat[self.pos:self.pos + size]
        self.pos += size
        return chunk

    def done(self) -> None:
        if self.pos != self.flat.size:
            raise ValueError(f"array {self.name!r} has {self.flat.size - self.pos} values too many")


_PREV_KEYS = ("prev_J", "prev_v_d", "prev_lower", "prev_upper")


def _unpack(a: dict[str, np.ndarray]) -> ProblemSet:
    count = a["names"].shape[0]
    if "has_previous" in a:  # schema /2: at most one earlier QP
        a = {**a, "history_len": a["has_previous"].astype(np.int64)}
    if "history_len" not in a:  # schema /1: none
        a = {**a, "history_len": np.zeros(count, dtype=np.int64),
             **{key: np.zeros(0) for key in _PREV_KEYS}}
    if "per_arm" not in a:  # schema /3 and older: one v_d (n,) per QP
        a = {**a, "per_arm": np.zeros(count, dtype=bool)}
    if "margin" not in a:  # schema /4 and older: not measured
        a = {**a, "margin": np.full(count, np.nan), "kappa_free": np.full(count, np.nan)}
    if "prev_per_arm" not in a:
        a = {**a, "prev_per_arm": np.zeros(int(np.sum(a["history_len"])), dtype=bool)}
    shared = {"": iter(a["per_arm"].tolist()), "prev_": iter(a["prev_per_arm"].tolist())}
    readers = {key: _Reader(key, a[key]) for key in
               ("J", "v_d", "lower", "upper", "q", "x", "y", "z_box", *_PREV_KEYS)}
    arm_m = _Reader("m", a["m"])
    for key in ("t", "k", "n", "feasible", "history_len", "per_arm", "margin", "kappa_free"):
        if a[key].shape != (count,):
            raise ValueError(f"array {key!r} has shape {a[key].shape}, expected ({count},)")
    if a["prev_per_arm"].shape != (int(np.sum(a["history_len"])),):
        raise ValueError("array 'prev_per_arm' does not match history_len")
    items = []
    for j in range(count):
        k, n = int(a["k"][j]), int(a["n"][j])
        ms = [int(m) for m in arm_m.take(k)]
        take = {key: r.take for key, r in readers.items()} | {"per_arm": shared}
        qp = _read_qp(take, "", n, ms)
        history = tuple(_read_qp(take, "prev_", n, ms) for _ in range(int(a["history_len"][j])))
        configs = tuple(take["q"](m).copy() for m in ms)
        x = y = z = None
        if bool(a["feasible"][j]):
            x, y, z = (take["x"](qp.size).copy(), take["y"](k * n).copy(),
                       take["z_box"](qp.size).copy())
        items.append(ProblemItem(str(a["names"][j]), qp, x, configs, float(a["t"][j]), y, z,
                                 history, float(a["margin"][j]), float(a["kappa_free"][j])))
    for r in (*readers.values(), arm_m):
        r.done()
    return ProblemSet(str(a["scenario"]), float(a["period_s"]), items,
                      json.loads(str(a["meta"])))


def _read_qp(take, prefix: str, n: int, ms: list[int]) -> CoopQP:
    """The next QP (5) off the readers whose keys start with `prefix` (v_d (n,), or (k, n)
    per-arm tasks where its `per_arm` flag says so)."""
    jacs = tuple(take[prefix + "J"](n * m).copy().reshape(n, m) for m in ms)
    rows = len(ms) if next(take["per_arm"][prefix]) else 0
    v_d = take[prefix + "v_d"](max(rows, 1) * n).copy()
    return CoopQP(jacs, v_d.reshape(rows, n) if rows else v_d,
                  tuple(take[prefix + "lower"](m).copy() for m in ms),
                  tuple(take[prefix + "upper"](m).copy() for m in ms))
