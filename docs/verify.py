"""`make docs`: the README and docs/ say only what the code and the committed runs say.

Two checks, both from the files alone:

- Every command quoted in a fenced block or an inline code span (`dualnet-bench CMD ...`,
  `.venv/bin/python benchmarks/NAME.py ...`) exists, its `--help` exits 0, and every option it
  quotes (`--name`) is one that `--help` lists.
- Every generated block, written as

      <!-- include results/report.md#Verdict -->
      ... (a copy of that section of the committed file) ...
      <!-- end include -->

  holds exactly the section of the committed file it names (the heading's text after the `#`;
  the section runs to the next heading of the same or a higher level, and a page title's to
  its first subsection). So every number
  in the README's verdict comes from a committed file. `#**Label**` names instead the paragraph
  that opens with that bold label (and its list). `--write` refreshes the copies.

Exit 1 with one line per problem; 0 when all hold.
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VENV_BIN = ROOT / ".venv" / "bin"
FENCE = re.compile(r"^```[a-z]*\n(.*?)^```", re.M | re.S)
SPAN = re.compile(r"`([^`\n]+)`")
INCLUDE = re.compile(r"<!-- include (\S+?)#(.+?) -->\n(.*?)<!-- end include -->\n", re.S)
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def commands(text: str) -> list[str]:
    """The dualnet-bench and benchmark commands quoted in fenced blocks and code spans."""
    lines = [ln for block in FENCE.findall(text) for ln in block.splitlines()]
    lines += SPAN.findall(FENCE.sub("", text))
    found = []
    for line in lines:
        line = line.split("#", 1)[0].strip()
        line = line.removeprefix(".venv/bin/").removeprefix("$ ")
        if line.startswith(("dualnet-bench ", "python benchmarks/")) and "<" not in line:
            found.append(line)
    return found


def _argv(command: str) -> tuple[list[str], list[str]] | None:
    """(the argv that asks for help, the options the command quotes), or None if unparsable."""
    try:
        words = shlex.split(command)
    except ValueError:
        return None
    if words[0] == "python":
        return [str(VENV_BIN / "python"), words[1], "--help"], OPTION.findall(command)
    sub = [w for w in words[1:2] if not w.startswith("-")]
    return [str(VENV_BIN / "dualnet-bench"), *sub, "--help"], OPTION.findall(command)


@cache
def help_text(argv: tuple[str, ...]) -> tuple[int, str]:
    done = subprocess.run(list(argv), capture_output=True, text=True, timeout=120, cwd=ROOT)
    return done.returncode, done.stdout + done.stderr


def check_command(page: Path, command: str) -> list[str]:
    parsed = _argv(command)
    if parsed is None:
        return [f"{page.name}: cannot parse `{command}`"]
    argv, options = parsed
    code, text = help_text(tuple(argv))
    if code != 0:
        return [f"{page.name}: `{' '.join(argv[1:])}` exits {code} (quoted as `{command}`)"]
    listed = set(OPTION.findall(text))
    return [f"{page.name}: `{command}` quotes {opt}, which its --help does not list"
            for opt in options if opt not in listed and opt != "--help"]


def paragraph(lines: list[str], label: str) -> str:
    """The block that opens with the bold `label` (its first line that starts with it), with
    the list that follows it, up to the next table, heading or bold label."""
    start = next(i for i, line in enumerate(lines) if line.startswith(label))
    end = next((j for j in range(start + 1, len(lines))
                if lines[j].startswith(("|", "#", "**", "!["))), len(lines))
    return "".join(lines[start:end]).strip("\n") + "\n"


def section(path: Path, heading: str) -> str:
    """The section of a Markdown file under `heading` (without the heading line), or, for a
    `heading` that starts with `**`, the paragraph that opens with that bold label."""
    lines = path.read_text().splitlines(keepends=True)
    if heading.startswith("**"):
        try:
            return paragraph(lines, heading)
        except StopIteration:
            raise LookupError(f"{path.relative_to(ROOT)} has no paragraph '{heading}'") from None
    for i, line in enumerate(lines):
        level = len(line) - len(line.lstrip("#"))
        if level and line[level:].strip() == heading:
            stop = max(level, 2)  # a page title's section runs to its first subsection
            end = next((j for j in range(i + 1, len(lines))
                        if 0 < len(lines[j]) - len(lines[j].lstrip("#")) <= stop), len(lines))
            return "".join(lines[i + 1:end]).strip("\n") + "\n"
    raise LookupError(f"{path.relative_to(ROOT)} has no heading '{heading}'")


def check_includes(page: Path, write: bool) -> list[str]:
    text = page.read_text()
    problems: list[str] = []

    def refresh(match: re.Match) -> str:
        source, heading, held = match.groups()
        try:
            fresh = section(ROOT / source, heading)
        except (OSError, LookupError) as exc:
            problems.append(f"{page.name}: include {source}#{heading}: {exc}")
            return match.group(0)
        if fresh != held and not write:
            problems.append(f"{page.name}: the copy of {source}#{heading} differs from the "
                            "committed file (run `make docs-write`)")
        return f"<!-- include {source}#{heading} -->\n{fresh}<!-- end include -->\n"

    new = INCLUDE.sub(refresh, text)
    if write and new != text:
        page.write_text(new)
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="refresh the generated copies")
    args = parser.parse_args(argv)
    problems = []
    for page in PAGES:
        problems += check_includes(page, args.write)
        for command in dict.fromkeys(commands(page.read_text())):
            problems += check_command(page, command)
    for line in problems:
        print(line)
    print(f"docs: {len(PAGES)} pages, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
