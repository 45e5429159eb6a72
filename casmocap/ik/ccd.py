"""Cyclic coordinate descent (CCD) IK on a Model's joint axes.

CCD (Wang & Chen 1991, "A combined optimization method for solving the inverse kinematics problem
of mechanical manipulators", IEEE Trans. Robotics and Automation 7:489; surveyed by Kenwright 2012,
"Inverse kinematics - cyclic coordinate descent (CCD)", Journal of Graphics Tools 16:177) visits
one joint axis at a time, from the effectors toward the base, and moves it by the amount that
minimises the effector error with every other coordinate fixed. For a rotation about an axis
``n`` through ``c`` that optimum is closed form: with ``u_i = e_i - c`` the effector points and
``v_i = t_i - c`` their targets,

    delta = atan2(sum_i w_i n . (u_i x v_i), sum_i w_i (u_i . v_i - (n . u_i)(n . v_i)))

and for a translation along ``n`` it is the weighted mean of ``n . (t_i - e_i)``. The update is then
clamped to the coordinate's range and applied, as a rigid motion, to every effector point and
axis below it: sequential over axes (the method's nature), vectorised over points and axes.

Effectors are points on bodies: :class:`PointTask` targets and the markers of a
:class:`MarkerTask` (missing markers get weight 0). Each sweep starts from the model's forward
kinematics, and the reported objective is always evaluated by forward kinematics.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.ik._chains import angle_about_axis, axis_set, descendants, rotation_matrices
from casmocap.ik._evaluation import TaskEvaluator
from casmocap.ik.base import IKResult, LevelStats
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, Joint
from casmocap.model.model import Model
from casmocap.tasks import FrameData, MarkerTask, PointTask, Task


@dataclass(frozen=True)
class CCDSettings:
    """Settings of :class:`CCDSolver`.

    Attributes:
        tolerance: stop when the weighted RMS effector error is below this [m].
        max_sweeps: cap on sweeps over all axes.
        min_improvement: stop when a sweep lowers the objective by less than this fraction.
        joint_limits: clamp at the model's coordinate ranges.
    """

    tolerance: float = 1e-6
    max_sweeps: int = 500
    min_improvement: float = 1e-10
    joint_limits: bool = True


@dataclass(frozen=True)
class _Effector:
    body: str
    point: NDArray[np.float64]


def effectors_of(model: Model, tasks: Sequence[Task], method: str) -> list[_Effector]:
    """Effector points of point and marker tasks, in task order (markers in task order).

    Raises:
        UnsupportedProblem: any other task type.
    """
    out: list[_Effector] = []
    for task in tasks:
        if isinstance(task, PointTask):
            out.append(_Effector(task.body, np.asarray(task.point_in_body, dtype=float)))
        elif isinstance(task, MarkerTask):
            out.extend(
                _Effector(model.marker(m).body, model.marker(m).offset) for m in task.markers
            )
        else:
            raise UnsupportedProblem(
                f"{method} cannot express task '{task.name}' ({type(task).__name__}): it moves "
                "points on bodies toward targets (PointTask, MarkerTask)"
            )
    return out


def targets_and_weights(tasks: Sequence[Task], model: Model, p: NDArray) -> tuple[NDArray, NDArray]:
    """Targets (n, 3) [m] and weights (n,) of the effectors from the tasks' parameter vector."""
    targets, weights, offset = [], [], 0
    for task in tasks:
        values = p[offset : offset + task.n_params(model)]
        offset += task.n_params(model)
        if isinstance(task, PointTask):
            targets.append(values[0:3][None])
            weights.append(values[3:4])
        elif isinstance(task, MarkerTask):
            n = len(task.markers)
            targets.append(values[: 3 * n].reshape(n, 3))
            weights.append(values[3 * n :])
        else:
            raise UnsupportedProblem(
                f"task '{task.name}' ({type(task).__name__}) has no effector points "
                "(PointTask, MarkerTask)"
            )
    return np.concatenate(targets), np.concatenate(weights)


def chain_joints(model: Model, bodies: Sequence[str]) -> tuple[Joint, ...]:
    """Joints from ground to every body in ``bodies``, parent first, without fully locked joints."""
    needed: set[str] = set()
    for body in bodies:
        node = body
        while node != GROUND:
            joint = model.joint_of_body(node)
            needed.add(joint.name)
            node = joint.parent
    return tuple(
        j for j in model.joints_in_order
        if j.name in needed and not all(model.coordinate(c).locked for c in j.coordinates)
    )  # fmt: skip


