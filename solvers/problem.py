"""The cooperative task-execution QP of the paper (eq. 5).

For k arms, arm i with m_i joints, position Jacobian J_i (n x m_i) and joint-speed bounds
eta_minus_i <= eta_plus_i:

    minimize   1/2 * sum_i |theta_dot_i|^2
    subject to J_i theta_dot_i = v_d               for i = 1..k        (eq. 5)
               eta_minus_i <= theta_dot_i <= eta_plus_i

The problem separates by arm (Remark 2): :meth:`CoopQP.modules` returns the k one-arm
subproblems, each itself a :class:`CoopQP` with k = 1, which is what one module of the
network (eq. 14) sees.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TypeVar

import numpy as np
import qpsolvers
import scipy.sparse as sp

T = TypeVar("T")


def g(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The piecewise-linear activation of eq. (8): each x_j clipped to [eta_minus_j, eta_plus_j]."""
    return np.minimum(np.maximum(x, lower), upper)


def frozen(value, dtype=float) -> np.ndarray:
    """A read-only copy of `value` whose memory no one can make writeable again.

    The data lives in an immutable bytes object, so `setflags(write=True)` fails on it and on
    every view of it: no solver can change what the next one solves.
    """
    arr = np.ascontiguousarray(value, dtype=dtype)
    return np.frombuffer(arr.tobytes(), dtype=arr.dtype).reshape(arr.shape)


def _finite_array(value, what: str, ndim: int | tuple[int, ...]) -> np.ndarray:
    """`value` as a read-only float array of `ndim` dimensions, refusing NaN and inf."""
    arr = np.array(value, dtype=float)
    dims = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in dims:
        want = " or ".join(f"{d}-D" for d in dims)
        raise ValueError(f"{what} must be a {want} array, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains NaN or inf; only finite values are accepted.")
    return frozen(arr)


def _per_arm(value, k: int, what: str) -> tuple:
    if isinstance(value, np.ndarray) and value.ndim == 1:
        raise ValueError(
            f"{what} must be a sequence of k = {k} per-arm arrays, got one array; "
            "nothing is broadcast."
        )
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{what} must be a sequence of k = {k} per-arm arrays.") from None
    if len(items) != k:
        raise ValueError(f"{what} has {len(items)} entries but there are k = {k} arms.")
    return items


