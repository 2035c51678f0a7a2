"""Semismooth Newton on the dual of eq. (12), one module per arm. Not a network: the ceiling
of the dual formulation. Not eq. (14).

Module i maximises the same concave dual as eq. (14) climbs, q_i(lambda) = min over the box of
1/2 |theta|^2 + lambda^T (J_i theta - v_i), whose gradient r_i = J_i g(-J_i^T lambda) - v_i is
the right side of eq. (14a). Each step solves, with F the joints g leaves free,

    (J_F J_F^T + delta I) d = r_i,     delta = |r_i| min(1, |r_i|)   (a vanishing regulariser)

and takes lambda += t d, t the first of 1, 1/2, 1/4, .. that meets Armijo's condition on q_i
(or brings |r_i|_inf within the tolerance). It needs what a module of eq. (14) needs, J_i, the
bounds and v_i, plus an n x n linear solve per step: a numerical method, not a circuit. The
output, mu_i (eq. 9), stopping rule, cap, time limit, Farkas test (every step, on r_i and d)
and warm start are those of `solvers.dualnet`; time_eps is the number of steps.
"""

from __future__ import annotations

from typing import ClassVar

from solvers import _family_kernels as fk
from solvers import register
from solvers.dualnet_accel import FamilyNet, factory

__all__ = ["DualNetNewton"]


class DualNetNewton(FamilyNet):
    """Not a network: the ceiling of the dual formulation (see the module docstring).
    Options: the common ones of `FamilyNet`."""

    name: ClassVar[str] = "dualnet-newton"
    method: ClassVar[int] = fk.NEWTON


register(DualNetNewton.name, factory(DualNetNewton))
