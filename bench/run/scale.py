"""The scale grid: random teams of 7-joint arms, k = 1 .. 1024, the solvers that fit each k.

`dualnet-bench run --grid scale` runs it (warm mode, preset mid, three problems per k, one
worker: the parallel solvers need the machine's cores to themselves); `bench.analysis.scale`
draws runtime against k and fits cost ~ k^p per solver.

A dense solver works on the stacked QP (5) with N = k m variables and k n equality rows: its
memory grows as (N + k n)^2 and one factorisation as (N + k n)^3 / 3 flops. It runs only at
the k where both estimates stay under DENSE_FLOP_CAP and the memory this machine has, so the
grid stays within minutes; the sparse and per-module solvers run at every k.
"""

from __future__ import annotations

from dataclasses import replace

import solvers
from bench.measure.memory import available_bytes
from bench.run.config import GridConfig, conditioning_config

SCALE_KS = (1, 4, 16, 64, 256, 1024)
SCALE_M = 7
#: Decentralised (one module per arm) and sparse solvers: every k.
PER_MODULE = ("dualnet", "dualnet-parallel", "proxsuite-batch", "proxsuite-modules")
SPARSE = ("osqp", "clarabel")
#: Solvers on the dense stacked QP (5) (their class's `dense`): only where `dense_fits`.
DENSE = ("proxsuite", "daqp")
SCALE_SOLVERS = PER_MODULE + SPARSE + DENSE
#: Largest factorisation a dense solver may need per iteration in the grid (about a second
#: on one core of a 2020s server): beyond it a problem costs minutes of repeats.
DENSE_FLOP_CAP = 1e9
#: Bytes per stored value.
WORD = 8


def dense_bytes(k: int, m: int, n: int = 3) -> float:
    """Estimated memory of a dense solver on QP (5): H (N x N), A (k n x N) and the KKT
    matrix ((N + k n)^2), N = k m, in bytes."""
    size, rows = k * m, k * n
    return float(WORD * (size * size + rows * size + (size + rows) ** 2))


def dense_flops(k: int, m: int, n: int = 3) -> float:
    """Flops of one dense factorisation of the KKT matrix of QP (5): (N + k n)^3 / 3."""
    return float((k * m + k * n) ** 3 / 3.0)


def dense_fits(k: int, m: int, n: int = 3, memory: float | None = None) -> bool:
    """Whether a dense solver runs at this team size in the scale grid (see module doc)."""
    have = available_bytes() if memory is None else memory
    return dense_flops(k, m, n) <= DENSE_FLOP_CAP and dense_bytes(k, m, n) <= have / 2


def dense_max_k(ks: tuple[int, ...], m: int, n: int = 3, memory: float | None = None) -> int:
    """The largest k of `ks` at which the dense solvers run (0: none)."""
    return max((k for k in ks if dense_fits(k, m, n, memory)), default=0)


def check_dense(cfg: GridConfig, memory: float | None = None) -> None:
    """Refuse, before any work, a grid whose dense solvers would not fit in memory at its
    largest team (one line with the estimate)."""
    dense = [s for s in cfg.solver_names() if solvers.info(s).dense]
    if not dense or not cfg.ks:
        return
    have = available_bytes() if memory is None else memory
    for spec in cfg.sets():
        if spec.k is None or spec.k > cfg.max_k.get(dense[0], spec.k):
            continue
        m = max(spec.m) if isinstance(spec.m, tuple) else spec.m or SCALE_M
        need = dense_bytes(spec.k, m)
        if need > have:
            raise ValueError(f"{', '.join(dense)} at k = {spec.k} would need about "
                             f"{need / 1e9:.3g} GB (the dense stacked QP of {spec.k * m} "
                             f"variables), more than the {have / 1e9:.3g} GB available; "
                             "lower --k or leave out the dense solvers.")


def scale_config(ks: tuple[int, ...] = SCALE_KS, m: int = SCALE_M,
                 memory: float | None = None) -> GridConfig:
    """The scale grid: the random scenario at k in `ks`, m joints per arm, warm mode, preset
    mid, 3 problems of one team (seed) per k, every solver on all of them; the dense solvers
    capped at `dense_max_k`."""
    cap = dense_max_k(ks, m, memory=memory)
    return GridConfig(scenarios=("random",), ks=tuple(ks), ms=(m,), solvers=SCALE_SOLVERS,
                      presets=("mid",), modes=("warm",), count=3, seeds=1, repeats=3,
                      subsets={}, infeasible=0.0,
                      max_k={name: cap for name in SCALE_SOLVERS if solvers.info(name).dense})


GRIDS = {"scale": scale_config, "conditioning": conditioning_config}


def named_grid(name: str, **kw) -> GridConfig:
    """A named grid (`dualnet-bench run --grid NAME`), with GridConfig fields in `kw`."""
    if name not in GRIDS:
        raise ValueError(f"unknown grid {name!r}; choose one of {', '.join(GRIDS)}.")
    return replace(GRIDS[name](), **kw)
