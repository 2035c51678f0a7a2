"""numba's cache of the kernels follows every kernel source (`solvers._kernel_cache`): a change
in any module that numba compiles drops the cached code, nothing else does."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from solvers import _kernel_cache as cache


def _package(tmp_path: Path) -> tuple[Path, Path]:
    package, where = tmp_path / "pkg", tmp_path / "pkg" / "__pycache__"
    where.mkdir(parents=True)
    (package / "kernels.py").write_text("from numba import njit\n")
    (package / "calls.py").write_text("import numba\n")
    (package / "plain.py").write_text("x = 1\n")
    return package, where


def _cached(where: Path) -> list[Path]:
    files = [where / "calls.f-10.py311.nbi", where / "calls.f-10.py311.1.nbc"]
    for p in files:
        p.write_bytes(b"compiled")
    return files


def test_a_kernel_source_change_drops_the_cached_kernels(tmp_path):
    package, where = _package(tmp_path)
    first = _cached(where)
    assert cache.refresh(package, where)  # no stamp yet: the cache may predate any source
    assert not any(p.exists() for p in first)
    again = _cached(where)
    assert not cache.refresh(package, where)  # the stamp matches: kept
    assert all(p.exists() for p in again)
    (package / "kernels.py").write_text("from numba import njit\n# an edit\n")
    assert cache.refresh(package, where)  # another file's kernel changed: dropped
    assert not any(p.exists() for p in again)
    kept = _cached(where)
    (package / "plain.py").write_text("x = 2\n")  # not compiled by numba: kept
    assert not cache.refresh(package, where)
    assert all(p.exists() for p in kept)


def test_the_digest_covers_every_compiled_source(tmp_path):
    package, _ = _package(tmp_path)
    assert list(cache.sources(package)) == ["calls.py", "kernels.py"]
    before = cache.digest(cache.sources(package))
    (package / "calls.py").write_text("import numba  \n")  # one byte more
    assert cache.digest(cache.sources(package)) != before


@pytest.mark.skipif(bool(os.environ.get("NUMBA_CACHE_DIR")), reason="the cache is elsewhere")
def test_the_package_cache_is_stamped_with_its_sources():
    stamp = cache.PACKAGE / "__pycache__" / cache.STAMP
    assert stamp.read_text() == cache.digest(cache.sources())
    assert {"_dualnet_kernels.py", "_team_kernels.py", "_team_calls.py"} <= set(cache.sources())
