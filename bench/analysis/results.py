"""A run read back: its results CSV (checked cell by cell) and its meta JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from pandas.api.types import union_categoricals

from bench.measure.metrics import success_rule
from bench.run.rows import (
    BOOLEANS,
    COLUMNS,
    CSV_NAME,
    FLOATS,
    INTEGERS,
    KEY,
    LATER,
    META_NAME,
    SCHEMA,
)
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


#: Rows read at a time: the file streams through in chunks, each checked and converted to
#: its columns' types before the next is read, its text columns as categories (one small code
#: per row: a 10^6-row CSV reads into a few hundred MB).
CHUNK_ROWS = 100_000
#: The columns every load reads: the key, and what success and the warnings are judged by.
NEEDED = (*KEY, "runtime", "found", *RESIDUALS, "bound_violation", "status", "success",
          "feasible")
#: Memory a report takes per row read, beyond what the process holds before it reads
#: (measured by benchmarks/report_scale.py: 0.4 GB peak at 4 x 10^4 rows, 0.8-1.0 GB at 10^6,
#: 450-600 bytes a row; charged here with a margin).
REPORT_ROW_BYTES = 800


def load_results(csv_path: str | Path, columns: Sequence[str] | None = None,
                 memory_bytes: float | None = None) -> pd.DataFrame:
    """Read a results CSV, refusing one that lacks any of COLUMNS (named in the error); text
    columns come back as categoricals.

    `columns` (None: all) reads only those and NEEDED (the file must hold every column all
    the same; the others are neither read nor checked). With `memory_bytes`, reading stops
    with a ValueError (and the estimate) once the rows read would take more than that in a
    report (REPORT_ROW_BYTES each). Each key (problem, solver, preset,
    mode) counts once (the last row); success is recomputed from the row
    (`recompute_success`). What was wrong with the file -- duplicate keys, NaN runtimes, a
    success column that disagrees -- is listed in df.attrs["warnings"].
    """
    path = Path(csv_path)
    if not path.is_file():
        raise ValueError(f"no results file at {path}; run `dualnet-bench run` first.")
    wanted = COLUMNS if columns is None else tuple(c for c in COLUMNS
                                                   if c in set(columns) | set(NEEDED))
    df = _read_chunked(path, wanted, memory_bytes)
    warnings = []
    dup = df.duplicated(list(KEY), keep="last")
    if dup.any():
        warnings.append(f"{int(dup.sum())} duplicate row(s) of the same (problem, solver, "
                        "preset, mode): each key counts once (its last row).")
        df = df[~dup].reset_index(drop=True)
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


def _read_chunked(path: Path, wanted: Sequence[str], memory_bytes: float | None = None
                  ) -> pd.DataFrame:
    """The `wanted` columns of the CSV, read CHUNK_ROWS rows at a time, each chunk checked
    (`_check_cells`), typed (`_typed`) and its cost checked (`_check_fits`) as it comes; a
    truncated or damaged gzip copy is one ValueError."""
    import zlib

    chunks = []
    try:  # each chunk's index goes on from the last one's: a row's index is its place
        _check_header(path, pd.read_csv(path, nrows=0).columns)
        dtypes = {c: t for c, t in SCHEMA.read_dtypes.items() if c in wanted}
        with pd.read_csv(path, dtype=dtypes, chunksize=CHUNK_ROWS,
                         usecols=lambda c: c in wanted) as reader:
            for chunk in reader:
                chunks.append(_typed(path, chunk, wanted))
                _check_fits(path, sum(len(c) for c in chunks), memory_bytes)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not a readable CSV ({exc}).") from None
    except (EOFError, zlib.error, OSError) as exc:  # gzip: cut short, or not gzip at all
        if isinstance(exc, OSError) and not path.name.endswith(".gz"):
            raise
        raise ValueError(f"{path} is a damaged or truncated gzip file ({exc}); rerun the run "
                         "or restore the file.") from None
    if not chunks:
        raise ValueError(f"{path} is not a readable CSV (no rows).")
    return _concat(chunks)


def _check_fits(path: Path, rows: int, memory_bytes: float | None) -> None:
    need = rows * REPORT_ROW_BYTES
    if memory_bytes is not None and need > memory_bytes:
        raise ValueError(f"{path} holds at least {rows} rows: a report of them needs about "
                         f"{need / 2**30:.2g} GB ({REPORT_ROW_BYTES} bytes a row, estimated), "
                         f"more than the {memory_bytes / 2**30:.2g} GB available; report a "
                         "smaller run, or on a machine with more free memory.")


def _check_header(path: Path, header: pd.Index) -> None:
    missing = [c for c in COLUMNS if c not in header and c not in LATER]
    if missing:
        raise ValueError(f"{path} is not a dualnet-bench results file: it lacks the column(s) "
                         f"{', '.join(missing)}.")


def _concat(chunks: list[pd.DataFrame]) -> pd.DataFrame:
    """The chunks one after the other; categorical columns joined over the union of their
    categories (sorted, so grouping orders them as it orders text)."""
    if len(chunks) == 1:
        return chunks[0]
    out = {}
    for col in chunks[0].columns:
        parts = [c[col] for c in chunks]
        if isinstance(parts[0].dtype, pd.CategoricalDtype):
            out[col] = pd.Series(union_categoricals(parts, sort_categories=True))
        else:
            out[col] = pd.concat(parts, ignore_index=True)
    return pd.DataFrame(out)


def _typed(path: Path, df: pd.DataFrame, wanted: Sequence[str] = COLUMNS) -> pd.DataFrame:
    """One chunk with every `wanted` column present, checked, and as its type: numbers,
    booleans, text as categories (host and cpu "?" where empty)."""
    for col in LATER:
        if col not in df.columns and col in wanted:
            df[col] = math.nan
    _check_cells(path, df)
    for col in BOOLEANS:
        if col in df.columns:
            df[col] = _bools(df[col])
    for col in FLOATS:
        if col in df.columns:
            df[col] = pd.to_numeric(df[col], errors="coerce")
    for col in ("host", "cpu"):
        if col in df.columns:
            df[col] = df[col].fillna("?")
    for col in SCHEMA.text:
        if col not in df.columns:
            continue
        marked = df[col].str.contains(MARKUP, regex=True, na=False)
        if marked.any():
            df.loc[marked, col] = df.loc[marked, col].map(_inert)
        df[col] = df[col].astype("category")
    return df[[c for c in wanted if c in df.columns]]


#: Characters that make text markup in Markdown and HTML: a cell or meta string holding any is
#: read back with them escaped, so the report (its headings and header lines too) shows it as
#: text and never as a tag.
MARKUP = r"[<>&]"


def _inert(value: object) -> object:
    import html

    return html.escape(value, quote=False) if isinstance(value, str) else value


def _inert_all(value: object) -> object:
    """`value` with every string in it (keys and values, at any depth) made `_inert`."""
    if isinstance(value, dict):
        return {_inert(k): _inert_all(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_inert_all(v) for v in value]
    return _inert(value)


def _check_cells(path: Path, df: pd.DataFrame) -> None:
    """Refuse empty key cells and text in numeric columns, naming the file, column, value
    (`df`'s index counts the file's rows from 0)."""
    for col in (c for c in (*KEY, "scenario", "status") if c in df.columns):
        empty = df[col].isna() | (df[col].astype(str).str.strip() == "")
        if empty.any():
            raise ValueError(f"{path} line {int(empty.idxmax()) + 2}: column {col} is empty.")
    for col in (c for c in FLOATS + INTEGERS if c in df.columns):
        as_number = pd.to_numeric(df[col], errors="coerce")
        bad = as_number.isna() & df[col].notna()
        if bad.any():
            row = int(bad.idxmax())
            raise ValueError(f"{path} line {row + 2}: column {col} holds {df[col][row]!r}, "
                             "not a number.")


def recompute_success(df: pd.DataFrame) -> pd.Series:
    """`bench.measure.metrics.success_rule` per row, the rule the harness judged each solve
    by: on a feasible problem found, status "optimal", and the three residuals of eq. (6) and
    the bound violation within the preset's eps_abs; on an infeasible one status "infeasible"
    and nothing found. A preset this version does not know keeps the CSV's own success."""
    tol = df["preset"].map({name: p.eps_abs for name, p in PRESETS.items()}).astype(float)
    rule = success_rule(df["found"], df["status"], df["primal_residual"], df["dual_residual"],
                        df["duality_gap"], df["bound_violation"], df["feasible"],
                        tol.to_numpy())
    return pd.Series(rule, index=df.index).where(tol.notna(), df["success"]).astype(bool)


