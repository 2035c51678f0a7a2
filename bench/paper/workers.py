"""Where the reproductions' runs go: the executor's one pool (bench.run.executor.Dask), or this
process. Both reproductions (bench.paper.reproduce, bench.paper.robots) map their runs here."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

from bench.run.executor import Dask, sigterm_as_interrupt

R = TypeVar("R")
T = TypeVar("T")


def run_each(execute: Callable[[R], T], runs: Sequence[R], jobs: int = 1,
             scheduler: str | None = None, progress: Callable[[R], None] | None = None
             ) -> Iterator[tuple[R, T]]:
    """(run, execute(run)) for every run as each finishes: on a Dask cluster of `jobs`
    single-threaded worker processes on this machine (or the one whose scheduler is at
    `scheduler`), in this process for jobs = 1 without a scheduler. Ctrl-C or SIGTERM ends
    the cluster; its workers also die with this process. `execute` must be a module-level
    function (it travels to the workers by name)."""
    if isinstance(jobs, bool) or not (isinstance(jobs, int) and jobs >= 1):
        raise ValueError(f"jobs must be a positive number of worker processes, got {jobs!r}.")
    if scheduler is None and (jobs == 1 or len(runs) <= 1):
        return _in_process(execute, runs, progress)
    return _on_dask(execute, runs, min(jobs, len(runs)), scheduler, progress)


def _in_process(execute: Callable[[R], T], runs: Sequence[R],
                progress: Callable[[R], None] | None) -> Iterator[tuple[R, T]]:
    for run in runs:
        rec = execute(run)
        if progress:
            progress(run)
        yield run, rec


def _on_dask(execute: Callable[[R], T], runs: Sequence[R], jobs: int, scheduler: str | None,
             progress: Callable[[R], None] | None) -> Iterator[tuple[R, T]]:
    with sigterm_as_interrupt(), contextlib.closing(Dask(jobs, scheduler)) as cluster:
        for run, rec in cluster.imap_unordered(execute, runs):
            if progress:
                progress(run)
            yield run, rec
