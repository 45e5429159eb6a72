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
clamped to the coordinate's range (wrapped, for a full-turn hinge coordinate) and applied, as a rigid motion, to every effector point and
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
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.baselines._chains import FULL_TURN_RAD, axis_set, descendants, periodic_coordinates
from casmocap.ik.baselines._evaluation import TaskEvaluator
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


class _CompiledSweep:
    """The sweep Function evaluated through ``Function.buffer()`` into preallocated arrays."""

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffer, self._eval = function.buffer()
        n_q = function.size1_in(0)
        self._q = np.zeros(n_q)
        self._targets = np.zeros(function.numel_in(1))
        self._weights = np.zeros(function.numel_in(2))
        self._q_next = np.zeros(n_q)
        self._objective = np.zeros(1)
        for index, array in enumerate((self._q, self._targets, self._weights)):
            self._buffer.set_arg(index, memoryview(array))  # type: ignore[call-arg,arg-type]
        for index, array in enumerate((self._q_next, self._objective)):
            self._buffer.set_res(index, memoryview(array))  # type: ignore[call-arg,arg-type]

    def set_task(self, targets: NDArray[np.float64], weights: NDArray[np.float64]) -> None:
        """Targets (n, 3) [m] and weights (n,) of the effectors for the next sweeps."""
        self._targets[:] = targets.reshape(-1)  # (n, 3) row-major = (3, n) column-major
        self._weights[:] = weights

    def __call__(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """One sweep from q (n_q,): (next q (n_q,), objective there [weighted m^2])."""
        self._q[:] = q
        self._eval()
        return self._q_next.copy(), float(self._objective[0])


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
        self._periodic = periodic_coordinates(model) & self.settings.joint_limits
        self._sweep = _CompiledSweep(self._sweep_function())

    def _sweep_function(self) -> ca.Function:
        """One CCD sweep as a CasADi Function ``(q, targets (3, n), weights (n,)) -> (q, objective)``.

        The sweep starts from the forward kinematics of ``q`` (effector points, axis directions
        and pivots), visits the active axes distal first, and applies each clamped closed-form
        update as a rigid motion to the points and axes below it; the objective is evaluated by
        forward kinematics of the new ``q``. Built once, evaluated per sweep through a buffer.
        """
        n_q, n_e = self.model.n_q, len(self.effectors)
        q = ca.SX.sym("q", n_q)
        targets = ca.SX.sym("targets", 3, n_e)
        weights = ca.SX.sym("weights", n_e)
        effector_points = ca.Function(
            "effector_points",
            [q],
            [ca.horzcat(*[self.kin.point_function(e.body, e.point)(q) for e in self.effectors])],
        )
        directions, pivots = self.axes.function(q)
        points = effector_points(q)
        coordinates = [q[i] for i in range(n_q)]
        for j in range(self.axes.size - 1, -1, -1):  # distal axes first (Wang & Chen 1991)
            cols = np.flatnonzero(self._moves_point[j]).tolist()
            if not self._active[j] or not cols:
                continue
            i = int(self.axes.q_indices[j])
            n, c = directions[:, j], pivots[:, j]
            w = weights[cols]
            if self.axes.is_rotation[j]:
                u = points[:, cols] - ca.repmat(c, 1, len(cols))
                v = targets[:, cols] - ca.repmat(c, 1, len(cols))
                sin_part = ca.dot(n, ca.cross(u, v) @ w)
                cos_part = ca.dot(ca.sum1(u * v).T - ((n.T @ u) * (n.T @ v)).T, w)
                delta = ca.atan2(sin_part, cos_part)
            else:
                total = ca.sum1(w)
                shift = ca.dot((n.T @ (targets[:, cols] - points[:, cols])).T, w)
                delta = ca.if_else(total > 0, shift / ca.if_else(total > 0, total, 1.0), 0.0)
            if self._periodic[i]:  # a full-turn hinge: wrap into its range, turn by delta
                moved = coordinates[i] + delta
                turns = ca.floor((moved - self.lower[i]) / FULL_TURN_RAD)
                coordinates[i] = moved - turns * FULL_TURN_RAD
            else:
                clamped = ca.fmin(ca.fmax(coordinates[i] + delta, self.lower[i]), self.upper[i])
                delta = clamped - coordinates[i]
                coordinates[i] = clamped
            below = np.flatnonzero(self.axes.moves_axis[j]).tolist()
            if self.axes.is_rotation[j]:
                k = ca.skew(n)
                rotation = ca.SX.eye(3) + ca.sin(delta) * k + (1.0 - ca.cos(delta)) * (k @ k)
                points[:, cols] = rotation @ (points[:, cols] - ca.repmat(c, 1, len(cols))) + c
                if below:
                    pivots[:, below] = (
                        rotation @ (pivots[:, below] - ca.repmat(c, 1, len(below))) + c
                    )
                    directions[:, below] = rotation @ directions[:, below]
            else:
                points[:, cols] = points[:, cols] + ca.repmat(delta * n, 1, len(cols))
                if below:
                    pivots[:, below] = pivots[:, below] + ca.repmat(delta * n, 1, len(below))
        q_new = ca.vertcat(*coordinates)
        error = effector_points(q_new) - targets
        objective = ca.dot(ca.sum1(error * error).T, weights)
        return ca.Function(
            "ccd_sweep", [q, targets, weights], [q_new, objective],
            ["q", "targets", "weights"], ["q_next", "objective"],
        )  # fmt: skip

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        st = self.settings
        p = self.evaluator.parameters(frame)
        targets, weights = targets_and_weights(self.tasks, self.model, p)
        q = np.clip(np.asarray(q_initial, dtype=float), self.lower, self.upper)
        total_weight = max(float(weights.sum()), 1e-300)
        sweep = self._sweep
        sweep.set_task(targets, weights)
        previous = float(self.evaluator.objectives(q, p).sum())
        sweeps, converged = 0, previous / total_weight <= st.tolerance**2
        while not converged and sweeps < st.max_sweeps:
            sweeps += 1
            q_next, current = sweep(q)
            if current > previous:  # round-off only: an exact CCD sweep never increases it
                break
            q = q_next
            converged = current / total_weight <= st.tolerance**2
            if previous - current <= st.min_improvement * max(previous, 1e-300):
                break
            previous = current
        objectives = self.evaluator.objectives(q, p)
        converged = bool(objectives.sum() / total_weight <= st.tolerance**2)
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
