"""bench.problems.export: qpsolvers Problem files that load back equal, and a qpbenchmark
test-set module."""

from __future__ import annotations

import importlib.util
import py_compile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
from conftest import random_qp

from bench.problems.export import class_name_for, export_problem_set, file_stem
from solvers.problem import CoopQP


@dataclass
class _Item:
    """Test data shaped like bench.problems.sets.ProblemItem (no exact solution needed here)."""

    name: str
    qp: CoopQP
    solution: np.ndarray | None = None
    y: np.ndarray | None = None
    z_box: np.ndarray | None = None


def _items() -> list[_Item]:
    rng = np.random.default_rng(3)
    items = []
    for i, ms in enumerate([(6,), (6, 7), (4, 6, 7)]):
        qp = random_qp(rng, ms, eta=0.5 + i)
        x = rng.standard_normal(qp.size) if i != 1 else None  # one "infeasible" item
        items.append(_Item(f"random k={len(ms)} #{i}", qp, x))
    return items


def _arrays(problem: qpsolvers.Problem) -> dict[str, np.ndarray]:
    return {key: np.asarray(getattr(problem, key)) for key in ("P", "q", "A", "b", "lb", "ub")}


def test_files_load_back_equal(tmp_path: Path) -> None:
    items = _items()
    export = export_problem_set(items, tmp_path, meta={"scenario": "test"})
    assert [p.name for p in export.problems] == [f"{file_stem(i.name)}.npz" for i in items]
    for item, path in zip(items, export.problems, strict=True):
        loaded = qpsolvers.Problem.load(str(path))
        assert loaded.G is None and loaded.h is None
        expected = _arrays(item.qp.stacked(sparse=False))
        for key, value in _arrays(loaded).items():
            np.testing.assert_array_equal(value, expected[key], err_msg=f"{path.name}: {key}")


def test_solutions_file_marks_infeasible(tmp_path: Path) -> None:
    items = _items()
    export = export_problem_set(items, tmp_path)
    with np.load(export.solutions) as sol:
        for item in items:
            stem = file_stem(item.name)
            assert bool(sol[f"{stem}/feasible"]) == (item.solution is not None)
            if item.solution is None:
                assert np.isnan(sol[f"{stem}/x"]).all()
            else:
                np.testing.assert_array_equal(sol[f"{stem}/x"], item.solution)


def test_module_compiles_and_names_its_class(tmp_path: Path) -> None:
    export = export_problem_set(_items(), tmp_path, module_name="coop_qps")
    py_compile.compile(str(export.module), doraise=True)
    assert export.class_name == class_name_for("coop_qps") == "CoopQps"
    assert "class CoopQps(qpbenchmark.TestSet)" in export.module.read_text()


@pytest.mark.skipif(importlib.util.find_spec("qpbenchmark") is None,
                    reason="qpbenchmark is not installed, so the generated test set is only "
                           "compiled, not loaded (pip install qpbenchmark to run this test)")
def test_qpbenchmark_loads_the_test_set(tmp_path: Path) -> None:
    from qpbenchmark.benchmark import load_test_set

    items = _items()
    export = export_problem_set(items, tmp_path, module_name="coop_qps_load")
    test_set = load_test_set(str(export.module))
    problems = list(test_set)
    assert sorted(p.name for p in problems) == sorted(file_stem(i.name) for i in items)
    assert test_set.tolerances["high_accuracy"].primal == 1e-9


@pytest.mark.parametrize("bad", ["Dualnet", "2x", "a-b", "a__b", ""])
def test_bad_module_name_refused(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ValueError, match="module name"):
        export_problem_set(_items(), tmp_path, module_name=bad)


def test_repeated_names_get_distinct_files_and_empty_set_refused(tmp_path: Path) -> None:
    a, b, c = _items()
    b.name = a.name.replace("=", "_")  # sanitises to a's file stem
    c.name = a.name
    export = export_problem_set([a, b, c], tmp_path)
    stem = file_stem(a.name)
    assert [p.stem for p in export.problems] == [stem, f"{stem}_2", f"{stem}_3"]
    assert export.renamed == {f"#1 {b.name}": f"{stem}_2", f"#2 {c.name}": f"{stem}_3"}
    loaded = qpsolvers.Problem.load(str(export.problems[2]))
    np.testing.assert_array_equal(loaded.A, c.qp.A())
    with pytest.raises(ValueError, match="empty"):
        export_problem_set([], tmp_path)


def _parquet_rows(path: Path, module: Path, class_name: str) -> list[dict]:
    """The Parquet test set's problems: through the exported ParquetTestSet module when
    qpbenchmark is installed, else read by the same schema (ProblemList.KEYS, matrices
    reshaped by len(q))."""
    keys = ("name", "P", "q", "A", "b", "lb", "ub", "G", "h")
    if importlib.util.find_spec("qpbenchmark") is None:
        import pandas as pd

        rows = []
        for _, r in pd.read_parquet(path).iterrows():
            N = r["q"].size
            rows.append({key: r[key].reshape(-1, N) if key in ("P", "A") else r[key]
                         for key in keys})
        return rows
    spec = importlib.util.spec_from_file_location(module.stem, module)
    loaded = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loaded)
    return [{key: getattr(p, key) for key in keys} for p in getattr(loaded, class_name)()]


def test_parquet_test_set_reads_back_pose_tasks(tmp_path: Path) -> None:
    """n = 6 per-arm targets (a real-robot set) and shared n = 3 ones, read back equal."""
    import pandas as pd

    from bench.problems.generator import problem_set

    items = list(problem_set("pandas_tray", period_s=0.05, count=2)) + _items()
    done = export_problem_set(items, tmp_path, module_name="pose_set")
    assert done.parquet == tmp_path / "pose_set.parquet" and done.parquet_module.is_file()
    py_compile.compile(str(done.parquet_module), doraise=True)
    rows = _parquet_rows(done.parquet, done.parquet_module, "PoseSetParquet")
    stems = [p.stem for p in done.problems]
    assert [r["name"] for r in rows] == stems
    for item, row in zip(items, rows, strict=True):
        qp = item.qp
        np.testing.assert_array_equal(row["A"], qp.A_dense)
        np.testing.assert_array_equal(row["b"], qp.targets.ravel())
        np.testing.assert_array_equal(row["P"], np.eye(qp.size))
        np.testing.assert_array_equal(row["lb"], qp.lb)
        np.testing.assert_array_equal(row["ub"], qp.ub)
        assert row["G"] is None and row["h"] is None
    extra = pd.read_parquet(done.parquet)
    assert list(extra["n"]) == [6, 6, 3, 3, 3]
    np.testing.assert_array_equal(extra["x"][0], items[0].solution)
    assert not extra["feasible"][3] and np.all(np.isnan(extra["x"][3]))


def test_each_problem_carries_its_expected_status(tmp_path) -> None:
    import json

    from bench.problems.agreement import load

    items = [it for it in load() if it.qp.size <= 40][:6]
    items.append(next(it for it in load() if not it.feasible))
    out = export_problem_set(items, tmp_path)
    expected = json.loads((tmp_path / "expected_status.json").read_text())
    assert [expected[p.stem] for p in out.problems] == [
        "optimal" if it.feasible else "infeasible" for it in items]
    src = out.module.read_text()
    assert "EXPECTED_STATUS" in src and "_chosen_settings" in src
    compile(src, str(out.module), "exec")
