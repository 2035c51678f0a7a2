"""Zhang's LVI-based primal-dual neural network (LVI-PDNN) for QP (5), one module per arm.
Not eq. (14).

Module i has the state y = [x; u] (m_i + n; u = -lambda_i in the sign of eq. 6a) and sees J_i,
its bounds and v_i. QP (5) of one arm is the linear variational inequality on
Omega = [eta_minus, eta_plus] x R^n with

    H = [[I, -J_i^T], [J_i, 0]],     p = [0; -v_i],
    dy/dt = gamma (I + H^T) (P_Omega(y - (H y + p)) - y)            (LVI-PDNN)
    dy/dt = gamma (P_Omega(y - (H y + p)) - y)                      (simplified LVI-PDNN)

(P_Omega clips x to the box, leaves u as it is). Its output is the state x clipped to the box
(exact there while the state converges to it); lambda = -u and mu = J_i^T u - g(J_i^T u) are
the multipliers it implies (eq. 9). Integrated by forward Euler:
with step h gamma given (option step), or, for the full form, He's projection-contraction step
relax |e|^2 / |(I + H^T) e|^2 (the largest for which the distance to every solution shrinks,
times relax in (0, 2)); the simplified form's default is 0.95 / max(|J_i|_2^2, 1), inside
Euler's stability bound min(2, 1 / |J_i|_2^2) on its interior linearisation (eigenvalues
-1 and the roots of s^2 + s + sigma^2 = 0, sigma a singular value of J_i). It stops when
(x, lambda, mu) passes the preset's test (`solvers._family_kernels`) and its dual output
g(-J_i^T lambda) the stopping rule of `solvers.dualnet` (without it, a QP infeasible by less
than the tolerance could be claimed solved), on a Farkas certificate, its cap or the time
limit; warm starts begin from the last answer (x, lambda, mu).
"""

from __future__ import annotations

from typing import Any, ClassVar

from solvers import _family_kernels as fk
from solvers import register
from solvers.dualnet_accel import FamilyNet, factory, number_option

__all__ = ["LviPdnn", "LviPdnnSimple"]


class LviPdnn(FamilyNet):
    """The LVI-based primal-dual network, not eq. 14. Options: step (h gamma; default: He's
    step), relax (in (0, 2), default 1.8), simplified (False: with (I + H^T)), and the
    common ones of `FamilyNet`."""

    name: ClassVar[str] = "lvi-pdnn"
    method: ClassVar[int] = fk.LVI
    dual: ClassVar[bool] = False
    simplified: ClassVar[bool] = False
    #: a linear rate: its 2e5-step cap (~1 s a call) on every singular item, 1e3-1e5 steps on
    #: real_random (measured at preset mid)
    slow_subset: ClassVar[int | None] = 2
    _OWN: ClassVar[tuple[str, ...]] = ("step", "relax", "simplified")

    def _parse(self, opts: dict[str, Any]) -> None:
        self.step = number_option(self.name, opts, "step", None)
        self.relax = number_option(self.name, opts, "relax", 1.8, high=2.0)
        self.simple = self._flag(opts, "simplified", self.simplified)

    def params(self) -> dict[int, float]:
        return {fk.RELAX: self.relax, fk.SIMPLE: float(self.simple)}


class LviPdnnSimple(LviPdnn):
    """The simplified LVI-PDNN (no (I + H^T)), not eq. 14: `LviPdnn` with simplified=True."""

    name: ClassVar[str] = "lvi-pdnn-simple"
    simplified: ClassVar[bool] = True


for _cls in (LviPdnn, LviPdnnSimple):
    register(_cls.name, factory(_cls))
