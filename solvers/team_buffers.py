"""What every thin team shares (`solvers.team_api.NetworkTeam`, the native peers of
`solvers.team_peers`): a team shape's padded input buffers, the copy of a caller's J, v and
bounds into them, its checks (bad input: one ValueError sentence before anything is solved)
and the short path of the compiled call on a caller's arrays once it is compiled
(`TeamBuffers._quick`). The parts' shapes and kinds: `solvers.team_api`'s docstring.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba.core.registry import CPUDispatcher

from solvers import _peer_calls as peer_calls
from solvers import _team_calls as calls
from solvers import _team_kernels as team
from solvers._dispatch import compiled, given

__all__ = ["TeamBuffers"]


def _seq(value: Any) -> Any:
    return tuple(value) if type(value) is list else value



class TeamBuffers:
    """A team shape's input buffers (padded) and the copy of J, v, bounds into them."""

    #: The compiled calls `load` makes: on a caller's per-arm arrays (`given_call`, through
    #: `solvers._dispatch.given`) and on the buffers' own data (`own_call`); each team sets its
    #: own.
    given_call: CPUDispatcher | None = None
    own_call: CPUDispatcher | None = None
    #: The library's data after the input buffers in `store`: None (none), "dense" (A, bu,
    #: bl: `solvers._peer_calls.dense_at`) or "sparse" (Ax, rhs: `sparse_at`; `negated`:
    #: Clarabel's layout).
    parts: str | None = None
    negated = False

    def __init__(self, ms: Sequence[int], n: int) -> None:
        self.ms, self.n, self.k = tuple(int(m) for m in ms), int(n), len(ms)
        if self.k < 1 or self.n < 1 or min(self.ms) < self.n:
            raise ValueError(f"a team needs k >= 1 arms with m_i >= n >= 1 joints, got "
                             f"ms = {self.ms}, n = {self.n}.")
        self.uniform = len(set(self.ms)) == 1
        self.J, self.v, self.lower, self.upper = self._buffers(max(self.ms))
        self._vshape = (self.n,)
        self._Jv = [self.J[i, :, :m] for i, m in enumerate(self.ms)]
        self._lov = [self.lower[i, :m] for i, m in enumerate(self.ms)]
        self._hiv = [self.upper[i, :m] for i, m in enumerate(self.ms)]
        self.quick = False  # whether `load` is `_quick`'s closure

    def _buffers(self, width: int) -> tuple[np.ndarray, ...]:
        """J (k, n, m_max), v (k, n), lower and upper (k, m_max): views of one float64 array
        `store` that also holds the library's own arrays after them (`parts`), so that a
        compiled call on all of them unboxes one array (numba's dispatch unboxes each array
        argument: ~0.1-0.5 us apiece); and the team's layout W."""
        self.width = width
        self.W = team.workspace(self.ms, self.n)[1]
        offsets = team.arms_at(0, self.k, self.n, width)
        self._parts_at = self._library_at(offsets[-1])
        self.store = np.zeros(self._parts_at[-1])
        return self._views(self.store, offsets)

    def _views(self, S: np.ndarray, offsets: tuple) -> tuple[np.ndarray, ...]:
        """J, v, lower, upper as views of S at `offsets` (`arms_at`)."""
        j, lo, hi, v, end = offsets
        k, n, width = self.k, self.n, self.width
        return (S[j:lo].reshape(k, n, width), S[v:end].reshape(k, n),
                S[lo:hi].reshape(k, width), S[hi:v].reshape(k, width))

    def _library_at(self, end: int) -> tuple[int, ...]:
        """Offsets of the library's data (`parts`) after the input buffers ending at `end`,
        its end last: `dense_at`'s, `sparse_at`'s, or (end,) for none."""
        kn, N = self.k * self.n, sum(self.ms)
        if self.parts == "dense":
            return peer_calls.dense_at(end, kn, N)
        if self.parts == "sparse":
            return peer_calls.sparse_at(end, kn, N, self.n, self.negated)
        return (end,)

    def _library_parts(self) -> tuple[np.ndarray, ...]:
        """The library's data in the store, after the input buffers: A (k n, N), bu, bl
        (dense), or Ax, rhs (sparse); and the compiled calls' arguments on the store."""
        S, at = self.store, self._parts_at
        if self.parts == "dense":
            self._rest = (S, self.W, self.n, self.width)
            a, bu, bl, stop = at
            return S[a:bu].reshape(self.k * self.n, sum(self.ms)), S[bu:bl], S[bl:stop]
        self._rest = (S, self.W, self.n, self.width, self.negated)
        ax, rhs, stop = at
        return S[ax:rhs], S[rhs:stop]

    arm_J = property(lambda self: tuple(self._Jv), doc="arm i's J_i (n, m_i): a buffer view")
    arm_lower = property(lambda self: tuple(self._lov), doc="arm i's lower bounds: a view")
    arm_upper = property(lambda self: tuple(self._hiv), doc="arm i's upper bounds: a view")

    def copy_in(self, J: Any, v: Any, lower: Any, upper: Any) -> None:
        """J, v, bounds into the buffers; every shape is checked (a ValueError sentence)
        before anything is copied."""
        if type(v) is not np.ndarray:
            v = np.asarray(v, dtype=float)
        if v.shape != self._vshape and v.shape != self.v.shape:
            raise ValueError(f"v must have shape ({self.n},) or ({self.k}, {self.n}), got "
                             f"{v.shape}.")
        pairs = [(self.v, v)]
        self._arms(pairs, self.J, self._Jv, J, "J")
        self._arms(pairs, self.lower, self._lov, lower, "lower")
        self._arms(pairs, self.upper, self._hiv, upper, "upper")
        for dst, src in pairs:
            np.copyto(dst, src)

    def _arms(self, pairs: list, whole: np.ndarray, views: list, value: Any,
              what: str) -> None:
        """(destination, source) pairs for `value`: arm i's array into views[i] (its unpadded
        part of `whole`), or one stacked array of whole's shape when every arm has the same
        m."""
        if type(value) is np.ndarray and value.ndim == whole.ndim:
            if value.shape != whole.shape or not self.uniform:
                raise ValueError(f"{what} as one array must have shape {whole.shape} (a team "
                                 f"of equal arms), got {value.shape}.")
            pairs.append((whole, value))
            return
        if len(value) != self.k:
            raise ValueError(f"{what} has {len(value)} entries but the team has k = {self.k} "
                             "arms.")
        if self.uniform:  # one conversion in numpy (k = 1024: 0.5 ms, arm by arm 1.5 ms)
            try:
                stacked = np.asarray(value, dtype=float)
            except (TypeError, ValueError):  # parts of different shapes: named below
                stacked = None
            if stacked is not None and stacked.shape == whole.shape:
                pairs.append((whole, stacked))
                return
        for i, dst in enumerate(views):
            part = value[i]
            if type(part) is not np.ndarray:
                part = np.asarray(part, dtype=float)
            if part.shape != dst.shape:
                raise ValueError(f"{what}[{i}] must have shape {dst.shape}, got "
                                 f"{part.shape}.")
            pairs.append((dst, part))

    def load(self, J: Any, v: Any, lower: Any, upper: Any) -> int:
        """The period's data (J None: the buffers as they are) checked and written on by one
        compiled call: `given_call` on the caller's per-arm arrays, else `own_call` on the
        buffers, both on `self._rest`; bad input raises its ValueError sentence. The call's
        code (>= 0). Once `given_call` is compiled for this team, `load` is `_quick`'s
        closure."""
        code = None
        if J is not None:
            J, lower, upper = _seq(J), _seq(lower), _seq(upper)
            code = self.given(J, v, lower, upper)
            if code is None:  # stacked, or not float64 arrays: copied in Python
                self.copy_in(J, v, lower, upper)
        if code is None:
            code = self._own(*self._rest)
        if code < 0:
            self.fault(code, J, v, lower, upper)
        return code

    def _own(self, *args: Any) -> int:
        self._own = compiled(self.own_call, args)  # once: then the entry itself
        return self._own(*args)

    def given(self, J: Any, v: Any, lower: Any, upper: Any) -> int | None:
        """`given_call(J, v, lower, upper, *self._rest)` on per-arm tuples
        (`solvers._dispatch.given`); None where they are not float64 arrays (the caller
        copies them in Python)."""
        code = given(self.given_call, self.k, J, v, lower, upper, self._rest)
        if code is not None and not self.quick:
            self.load, self.quick = self._quick(), True
        return code

    def _quick(self) -> Any:
        """`load` once `given_call` is compiled for this team (numba's dispatch closed to the
        kinds of input compiled): that call straight on the caller's arrays, the general
        `load` for the rest (no arrays, or arrays of a kind not compiled). A closure: with
        `NetworkTeam._quick_solve`, the method calls and attribute reads it saves were ~0.4 us
        of the 5.1 team's whole call (3.6 us, warm caches)."""
        # The team through a weak proxy: the closure is its attribute, and a strong reference
        # back would make a cycle, which a loop run with the collector off never frees.
        me = weakref.proxy(self)
        call, rest = self.given_call, self._rest
        general, fault = type(self).load.__get__(me), type(self).fault.__get__(me)

        def load(J: Any, v: Any, lower: Any, upper: Any) -> int:
            if J is None:
                return general(J, v, lower, upper)
            if type(J) is list:  # `_seq` written out: three calls fewer
                J = tuple(J)
            if type(lower) is list:
                lower = tuple(lower)
            if type(upper) is list:
                upper = tuple(upper)
            try:
                code = call(J, v, lower, upper, *rest)
            except (TypeError, ValueError):  # numba: not a compiled kind of input
                return general(J, v, lower, upper)
            if code < 0:
                fault(code, J, v, lower, upper)
            return code

        return load

    def fault(self, code: int, J: Any, v: Any, lower: Any, upper: Any) -> None:
        """Raise the ValueError sentence of a compiled call's fault code (8 i + kind, negated):
        a shape that does not fit is named by `copy_in`'s own check."""
        i, kind = divmod(-code, 8)
        if kind == calls.SHAPE:
            self.copy_in(J, v, lower, upper)  # raises: it names the part
            raise ValueError("the team's input does not fit its shape; the team was not "
                             "solved.")
        head, tail = calls.fault_words(kind)
        raise ValueError(f"{head}{i}{tail}; the team was not solved.")
