"""A problem set for qpbenchmark: `qpsolvers.Problem` files plus a test-set module.

Each QP (5) becomes `data/<name>.npz` (P = I, q = 0, A = blockdiag(J_i), b = the stacked v_i,
the stacked bounds; dense, as `Problem.save` keeps arrays as given), beside `<module>.py`
(a `qpbenchmark.TestSet`: `qpbenchmark <out>/<module>.py run`), `solutions.npz` (exact x,
y, z_box; NaN where infeasible) and `expected_status.json` ("optimal" or "infeasible" per
problem). qpbenchmark 2.x has no notion of an infeasible problem: the module extends its success
rule so that there finding no solution succeeds (its results keep no status) and a claimed one
fails; and it keeps only the settings a `--settings` run names, which its report needs.
Beside them, the same QPs as one Parquet file in the layout of qpbenchmark's `ParquetTestSet`
(as ik_qpbenchmark ships its IK problems) with its module `<module>_parquet.py`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from solvers.base import PRESETS
from solvers.problem import CoopQP

#: Each of our presets under its qpbenchmark name (qpbenchmark calls them settings).
QPBENCHMARK_PRESETS = {"low": "low_accuracy", "mid": "mid_accuracy", "high": "high_accuracy"}

_MODULE_NAME = re.compile(r"[a-z][a-z0-9]*(_[a-z0-9]+)*")
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


class _Item(Protocol):
    """What export needs of a `bench.problems.sets.ProblemItem`."""
    name: str
    qp: CoopQP
    solution: np.ndarray | None
    y: np.ndarray | None
    z_box: np.ndarray | None


@dataclass(frozen=True)
class Export:
    """Where an export went: the test-set module, the problem files, the solutions file, the
    Parquet test set and its module."""

    module: Path
    problems: tuple[Path, ...]
    solutions: Path
    class_name: str
    renamed: dict[str, str]  # "#<index> <name>" -> file stem, for names that were not unique
    parquet: Path | None = None
    parquet_module: Path | None = None


#: The columns qpbenchmark's ParquetTestSet reads (its ProblemList.KEYS): matrices flattened
#: row-major (reshaped by the length of q), None for the absent G, h.
PARQUET_KEYS = ("P", "q", "G", "h", "A", "b", "lb", "ub", "name")
#: Our columns beside them: where each QP comes from, its expected status and its exact
#: answer (NaN: infeasible).
PARQUET_EXTRA = ("k", "n", "m", "feasible", "expected_status", "x", "y", "z_box")
#: The file beside the module naming each problem's expected status.
EXPECTED_NAME = "expected_status.json"


def save_parquet(items: list[_Item], names: list[str], path: Path) -> None:
    """The QPs (5) as one Parquet file of ParquetTestSet's layout: P = I, q = 0, A =
    blockdiag(J_i) dense row-major, b = the stacked v_i (n = 3 or 6 per arm), lb, ub, plus
    PARQUET_EXTRA."""
    import pandas as pd

    rows = []
    for item, name in zip(items, names, strict=True):
        qp = item.qp
        rows.append({"P": np.eye(qp.size).ravel(), "q": np.zeros(qp.size), "G": None,
                     "h": None, "A": np.array(qp.A_dense).ravel(), "b": np.array(qp.b),
                     "lb": np.array(qp.lb), "ub": np.array(qp.ub), "name": name,
                     "k": qp.k, "n": qp.n, "m": list(qp.ms),
                     "feasible": item.solution is not None,
                     "expected_status": expected_status(item),
                     "x": _nan_or(item.solution, qp.size),
                     "y": _nan_or(item.y, qp.k * qp.n), "z_box": _nan_or(item.z_box, qp.size)})
    try:
        pd.DataFrame(rows).to_parquet(path, engine="pyarrow", index=False)
    except ImportError:
        raise ValueError("the Parquet export needs pyarrow: install the extra with "
                         "`pip install 'dualnet-bench[parquet]'`.") from None


def _require_pyarrow() -> None:
    import importlib.util

    if importlib.util.find_spec("pyarrow") is None:
        raise ValueError("the Parquet export needs pyarrow: install the extra with "
                         "`pip install 'dualnet-bench[parquet]'`.")


def class_name_for(module_name: str) -> str:
    """The class name qpbenchmark's `load_test_set` looks for in `<module_name>.py`."""
    return module_name.title().replace("_", "")


