"""`Result.extras` made on first use: the network's per-module read-out (views of its answer
block, an int64 copy of the iterations, the status words) costs more than its team kernel at
k <= 2, and a control loop that reads only x and the status never needs it.

`LazyExtras` is a dict (every consumer's `isinstance(extras, dict)`, `extras.get`, `{**extras}`
and `dict(extras)` work): every reading or writing method first fills it from its maker, once;
pickled or copied, it is the plain dict of its entries. (json's C encoder reads a dict's
storage directly: dump `dict(extras)`.)
`network_extras` is the network's maker (from its answer block), `module_extras` the entries'
one layout, shared with the numpy reference.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from solvers import _dualnet_kernels as kernels
from solvers import _team_kernels as team

__all__ = ["LazyExtras", "module_extras", "network_extras"]


class LazyExtras(dict):
    """A dict whose entries are `make(*args)`, made on the first use of any of them."""

    __slots__ = ("_make", "_args")

    def __init__(self, make: Callable[..., dict] | None = None, *args: Any) -> None:
        # dict.__init__ takes no entries here: they come from `make` on first use
        self._make, self._args = make, args

    def filled(self) -> LazyExtras:
        """Self, with its entries made (once)."""
        make = self._make
        if make is not None:
            self._make = None
            dict.update(self, make(*self._args))
            self._args = ()
        return self

    def __reduce__(self) -> tuple:
        return dict, (dict.copy(self.filled()),)

    def __eq__(self, other: object) -> bool:  # dict's compare reads both dicts' storage
        if isinstance(other, LazyExtras):
            other.filled()
        return dict.__eq__(self.filled(), other)

    def __ne__(self, other: object) -> bool:
        equal = self.__eq__(other)
        return equal if equal is NotImplemented else not equal

    __hash__ = None  # type: ignore[assignment]  # as dict's


def _filling(name: str) -> Callable:
    method = getattr(dict, name)

    def call(self: LazyExtras, *args: Any, **kw: Any) -> Any:
        return method(self.filled(), *args, **kw)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = method.__doc__
    return call


#: dict's methods that read or write entries (dict's own C code reads a subclass through
#: them once __iter__ is overridden: `{**d}`, `dict(d)`, `d | e` alike; == is above).
for _name in ("__getitem__", "__setitem__", "__delitem__", "__contains__", "__iter__",
              "__reversed__", "__len__", "__repr__", "__or__", "__ror__",
              "__ior__", "get", "keys", "values", "items", "setdefault", "pop", "popitem",
              "update", "copy", "clear"):
    setattr(LazyExtras, _name, _filling(_name))


def network_extras(out: np.ndarray, at: tuple, k: int, eps: float) -> dict[str, Any]:
    """The network's per-module extras read from its answer block `out` (offsets `at`, k
    modules, step `eps`): views of `out`, the answer's own copy. The maker of its
    `LazyExtras`, a function rather than a solver's method: a Result's extras then hold no
    solver (which holds its last Result: a cycle the collector alone would free)."""
    head = out[:team.HEAD].tolist()
    its, codes, times, teps = at[3:7]
    done = int(head[team.STATUS]) == kernels.OPTIMAL  # every module converged
    return module_extras(out[its:its + k].astype(np.int64), None if done else
                         out[codes:codes + k].astype(np.int64), out[times:times + k],
                         out[teps:teps + k], head[team.TIME_EPS], head[team.LATENCY], eps)


def module_extras(its: np.ndarray, codes: np.ndarray | None, times: np.ndarray,
                  teps: np.ndarray, time_eps: float, latency: float,
                  eps: float) -> dict[str, Any]:
    """The modules' extras (as `solvers.dualnet.DualNet.convert` makes them) from their
    parts; codes None: every module converged."""
    status = ["optimal"] * its.size if codes is None else \
        [team.STATUS_NAMES[c] for c in codes.tolist()]
    return {"time_eps": time_eps, "time_s": time_eps * eps, "module_times": times,
            "latency": latency, "module_iterations": its, "module_time_eps": teps,
            "module_status": status}
