"""One row of the results CSV (`Row`): the schema, declared once.

The CSV's columns and their order, the key that names a row, which columns are read back as
numbers, integers, booleans or text, all derive from the fields of `Row` (`schema_of`): a new
column is one field. This module imports only the standard library, so reading a results
folder (bench.analysis.results) loads neither Pinocchio nor the scenarios.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any

CSV_NAME = "results.csv"
META_NAME = "meta.json"


def _key() -> Any:
    """A field that names the row (with the others so marked): one row per key."""
    return field(metadata={"key": True})


@dataclass(frozen=True)
class Row:
    """One solve of one problem: qpbenchmark's columns first, then ours; the order is the file's.

    Times are medians over the timed calls (s); the three residuals are eq. (6)'s KKT
    residuals in qpsolvers' definitions (bench.measure.metrics); `success` is the rule of
    bench.measure.metrics.is_success.
    """

    problem: str = _key()
    solver: str = _key()
    preset: str = _key()
    runtime: float
    found: bool
    primal_residual: float
    dual_residual: float
    duality_gap: float
    scenario: str
    k: int
    m: str
    n: int
    mode: str = _key()
    call_time: float
    prepare_time: float
    solve_time: float
    runtime_p95: float
    repeats: int
    iterations: int
    time_eps: float
    latency: float
    peak_memory: float
    optimality_gap: float
    x_error: float
    bound_violation: float
    status: str
    success: bool
    found_disagrees: bool
    feasible: bool
    #: how far the problem's box can shrink (relative) before it is infeasible (< 0:
    #: infeasible) and kappa of its free-joint block J_F J_F^T at x* (bench.problems.margin)
    margin: float
    kappa_free: float
    duals: str
    host: str
    cpu: str
    reason: str

    def as_dict(self) -> dict[str, Any]:
        """The row as a dict in column order (what the writer and executors pass around)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class Schema:
    """What a row class declares: its columns in order, its key, the columns of each type."""

    columns: tuple[str, ...]
    key: tuple[str, ...]
    floats: tuple[str, ...]
    integers: tuple[str, ...]
    booleans: tuple[str, ...]
    text: tuple[str, ...]

    @property
    def read_dtypes(self) -> dict[str, type]:
        """pandas dtypes for `read_csv`: text columns as str (m "6" is not the number 6);
        numbers are checked and booleans converted after reading (`bench.analysis.results`)."""
        return {c: str for c in self.text}


def schema_of(cls: type) -> Schema:
    """The schema a row dataclass declares by its fields and their types (bool, int, float,
    str); a field of another type is refused."""
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    by_type: dict[type, list[str]] = {bool: [], int: [], float: [], str: []}
    for f in fields:
        if hints[f.name] not in by_type:
            raise ValueError(f"column {f.name} has type {hints[f.name]!r}; a CSV column is a "
                             "bool, int, float or str.")
        by_type[hints[f.name]].append(f.name)
    return Schema(tuple(f.name for f in fields),
                  tuple(f.name for f in fields if f.metadata.get("key")),
                  tuple(by_type[float]), tuple(by_type[int]), tuple(by_type[bool]),
                  tuple(by_type[str]))


SCHEMA = schema_of(Row)
#: The columns, in the file's order.
COLUMNS = SCHEMA.columns
#: The columns that name a row: one row per (problem, solver, preset, mode).
KEY = SCHEMA.key
#: Columns added after committed runs were written: a results file without them reads back
#: with NaN there (the problem's margin and kappa were not measured).
LATER = ("margin", "kappa_free")
#: Columns read back as numbers, integers and booleans.
FLOATS, INTEGERS, BOOLEANS = SCHEMA.floats, SCHEMA.integers, SCHEMA.booleans