def _check_module_name(module_name: str) -> None:
    import keyword
    import sys

    if keyword.iskeyword(module_name) or module_name in sys.stdlib_module_names:
        raise ValueError(f"module name {module_name!r} is a Python keyword or standard module "
                         "and could not be imported as the test set; choose another, e.g. "
                         "'dualnet_bench'.")
    if not _MODULE_NAME.fullmatch(module_name):
        raise ValueError(f"module name {module_name!r} is not accepted; use lower-case letters, "
                         "digits and single underscores, starting with a letter (e.g. "
                         "'dualnet_bench').")


def file_stem(name: str) -> str:
    """A problem name made safe as a file name (qpbenchmark names problems by file stem)."""
    stem = _UNSAFE.sub("_", name).strip("._")
    if not stem:
        raise ValueError(f"problem name {name!r} has no character usable in a file name.")
    return stem


def _unique_stems(names: list[str]) -> tuple[list[str], dict[str, str]]:
    """File stems for `names`, and the renames: a stem already taken (a repeated name, or two
    names that sanitise alike) gets `_2`, `_3`... in set order, since qpbenchmark keys its
    results by problem name."""
    stems, renamed, taken = [], {}, set()  # type: list[str], dict[str, str], set[str]
    for i, name in enumerate(names):
        stem = base = file_stem(name)
        copy = 1
        while stem in taken:
            copy += 1
            stem = f"{base}_{copy}"
        if stem != base:
            renamed[f"#{i} {name}"] = stem
        taken.add(stem)
        stems.append(stem)
    return stems, renamed


def _nan_or(value: np.ndarray | None, size: int) -> np.ndarray:
    return np.full(size, np.nan) if value is None else np.asarray(value, dtype=float)


def expected_status(item: _Item) -> str:
    return "optimal" if item.solution is not None else "infeasible"  # of QP (5)


def save_expected(items: list[_Item], stems: list[str], path: Path) -> None:
    """{problem name: expected status} as JSON, in the set's order."""
    path.write_text(json.dumps({stem: expected_status(item)
                                for item, stem in zip(items, stems, strict=True)}, indent=1))


def save_solutions(items: list[_Item], stems: list[str], path: Path) -> None:
    """Exact x, y, z_box of each problem as `<stem>/x` etc. in one .npz (NaN = infeasible)."""
    arrays: dict[str, np.ndarray] = {}
    for item, stem in zip(items, stems, strict=True):
        qp = item.qp
        arrays[f"{stem}/x"] = _nan_or(item.solution, qp.size)
        arrays[f"{stem}/y"] = _nan_or(item.y, qp.k * qp.n)
        arrays[f"{stem}/z_box"] = _nan_or(item.z_box, qp.size)
        arrays[f"{stem}/feasible"] = np.array(item.solution is not None)
    np.savez_compressed(path, **arrays)