#: Largest meta JSON read, bytes (a run writes a few kB; anything this size is not one).
MAX_META_BYTES = 16 * 2**20
#: Fields of a run's meta that are objects, and those that are text (as bench.run.store
#: writes them): a meta JSON with another type there is refused, not half read.
META_OBJECTS = ("machine", "config", "solvers", "timing", "harness_overhead", "conditions")
META_TEXT = ("run_id", "status", "started", "date")


def load_meta(csv_path: Path) -> dict:
    """The meta JSON beside the CSV (<stem>.json or meta.json); {} when there is none. It is
    read up to MAX_META_BYTES, and its known fields must have the types the runner writes."""
    for candidate in (csv_path.with_suffix(".json"), csv_path.parent / META_NAME):
        if candidate.is_file():
            with open(candidate, "rb") as f:
                data = f.read(MAX_META_BYTES + 1)
            if len(data) > MAX_META_BYTES:
                raise ValueError(f"{candidate} is over {MAX_META_BYTES // 2**20} MB: not a "
                                 "run's meta JSON.")
            try:
                meta = json.loads(data)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise ValueError(f"{candidate} is not valid JSON ({exc}).") from None
            except RecursionError:
                raise ValueError(f"{candidate} is nested too deeply to be a run's meta "
                                 "JSON.") from None
            _check_meta(candidate, meta)
            return _inert_all(meta)
    return {}


def _check_meta(path: Path, meta: object) -> None:
    if not isinstance(meta, dict):
        raise ValueError(f"{path} is not a run's meta JSON (an object), but a "
                         f"{type(meta).__name__}.")
    for fields, kind, word in ((META_OBJECTS, dict, "an object"), (META_TEXT, str, "text")):
        for key in fields:
            if meta.get(key) is not None and not isinstance(meta[key], kind):
                raise ValueError(f"{path}: {key} must be {word}, got a "
                                 f"{type(meta[key]).__name__}.")
    libraries = (meta.get("machine") or {}).get("libraries")
    if libraries is not None and not isinstance(libraries, dict):
        raise ValueError(f"{path}: machine.libraries must be an object, got a "
                         f"{type(libraries).__name__}.")


def incomplete_warnings(meta: dict) -> list[str]:
    """A warning for a run that did not finish (meta status other than "finished": stopped,
    crashed or still running), so a report of its rows says they are a part."""
    status = meta.get("status")
    if not meta or status == "finished":
        return []
    return [f"the run that wrote these results did not finish (meta status {status!r}): the "
            "tables cover only the rows it wrote; rerun its command with --resume to "
            "complete it."]


def time_limit_of(meta: dict) -> float | None:
    """The run's per-solve time limit (runner meta: config.time_limit_s), None if absent."""
    limit = (meta.get("config") or {}).get("time_limit_s", meta.get("time_limit_s"))
    return float(limit) if isinstance(limit, (int, float)) else None
