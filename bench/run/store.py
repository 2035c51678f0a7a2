"""The results file: rows (schema: bench.run.rows.Row), writer, resume, lock (the meta JSON:
bench.run.meta)."""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from bench.measure import metrics
from bench.measure.timing import Timing
from bench.names import m_label
from bench.run.rows import BOOLEANS, COLUMNS, CSV_NAME, FLOATS, INTEGERS, KEY, META_NAME, Row  # noqa: F401  (the folder's file names)
from solvers.base import STATUSES, Result


def _extra(result: Result, key: str) -> float:
    value = result.extras.get(key)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _median(values: list[float]) -> float:
    """Median of the finite values (NaN where none: a backend that reports no time)."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def make_row(problem: str, scenario: str, item, solver_name: str, preset: str, mode: str,
             timing: Timing) -> dict[str, Any]:
    """One CSV row: the metrics of the last Result, medians (and p95) over the timed calls."""
    qp, result = item.qp, timing.result
    feasible = item.solution is not None
    m = metrics.evaluate(qp, result, item.solution, preset)
    reason = timing.reason
    if result.x is not None and metrics.usable_x(qp, result.x) is None:
        reason = (reason + "; " if reason else "") + "x has the wrong size or NaN/inf entries"
    runtimes = [v for v in timing.runtime if math.isfinite(v)]
    return Row(
        problem=problem, solver=solver_name, preset=preset, runtime=_median(timing.runtime),
        found=bool(result.found), primal_residual=m.primal_residual,
        dual_residual=m.dual_residual, duality_gap=m.duality_gap, scenario=scenario, k=qp.k,
        m=m_label(qp.ms), n=qp.n, mode=mode, call_time=_median(timing.call_time),
        prepare_time=_median(timing.prepare_time), solve_time=_median(timing.solve_time),
        runtime_p95=float(np.percentile(runtimes, 95)) if runtimes else math.nan,
        repeats=timing.repeats, iterations=int(result.iterations),
        time_eps=_extra(result, "time_eps"), latency=_extra(result, "latency"),
        peak_memory=timing.peak_memory, optimality_gap=m.optimality_gap, x_error=m.x_error,
        bound_violation=m.bound_violation, status=result.status,
        success=metrics.is_success(result.found, m, preset, feasible, result.status),
        found_disagrees=metrics.found_disagrees(result.found, m, preset, feasible,
                                                 result.status),
        feasible=feasible, margin=float(getattr(item, "margin", math.nan)),
        kappa_free=float(getattr(item, "kappa_free", math.nan)),
        duals=m.duals, host=timing.host, cpu=timing.cpu,
        reason=reason.replace("\n", " "),
    ).as_dict()


def csv_line(values: Iterable[Any]) -> bytes:
    """One CSV record, newline-terminated, as UTF-8."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue().encode("utf-8")


class RowWriter:
    """Appends rows to the CSV, each row one whole line written, flushed and fsynced before the
    next: a killed run leaves only whole rows, and a failed write (a full disk) is cut back to
    the last whole row, so the file stays resumable. A symlinked CSV is refused."""

    def __init__(self, path: Path, resume: bool, done: set[tuple[str, ...]] | None = None
                 ) -> None:
        self.path = path
        if done is None:
            done = read_done(path) if resume and _exists(path) else set()
        self.done = set(done)
        mode = os.O_APPEND if resume else os.O_TRUNC
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | mode, 0o644)
        except OSError as exc:
            raise ValueError(f"cannot open {path} for writing ({_why(exc)}).") from None
        self.rows = len(self.done)
        if os.fstat(self._fd).st_size == 0:
            self._write(csv_line(COLUMNS))

    def _write(self, data: bytes) -> None:
        good = os.lseek(self._fd, 0, os.SEEK_END)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
            os.fsync(self._fd)
        except OSError as exc:
            try:
                os.ftruncate(self._fd, good)  # never leave half a row behind
            except OSError:
                pass
            raise ValueError(f"could not write a row to {self.path} ({_why(exc)}); its "
                             f"{self.rows} finished rows are kept: fix that and rerun with "
                             "--resume.") from None

    def write(self, row: dict[str, Any]) -> None:
        self._write(csv_line(row[c] for c in COLUMNS))
        self.done.add(tuple(str(row[c]) for c in KEY))
        self.rows += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _exists(path: Path) -> bool:
    return os.path.lexists(path)