def export_problem_set(
    problem_set: Iterable[_Item],
    out_dir: str | Path,
    module_name: str = "dualnet_bench",
    title: str = "dualnet-bench cooperative-manipulator QPs",
    meta: Mapping[str, Any] | None = None,
    time_limit_s: float = 10.0,
) -> Export:
    """Write `problem_set` (a `bench.problems.sets.ProblemSet` or its items) for qpbenchmark.

    Args:
        problem_set: items with .name, .qp (CoopQP, eq. 5), .solution, .y, .z_box.
        out_dir: folder to write into (created); existing files of the same names are replaced.
        module_name: name of the test-set module; its class is `class_name_for(module_name)`.
        title: the qpbenchmark report title.
        meta: facts about the set written into the module's description (scenario, period...).
        time_limit_s: qpbenchmark's per-solve time limit for every preset.

    Raises:
        ValueError: for an empty set or an unusable module name.
    """
    _check_module_name(module_name)
    if not (np.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f"time_limit_s must be a positive number of seconds, got {time_limit_s}.")
    items = list(problem_set)
    if not items:
        raise ValueError("the problem set is empty; there is nothing to export.")
    stems, renamed = _unique_stems([item.name for item in items])
    _require_pyarrow()  # before any file: a missing extra leaves no partial export
    out = Path(out_dir)
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    paths = []
    for item, stem in zip(items, stems, strict=True):
        path = data / f"{stem}.npz"
        item.qp.stacked(sparse=False).save(str(path))
        paths.append(path)
    solutions = out / "solutions.npz"
    save_solutions(items, stems, solutions)
    save_expected(items, stems, out / EXPECTED_NAME)
    infeasible = sum(item.solution is None for item in items)
    facts = {"problems": len(items), "infeasible": infeasible, **dict(meta or {})}
    module = out / f"{module_name}.py"
    module.write_text(test_set_source(module_name, title, facts, time_limit_s))
    parquet = out / f"{module_name}.parquet"
    save_parquet(items, stems, parquet)
    parquet_module = out / f"{module_name}_parquet.py"
    parquet_module.write_text(test_set_source(module_name, title, facts, time_limit_s,
                                              parquet=parquet.name))
    return Export(module, tuple(paths), solutions, class_name_for(module_name), renamed,
                  parquet, parquet_module)


def _tolerances_source(time_limit_s: float) -> str:
    lines = ['        "default": Tolerance(primal=1.0, dual=1.0, gap=1.0, '
             f"runtime={time_limit_s!r}),"]
    for preset, name in QPBENCHMARK_PRESETS.items():
        eps_abs = PRESETS[preset].eps_abs
        lines.append(
            f'        "{name}": Tolerance(primal={eps_abs!r}, dual={eps_abs!r}, gap={eps_abs!r}, '
            f"runtime={time_limit_s!r}),"
        )
    return "\n".join(lines)


def test_set_source(
    module_name: str, title: str, facts: Mapping[str, Any], time_limit_s: float = 10.0,
    parquet: str | None = None,
) -> str:
    """Python source of a qpbenchmark test-set module reading `data/*.npz` beside it, or with
    `parquet` a `qpbenchmark.ParquetTestSet` reading that file beside it."""
    _check_module_name(module_name)
    description = (
        "QPs of paper eq. 5 (Li et al. 2012): minimize 1/2 |x|^2 subject to J_i x_i = v_i for "
        "each arm i (v_i = v_d in the paper; n = 3 or 6 rows) and joint-speed bounds; "
        "exported by `dualnet-bench export`. Facts: "
        + json.dumps(dict(facts), sort_keys=True, default=str)
        + ". Exact solutions (NaN where infeasible) are in solutions.npz."
    )
    template = _TEMPLATE if parquet is None else _PARQUET_TEMPLATE
    body = _BODY.format(title=title, description=description,
                        tolerances=_tolerances_source(time_limit_s))
    return template.format(
        body=body,
        shared=_SHARED,
        module=module_name,
        parquet=parquet,
        cls=class_name_for(module_name if parquet is None else f"{module_name}_parquet"),
        title=title,
        description=description,
        tolerances=_tolerances_source(time_limit_s),
    )


#: The class body both generated test sets share (filled in first, then the module).
_BODY = '''    @property
    def title(self) -> str:
        return {title!r}

    @property
    def description(self) -> str:
        return {description!r}

    @property
    def sparse_only(self) -> bool:
        return False  # problems are stored dense; every backend can take them

    def define_tolerances(self, runtime: float = 10.0) -> None:
        """dualnet-bench presets low/mid/high = 1e-3/1e-6/1e-9 absolute, as qpbenchmark's."""
        self.tolerances = {{
{tolerances}
        }}

    def define_solver_settings(self) -> None:
        """qpbenchmark's settings; only the one a `--settings NAME` run names."""
        super().define_solver_settings()
        chosen = _chosen_settings(self.solver_settings)
        if chosen is not None:
            self.solver_settings = {{chosen: self.solver_settings[chosen]}}
            self.tolerances = {{chosen: self.tolerances[chosen]}}
'''

