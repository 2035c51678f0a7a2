"""What `dualnet-bench report` costs on a large results CSV: wall time and peak memory.

Builds a results folder of `--rows` rows (default 10^6) by replicating a committed run
(`--source`, default results/: its results.csv or results.csv.gz and meta.json) with distinct
set names: replica r renames every problem 'random-k2-m6-seed1-b0.5-0094' to
'random-k2-m6-seed1-b0.5-x<r>-0094', so the copy looks like a grid of more sets (each a new
cluster of the bootstrap), not duplicate keys. The last replica is cut to reach the row count.
Then it runs `python -m bench.cli report DIR` in a subprocess and prints its wall time, its
peak resident memory (getrusage RUSAGE_CHILDREN ru_maxrss) and the load (/proc/loadavg) before
and after. Prints, asserts nothing.

    .venv/bin/python benchmarks/report_scale.py [--rows 1000000] [--scratch DIR] [--keep]
"""

from __future__ import annotations

import argparse
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
#: The trailing sample index of a problem name (what `bench.analysis.stats.trajectory` strips).
SAMPLE = re.compile(r"-(\d+)$")


def _source_csv(source: Path) -> Path:
    for name in ("results.csv", "results.csv.gz"):
        if (source / name).is_file():
            return source / name
    raise SystemExit(f"report_scale: error: no results.csv(.gz) in {source}.")


def build(source: Path, folder: Path, rows: int) -> int:
    """Write folder/results.csv of `rows` rows (replicas of the source with renamed sets) and
    copy its meta.json; returns the number of replicas."""
    base = pd.read_csv(_source_csv(source), dtype=str, keep_default_na=False)
    folder.mkdir(parents=True, exist_ok=True)
    if (source / "meta.json").is_file():
        shutil.copy(source / "meta.json", folder / "meta.json")
    replicas = -(-rows // len(base))
    out = folder / "results.csv"
    written = 0
    for r in range(replicas):
        part = base.iloc[: rows - written].copy()
        part["problem"] = part["problem"].str.replace(SAMPLE, rf"-x{r}-\1", regex=True)
        part.to_csv(out, mode="w" if r == 0 else "a", header=r == 0, index=False)
        written += len(part)
    return replicas


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def measure(folder: Path) -> tuple[float, float, int]:
    """(wall s, peak RSS MiB of the report's process, its exit code)."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "report", str(folder)], cwd=ROOT,
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode:
        print(proc.stdout + proc.stderr, file=sys.stderr)
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    return wall, peak_kib / 1024, proc.returncode


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=10**6, help="rows of the built CSV")
    p.add_argument("--source", type=Path, default=ROOT / "results",
                   help="folder of the run to replicate (default: results/)")
    p.add_argument("--scratch", type=Path, default=None,
                   help="folder to build in (default: a temporary one, removed after)")
    p.add_argument("--keep", action="store_true", help="keep the scratch folder")
    args = p.parse_args(argv)
    scratch = args.scratch or Path(tempfile.mkdtemp(prefix="report_scale_"))
    folder = scratch / f"rows_{args.rows}"
    try:
        t0 = time.perf_counter()
        replicas = build(args.source, folder, args.rows)
        size = (folder / "results.csv").stat().st_size / 2**20
        print(f"built {folder}: {args.rows} rows ({replicas} replicas of {args.source}), "
              f"{size:.0f} MiB, in {time.perf_counter() - t0:.1f} s")
        print(f"load before: {_load()}")
        wall, peak, rc = measure(folder)
        print(f"load after: {_load()}")
        print(f"report: exit {rc}, wall {wall:.1f} s, peak RSS {peak:.0f} MiB "
              f"(getrusage RUSAGE_CHILDREN ru_maxrss)")
        return rc
    finally:
        if not args.keep and args.scratch is None:
            shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
