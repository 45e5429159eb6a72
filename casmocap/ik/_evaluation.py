"""Task objectives evaluated by forward kinematics, shared by the geometric IK methods.

The geometric methods (analytic, FABRIK, CCD) move points and axes of their own; what they report
is never taken from those internal points but from the model's forward kinematics at the returned
posture: each task's objective ``sum_i w_i r_i(q)^2`` from the same task residuals that the
lexicographic solver minimises, through one compiled CasADi Function.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.hierarchy import Hierarchy, Level, symbolic_levels, task_parameters
from casmocap.kinematics import Kinematics
from casmocap.tasks import FrameData, Task, objective_of


class TaskEvaluator:
    """Per-task objectives of a set of tasks at a posture.

    Attributes:
        hierarchy: the tasks as one level (their parameter layout).
    """

    def __init__(self, kin: Kinematics, tasks: Sequence[Task]):
        self.kin = kin
        self.hierarchy = Hierarchy((Level(tuple(tasks), "targets"),))
        self.hierarchy.validate(kin.model)
        sym = symbolic_levels(kin, self.hierarchy)
        per_task = ca.vertcat(*[objective_of([t]) for t in sym.terms[0]])
        self._function = ca.Function("task_objectives", [sym.q, sym.p], [per_task])

    def parameters(self, frame: FrameData) -> NDArray[np.float64]:
        """Parameter vector of every task for one frame."""
        return task_parameters(self.kin.model, self.hierarchy, frame)

    def objectives(self, q: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Objective of each task (n_tasks,) [weighted m^2 for point and marker tasks] at q (n_q,)."""
        return np.asarray(self._function(q, p)).reshape(-1)
