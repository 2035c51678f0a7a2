"""Names of the suite, built and parsed here alone: m labels, set labels and problem names.

A problem is named "<scenario>-k<k>-m<m>[-<tag>...]-<step:04d>": the scenario, its team size
k and joints per arm m (`m_label`), the tags of what sets its QPs (5) apart beyond those
(n6 for a pose task, seed<s>, eta<eta>, x<speed>, jl for Remark 1's joint limits, b<budget>
for a budget-scaled item) and the step at its sample period (t = step T_s). `ProblemName`
is such a name parsed, `str()` of it builds the name back. Imports nothing but the standard
library and numpy's integer type (no Pinocchio).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

#: The tag a budget-scaled item carries in place of its eta (bench.problems.budget).
BUDGET_TAG = "b"
#: The tag of a uniform joint-speed bound eta (4 significant digits).
ETA_TAG = "eta"


def m_label(m: int | Sequence[int]) -> str:
    """Joints per arm as one token of names and labels: `6`, or `4_6_7` for a mixed team."""
    ms = (m,) if isinstance(m, int | np.integer) else tuple(m)
    return str(ms[0]) if len(set(ms)) == 1 else "_".join(map(str, ms))


def parse_m(text: str) -> int | tuple[int, ...]:
    """Joints per arm from text: `6`, or a mixed team `4_6_7` (`4-6-7` is read the same)."""
    parts = str(text).replace("-", "_").split("_")
    try:
        ms = tuple(int(p) for p in parts)
    except ValueError:
        raise ValueError(f"joints per arm must be an integer like 6 or a team like 4_6_7, "
                         f"got {text!r}.") from None
    if any(mi < 1 for mi in ms):
        raise ValueError(f"joints per arm must be positive, got {text!r}.")
    return ms[0] if len(ms) == 1 else ms


def set_label(scenario: str, k: int | None, m: int | Sequence[int] | None) -> str:
    """A problem set's label: the scenario alone for a fixed team, else `<scenario>-k<k>-m<m>`."""
    if k is None and m is None:
        return scenario
    return f"{scenario}-k{k}-m{m_label(m) if m is not None else None}"


@dataclass(frozen=True)
class ProblemName:
    """A problem name parsed: scenario, k, m (`m_label` text), tags in order, step."""

    scenario: str
    k: int
    m: str
    tags: tuple[str, ...]
    step: int

    @property
    def prefix(self) -> str:
        """The name without its step: what every item of one rollout shares."""
        return "-".join([self.scenario, f"k{self.k}", f"m{self.m}", *self.tags])

    def __str__(self) -> str:
        return f"{self.prefix}-{self.step:04d}"

    def tag(self, head: str) -> str | None:
        """The value of the first tag starting with `head` ("seed" -> "0"), None if none."""
        for tag in self.tags:
            if tag.startswith(head) and tag[len(head):][:1].replace(".", "").isdigit():
                return tag[len(head):]
        return None

    def with_budget(self, budget: float) -> ProblemName:
        """The name of this item scaled to a speed budget: its eta tag replaced by b<budget>."""
        kept = tuple(t for t in self.tags if not t.startswith(ETA_TAG))
        return replace(self, tags=(*kept, f"{BUDGET_TAG}{budget:g}"))


def problem_prefix(scenario_name: str, ms: Sequence[int], tags: Sequence[str]) -> str:
    """The prefix of a rollout's names: a scenario's own name (`random-seed0`: its first token
    the scenario, the rest tags; a `k...` token is replaced by the team's k), m and `tags`."""
    base, *rest = scenario_name.split("-")
    own = tuple(tok for tok in rest if not tok.startswith("k"))
    return ProblemName(base, len(ms), m_label(ms), (*own, *tags), 0).prefix


def problem_name(prefix: str, step: int) -> str:
    """The name of the item at `step` of the rollout whose names start with `prefix`."""
    return f"{prefix}-{int(step):04d}"


def parse_problem(name: str) -> ProblemName:
    """A problem name read back into its parts; ValueError (one line) for another string."""
    parts = str(name).split("-")
    if (len(parts) < 4 or not parts[1].startswith("k") or not parts[1][1:].isdigit()
            or not parts[2].startswith("m") or not parts[-1].isdigit()):
        raise ValueError(f"{name!r} is not a problem name like random-k4-m6-seed0-eta1-0007.")
    parse_m(parts[2][1:])  # refuses a malformed m
    return ProblemName(parts[0], int(parts[1][1:]), parts[2][1:], tuple(parts[3:-1]),
                       int(parts[-1]))


def budget_name(name: str, budget: float) -> str:
    """`name` of an item scaled to `budget` (bench.problems.budget): eta tag -> b<budget>."""
    return str(parse_problem(name).with_budget(budget))