#: Both modules: the expected statuses, the success rule extended to them, the chosen settings.
_SHARED = '''
HERE = Path(__file__).resolve().parent
#: Each problem's expected status ("optimal" or "infeasible"), written by the export.
EXPECTED_STATUS = json.loads((HERE / "expected_status.json").read_text())


def _chosen_settings(known) -> Optional[str]:
    """The settings named by `--settings NAME` (or `--settings=NAME`) on the command line."""
    argv = sys.argv[1:]
    for i, arg in enumerate(argv):
        if arg == "--settings" and i + 1 < len(argv) and argv[i + 1] in known:
            return argv[i + 1]
        if arg.startswith("--settings=") and arg.split("=", 1)[1] in known:
            return arg.split("=", 1)[1]
    return None


def _scored_as_expected(build):
    """qpbenchmark's success (found, residuals within tolerance), where a problem expected
    infeasible succeeds when no solution is found and fails when one is claimed."""
    def rate(self, primal, dual, gap):
        kept = self.df
        infeasible = kept["problem"].map(EXPECTED_STATUS).eq("infeasible")
        df = kept.copy()
        correct = infeasible & ~df["found"].astype(bool)
        df.loc[infeasible, "found"] = correct[infeasible]
        df.loc[correct, ["primal_residual", "dual_residual", "duality_gap"]] = 0.0
        self.df = df
        try:
            return build(self, primal, dual, gap)
        finally:
            self.df = kept
    rate.expected_status = True
    return rate


if not getattr(Results.build_success_rate_df, "expected_status", False):
    Results.build_success_rate_df = _scored_as_expected(Results.build_success_rate_df)
'''

_TEMPLATE = '''#!/usr/bin/env python3
"""{title}: a qpbenchmark test set written by `dualnet-bench export`.

Run it with `qpbenchmark {module}.py run` (or `python {module}.py run`); add
`--solver osqp --settings high_accuracy` to run a subset. Results go to results/{module}.csv.
Problems listed "infeasible" in expected_status.json count as a success when no solution is
found (qpbenchmark's success rule extended here; qpbenchmark itself has no such notion).
"""

import json
import sys
from pathlib import Path
from typing import Iterator, Optional

import qpbenchmark
from qpbenchmark import Problem, Tolerance
from qpbenchmark.benchmark import main
from qpbenchmark.results import Results
{shared}


class {cls}(qpbenchmark.TestSet):
    """{title}."""

{body}
    def __iter__(self) -> Iterator[Problem]:
        for path in sorted((HERE / "data").glob("*.npz")):
            yield Problem.load(str(path))


if __name__ == "__main__":
    (HERE / "results").mkdir(exist_ok=True)
    main(test_set_path=Path(__file__).resolve(),
         results_path=HERE / "results" / "{module}.csv")
'''

_PARQUET_TEMPLATE = '''#!/usr/bin/env python3
"""{title}: a qpbenchmark ParquetTestSet written by `dualnet-bench export`.

Run it with `qpbenchmark {module}_parquet.py run` (or `python {module}_parquet.py run`); the
problems are the rows of {parquet} beside it. Results go to results/{module}_parquet.csv.
"""

import json
import sys
from pathlib import Path
from typing import Optional

from qpbenchmark import ParquetTestSet, Tolerance
from qpbenchmark.benchmark import main
from qpbenchmark.results import Results
{shared}


class {cls}(ParquetTestSet):
    """{title}."""

    def __init__(self) -> None:
        super().__init__(HERE / "{parquet}")

{body}

if __name__ == "__main__":
    (HERE / "results").mkdir(exist_ok=True)
    main(test_set_path=Path(__file__).resolve(),
         results_path=HERE / "results" / "{module}_parquet.csv")
'''
