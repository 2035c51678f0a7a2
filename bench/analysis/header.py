"""The report's conditions: the run's facts, machine, threads, harness overhead, time limit,
hosts, how intervals are drawn, warnings and versions."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from bench.analysis import stats
from bench.analysis.tables import fmt, markdown_table

__all__ = ["header", "versions_frame"]


def header(df: pd.DataFrame, meta: dict, csv_path: Path, time_limit_s: float,
           limit_given: bool, presets: list[str], modes: list[str], hosts: list[str]) -> str:
    """Results, date, machine, BLAS threads, harness overhead, time limit, hosts, intervals,
    warnings, versions (Markdown, without the report's title)."""
    machine = meta.get("machine") or {}
    lines = ["## Measurement conditions", "",
             f"Results: `{csv_path.name}`, {len(df)} rows, {df['problem'].nunique()} problems "
             f"({int((~df.drop_duplicates('problem')['feasible']).sum())} infeasible), "
             f"{df['solver'].nunique()} solvers, presets {', '.join(presets)}, "
             f"modes {', '.join(modes)}.", ""]
    facts = {"date": meta.get("date"), "CPU": machine.get("cpu"), "cores": machine.get("cores"),
             "platform": machine.get("platform"), "Python": machine.get("python"),
             "run wall time [s]": meta.get("wall_s"), "repeats per solve":
             (meta.get("config") or {}).get("repeats")}
    lines += [f"- {key}: {fmt(val) if isinstance(val, float) else val}"
              for key, val in facts.items() if val is not None]
    subsets = (meta.get("config") or {}).get("subsets") or {}
    if subsets:
        lines.append("- slow solvers on an evenly spread subset of each cell (problems per "
                     "cell; their aggregates cover those only): "
                     + ", ".join(f"{n} {c}" for n, c in sorted(subsets.items())))
    blas = meta.get("blas_threads")
    if blas:
        lines.append("- BLAS threads: " + ", ".join(
            f"{b.get('internal_api', '?')} {b.get('num_threads', '?')}" for b in blas))
    overhead = meta.get("harness_overhead") or {}
    if overhead:
        lines.append("- harness overhead (null solver, per solve): " + ", ".join(
            f"{key.removesuffix('_s')} {fmt(val * 1e6)} µs" for key, val in overhead.items()
            if isinstance(val, (int, float))))
    else:
        lines.append("- harness overhead: not recorded in the meta file")
    limit_note = "" if limit_given else " (not in the meta file; qpbenchmark's default)"
    lines += [f"- time limit charged for a failed solve: {time_limit_s:g} s{limit_note}",
              f"- hosts: {'; '.join(hosts)} (times are "
              "compared only within one host and CPU)",
              f"- intervals: 95% percentile bootstrap in brackets, resampling whole problem "
              f"sets (each a trajectory of one team), or blocks of {stats.BLOCK} consecutive "
              f"samples where a group has fewer than {stats.MIN_CLUSTERS} sets; "
              f"{stats.RESAMPLES} resamples, seed {stats.SEED}", ""]
    for warning in df.attrs.get("warnings", []):
        lines.append(f"> Warning: {warning}\n")
    versions = versions_frame(meta)
    if not versions.empty:
        lines.append(f"**Library and backend versions**\n\n"
                     f"{markdown_table(versions, index_name='package')}\n")
    return "\n".join(lines) + "\n"


def versions_frame(meta: dict) -> pd.DataFrame:
    """Library versions (machine.libraries) and each solver's backend versions, one table."""
    found: dict[str, str] = dict((meta.get("machine") or {}).get("libraries") or {})
    for solver, backends in (meta.get("solvers") or {}).items():
        for backend, version in (backends or {}).items():
            if backend != "error":
                found.setdefault(backend, str(version))
            else:
                found[f"{solver} (error)"] = str(version)
    return pd.DataFrame({"version": pd.Series(found, dtype=str)}).sort_index()
