"""Calling a compiled function on a caller's arrays: numba's type dispatch on their exact
types (its fastest match), compiling only the kinds of input accepted here (float64 arrays of
the right dimensions, per-arm tuples of them) and refusing the rest, so the caller's own
Python path answers those (and names what is wrong). Used by `solvers.team_api`.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numba import types
from numba.core.registry import CPUDispatcher

_F64 = np.dtype(np.float64)
#: float64 arrays of any layout, read-only or not, by dimensions.
READ = {d: types.Array(types.float64, d, "A", readonly=True) for d in (1, 2)}
#: The most arms whose per-arm tuples `given` compiles a call for: numba compiles one per team
#: size (then caches it), in a time that grows with it (measured here, the network's call on
#: top of its kernels: k = 16 8 s, 32 12 s, 64 22 s, 128 62 s, 256 233 s; numba refuses tuples
#: of 1000 or more), so larger teams take the caller's Python copy-in instead (k = 64: that
#: copy-in ~2x the compiled one's ~40 us).
MAX_ARMS = 64


def compiled(kernel: CPUDispatcher, args: tuple) -> Any:
    """The compiled function of `kernel` for the types of `args` (compiled here if new):
    calling it skips numba's per-call type dispatch (~0.3 us)."""
    sig = tuple(numba.typeof(a) for a in args)
    if sig not in kernel.overloads:
        kernel.compile(sig)
    return kernel.overloads[sig].entry_point


#: Calls on a caller's arrays whose compilation `given` has closed: numba's type
#: dispatch picks a compiled version (exact types: its fastest match) or refuses with a
#: TypeError, instead of compiling one for whatever it is given. By id: hashing a dispatcher
#: costs ~1 us (callers keep their own flag for the per-call path).
_CLOSED: set[int] = set()


def _array_type(value: Any, ndim: int) -> types.Array | None:
    """numba's type of a float64 array of `ndim` dimensions (any layout), else None."""
    if type(value) is np.ndarray and value.dtype == _F64 and value.ndim == ndim:
        return numba.typeof(value)
    return None


def _caller_type(value: Any, ndim: int, k: int) -> types.Type | None:
    """numba's type for a tuple of k float64 arrays of `ndim` dimensions: their own type
    where they share one, any layout where they differ; None for anything else."""
    if type(value) is not tuple or len(value) != k or k > MAX_ARMS:
        return None
    kinds = {_array_type(p, ndim) for p in value}
    if None in kinds:
        return None
    return types.UniTuple(kinds.pop() if len(kinds) == 1 else READ[ndim], k)


def given(kernel: CPUDispatcher, k: int, J: Any, v: Any, lower: Any, upper: Any,
          rest: tuple) -> int | None:
    """`kernel(J, v, lower, upper, *rest)` where J, lower and upper are per-arm tuples of
    float64 arrays and v one (1-D or 2-D); None otherwise (the caller copies them in
    Python). A new kind of input is compiled once, here (numba's cache keeps it)."""
    if id(kernel) in _CLOSED:
        try:
            return kernel(J, v, lower, upper, *rest)
        except (TypeError, ValueError):  # numba: no compiled version for these types
            pass
    parts = (_caller_type(J, 2, k), _array_type(v, 1) or _array_type(v, 2),
             _caller_type(lower, 1, k), _caller_type(upper, 1, k))
    sig = (*parts, *(numba.typeof(a) for a in rest))
    if None in parts or sig in kernel.overloads:
        return None
    kernel.disable_compile(False)
    try:
        kernel.compile(sig)
    finally:
        if kernel.signatures:
            kernel.disable_compile(True)
            _CLOSED.add(id(kernel))
    return kernel(J, v, lower, upper, *rest)
