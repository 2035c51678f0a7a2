"""The solver registry: `available()`, `make(name, preset)`, `info(name)` (the class).

Each backend lives in one module of this package that registers itself when imported; the
registry finds those modules itself, so adding a solver is adding one file. A backend whose
library is not installed is skipped with the reason (`unavailable()`). A solver's traits
(realtime, warm_starts, dense, slow_subset, reference, certifies_infeasible: solvers.base.Solver)
are class attributes, read through `info(name)` without building one.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
from collections.abc import Callable, Sequence
from typing import Any

# OpenMP reads its wait policy once, when loaded, and solvers.problem's imports load it:
# passive unless the user chose (the network's threads: solvers._team_kernels)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from solvers import _kernel_cache
from solvers.base import PRESETS, Result, Solver, Tolerance, get_preset

# Before any kernel runs (numba loads a kernel's cached code at its first call): the cached
# code of kernels whose sources changed is dropped.
_kernel_cache.refresh()

__all__ = ["PRESETS", "Result", "Solver", "Tolerance", "available", "check_names", "get_preset",
           "info", "make", "register", "unavailable"]

#: Modules of this package that hold no solver.
_NOT_SOLVERS = frozenset({"base", "problem"})

_FACTORIES: dict[str, Callable[..., Solver]] = {}
_CLASSES: dict[str, type[Solver]] = {}
_MISSING: dict[str, str] = {}
_HARNESS_ONLY: set[str] = set()
_loaded = False


def register(name: str, factory: Callable[..., Solver], harness_only: bool = False) -> None:
    """Add a solver under `name`; `factory(preset=..., **options)` makes one: its class, or a
    function carrying the class as `solver_class` (`info` reads the traits there).

    A harness-only solver (the null solver) can be made by name but is not listed by
    `available()`, so no grid or test that loops over the solvers picks it up by accident.
    """
    cls = getattr(factory, "solver_class", factory)
    _FACTORIES[name] = factory
    # a bare factory (a test's lambda) has the template's traits
    _CLASSES[name] = cls if isinstance(cls, type) and issubclass(cls, Solver) else Solver
    if harness_only:
        _HARNESS_ONLY.add(name)


def unregister(name: str) -> None:
    """Remove a solver (used by tests that register test-only solvers)."""
    _FACTORIES.pop(name, None)
    _CLASSES.pop(name, None)
    _HARNESS_ONLY.discard(name)


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in solver_modules():
        try:
            importlib.import_module(module)
        except ImportError as exc:  # an optional backend is not installed
            if (exc.name or "").startswith("solvers"):
                raise  # our own module is broken: that is a bug, not a missing backend
            _MISSING[module.removeprefix("solvers.").rstrip("_")] = str(exc)


def solver_modules() -> list[str]:
    """The modules that register solvers: every public module of this package but the
    interface (`base`) and the problem (`problem`), in name order."""
    return [f"{__name__}.{info.name}" for info in pkgutil.iter_modules(__path__)
            if not info.name.startswith("_") and info.name not in _NOT_SOLVERS]


def available(include_harness: bool = False) -> list[str]:
    """Names of the solvers whose backends import, in registration order."""
    _load()
    return [n for n in _FACTORIES if include_harness or n not in _HARNESS_ONLY]


def check_names(names: Sequence[str], include_harness: bool = False) -> list[str]:
    """`names` as a list, or a ValueError naming every unknown one and the available ones
    (harness-only solvers are accepted with `include_harness` but never listed)."""
    known = available(include_harness)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown solver(s) {', '.join(unknown)}; available: "
                         f"{', '.join(available()) or 'none'}.")
    return list(names)


def unavailable() -> dict[str, str]:
    """Backends that could not be imported, with the reason."""
    _load()
    return dict(_MISSING)


def info(name: str) -> type[Solver]:
    """The class of solver `name`, not built: its traits are class attributes (`realtime`,
    `warm_starts`, `dense`, `slow_subset`, `reference`, `certifies_infeasible`)."""
    _load()
    try:
        return _CLASSES[name]
    except KeyError:
        raise ValueError(
            f"unknown solver {name!r}; available: {', '.join(available()) or 'none'}."
        ) from None


def traits(trait: str) -> dict[str, Any]:
    """Every available solver's value of `trait` (harness-only ones too), by name."""
    _load()
    return {name: getattr(cls, trait) for name, cls in _CLASSES.items()}


def make(name: str, preset: str | Tolerance = "mid", time_limit_s: float | None = None,
         **options: Any) -> Solver:
    """Make the solver `name` at a tolerance preset; options go to the backend as given.

    `time_limit_s` (wall seconds per solve, None: none) is the harness's, not a backend
    option: it is set on the made solver (`Solver.time_limit_s`), which passes it on natively.
    """
    _load()
    get_preset(preset)  # a bad preset is reported before a bad name is looked for
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown solver {name!r}; available: {', '.join(available()) or 'none'}."
        ) from None
    solver = factory(preset=preset, **options)
    solver.time_limit_s = time_limit_s
    return solver
