"""The package layout: the import graph (no circle, nothing pointing up a stage), reading a
results folder without Pinocchio, and the one-place rules (a solver is one file, a scenario one
builder plus one entry, a CSV column one field)."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bench import names
from bench.run import rows

ROOT = Path(__file__).resolve().parents[1]
#: bench's stages, lowest first: a module imports only from its own stage or those below.
STAGES = ("names", "world", "scenarios", "problems", "measure", "run", "realtime", "analysis",
          "paper", "cli")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in ("bench", "solvers"):
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = path
    return mods


def _imports(path: Path, mods: dict[str, Path], me: str) -> set[str]:
    """The project modules `path` imports, at the top or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names_ = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names_ = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names_:
            while name and name not in mods:
                name = name.rpartition(".")[0]
            if name and name != me:
                found.add(name)
    return found


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(p, mods, m) for m, p in mods.items()}


def circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(group)

    sys.setrecursionlimit(10_000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def stage(module: str) -> int | None:
    """A bench module's stage (its index in STAGES); None for bench itself and solvers."""
    parts = module.split(".")
    if parts[0] != "bench" or len(parts) < 2:
        return None
    return STAGES.index(parts[1]) if parts[1] in STAGES else None


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """(importer, imported) pairs that point up a stage, or from solvers into bench."""
    bad = []
    for src, targets in graph.items():
        for dst in targets:
            if src.startswith("solvers") and dst.startswith("bench"):
                bad.append((src, dst))
            elif stage(src) is not None and stage(dst) is not None and stage(dst) > stage(src):
                bad.append((src, dst))
    return bad


def test_the_import_graph_has_no_circle():
    assert circles(import_graph()) == []


def test_no_import_points_up_a_stage():
    assert upward(import_graph()) == []


def test_the_graph_checks_catch_a_circle_and_an_upward_import():
    graph = {"bench.run.a": {"bench.analysis.b"}, "bench.analysis.b": {"bench.run.a"},
             "solvers.x": {"bench.names"}, "bench.world.y": {"bench.names"}}
    assert circles(graph) == [{"bench.run.a", "bench.analysis.b"}]
    assert sorted(upward(graph)) == [("bench.run.a", "bench.analysis.b"),
                                     ("solvers.x", "bench.names")]


def test_every_bench_package_is_a_stage():
    packages = {p.name for p in (ROOT / "bench").iterdir() if (p / "__init__.py").is_file()}
    assert packages <= set(STAGES) - {"names"}


# --- reading results ---------------------------------------------------------------------------
def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_reading_a_results_folder_does_not_import_pinocchio():
    out = _run("""
        import sys
        from bench.analysis import results
        df = results.load_results(results.find_results_csv("results"))
        print(len(df) > 0, "pinocchio" in sys.modules, "bench.scenarios" in sys.modules)
    """)
    assert out == "True False False"


def test_the_pinocchio_probe_sees_an_import():  # the probe above can fail
    assert _run("import sys, bench.scenarios.registry; print('pinocchio' in sys.modules)") \
        == "True"


# --- names ------------------------------------------------------------------------------------
def test_a_problem_name_is_built_and_parsed_back():
    prefix = names.problem_prefix("random-seed0", (4, 6, 7), ["eta0.1244", "jl"])
    name = names.problem_name(prefix, 7)
    assert name == "random-k3-m4_6_7-seed0-eta0.1244-jl-0007"
    parsed = names.parse_problem(name)
    assert (parsed.scenario, parsed.k, parsed.m, parsed.step) == ("random", 3, "4_6_7", 7)
    assert parsed.tags == ("seed0", "eta0.1244", "jl") and str(parsed) == name
    assert parsed.tag("seed") == "0" and parsed.tag("eta") == "0.1244" and parsed.tag("x") is None
    assert names.parse_m(parsed.m) == (4, 6, 7)


def test_a_k_token_of_the_scenario_name_gives_way_to_the_teams_k():
    assert names.problem_prefix("transport-k9", (6, 6), []) == "transport-k2-m6"


def test_a_budget_name_replaces_the_eta_tag():
    assert names.budget_name("random-k4-m6-seed1-eta0.131-0351", 0.5) \
        == "random-k4-m6-seed1-b0.5-0351"
    assert names.budget_name("transport-k2-m6-0010", 1) == "transport-k2-m6-b1-0010"


@pytest.mark.parametrize("bad", ["transport", "random-k4-m6", "random-4-m6-0001",
                                 "random-k4-6-0001", "random-k4-m6-00x1", "random-k4-mx-0001"])
def test_other_strings_are_not_problem_names(bad):
    with pytest.raises(ValueError, match="is not a problem name|joints per arm"):
        names.parse_problem(bad)


def test_set_labels():
    assert names.set_label("transport", None, None) == "transport"
    assert names.set_label("random", 4, (6, 6, 6, 6)) == "random-k4-m6"


# --- the CSV schema ---------------------------------------------------------------------------
def test_the_schema_is_the_rows_fields():
    fields = [f.name for f in dataclasses.fields(rows.Row)]
    assert rows.COLUMNS == tuple(fields)
    assert rows.KEY == ("problem", "solver", "preset", "mode")
    assert "found_disagrees" in rows.BOOLEANS and "k" in rows.INTEGERS
    assert "runtime" in rows.FLOATS and rows.SCHEMA.read_dtypes["m"] is str
    typed = rows.FLOATS + rows.INTEGERS + rows.BOOLEANS + rows.SCHEMA.text
    assert sorted(typed) == sorted(fields)


def test_a_new_column_is_one_field():
    @dataclasses.dataclass(frozen=True)
    class Wider(rows.Row):
        spare: float

    schema = rows.schema_of(Wider)
    assert schema.columns == (*rows.COLUMNS, "spare") and "spare" in schema.floats
    assert schema.key == rows.KEY and "spare" not in schema.read_dtypes


def test_a_column_of_another_type_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Odd(rows.Row):
        extra: list

    with pytest.raises(ValueError, match="column extra has type"):
        rows.schema_of(Odd)


def test_the_store_and_the_reader_use_the_one_schema():
    from bench.analysis import results
    from bench.run import store

    for module in (store, results):
        assert module.COLUMNS is rows.COLUMNS and module.KEY is rows.KEY


def test_the_reader_converts_every_boolean_column(tmp_path):
    from bench.analysis import results

    values = {c: "1.0" for c in rows.FLOATS} | {c: "1" for c in rows.INTEGERS}
    values |= {c: "x" for c in rows.SCHEMA.text} | {c: "False" for c in rows.BOOLEANS}
    values |= {"status": "optimal", "preset": "high", "found_disagrees": "True", "m": "6"}
    path = tmp_path / rows.CSV_NAME
    path.write_text(",".join(rows.COLUMNS) + "\n" + ",".join(values[c] for c in rows.COLUMNS)
                    + "\n")
    df = results.load_results(path)
    for column in rows.BOOLEANS:
        assert df[column].dtype == bool, column
    assert bool(df["found_disagrees"][0]) and not df["feasible"][0]


# --- solvers: one file each, traits on the class -----------------------------------------------
NEW_SOLVER = '''
"""A solver made for the layout test: this one file is all it takes."""
import numpy as np
from solvers import register
from solvers.base import Outcome, Solver


class Zeros(Solver):
    name = "t-zeros"
    realtime = False
    slow_subset = 3

    def run(self, job):
        qp, _ = job
        return Outcome("optimal", np.zeros(qp.size))


register(Zeros.name, Zeros)
'''


def test_a_new_solver_is_one_file(tmp_path):
    (tmp_path / "zeros.py").write_text(NEW_SOLVER)
    out = _run(f"""
        import solvers
        solvers.__path__.append({str(tmp_path)!r})
        from bench.run import config
        cls = solvers.info("t-zeros")
        print("t-zeros" in solvers.available(), cls.__name__, cls.realtime,
              config.slow_subsets()["t-zeros"], type(solvers.make("t-zeros")) is cls)
    """)
    assert out == "True Zeros False 3 True"


def test_info_gives_the_class_without_building_it(monkeypatch):
    import solvers
    from solvers.exact import ExactSolver

    def refuse(*args, **kwargs):
        raise AssertionError("built")

    monkeypatch.setattr(ExactSolver, "__init__", refuse)
    assert solvers.info("exact") is ExactSolver and ExactSolver.reference
    with pytest.raises(ValueError, match="unknown solver 'nope'"):
        solvers.info("nope")


def test_every_solver_class_says_what_its_instances_do():
    import solvers

    for name in solvers.available(include_harness=True):
        cls, made = solvers.info(name), solvers.make(name, "mid")
        assert type(made) is cls, name
        assert (made.realtime, made.warm_starts) == (cls.realtime, cls.warm_starts), name


def test_the_grid_reads_solver_facts_from_the_classes():
    import solvers
    from bench.run import config, scale

    assert "exact" not in config.GridConfig().solver_names()
    subsets = config.slow_subsets()
    assert subsets["qpsolvers:quadprog"] == 5 and "osqp" not in subsets
    assert all(solvers.info(n).slow_subset == c for n, c in subsets.items())
    dense = {n for n in scale.SCALE_SOLVERS if solvers.info(n).dense}
    assert dense == set(scale.DENSE) and not solvers.info("proxsuite-modules").dense
    assert not solvers.info("qpsolvers:quadprog").certifies_infeasible


def test_a_bare_factory_has_the_templates_traits():
    import solvers
    from solvers.base import Solver

    solvers.register("t-bare", lambda preset="mid", **kw: None)
    try:
        assert solvers.info("t-bare") is Solver
    finally:
        solvers.unregister("t-bare")


# --- extras ---------------------------------------------------------------------------------
def test_a_run_on_workers_without_dask_names_the_extra(monkeypatch):
    from bench.run import executor

    monkeypatch.setitem(sys.modules, "dask", None)  # import dask raises ImportError
    with pytest.raises(ValueError, match=r"dualnet-bench\[dask\]"):
        executor.Dask(1)
