"""Every command the README and docs/ show in a fenced shell block runs, and every fenced
Python block.

The blocks (```sh, ```bash, ```shell, ```console or unlabelled) are read afresh from
README.md and docs/*.md, so the test follows the README as it changes: each line that starts
with `dualnet-bench` (or `.venv/bin/dualnet-bench`, after an optional `$ `) runs in this
process on a tiny grid (every cell the conftest's small set, `shrink` below), in a scratch
folder where its relative paths land; each `make TARGET` line is checked with `make -n`
(a dry run: the target exists and its recipe expands); `make bench` is left to the lead.
"""

from __future__ import annotations

import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from bench.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]
#: The labels of the fenced blocks read as shell (no label: shell too).
SHELL = ("sh", "bash", "shell", "console", "")
PROGRAMS = ("dualnet-bench", ".venv/bin/dualnet-bench")
#: Flags appended per command (where the example does not give the flag itself) so that the
#: example runs on a tiny grid: (flag, value or None for a switch).
SHRINK: dict[str, list[tuple[str, str | None]]] = {
    "run": [("--count", "2"), ("--repeats", "1"), ("--target-time-s", "0"),
            ("--solvers", "pinv"), ("--presets", "mid"), ("--modes", "cold")],
    "precision": [("--count", "1"), ("--k", "1"), ("--solvers", "pinv")],
    "reproduce": [("--quick", None), ("--solvers", "exact"), ("--periods-ms", "10"),
                  ("--jobs", "1")],
    "check": [("--solvers", "pinv")],
    "problems": [("--count", "2")],
    "realtime": [("--quick", None)],
}


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def fences(text: str) -> list[tuple[str, str]]:
    """(label, body) of each fenced block of `text`, fences paired in order of appearance."""
    out, label, body = [], None, []
    for line in text.splitlines(keepends=True):
        if line.startswith("```"):
            if label is None:
                label, body = line[3:].strip(), []
            else:
                out.append((label, "".join(body)))
                label = None
        elif label is not None:
            body.append(line)
    return out


def commands(text: str) -> list[str]:
    """The command lines of the fenced shell blocks of `text` that start with a program of
    PROGRAMS or `make` (comments dropped, `\\` continuations joined)."""
    out = []
    for label, body in fences(text):
        if label not in SHELL:
            continue
        joined = body.replace("\\\n", " ")
        for line in joined.splitlines():
            line = line.strip().removeprefix("$ ").strip()
            words = shlex.split(line, comments=True) if line else []
            if words and (words[0] in PROGRAMS or words[0] == "make"):
                out.append(shlex.join(words))
    return out


def examples() -> list[tuple[str, str]]:
    found = [(path.relative_to(ROOT).as_posix(), line) for path in documents()
             if path.is_file() for line in commands(path.read_text(encoding="utf-8"))]
    return list(dict.fromkeys(found))


def test_the_extraction_finds_what_a_block_shows():
    """Near miss of the runs below: the parser finds commands and skips prose, comments and
    Python blocks."""
    text = ("Text `dualnet-bench run` inline.\n\n```sh\n$ dualnet-bench run --quick  # ok\n"
            "make test\n# dualnet-bench report\npython x.py\n```\n\n```\ndualnet-bench \\\n"
            "  report results\n```\n\n```python\ndualnet-bench solvers\n```\nIt's prose "
            "(a quote: a fence paired wrongly would read it as a command).\n\n```bash\n"
            "dualnet-bench robots\n```\n")
    assert commands(text) == ["dualnet-bench run --quick", "make test",
                              "dualnet-bench report results", "dualnet-bench robots"]
    assert [label for label, _ in fences(text)] == ["sh", "", "python", "bash"]


def test_the_documents_show_commands():
    lines = [line for _, line in examples()]
    assert any(line.startswith(PROGRAMS) for line in lines), lines


def _value(words: list[str], flag: str) -> str | None:
    for j, word in enumerate(words):
        if word == flag and j + 1 < len(words):
            return words[j + 1]
        if word.startswith(flag + "="):
            return word.split("=", 1)[1]
    return None


