"""A hostile user's inputs, third pass: each is one line `dualnet-bench <cmd>: error: ...`
with exit 2, before any file is touched; never a traceback, a hang or a silent default.

Dask traffic goes only to 127.0.0.1, to servers each test starts and stops itself.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from conftest import TINY_GRID, cli_call

from bench.analysis import results
from bench.cli import run as cli_run
from bench.run import store

pytestmark = pytest.mark.usefixtures("small_grid")


def one_line(code: int, err: str, command: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"dualnet-bench {command}: error: "), err
    return lines[0]


@pytest.fixture
def finished(tmp_path, capsys) -> tuple[Path, bytes]:
    """A finished run's folder and its CSV's bytes."""
    out = tmp_path / "out"
    assert cli_call(["run", *TINY_GRID, "--out", str(out)], capsys)[0] == 0
    return out, (out / store.CSV_NAME).read_bytes()


# --- the grid is checked before a forced run replaces anything ---------------------------------
@pytest.mark.parametrize("extra, words", [
    (["--m", "2"], "from 4 to 64"), (["--m", "65"], "from 4 to 64"),
    (["--m", "4_6_7"], "3 joint counts for k = 1"),
    (["--scenario", "singular", "--count", "1000"], "spans at most"),
    (["--scenario", "real_random", "--m", "5"], "no arm of"),
    (["--solvers", "t-exact,t-exact"], "more than once"),
    (["--presets", "mid,mid"], "more than once"), (["--modes", "cold,cold"], "more than once"),
    (["--scenario", "random,random"], "more than once"),
], ids=lambda a: " ".join(a) if isinstance(a, list) else "")
def test_a_forced_run_with_a_bad_grid_keeps_the_old_rows(finished, capsys, extra, words):
    out, before = finished
    code, err = cli_call(["run", *TINY_GRID, *extra, "--force", "--out", str(out)], capsys)
    assert words in one_line(code, err, "run")
    assert (out / store.CSV_NAME).read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "results.csv"]  # no .bak


def test_a_forced_run_of_a_good_grid_replaces_the_rows(finished, capsys):
    """Near miss of the refusals above: the same --force with a valid grid does replace."""
    out, _ = finished
    assert cli_call(["run", *TINY_GRID, "--force", "--out", str(out)], capsys)[0] == 0
    assert (out / "results.csv.bak").is_file()


def _toml(tmp_path: Path, text: str) -> str:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("text, words", [
    ('[solver_options.osqp]\nbogus_option = 3\n', "unknown osqp option(s) bogus_option"),
    ('[solver_options.nosuch]\nstep = 1\n', "nosuch"),
    ('ks = [1, 8]\nms = [6, [4, 6, 7]]\n', "3 joint counts for k = 1"),
    ("a = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
])
def test_a_bad_config_is_refused_before_the_folder_exists(tmp_path, capsys, text, words):
    out = tmp_path / "out"
    grid = TINY_GRID[:2] + TINY_GRID[6:]  # without --k and --m: the file's ks and ms
    code, err = cli_call(["run", *grid, "--config", _toml(tmp_path, text), "--out", str(out)],
                     capsys)
    assert words in one_line(code, err, "run")
    assert not out.exists()


def test_a_known_solver_option_is_accepted(tmp_path, capsys):
    """Near miss of the option refusal: a real option of the solver runs."""
    out = tmp_path / "out"
    config = _toml(tmp_path, '[solver_options.osqp]\nmax_iter = 400\n')
    grid = [*TINY_GRID[:7], "osqp", *TINY_GRID[8:]]
    assert cli_call(["run", *grid, "--config", config, "--out", str(out)], capsys)[0] == 0


def test_an_endless_config_file_is_read_only_to_its_cap(tmp_path, capsys):
    code, err = cli_call(["run", *TINY_GRID, "--config", "/dev/zero", "--out", str(tmp_path / "o")],
                     capsys)
    assert "not a grid config" in one_line(code, err, "run")


# --- files ----------------------------------------------------------------------------------
def test_a_truncated_gzip_csv_is_one_line(finished, capsys):
    out, before = finished
    (out / store.CSV_NAME).unlink()
    (out / "results.csv.gz").write_bytes(gzip.compress(before)[:200])
    code, err = cli_call(["report", str(out)], capsys)
    assert "damaged or truncated gzip" in one_line(code, err, "report")


@pytest.mark.parametrize("edit, words", [
    (lambda m: {**m, "machine": "a string"}, "machine must be an object"),
    (lambda m: {**m, "config": [1, 2]}, "config must be an object"),
    (lambda m: {**m, "status": 3}, "status must be text"),
    (lambda m: {**m, "machine": {"libraries": [1]}}, "machine.libraries must be an object"),
], ids=["machine", "config", "status", "libraries"])
def test_a_meta_of_the_wrong_types_is_one_line(finished, capsys, edit, words):
    out, _ = finished
    meta = out / store.META_NAME
    meta.write_text(json.dumps(edit(json.loads(meta.read_text()))))
    code, err = cli_call(["report", str(out)], capsys)
    assert words in one_line(code, err, "report")


def test_a_deep_or_huge_meta_is_one_line(finished, capsys, monkeypatch):
    out, _ = finished
    meta = out / store.META_NAME
    meta.write_text("[" * 100_000 + "]" * 100_000)
    assert "nested too deeply" in one_line(*cli_call(["report", str(out)], capsys), "report")
    monkeypatch.setattr(results, "MAX_META_BYTES", 1000)
    meta.write_text(json.dumps({"pad": "x" * 2000}))
    assert "over 0 MB" in one_line(*cli_call(["report", str(out)], capsys), "report")


def test_a_good_meta_reads_back_and_markup_is_inert(finished):
    """Near miss of the refusals above; a tag in a meta string or a CSV cell is escaped."""
    out, _ = finished
    meta_path = out / store.META_NAME
    meta = json.loads(meta_path.read_text())
    meta["machine"]["cpu"] = "<script>alert(1)</script>"
    meta_path.write_text(json.dumps(meta))
    got = results.load_meta(out / store.CSV_NAME)
    assert got["machine"]["cpu"] == "&lt;script&gt;alert(1)&lt;/script&gt;"
    assert got["run_id"] == meta["run_id"]
    text = (out / store.CSV_NAME).read_text().replace(",t-exact,", ",<i>t</i>,")
    (out / store.CSV_NAME).write_text(text)
    assert set(results.load_results(out / store.CSV_NAME)["solver"]) == {"&lt;i&gt;t&lt;/i&gt;"}


def test_the_csv_is_read_in_chunks_with_the_right_lines(finished, monkeypatch):
    """A cell error in the second chunk names its line in the whole file."""
    out, _ = finished
    monkeypatch.setattr(results, "CHUNK_ROWS", 2)
    whole = results.load_results(out / store.CSV_NAME)
    assert len(whole) == 3 and whole["runtime"].dtype.kind == "f"
    lines = (out / store.CSV_NAME).read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[3].split(",")
    cells[header.index("iterations")] = "many"
    lines[3] = ",".join(cells)
    (out / store.CSV_NAME).write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="line 4: column iterations holds 'many'"):
        results.load_results(out / store.CSV_NAME)


def test_an_unfinished_run_is_named_in_the_report_warnings():
    assert results.incomplete_warnings({"status": "finished"}) == []
    assert results.incomplete_warnings({}) == []
    warning, = results.incomplete_warnings({"status": "running"})
    assert "did not finish" in warning and "--resume" in warning


def test_a_symlinked_report_is_refused_and_its_target_untouched(finished, capsys, tmp_path):
    out, _ = finished
    target = tmp_path / "elsewhere.md"
    target.write_text("keep me")
    (out / "report.md").symlink_to(target)
    code, err = cli_call(["report", str(out)], capsys)
    assert "is a symlink" in one_line(code, err, "report")
    assert target.read_text() == "keep me"


# --- precision, export ------------------------------------------------------------------------
@pytest.mark.parametrize("extra, words", [(["--count", "1000000000"], "at most 100"),
                                          (["--k", "1,100000"], "at most 1024")])
def test_precision_counts_are_bounded(tmp_path, capsys, extra, words):
    out = tmp_path / "out"
    code, err = cli_call(["precision", *extra, "--out", str(out)], capsys)
    assert words in one_line(code, err, "precision")
    assert not out.exists()


def test_the_precision_hint_names_a_command_that_works(finished, tmp_path):
    out, _ = finished
    assert cli_run._precision_hint(str(out)) == f"`dualnet-bench report {out}` draws it"
    alone = tmp_path / "alone"
    alone.mkdir()
    hint = cli_run._precision_hint(str(alone))
    assert f"dualnet-bench run --quick --out {alone}" in hint


@pytest.mark.parametrize("module", ["import", "class", "random"])
def test_an_unimportable_module_name_is_refused(tmp_path, capsys, module):
    out = tmp_path / "out"
    code, err = cli_call(["export", "--set", "agreement", "--module", module, "--out", str(out)],
                     capsys)
    assert "could not be imported" in one_line(code, err, "export")
    assert not out.exists()


def test_without_pyarrow_the_export_writes_nothing(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "pyarrow" else real(name, *a))
    out = tmp_path / "out"
    code, err = cli_call(["export", "--set", "agreement", "--out", str(out)], capsys)
    assert "needs pyarrow" in one_line(code, err, "export")
    assert not out.exists()


# --- argparse -----------------------------------------------------------------------------
@pytest.mark.parametrize("argv, command", [
    (["run", "--k", "x"], "run"), (["run", "--bogus"], "run"), (["report", "a", "b"], "report"),
    (["run", "--modes"], "run"), (["precision", "--count", "0"], "precision"),
])
def test_argparse_errors_are_one_line_with_a_pointer_to_help(capsys, argv, command):
    code, err = cli_call(argv, capsys)
    line = one_line(code, err, command)
    assert line.endswith(f"(see `dualnet-bench {command} --help`)")
    assert "usage:" not in err


def test_an_unknown_command_is_one_line(capsys):
    code, err = cli_call(["bogus"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "invalid choice" in err


# --- the ETA --------------------------------------------------------------------------------
def test_the_eta_says_it_is_an_estimate_from_the_mean_job_time():
    from tqdm import tqdm

    line = tqdm.format_meter(2, 4, 10.0, bar_format=cli_run.ETA_FORMAT, unit="job")
    assert "2/4 jobs" in line and "estimated 00:10 left" in line  # (4 - 2) x 10 s / 2


# --- a user's own robot -------------------------------------------------------------------
@pytest.mark.parametrize("starts", ["nominal only", "all"])
def test_the_shipped_pandas_own_urdf_is_placed_where_it_reaches(capsys, monkeypatch, starts):
    """The Panda's URDF (zero pose outside its joint limits) reaches the task from the middle
    of its limits; with only the nominal start (the near miss) it is out of reach."""
    from bench.scenarios import robots as scenario_robots
    from bench.world import models

    if starts == "nominal only":
        monkeypatch.setattr(scenario_robots, "_starts", lambda arm, q_start: [q_start])
    scenario_robots._start.cache_clear()
    spec = models.spec("panda")
    code, err = cli_call(["problems", "--urdf", str(models.robots_dir() / spec.urdf), "--frame",
                      spec.frame, "--count", "2"], capsys)
    scenario_robots._start.cache_clear()
    if starts == "all":
        assert code == 0, err
    else:
        assert "out of reach of" in one_line(code, err, "problems")


# --- found in a pass over every command ---------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["problems", "--scenario", "random", "--count", "1000000000"], "count must be an integer"),
    (["problems", "--scenario", "random", "--k", "100000"], "GB to build"),
    (["problems", "--scenario", "random", "--m", "2"], "from 4 to 64"),
    (["export", "--set", "agreement", "--time-limit-s", "1e308"], "at most 3600 s"),
    (["precision", "--k", ""], "names no team size"),
])
def test_the_other_commands_bound_their_numbers(tmp_path, capsys, argv, words):
    out = ["--out", str(tmp_path / "o")] if argv[0] in ("export", "precision") else []
    code, err = cli_call([*argv, *out], capsys)
    assert words in one_line(code, err, argv[0])
    assert not (tmp_path / "o").exists()
