"""The simplified dual neural network (Liu and Wang 2006) for QP (5), one module per arm.
Not eq. (14).

For min 1/2 |x|^2 subject to J_i x = v_i and the box, the network keeps one state u (m_i) on
the box constraints only; the equality is met exactly by the output map:

    eps du/dt = -x + g(x - u),     x = (I - J_i^T K_i J_i) u + J_i^T K_i v_i,
    K_i = (J_i J_i^T)^-1,          mu_i = -u,     lambda_i = K_i J_i (u - x)

(g the clip of eq. 8). Each module needs J_i, its bounds, v_i and K_i (an n x n inverse of
its pose, as `dualnet-accel`'s matrix gain). Forward Euler with alpha = h / eps (option step,
default 1: the exact step of the interior linearisation, du/dt = -u). It stops on the preset's
test of (x, lambda, mu) (`solvers._family_kernels`), a Farkas certificate on lambda, its cap
or the time limit; warm starts begin from the last answer's mu.
"""

from __future__ import annotations

from typing import Any, ClassVar

from solvers import _family_kernels as fk
from solvers import register
from solvers.dualnet_accel import FamilyNet, factory, number_option

__all__ = ["SimplifiedDualNet"]


class SimplifiedDualNet(FamilyNet):
    """The simplified dual network, not eq. 14. Options: step (alpha = h / eps, in (0, 2),
    default 1), and the common ones of `FamilyNet`."""

    name: ClassVar[str] = "sdnn"
    method: ClassVar[int] = fk.SDNN
    dual: ClassVar[bool] = False
    #: its 2e5-step cap (~1 s a call) on 8% of real_random's items (measured at preset mid)
    slow_subset: ClassVar[int | None] = 8
    _OWN: ClassVar[tuple[str, ...]] = ("step",)

    def _parse(self, opts: dict[str, Any]) -> None:
        self.step = number_option(self.name, opts, "step", 1.0, high=2.0)


register(SimplifiedDualNet.name, factory(SimplifiedDualNet))
