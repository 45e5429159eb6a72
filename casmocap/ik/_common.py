"""What the lexicographic solvers (IPOPT and Gauss-Newton) share: bounds, limit and reach flags."""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.hierarchy import Hierarchy, SymbolicLevels
from casmocap.model.model import Model
from casmocap.tasks import CenterOfMassTask, FramePoseTask, GazeTask, PointTask, objective_of

#: An effector task whose squared residual (per unit weight) stays above this is flagged
#: ``unreachable`` [m^2]: (1 mm)^2.
UNREACHABLE_THRESHOLD_M2 = 1e-6
REACHABILITY_TASKS = (PointTask, FramePoseTask, CenterOfMassTask, GazeTask)


def solver_bounds(model: Model, hierarchy: Hierarchy) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bounds on q for IK: the model's (level 0), none when joint limits are off, and none for a
    rotational range spanning a full turn (it is no limit; left free, angles stay continuous)."""
    lb, ub = model.q_bounds()
    unlocked = np.array([not model.coordinate(n).locked for n in model.q_names], dtype=bool)
    if not hierarchy.constraints.joint_limits:
        lb[unlocked], ub[unlocked] = -np.inf, np.inf
    for i, name in enumerate(model.q_names):
        c = model.coordinate(name)
        if unlocked[i] and c.is_rotational and c.range[1] - c.range[0] >= 2 * np.pi - 1e-6:
            lb[i], ub[i] = -np.inf, np.inf
    return lb, ub


def limits_hit(
    model: Model, lb: NDArray, ub: NDArray, q: NDArray, tol: float = 1e-6
) -> tuple[str, ...]:
    """Names of free coordinates at (within ``tol`` of) a bound."""
    free = lb < ub
    hit = free & ((q <= lb + tol) | (q >= ub - tol))
    return tuple(n for n, h in zip(model.q_names, hit) if h)


def task_objectives_function(sym: SymbolicLevels) -> ca.Function:
    """(q, p) -> the objective of every task of the hierarchy, in hierarchy order."""
    flat = [t for level_terms in sym.terms for t in level_terms]
    return ca.Function("task_objectives", [sym.q, sym.p], [ca.vertcat(*[objective_of([t]) for t in flat])])


class ReachCheck:
    """Flags effector tasks (points, frames, centre of mass, gaze) left out of reach."""

    def __init__(self, hierarchy: Hierarchy, task_objectives: ca.Function):
        self._tasks = hierarchy.tasks
        self._targets = [i for i, t in enumerate(self._tasks) if isinstance(t, REACHABILITY_TASKS)]
        self.task_objectives = task_objectives

    def flags(self, q: NDArray, p: NDArray) -> list[str]:
        """``unreachable:<task>`` for each effector task above the threshold at q."""
        if not self._targets:
            return []
        per_task = np.asarray(self.task_objectives(q, p)).reshape(-1)
        return [
            f"unreachable:{self._tasks[i].name}"
            for i in self._targets
            if self._tasks[i].weight > 0
            and per_task[i] / self._tasks[i].weight > UNREACHABLE_THRESHOLD_M2
        ]
