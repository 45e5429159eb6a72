"""Forward kinematics of the geometric IK methods' tasks: objectives and a joint-space finish.

The geometric methods (analytic, FABRIK, CCD) move points and axes of their own; what they report
is never taken from those internal points but from the model's forward kinematics at the returned
posture: each task's objective ``sum_i w_i r_i(q)^2`` from the same task residuals that the
lexicographic solver minimises, through one compiled CasADi Function.

:class:`PointRefiner` finishes a geometric answer in joint space: bounded Levenberg-Marquardt
iterations (Levenberg 1944, Marquardt 1963; the bounds by an active set that fixes a coordinate at
a bound while the step pushes it outward) on the weighted effector point errors, over a chosen set
of coordinates, from the geometric method's posture. A point method leaves its effectors close to
their targets but its conversion back to joint angles and the clamping at the coordinate ranges
move them; a few such iterations restore ``FK(IK(x)) = x`` where the target is reachable within
the ranges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.hierarchy import Hierarchy, Level, symbolic_levels, task_parameters
from casmocap.ik.baselines._chains import wrap_periodic
from casmocap.kinematics import Kinematics
from casmocap.tasks import FrameData, Task, objective_of

#: Levenberg-Marquardt damping: start, and the cap at which a refinement gives up [m^2].
INITIAL_DAMPING = 1e-6
MAX_DAMPING = 1e6
#: A restart moves coordinates off their bounds by this fraction of their range (at most
#: BOUND_RELEASE_MAX [rad or m]).
BOUND_RELEASE_FRACTION = 0.05
BOUND_RELEASE_MAX = 0.1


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


@dataclass(frozen=True)
class Refinement:
    """Outcome of :meth:`PointRefiner.refine`.

    Attributes:
        q: posture (n_q,) [rad, m].
        iterations: accepted and rejected Levenberg-Marquardt iterations.
        max_distance: largest weighted-in effector-to-target distance at ``q`` [m].
    """

    q: NDArray[np.float64]
    iterations: int
    max_distance: float


class PointRefiner:
    """Bounded Levenberg-Marquardt on effector points over some coordinates (module docstring).

    Args:
        kin: the model's kinematics.
        points: effector points as (body, point in body (3,) [m]).
        q_indices: the coordinates it may move (k,); the others keep their values.
        lower, upper: coordinate bounds (n_q,) [rad, m].
        periodic: coordinates (n_q,) that wrap around their full-turn range instead of stopping
            at its ends (:func:`~casmocap.ik.baselines._chains.periodic_coordinates`).
    """

    def __init__(self, kin: Kinematics, points: Sequence[tuple[str, NDArray[np.float64]]],
                 q_indices: NDArray[np.intp], lower: NDArray[np.float64],
                 upper: NDArray[np.float64], periodic: NDArray[np.bool_]):  # fmt: skip
        q = ca.SX.sym("q", kin.model.n_q)
        positions = ca.vertcat(*[kin.point_function(body, p)(q) for body, p in points])
        jacobian = ca.jacobian(positions, q)[:, [int(i) for i in q_indices]]
        self._function = ca.Function(
            "effector_points_and_jacobian", [q], [positions, ca.densify(jacobian)]
        )
        self.q_indices = np.asarray(q_indices, dtype=np.intp)
        self.lower, self.upper = lower[self.q_indices], upper[self.q_indices]
        self.periodic = periodic[self.q_indices]
        # the active set only stops at bounds that are walls
        self._wall_lower = np.where(self.periodic, -np.inf, self.lower)
        self._wall_upper = np.where(self.periodic, np.inf, self.upper)
        self.n_points = len(points)

    def _evaluate(self, q: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        positions, jacobian = self._function(q)
        return np.asarray(positions).reshape(-1, 3), np.asarray(jacobian)

    def refine(self, q: NDArray[np.float64], targets: NDArray[np.float64],
               weights: NDArray[np.float64], tolerance: float, max_iter: int) -> Refinement:  # fmt: skip
        """Iterate from q (n_q,) toward targets (n, 3) [m] with weights (n,).

        Each run stops when every effector with weight > 0 is within ``tolerance`` [m], when the
        damping reaches its cap (no descent left), or after ``max_iter``. A run that ends short of
        the tolerance is repeated from postures whose coordinates on a bound are moved inside
        (first the given posture, then the run's result): at a bound the error can be stationary without being minimal (a straight knee at its range end
        has no gradient toward bending), which no descent leaves. The best run is returned.
        """
        best = self._run(q, targets, weights, tolerance, max_iter)
        iterations = best.iterations
        margin = np.minimum(BOUND_RELEASE_FRACTION * (self.upper - self.lower), BOUND_RELEASE_MAX)
        for origin in (np.asarray(q, dtype=float), best.q):  # the given posture, then the result
            if best.max_distance <= tolerance:
                break
            x = origin[self.q_indices]
            at_lower, at_upper = x <= self._wall_lower, x >= self._wall_upper
            if not (at_lower.any() or at_upper.any()):
                continue
            start = origin.copy()
            start[self.q_indices] = np.where(
                at_lower, self.lower + margin, np.where(at_upper, self.upper - margin, x)
            )
            again = self._run(start, targets, weights, tolerance, max_iter)
            iterations += again.iterations
            if again.max_distance < best.max_distance:
                best = again
        return Refinement(best.q, iterations, best.max_distance)

    def _run(self, q: NDArray[np.float64], targets: NDArray[np.float64],
             weights: NDArray[np.float64], tolerance: float, max_iter: int) -> Refinement:  # fmt: skip
        q = np.array(q, dtype=float)
        seen = weights > 0
        root_w = np.repeat(np.sqrt(np.where(seen, weights, 0.0)), 3)
        goal = np.where(seen[:, None], targets, 0.0).reshape(-1)

        def state(x: NDArray) -> tuple[NDArray, NDArray, float, float]:
            positions, jac = self._evaluate(x)
            error = np.where(seen[:, None], positions - targets, 0.0)
            residual = root_w * (positions.reshape(-1) - goal)
            distance = float(np.max(np.linalg.norm(error, axis=1), initial=0.0))
            return residual, root_w[:, None] * jac, float(residual @ residual), distance

        residual, jac, cost, distance = state(q)
        damping, iterations = INITIAL_DAMPING, 0
        while distance > tolerance and iterations < max_iter and damping < MAX_DAMPING:
            iterations += 1
            x = q[self.q_indices]
            free = np.ones(len(x), dtype=bool)
            gradient = jac.T @ residual
            for _ in range(len(x) + 1):  # fix coordinates at a bound that the step pushes out
                a = jac[:, free]
                step = np.zeros(len(x))
                step[free] = -np.linalg.solve(a.T @ a + damping * np.eye(int(free.sum())),
                                              gradient[free])  # fmt: skip
                out = free & (
                    ((x <= self._wall_lower) & (step < 0)) | ((x >= self._wall_upper) & (step > 0))
                )
                if not out.any():
                    break
                free &= ~out
            trial = q.copy()
            trial[self.q_indices] = np.clip(
                wrap_periodic(x + step, self.lower, self.periodic), self.lower, self.upper
            )
            r_new, j_new, c_new, d_new = state(trial)
            if c_new < cost:
                q, residual, jac, cost, distance = trial, r_new, j_new, c_new, d_new
                damping = max(damping / 10.0, INITIAL_DAMPING)
            else:
                damping *= 10.0
        return Refinement(q, iterations, distance)