@dataclass(frozen=True, eq=False)
class CoopQP:
    """QP (5): per-arm Jacobians J_i (n x m_i), each arm's task velocity, per-arm bounds.

    Args:
        jacobians: k arrays J_i of shape (n, m_i), m_i >= n.
        v_d: the task velocity, shape (n,): the paper's v_d, shared by every arm (eq. 5); or
            shape (k, n): row i is v_i, arm i's own task (a rotating payload's grasp twists).
        lower: k arrays eta_minus_i of shape (m_i,).
        upper: k arrays eta_plus_i of shape (m_i,), each >= the matching lower.

    Every array is read-only, and so is every stacked form (`A_dense`, `A_csc`, `b`, `lb`,
    `ub`, `problem`, `team`): each is computed once, on first use, and a solver cannot change
    what the next solver sees. A backend's own derived data (its right-hand side, its bound
    vectors) goes through `cached`, the one per-problem cache: no backend writes into the QP.

    Raises:
        ValueError: naming what is wrong (shapes, NaN/inf, lower > upper, k < 1, m_i < n).
    """

    jacobians: tuple[np.ndarray, ...]
    v_d: np.ndarray
    lower: tuple[np.ndarray, ...]
    upper: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        jacs = tuple(self.jacobians) if not isinstance(self.jacobians, np.ndarray) else None
        if jacs is None:
            raise ValueError("jacobians must be a sequence of per-arm 2-D arrays, not one array.")
        if len(jacs) < 1:
            raise ValueError("a CoopQP needs k >= 1 arms; got no Jacobian.")
        k = len(jacs)
        v_d = _finite_array(self.v_d, "v_d", (1, 2))
        if v_d.ndim == 2 and v_d.shape[0] != k:
            raise ValueError(f"v_d has {v_d.shape[0]} per-arm rows but there are k = {k} arms; "
                             "give one (n,) vector for all arms or a (k, n) array.")
        n = v_d.shape[-1]
        if n < 1:
            raise ValueError("v_d must have at least one component.")
        jacs = tuple(_finite_array(J, f"J_{i}", 2) for i, J in enumerate(jacs))
        lower = tuple(_finite_array(b, f"lower[{i}]", 1)
                      for i, b in enumerate(_per_arm(self.lower, k, "lower")))
        upper = tuple(_finite_array(b, f"upper[{i}]", 1)
                      for i, b in enumerate(_per_arm(self.upper, k, "upper")))
        for i, (J, lo, hi) in enumerate(zip(jacs, lower, upper, strict=True)):
            if J.shape[0] != n:
                raise ValueError(f"J_{i} has {J.shape[0]} rows but v_d has n = {n} components.")
            m = J.shape[1]
            if m < n:
                raise ValueError(
                    f"arm {i} has m = {m} joints < n = {n} task dimensions; "
                    "the arms must be redundant or square (m_i >= n)."
                )
            for name, b in (("lower", lo), ("upper", hi)):
                if b.shape != (m,):
                    raise ValueError(f"{name}[{i}] has shape {b.shape}, expected ({m},).")
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                raise ValueError(
                    f"lower[{i}] > upper[{i}] at joint(s) {bad.tolist()}; "
                    "bounds need lower <= upper."
                )
        object.__setattr__(self, "jacobians", jacs)
        object.__setattr__(self, "v_d", v_d)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def __reduce__(self):
        """Pickle by value and rebuild through the checks: the copy is read-only too."""
        return CoopQP, (self.jacobians, self.v_d, self.lower, self.upper)

    # --- sizes -------------------------------------------------------------------------------
    @property
    def k(self) -> int:
        """Number of arms (= network modules)."""
        return len(self.jacobians)

    @property
    def n(self) -> int:
        """Task-space dimension."""
        return self.v_d.shape[-1]

    @cached_property
    def ms(self) -> tuple[int, ...]:
        """Joints per arm, m_i."""
        return tuple(J.shape[1] for J in self.jacobians)

    @cached_property
    def size(self) -> int:
        """Number of decision variables, sum_i m_i."""
        return sum(self.ms)

    @cached_property
    def shape(self) -> tuple[int, tuple[int, ...]]:
        """(n, (m_1, .., m_k)): what fixes the sparsity pattern of every stacked form."""
        return self.n, self.ms

    @property
    def shared_task(self) -> bool:
        """True when every arm has the same task velocity (the paper's v_d, eq. 5)."""
        return self.v_d.ndim == 1 or bool(np.all(self.v_d == self.v_d[0]))

    @cached_property
    def targets(self) -> np.ndarray:
        """(k, n): row i is arm i's task velocity v_i (each row v_d in the paper's case)."""
        if self.v_d.ndim == 2:
            return self.v_d
        return frozen(np.broadcast_to(self.v_d, (self.k, self.n)))

    @cached_property
    def slices(self) -> tuple[slice, ...]:
        """Where each arm's joint speeds sit in the stacked x."""
        ends = np.cumsum((0,) + self.ms)
        return tuple(slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:], strict=True))

    # --- views -------------------------------------------------------------------------------
    def split(self, x: np.ndarray) -> list[np.ndarray]:
        """Stacked x -> per-arm theta_dot_i."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.size,):
            raise ValueError(f"x has shape {x.shape}, expected ({self.size},).")
        return [x[s] for s in self.slices]

    def modules(self) -> list[CoopQP]:
        """The k independent one-arm subproblems (Remark 2), one per network module."""
        return [CoopQP((J,), v, (lo,), (hi,)) for J, v, lo, hi in
                zip(self.jacobians, self.targets, self.lower, self.upper, strict=True)]

    # --- stacked forms, computed once and read-only --------------------------------------------
    @cached_property
    def lb(self) -> np.ndarray:
        """Stacked lower bounds (sum m_i,)."""
        return frozen(np.concatenate(self.lower))

    @cached_property
    def ub(self) -> np.ndarray:
        """Stacked upper bounds (sum m_i,)."""
        return frozen(np.concatenate(self.upper))

    @cached_property
    def b(self) -> np.ndarray:
        """Stacked right-hand side [v_1; ...; v_k] (k n,)."""
        return frozen(self.targets.ravel())

    @cached_property
    def A_dense(self) -> np.ndarray:
        """blockdiag(J_1, ..., J_k) as a dense (k n, sum m_i) array."""
        A = np.zeros((self.k * self.n, self.size))
        for i, (J, cols) in enumerate(zip(self.jacobians, self.slices, strict=True)):
            A[i * self.n:(i + 1) * self.n, cols] = J
        return frozen(A)

    def csc(self, box: tuple[float, ...] = ()) -> sp.csc_matrix:
        """[blockdiag(J_i); s_1 I; s_2 I; ..] for the signs s in `box`, CSC, every J entry
        stored (zeros too), computed once per `box`.

        The pattern (and so the order of `.data`) depends only on `shape`: a backend set up
        once per shape takes a new problem's values as `.data`, without building a matrix.
        """
        box = tuple(float(s) for s in box)
        cache = self.__dict__.setdefault("_csc", {})
        if box not in cache:
            indices, indptr, shape = csc_pattern(self.n, self.ms, box)
            signs = np.asarray(box, dtype=float)
            data = np.concatenate([np.column_stack(
                [J.T, np.broadcast_to(signs, (J.shape[1], len(box)))]).ravel()
                for J in self.jacobians])
            A = sp.csc_matrix((frozen(data), indices, indptr), shape=shape)
            cache[box] = A
        return cache[box]

    @property
    def A_csc(self) -> sp.csc_matrix:
        """blockdiag(J_i) as CSC with every J entry stored (`csc()` with no box rows)."""
        return self.csc()

    def A(self, sparse: bool = False):
        """blockdiag(J_1, ..., J_k), (k n x sum m_i): `A_csc` or `A_dense`, both cached."""
        return self.A_csc if sparse else self.A_dense

    def stacked(self, sparse: bool = False) -> qpsolvers.Problem:
        """The whole QP as a `qpsolvers.Problem`: P = I, q = 0, A = blockdiag(J_i), b, lb, ub.

        Computed once per `sparse` and shared: treat it as read-only (its arrays are)."""
        cache = self.__dict__.setdefault("_problems", {})
        if sparse not in cache:
            N = self.size
            P = sp.csc_matrix((frozen(np.ones(N)), frozen(np.arange(N), np.int32),
                               frozen(np.arange(N + 1), np.int32)), shape=(N, N)
                              ) if sparse else frozen(np.eye(N))
            cache[sparse] = qpsolvers.Problem(P, frozen(np.zeros(N)), None, None,
                                              self.A(sparse), self.b, self.lb, self.ub)
        return cache[sparse]

    def cached(self, key: str, build: Callable[[CoopQP], T]) -> T:
        """The one per-problem cache a backend may use: `build(self)` computed once per QP
        under `key` (name it after the backend) and kept with the QP; every array in it
        (alone or in a tuple) is made read-only, so no solve can change what the next sees."""
        store = self.__dict__.setdefault("_derived", {})
        if key not in store:
            value = build(self)
            for arr in value if isinstance(value, tuple) else (value,):
                if isinstance(arr, np.ndarray):
                    arr.setflags(write=False)
            store[key] = value
        return store[key]

    @cached_property
    def team(self) -> TeamArrays:
        """The team as padded C-contiguous arrays for a compiled kernel (see `TeamArrays`)."""
        return TeamArrays.of(self)

    # --- evaluation --------------------------------------------------------------------------
    def objective(self, x: np.ndarray) -> float:
        """f(x) = 1/2 |x|^2 (eq. 5)."""
        x = np.asarray(x, dtype=float)
        return 0.5 * float(x @ x)

    def equality_residuals(self, x: np.ndarray) -> np.ndarray:
        """Per-arm |J_i theta_dot_i - v_i|_inf, shape (k,)."""
        return np.array([np.max(np.abs(J @ xi - v)) for J, xi, v in
                         zip(self.jacobians, self.split(x), self.targets, strict=True)])

    def bound_violation(self, x: np.ndarray) -> float:
        """Largest violation of eta_minus <= x <= eta_plus (0 when inside)."""
        x = np.asarray(x, dtype=float)
        return float(max(0.0, np.max(self.lb - x), np.max(x - self.ub)))


@dataclass(frozen=True, eq=False)
class TeamArrays:
    """A team's data as the compiled team kernel takes it, padded to m_max = max_i m_i.

    J (k, n, m_max), lower and upper (k, m_max), targets (k, n), ms (k,) int64; a padded joint
    has J = 0 and bounds [0, 0], so its output is 0 and it adds nothing to J_i theta_dot_i.
    All read-only and C-contiguous. `shape`: (J's shape, the bytes of ms), the team's shape
    as a dictionary key (cheaper than `CoopQP.shape` at large k).
    """

    J: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    targets: np.ndarray
    ms: np.ndarray
    shape: tuple
    #: J, lower, upper and targets back to back in one array (`team_offsets` from 0), the
    #: four above being views of it: a compiled call unboxes one array, not four.
    data: np.ndarray

    @classmethod
    def of(cls, qp: CoopQP) -> TeamArrays:
        k, n, width = qp.k, qp.n, max(qp.ms)
        j0, lo0, hi0, v0, end = team_offsets(0, k, n, width)
        data = np.zeros(end)
        J, lo = data[j0:lo0].reshape(k, n, width), data[lo0:hi0].reshape(k, width)
        hi = data[hi0:v0].reshape(k, width)
        for i, (Ji, a, b) in enumerate(zip(qp.jacobians, qp.lower, qp.upper, strict=True)):
            J[i, :, :Ji.shape[1]], lo[i, :a.size], hi[i, :b.size] = Ji, a, b
        data[v0:end] = qp.targets.ravel()
        data = frozen(data)  # its views below are read-only for good too
        ms = frozen(np.asarray(qp.ms), dtype=np.int64)
        return cls(data[j0:lo0].reshape(k, n, width), data[lo0:hi0].reshape(k, width),
                   data[hi0:v0].reshape(k, width), data[v0:end].reshape(k, n), ms,
                   ((k, n, width), ms.data.tobytes()), data)


def team_offsets(start: int, k: int, n: int, width: int) -> tuple[int, int, int, int, int]:
    """Offsets of a team's data from `start` in one float64 array: J (k, n, m_max), lower and
    upper (k, m_max), v (k, n), and their end (`TeamArrays.data`; compiled as
    `solvers._team_kernels.arms_at` for the team's buffers)."""
    lo = start + k * n * width
    hi = lo + k * width
    v = hi + k * width
    return start, lo, hi, v, v + k * n


@functools.lru_cache(maxsize=64)
def csc_pattern(n: int, ms: tuple[int, ...], box: tuple[float, ...]):
    """CSC indices, indptr and shape of `CoopQP.csc` for one shape (cached)."""
    k, N = len(ms), sum(ms)
    arm = np.repeat(np.arange(k), ms)  # arm of each column
    rows = np.column_stack([arm[:, None] * n + np.arange(n),
                            k * n + N * np.arange(len(box)) + np.arange(N)[:, None]])
    indptr = np.arange(N + 1) * (n + len(box))
    return (frozen(rows.ravel(), np.int32), frozen(indptr, np.int32),
            (k * n + N * len(box), N))


def speed_bounds(m: int, eta: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric joint-speed bounds -eta <= theta_dot <= eta for m joints (the paper: eta = 1)."""
    if not (np.isfinite(eta) and eta > 0):
        raise ValueError(f"eta must be a positive finite speed in rad/s, got {eta}.")
    return np.full(m, -float(eta)), np.full(m, float(eta))