class CCDSolver:
    """CCD on a Model (see the module docstring).

    Raises:
        UnsupportedProblem: tasks other than points and markers; joints with coupling functions.
    """

    name = "ccd"

    def __init__(self, model: Model, tasks: Sequence[Task], settings: CCDSettings | None = None,
                 kinematics: Kinematics | None = None):  # fmt: skip
        self.model = model
        self.settings = settings or CCDSettings()
        self.kin = kinematics or Kinematics(model)
        self.tasks = tuple(tasks)
        self.effectors = effectors_of(model, self.tasks, "CCD")
        self.evaluator = TaskEvaluator(self.kin, self.tasks)
        bodies = [e.body for e in self.effectors]
        self.axes = axis_set(self.kin, chain_joints(model, bodies), "CCD")
        lower, upper = model.q_bounds()
        if not self.settings.joint_limits:
            free = lower < upper
            lower[free], upper[free] = -np.inf, np.inf
        self.lower, self.upper = lower, upper
        below = {b: descendants(model, b) for b in set(self.axes.child_bodies)}
        self._moves_point = np.array(
            [[e.body in below[b] for e in self.effectors] for b in self.axes.child_bodies],
            dtype=bool,
        ).reshape(self.axes.size, len(self.effectors))
        self._active = ~(self.lower[self.axes.q_indices] >= self.upper[self.axes.q_indices])
        q = ca.SX.sym("q", model.n_q)
        points = [self.kin.point_function(e.body, e.point)(q) for e in self.effectors]
        self._points = ca.Function("effector_points", [q], [ca.horzcat(*points)])

    def _state(self, q: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        directions, pivots = self.axes.function(q)
        points = np.asarray(self._points(q)).T
        return np.asarray(directions).T.copy(), np.asarray(pivots).T.copy(), points

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        st = self.settings
        p = self.evaluator.parameters(frame)
        targets, weights = targets_and_weights(self.tasks, self.model, p)
        q = np.clip(np.asarray(q_initial, dtype=float), self.lower, self.upper)
        total_weight = max(float(weights.sum()), 1e-300)

        def objective(points: NDArray) -> float:
            return float(weights @ np.sum((points - targets) ** 2, axis=1))

        directions, pivots, points = self._state(q)
        previous = objective(points)
        sweeps, converged = 0, previous / total_weight <= st.tolerance**2
        order = [j for j in range(self.axes.size - 1, -1, -1) if self._active[j]]
        while not converged and sweeps < st.max_sweeps:
            sweeps += 1
            for j in order:  # distal axes first (Wang & Chen 1991)
                moved = self._moves_point[j] & (weights > 0)
                if not moved.any():
                    continue
                n, c, i = directions[j], pivots[j], self.axes.q_indices[j]
                if self.axes.is_rotation[j]:
                    delta = float(
                        angle_about_axis(n, points[moved] - c, targets[moved] - c, weights[moved])
                    )
                else:
                    delta = float(
                        weights[moved]
                        @ ((targets[moved] - points[moved]) @ n)
                        / weights[moved].sum()
                    )
                delta = float(np.clip(q[i] + delta, self.lower[i], self.upper[i]) - q[i])
                if delta == 0.0:
                    continue
                q[i] += delta
                below = self.axes.moves_axis[j]
                if self.axes.is_rotation[j]:
                    rotation = rotation_matrices(n, delta)
                    points[self._moves_point[j]] = (
                        points[self._moves_point[j]] - c
                    ) @ rotation.T + c
                    pivots[below] = (pivots[below] - c) @ rotation.T + c
                    directions[below] = directions[below] @ rotation.T
                else:
                    points[self._moves_point[j]] += delta * n
                    pivots[below] += delta * n
            directions, pivots, points = self._state(q)  # re-synchronise with the model's FK
            current = objective(points)
            converged = current / total_weight <= st.tolerance**2
            if previous - current <= st.min_improvement * max(previous, 1e-300):
                break
            previous = current
        objectives = self.evaluator.objectives(q, p)
        status = (
            "Converged" if converged else "Stalled" if sweeps < st.max_sweeps else "Maximum_Sweeps"
        )
        flags = [] if converged else ["not_reached"]
        free = self.lower < self.upper
        if np.any(free & ((q <= self.lower + 1e-12) | (q >= self.upper - 1e-12))):
            flags.append("limit_active")
        wall = (time.perf_counter() - t0) * 1e3
        level = LevelStats(float(objectives.sum()), status, converged, sweeps)
        return IKResult(q, converged, status, sweeps, wall, (level,), tuple(flags))