def shrink(words: list[str], scratch: Path) -> list[str]:
    """The example's arguments (after the program) on a tiny grid, its paths in `scratch`:
    absolute paths under /tmp move there, a --urdf file that is a placeholder becomes the
    shipped arm whose frame it names (else the Panda)."""
    args = [str(scratch / Path(w).name) if w.startswith("/tmp/") else w for w in words]
    if "--urdf" in args and not Path(_value(args, "--urdf") or "").is_file():
        from bench.world import models

        frame = _value(args, "--frame")
        name = next((n for n, s in models.ROBOTS.items() if s.frame == frame), "panda")
        spec = models.spec(name)
        args[args.index("--urdf") + 1] = str(models.robots_dir() / spec.urdf)
        if frame is None:
            args += ["--frame", spec.frame]
        else:
            args[args.index("--frame") + 1] = spec.frame
    if args and args[0] == "run" and not ({"--scenario", "--quick", "--grid", "--config",
                                           "--urdf"} & set(args)):
        args += ["--scenario", "random", "--k", "1"]
    for flag, value in SHRINK.get(args[0] if args else "", []):
        if flag not in args and not any(a.startswith(flag + "=") for a in args):
            args += [flag] if value is None else [flag, value]
    if args and args[0] == "export" and "--scenario" in args and "--count" not in args:
        args += ["--count", "2"]
    return args


def _results_for(args: list[str], scratch: Path) -> None:
    """A `report DIR` example reports the run an earlier example wrote; where none did
    (examples run one by one), a tiny run writes DIR first."""
    folder = Path(args[1]) if len(args) > 1 and not args[1].startswith("-") else Path("results")
    folder = folder if folder.is_absolute() else scratch / folder
    if not (folder / "results.csv").is_file():
        tiny = ["run", "--scenario", "random", "--k", "1", "--out", str(folder)]
        assert cli.main(shrink(tiny, scratch)) == 0


def _realtime_for(args: list[str], scratch: Path) -> None:
    """A `realtime --report-only --out DIR` example rewrites the report of a measured run: the
    committed run of that name is copied into the scratch folder (a tiny quick run where the
    project commits none)."""
    out = Path(_value(args, "--out") or "results/realtime")
    folder = out if out.is_absolute() else scratch / out
    committed = ROOT / out
    if (committed / "cells.csv").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        for name in ("cells.csv", "meta.json"):
            if (committed / name).is_file():
                shutil.copy(committed / name, folder / name)
    else:
        tiny = [a for a in args if a != "--report-only"]
        assert cli.main(tiny) == 0


@pytest.mark.usefixtures("small_grid")
@pytest.mark.parametrize("where, line", examples(), ids=lambda v: v)
def test_the_example_runs(where, line, tmp_path, monkeypatch):
    words = shlex.split(line)
    if words[0] == "make":
        if words[1:2] == ["bench"]:
            pytest.skip("make bench is the full benchmark (the lead runs it)")
        done = subprocess.run(["make", "-n", *words[1:]], cwd=ROOT, capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, f"{where}: {line}: {done.stderr}"
        return
    monkeypatch.chdir(tmp_path)
    args = shrink(words[1:], tmp_path)
    if args and args[0] == "report":
        _results_for(args, tmp_path)
    if args and args[0] == "realtime" and "--report-only" in args:
        _realtime_for(args, tmp_path)
    try:
        code = cli.main(args)
    except SystemExit as exc:  # --help, or argparse refusing the example
        code = exc.code
    assert code == 0, f"{where}: `{line}` (run as {shlex.join(args)}) exited {code}"


def python_blocks() -> list[tuple[str, int, str]]:
    """(document, block number, code) of every fenced Python block of the documents."""
    out = []
    for path in documents():
        if path.is_file():
            blocks = [body for label, body in fences(path.read_text(encoding="utf-8"))
                      if label == "python"]
            out += [(path.relative_to(ROOT).as_posix(), i, b) for i, b in enumerate(blocks)]
    return out


def test_the_documents_show_python():
    assert any(doc == "README.md" for doc, _, _ in python_blocks())


@pytest.mark.parametrize("doc, number, code", python_blocks(),
                         ids=[f"{d}#{i}" for d, i, _ in python_blocks()])
def test_every_python_block_runs(doc, number, code, tmp_path, monkeypatch, capsys):
    """Each block runs as a reader would paste it (a fresh namespace, a scratch folder) and
    prints what it says it prints."""
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"{doc}, python block {number}", "exec"), {"__name__": "__main__"})
    printed = capsys.readouterr().out
    assert "print(" not in code or printed.strip(), printed
