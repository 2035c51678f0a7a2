"""Accuracy presets and backend options: the preset table every solver reads (qpbenchmark's
`low`, `mid`, `high`), the preset in a backend's own option names, and the one-sentence checks
of options given by hand. Re-exported by `solvers.base`, where backends import them from.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any


@dataclass(frozen=True)
class Tolerance:
    """A named accuracy preset (qpbenchmark's `low`, `mid`, `high`): absolute, relative 0."""

    name: str
    eps_abs: float
    eps_rel: float = 0.0


PRESETS: dict[str, Tolerance] = {
    "low": Tolerance("low", 1e-3),
    "mid": Tolerance("mid", 1e-6),
    "high": Tolerance("high", 1e-9),
}


def get_preset(name: str | Tolerance) -> Tolerance:
    """Look up a preset by name, with an error that lists the accepted ones."""
    if isinstance(name, Tolerance):
        return name
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}."
        ) from None


#: Placeholders of a `tolerance_names` table: the preset's absolute or relative tolerance.
ABS, REL = "<eps_abs>", "<eps_rel>"


def preset_options(names: Mapping[str, Any], tol: Tolerance) -> dict[str, Any]:
    """A preset as a backend's options (qpbenchmark's `set_eps_abs` / `set_eps_rel`): each
    ABS or REL of `names` becomes the preset's value, any other value is kept as it is."""
    value = {ABS: tol.eps_abs, REL: tol.eps_rel}
    return {key: value.get(v, v) if isinstance(v, str) else v for key, v in names.items()}


def distribution_version(dist: str) -> str:
    """The installed version of a distribution, "unknown" where it has no metadata."""
    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def check_options(owner: str, options: Iterable[str], accepted: Iterable[str] | None) -> None:
    """Reject option names `owner` does not know, in one sentence that lists the accepted ones.

    `accepted` None means the backend's names cannot be listed here: options pass through and
    the backend itself judges them (a bad one then comes back as an "error" Result).
    """
    if accepted is None:
        return
    allowed = sorted(set(accepted))
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {owner} option(s) {', '.join(unknown)}; accepted: "
                         f"{', '.join(allowed) or 'none'}.")


def check_choice(owner: str, what: str, value: Any, accepted: Iterable[str]) -> str:
    """`value` if it is one of `accepted`, else a ValueError sentence listing them."""
    accepted = tuple(accepted)
    if value not in accepted:
        raise ValueError(f"{owner} {what} must be one of {', '.join(map(repr, accepted))}, "
                         f"got {value!r}.")
    return value


def settings_fields(obj: Any) -> tuple[str, ...]:
    """Public non-callable attribute names of a backend's settings object."""
    return tuple(a for a in dir(obj) if not a.startswith("_") and not callable(getattr(obj, a)))
