"""A run read back: its results CSV (checked cell by cell) and its meta JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from bench.run.rows import BOOLEANS, COLUMNS, CSV_NAME, FLOATS, INTEGERS, KEY, META_NAME, SCHEMA
from solvers.base import PRESETS

#: The three KKT residuals of eq. (6), in qpsolvers' definitions.
RESIDUALS = ("primal_residual", "dual_residual", "duality_gap")


# --- loading ----------------------------------------------------------------------------------
def find_results_csv(results_dir: str | Path) -> Path:
    """The results CSV in `results_dir`: results.csv, else its gzip copy results.csv.gz (how
    the committed reference run is kept), else the only *.csv there (other than a
    work-precision sweep's precision.csv)."""
    folder = Path(results_dir)
    if not folder.is_dir():
        raise ValueError(f"results folder {folder} does not exist; run `dualnet-bench run` first.")
    for name in (CSV_NAME, CSV_NAME + ".gz"):
        if (folder / name).is_file():
            return folder / name
    csvs = sorted(p for p in folder.glob("*.csv") if p.name != "precision.csv")
    if len(csvs) != 1:
        raise ValueError(
            f"expected {CSV_NAME} (or exactly one .csv) in {folder}, found "
            f"{len(csvs)}: {', '.join(p.name for p in csvs) or 'none'}."
        )
    return csvs[0]


def _bools(col: pd.Series) -> pd.Series:
    return col.astype(str).str.lower().isin(("true", "1"))


def load_results(csv_path: str | Path) -> pd.DataFrame:
    """Read a results CSV, refusing one that lacks any of COLUMNS (named in the error).

    Each key (problem, solver, preset, mode) counts once (the last row); success is
    recomputed from the row (`recompute_success`). What was wrong with the file -- duplicate
    keys, NaN runtimes, a success column that disagrees -- is listed in df.attrs["warnings"].
    """
    path = Path(csv_path)
    if not path.is_file():
        raise ValueError(f"no results file at {path}; run `dualnet-bench run` first.")
    try:
        df = pd.read_csv(path, dtype=SCHEMA.read_dtypes)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not a readable CSV ({exc}).") from None
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{path} is not a dualnet-bench results file: it lacks the column(s) "
                         f"{', '.join(missing)}.")
    _check_cells(path, df)
    warnings = []
    dup = df.duplicated(list(KEY), keep="last")
    if dup.any():
        warnings.append(f"{int(dup.sum())} duplicate row(s) of the same (problem, solver, "
                        "preset, mode): each key counts once (its last row).")
        df = df[~dup].reset_index(drop=True)
    for col in BOOLEANS:
        df[col] = _bools(df[col])
    for col in ("host", "cpu"):
        df[col] = df[col].fillna("?")
    df["runtime"] = pd.to_numeric(df["runtime"], errors="coerce")
    nan = df["runtime"].isna()
    if nan.any():
        who = ", ".join(f"{s} {n}" for s, n in df[nan].groupby("solver").size().items())
        warnings.append(f"{int(nan.sum())} row(s) with a NaN runtime ({who}): charged at the "
                        "time limit in the means, left out of medians.")
    success = recompute_success(df)
    if (success != df["success"]).any():
        warnings.append(f"{int((success != df['success']).sum())} row(s) whose success column "
                        "disagrees with the rule recomputed from the row: the recomputed rule "
                        "is used.")
    df["success"] = success
    df.attrs["warnings"] = warnings
    return df


def _check_cells(path: Path, df: pd.DataFrame) -> None:
    """Refuse empty key cells and text in numeric columns, naming the file, column, value."""
    for col in (*KEY, "scenario", "status"):
        empty = df[col].isna() | (df[col].astype(str).str.strip() == "")
        if empty.any():
            raise ValueError(f"{path} line {int(empty.idxmax()) + 2}: column {col} is empty.")
    for col in FLOATS + INTEGERS:
        as_number = pd.to_numeric(df[col], errors="coerce")
        bad = as_number.isna() & df[col].notna()
        if bad.any():
            row = int(bad.idxmax())
            raise ValueError(f"{path} line {row + 2}: column {col} holds {df[col][row]!r}, "
                             "not a number.")


def recompute_success(df: pd.DataFrame) -> pd.Series:
    """metrics.is_success per row: on a feasible problem found and the three residuals
    within the preset's eps_abs; on an infeasible one status "infeasible" and nothing found.
    A preset this version does not know keeps the CSV's own success."""
    tol = df["preset"].map(lambda s: PRESETS[s].eps_abs if s in PRESETS else math.nan)
    ok = df["found"].copy()
    for col in RESIDUALS:
        ok &= pd.to_numeric(df[col], errors="coerce").fillna(math.inf) <= tol
    infeasible_ok = (df["status"] == "infeasible") & ~df["found"]
    rule = ok.where(df["feasible"], infeasible_ok)
    return rule.where(tol.notna(), df["success"]).astype(bool)


def load_meta(csv_path: Path) -> dict:
    """The meta JSON beside the CSV (<stem>.json or meta.json); {} when there is none."""
    for candidate in (csv_path.with_suffix(".json"), csv_path.parent / META_NAME):
        if candidate.is_file():
            try:
                meta = json.loads(candidate.read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(f"{candidate} is not valid JSON ({exc}).") from None
            if not isinstance(meta, dict):
                raise ValueError(f"{candidate} is not a run's meta JSON (an object), but a "
                                 f"{type(meta).__name__}.")
            return meta
    return {}


def time_limit_of(meta: dict) -> float | None:
    """The run's per-solve time limit (runner meta: config.time_limit_s), None if absent."""
    limit = (meta.get("config") or {}).get("time_limit_s", meta.get("time_limit_s"))
    return float(limit) if isinstance(limit, (int, float)) else None