def results_dir(out: str | os.PathLike) -> Path:
    """The results folder, made if missing; one line (ValueError) when it cannot be: a file
    in the way, no permission, a read-only or special file system, a name too long."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ValueError(f"the results folder {out} is a file, not a folder.") from None
    except OSError as exc:
        raise ValueError(f"cannot make the results folder {out} ({_why(exc)}).") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"the results folder {out} is not writable.")
    return out


def has_rows(path: Path) -> bool:
    """Whether the file at `path` holds anything but the header (a fresh run would lose it)."""
    try:
        size = os.stat(path, follow_symlinks=False).st_size
    except FileNotFoundError:
        return False
    header = csv_line(COLUMNS)
    if size not in (0, len(header)):
        return True
    return size > 0 and _read_text(path).encode() != header


#: Lock file descriptors this process holds; a forked child closes its copies.
_HELD: set[int] = set()


def _close_held_in_child() -> None:
    for fd in list(_HELD):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_held_in_child)


class ResultsLock:
    """`<csv>.lock`, held through an exclusive flock on it: the kernel gives it to one process
    at a time and frees it when that process dies, so a stale lock (a killed run) is simply
    taken and a live one never is. The file holds the owner's host and PID for the message.
    A lock replaced or removed between open and flock is opened again."""

    def __init__(self, csv_path: Path) -> None:
        self.path = Path(str(csv_path) + ".lock")
        self._fd = -1
        for _ in range(20):
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _read_fd(fd).strip() or "unknown PID"
                os.close(fd)
                raise ValueError(
                    f"another run ({_owner(owner)}) is writing {csv_path}; wait for it to finish "
                    f"or choose another --out.") from None
            if self._same_file(fd):
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{platform.node()} {os.getpid()}\n".encode(), 0)
                self._fd = fd
                _HELD.add(fd)
                return
            os.close(fd)  # released and removed by its owner meanwhile: take the new one
        raise ValueError(f"could not take the lock {self.path}; another run keeps making it.")

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise ValueError(f"cannot make the lock {self.path} ({_why(exc)}); a symlinked "
                             "or unwritable results folder is refused.") from None

    def _same_file(self, fd: int) -> bool:
        try:
            st = os.stat(self.path, follow_symlinks=False)
        except FileNotFoundError:
            return False
        mine = os.fstat(fd)
        return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)

    def release(self) -> None:
        if self._fd >= 0:
            try:
                self.path.unlink(missing_ok=True)  # unlinked while held: no one takes it half-way
            finally:
                _HELD.discard(self._fd)
                os.close(self._fd)
                self._fd = -1


def _read_fd(fd: int) -> str:
    try:
        return os.pread(fd, 200, 0).decode("utf-8", "replace")
    except OSError:
        return ""


def _owner(stamp: str) -> str:
    host, _, pid = stamp.partition(" ")
    return f"PID {pid} on {host}" if pid else stamp


def read_done(path: Path, allowed: dict[str, set[str]] | None = None) -> set[tuple[str, ...]]:
    """Keys of the finished rows of a results CSV, parsed strictly: the header of this version,
    whole lines, closed quotes, every key cell filled and unique, numbers in the numeric
    columns, True/False in the boolean ones, a known status. `allowed` maps a column to the
    values this run may have written there: a row with another value is another run's."""
    text = _read_text(path)
    if text and not text.endswith("\n"):
        raise ValueError(f"{path} ends in a partial line (an interrupted write?); remove that "
                         "line or start a fresh run without --resume.")
    try:
        rows = list(csv.reader(io.StringIO(text), strict=True))
    except csv.Error as exc:
        raise ValueError(f"{path} is not a well-formed CSV ({exc}; an unclosed quote?); "
                         "cannot resume it.") from None
    if not rows or tuple(rows[0]) != COLUMNS:
        raise ValueError(f"{path} does not have the results header of this version; "
                         "resume only a CSV written by `dualnet-bench run`.")
    bad = [i + 1 for i, r in enumerate(rows[1:], start=1) if len(r) != len(COLUMNS)]
    if bad:
        raise ValueError(f"{path} has malformed rows at line(s) {bad[:5]}; cannot resume it.")
    seen: dict[tuple[str, ...], int] = {}
    for line, values in enumerate(rows[1:], start=2):
        row = dict(zip(COLUMNS, values, strict=True))
        _check_row(path, line, row, allowed or {})
        key = tuple(row[c] for c in KEY)
        if key in seen:
            raise ValueError(f"{path} has the row {key} twice (lines {seen[key]} and {line}); "
                             "cannot resume it.")
        seen[key] = line
    return set(seen)


def _read_text(path: Path) -> str:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise ValueError(f"cannot read {path} ({_why(exc)}); a symlinked results file is "
                         "refused.") from None
    with os.fdopen(fd, "rb") as f:
        data = f.read()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not UTF-8 text (byte {exc.start}); cannot resume it.") \
            from None


def _check_row(path: Path, line: int, row: dict[str, str], allowed: dict[str, set[str]]) -> None:
    def refuse(column: str, what: str) -> ValueError:
        return ValueError(f"{path} line {line}: column {column} holds {row[column]!r}, "
                          f"{what}; cannot resume it.")

    for column in KEY + ("scenario", "status"):
        if not row[column].strip():
            raise refuse(column, "an empty cell")
    for column in FLOATS:
        try:
            float(row[column])
        except ValueError:
            raise refuse(column, "not a number") from None
    for column in INTEGERS:
        if not row[column].lstrip("-").isdigit():
            raise refuse(column, "not an integer")
    for column in BOOLEANS:
        if row[column] not in ("True", "False"):
            raise refuse(column, "not True or False")
    if row["status"] not in STATUSES:
        raise refuse("status", f"not one of {', '.join(STATUSES)}")
    for column, values in allowed.items():
        if row[column] not in values:
            raise refuse(column, "which this run does not make (a row of another run)")


def write_json(path: Path, data: Any) -> Path:
    """Write JSON atomically: a temporary file beside `path`, fsynced, renamed over it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
        try:
            view = memoryview((json.dumps(data, indent=2, default=str) + "\n").encode())
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ValueError(f"cannot write {path} ({_why(exc)}).") from None
    return path
