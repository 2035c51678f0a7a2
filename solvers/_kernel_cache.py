"""numba's on-disk cache of this package's compiled kernels, kept in step with all their sources.

numba stamps each cached function with its own source file only ("cache invalidation fails to
recognize changes in symbols defined in a different file", numba's notes on caching), while a
compiled call carries the code of every kernel it calls or inlines from other files
(`solvers._team_kernels`): after an edit of `_dualnet_kernels.py`, or a `git pull` that changes
it, the cached entries of `_team_calls` would still run the old kernels. `refresh` stamps the
cache with a digest of every module here that numba compiles and drops the cached kernels when
that digest changes: once, when the package is imported, before any kernel is loaded.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
#: The stamp's file name, beside the cached kernels.
STAMP = "kernels.stamp"


def sources(package: Path = PACKAGE) -> dict[str, bytes]:
    """The package's modules that compile with numba: name -> source, by name."""
    texts = {p.name: p.read_bytes() for p in sorted(package.glob("*.py"))}
    return {name: text for name, text in texts.items() if b"numba" in text}


def digest(files: dict[str, bytes]) -> str:
    """One digest of the files' names and contents."""
    h = hashlib.sha256()
    for name, text in files.items():
        h.update(name.encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def cache_dir(package: Path = PACKAGE) -> Path:
    """Where numba caches the package's functions: under NUMBA_CACHE_DIR when it is set (as
    numba's `UserProvidedCacheLocator` names it), else the package's own __pycache__."""
    if os.environ.get("NUMBA_CACHE_DIR"):  # numba itself is imported only then
        from numba.core.caching import UserProvidedCacheLocator
        from numba.core.config import CACHE_DIR

        probe = str(package / "__init__.py")
        return Path(CACHE_DIR) / UserProvidedCacheLocator.get_suitable_cache_subpath(probe)
    return package / "__pycache__"


def refresh(package: Path = PACKAGE, where: Path | None = None) -> bool:
    """Drop the cached kernels (numba's *.nbi and *.nbc files) unless the stamp in the cache
    directory names the sources' digest, then write it; True when kernels were dropped. A
    cache that cannot be written (a read-only install) is left alone."""
    where = cache_dir(package) if where is None else where
    stamp, now = where / STAMP, digest(sources(package))
    try:
        if stamp.read_text() == now:
            return False
    except OSError:
        pass  # no stamp yet: whatever is cached may predate any source
    try:
        dropped = list(where.glob("*.nb[ic]"))
        for p in dropped:
            p.unlink(missing_ok=True)
        where.mkdir(parents=True, exist_ok=True)
        tmp = where / f"{STAMP}.{os.getpid()}"
        tmp.write_text(now)
        tmp.replace(stamp)  # atomic: a process beside this one reads one stamp or the other
    except OSError:
        return False
    return bool(dropped)
