"""Joint-speed bounds with Remark 1's joint-angle limits: the one module that folds them in.

Remark 1 keeps every joint inside [theta_minus, theta_plus] by tightening the speed bounds of
QP (5) at the configuration theta:

    max(eta_minus, c0 (theta_minus - theta)) <= theta_dot <= min(eta_plus, c0 (theta_plus - theta))

so a joint may approach a limit no faster than c0 times its distance to it (an exponential
approach, never a crossing). The arms (bench.world.robots.Arm.speed_bounds) and the scenarios
(bench.scenarios.registry.Scenario.bounds) call `joint_limited_bounds` here, or `team_bounds`
for a whole team.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def joint_limited_bounds(
    eta_minus: np.ndarray,
    eta_plus: np.ndarray,
    theta: np.ndarray,
    theta_min: np.ndarray,
    theta_max: np.ndarray,
    c0: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Remark 1: joint-angle limits folded into the speed bounds.

        max(eta_minus, c0 (theta_min - theta)) <= theta_dot <= min(eta_plus, c0 (theta_max - theta))

    Where theta lies outside its limits the interval would be empty; it is then clamped to the
    nearest feasible speed (the one pulling the joint back), so the bounds stay ordered.
    """
    if not (np.isfinite(c0) and c0 > 0):
        raise ValueError(f"c0 must be positive and finite, got {c0}.")
    lo = np.maximum(eta_minus, c0 * (np.asarray(theta_min) - theta))
    hi = np.minimum(eta_plus, c0 * (np.asarray(theta_max) - theta))
    return np.minimum(lo, eta_plus), np.maximum(hi, np.minimum(lo, eta_plus))


def team_bounds(eta_minus: Sequence[np.ndarray], eta_plus: Sequence[np.ndarray],
                thetas: Sequence[np.ndarray], theta_min: Sequence[np.ndarray],
                theta_max: Sequence[np.ndarray], c0: float = 1.0
                ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """`joint_limited_bounds` for each arm of a team: (lower per arm, upper per arm)."""
    pairs = [joint_limited_bounds(lo, hi, q, a, b, c0) for lo, hi, q, a, b in
             zip(eta_minus, eta_plus, thetas, theta_min, theta_max, strict=True)]
    return tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)
