"""What the fast path evaluates and compares per iteration: everything evaluated at one posture,
and the lexicographic step judge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from casmocap.buffered import BufferedFunction
from casmocap.ik._hierarchical_step import LinearisedLevel

__all__ = ["BufferedFunction", "Point", "judge"]


def judge(new: NDArray, old: NDArray, allowed: NDArray, floor: NDArray | float = 1e-16) -> int:
    """Lexicographic comparison with the tolerance rule: +1 take the step, 0 stationary, -1 reject.

    Levels are compared from the highest: a level that rises above ``allowed`` (its best value so
    far plus its tolerance delta_j, the rule of the IPOPT path) rejects the step; a level that
    improves accepts it; a level within its window defers to the levels below it. Changes
    within ``1e-13`` relative (a few hundred round-offs of a sum of squares) or ``floor``
    absolute count as none: a wider window would let a lower level block a higher one's last
    digits. (Level 0's merit, the squared constraint violation, needs a floor far below the
    others': a violation of 3e-9 m is 1e-17 m^2, and its repair must count as progress.)
    """
    eps = floor + 1e-13 * np.abs(old)
    for j in range(len(new)):
        if new[j] > old[j] + eps[j] and new[j] > allowed[j]:
            return -1
        if new[j] < old[j] - eps[j]:
            return 1
    return 0


@dataclass
class Point:
    """Everything evaluated at one posture."""

    q: NDArray[np.float64]
    levels: list[LinearisedLevel]
    eq: NDArray[np.float64]  # (n_eq,) equality residuals
    eq_jac: NDArray[np.float64]
    ineq: NDArray[np.float64]  # (n_ineq,) c(q) - lower, >= 0 when satisfied
    ineq_jac: NDArray[np.float64]
    p: NDArray[np.float64]  # the frame's task parameters
    #: violations up to this count as none in the merit [m or rad]
    dead_zone: float = 0.0

    @property
    def objectives(self) -> NDArray[np.float64]:
        return np.array([lv.residual @ lv.residual for lv in self.levels])

    @property
    def violation(self) -> float:
        """Sum of squared constraint violations beyond ``dead_zone``. Within it a posture is
        feasible: a repair of 1e-10 m must not outrank the levels (a step that trades a level-1
        loss for such a repair, and the next one the repair back for a level-1 gain, would be
        accepted in turn for ever)."""
        if not (self.eq.size or self.ineq.size):
            return 0.0
        dz = self.dead_zone
        eq = np.maximum(np.abs(self.eq) - dz, 0.0)
        ineq = np.maximum(-self.ineq - dz, 0.0)
        return float(eq @ eq + ineq @ ineq)

    def merit(self) -> NDArray[np.float64]:
        """(violation, F_1, ..., F_K): what the lexicographic judge compares."""
        return np.array([self.violation, *(float(lv.residual @ lv.residual) for lv in self.levels)])

    def max_violation(self) -> float:
        if not (self.eq.size or self.ineq.size):
            return 0.0
        parts = [np.abs(self.eq), np.maximum(-self.ineq, 0.0)]
        return float(max((float(x.max()) for x in parts if x.size), default=0.0))
