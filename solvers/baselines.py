"""The baseline IK methods of :mod:`casmocap.ik` as entrants: analytic limb IK, FABRIK, CCD and
Jacobian damped least squares with priorities.

Each wraps one class of the :class:`~casmocap.ik.base.Solver` protocol, built from the problem's
model and its tasks (or hierarchy, when the class takes one) and run frame by frame
(:func:`casmocap.benchmark.solve_frames`). A method raises
:class:`~casmocap.errors.UnsupportedProblem` at construction for a problem it cannot express; the
entrant then reports the combination unsupported with that reason, as it does when the method's
module is not there to import.

``scope`` says what a method is given: every task of the hierarchy (``all-levels``; a class that
takes a hierarchy gets it whole, one that takes tasks gets them all, and rejects what it cannot
weigh), or the top level's tasks only (``top-level``, for closed-form methods that solve one
target per limb; the lower levels are then not attempted, and the table's priority columns say
what that costs), or every tracking task (markers, points, frames) of every level in one set,
without the posture and coordinate tasks (``tracking``, for methods that only move points toward
targets: CCD, FABRIK).
"""

from __future__ import annotations

import importlib
import inspect
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from casmocap.benchmark import EntrantResult, ProblemData, solve_frames
from casmocap.errors import UnsupportedProblem
from casmocap.hierarchy import Hierarchy, Level
from casmocap.model.elements import GROUND, JointType
from casmocap.tasks import CoordinateTask, PointTask, PostureTask

Scope = Literal["all-levels", "top-level", "tracking"]


@dataclass(frozen=True)
class BaselineEntrant:
    """One baseline method in one configuration.

    Attributes:
        name: the entrant's name in the tables.
        module: the module holding the solver class.
        class_name: the solver class.
        scope: what the solver is given (see the module docstring).
        settings_class: the settings class in the same module, or None for the default.
        settings: keyword arguments of the settings class.
        method_note: what the method does beyond its name, for the table's note column.
    """

    name: str
    module: str
    class_name: str
    scope: Scope = "all-levels"
    settings_class: str | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    method_note: str = ""

    def _build(self, problem: ProblemData) -> tuple[Any, float]:
        """(solver, construction time [s]); ImportError / UnsupportedProblem pass through."""
        module = importlib.import_module(self.module)
        cls = getattr(module, self.class_name)
        hierarchy = problem.hierarchy
        if self.scope == "top-level":
            hierarchy = replace(hierarchy, levels=hierarchy.levels[:1])
        elif self.scope == "tracking":
            kept = tuple(
                t for t in hierarchy.tasks if not isinstance(t, (PostureTask, CoordinateTask))
            )
            hierarchy = replace(hierarchy, levels=(Level(kept, "tracking"),))
        params = list(inspect.signature(cls).parameters)
        takes_hierarchy = len(params) > 1 and "hierarch" in params[1]
        what: Hierarchy | tuple = hierarchy if takes_hierarchy else hierarchy.tasks
        args: list[Any] = [problem.model, what]
        if self.settings_class is not None:
            args.append(getattr(module, self.settings_class)(**dict(self.settings)))
        t0 = time.perf_counter()
        solver = cls(*args)
        return solver, time.perf_counter() - t0

    def supports(self, problem: ProblemData) -> bool | str:
        try:
            self._build(problem)
        except ImportError as exc:
            return f"{self.module}.{self.class_name} is not available ({exc})"
        except AttributeError as exc:
            return f"{self.module}: {exc}"
        return True  # UnsupportedProblem propagates: the harness records its message

    def run(self, problem: ProblemData) -> EntrantResult:
        solver, setup_s = self._build(problem)
        result = solve_frames(solver, problem, setup_s)
        levels = len(problem.hierarchy.levels)
        notes = {"top-level": "level 1 only" if levels > 1 else "all tasks",
                 "tracking": "tracking tasks of every level in one set, no posture task",
                 "all-levels": "the problem's hierarchy"}  # fmt: skip
        note = notes[self.scope]
        return replace(result, notes=(note, self.method_note) if self.method_note else (note,))


ENTRANTS = (
    BaselineEntrant("analytic-limb", "casmocap.ik.baselines.analytic", "AnalyticLimbSolver", "top-level"),
    BaselineEntrant(
        "fabrik",
        "casmocap.ik.baselines.fabrik",
        "FabrikSolver",
        "tracking",
        method_note="point iteration, then a bounded joint-space finish (flag refined)",
    ),
    BaselineEntrant(
        "fabrik-points",
        "casmocap.ik.baselines.fabrik",
        "FabrikSolver",
        "tracking",
        settings_class="FabrikSettings",
        settings={"refine_iterations": 0, "max_iter": 200},
        method_note="point iteration only (200 iterations), no joint-space finish",
    ),
    BaselineEntrant("ccd", "casmocap.ik.baselines.ccd", "CCDSolver", "tracking"),
    BaselineEntrant("dls-priorities", "casmocap.ik.baselines.jacobian", "JacobianSolver"),
)


@dataclass(frozen=True)
class TwoLinkEntrant:
    """The planar 2-link closed form (:func:`casmocap.ik.baselines.analytic.two_link_planar`) on a model that
    is exactly such a chain: two hinges about z from ground, the second at ``(l1, 0, 0)`` of the
    first body, one point task at ``(l2, 0, 0)`` of the second body. The elbow branch is the sign
    of the elbow's range (a range across 0 picks the branch of the starting posture)."""

    name: str = "analytic-2link"

    def _geometry(self, problem: ProblemData) -> tuple[float, float, str, int]:
        from casmocap.ik.baselines.analytic import two_link_planar  # noqa: F401  (availability check)

        model, tasks = problem.model, problem.hierarchy.tasks
        if len(model.joints) != 2 or len(tasks) != 1 or not isinstance(tasks[0], PointTask):
            raise UnsupportedProblem(
                "the 2-link closed form needs a 2-joint model and one point task"
            )
        first, second = model.joints_in_order
        task = tasks[0]
        planar = all(
            j.type is JointType.HINGE and np.allclose(j.axes[0].axis, (0, 0, 1))
            and np.allclose(j.frame_in_parent.rotation, np.eye(3)) and j.frame_in_child.is_identity()
            for j in (first, second)
        )  # fmt: skip
        l1_vec, l2_vec = second.frame_in_parent.translation, np.asarray(task.point_in_body)
        if not (planar and first.parent == GROUND and first.frame_in_parent.is_identity()
                and task.body == second.child and l1_vec[0] > 0 and l2_vec[0] > 0
                and np.allclose(l1_vec[1:], 0) and np.allclose(l2_vec[1:], 0)):  # fmt: skip
            raise UnsupportedProblem(
                "the model is not a planar 2-link chain along x with hinges about z"
            )
        lo, hi = model.coordinate(second.coordinates[0]).range
        start = problem.q_initial if problem.q_initial is not None else model.default_q()
        elbow = (
            1
            if lo >= 0
            else -1
            if hi <= 0
            else (1 if start[model.q_index(second.coordinates[0])] >= 0 else -1)
        )
        return float(l1_vec[0]), float(l2_vec[0]), task.name, elbow

    def supports(self, problem: ProblemData) -> bool | str:
        try:
            self._geometry(problem)
        except ImportError as exc:
            return f"casmocap.ik.baselines.analytic is not available ({exc})"
        return True

    def run(self, problem: ProblemData) -> EntrantResult:
        from casmocap.ik.baselines.analytic import two_link_planar

        l1, l2, task, elbow = self._geometry(problem)
        model, n = problem.model, problem.n_frames
        q, times, reached = np.zeros((n, model.n_q)), np.zeros(n), np.zeros(n, dtype=bool)
        shoulder, elbow_name = (j.coordinates[0] for j in model.joints_in_order)
        for i, frame in enumerate(problem.frames):
            target = np.asarray(frame.targets[task], dtype=float)
            t0 = time.perf_counter()
            solution = two_link_planar(l1, l2, target[:2], elbow)  # type: ignore[arg-type]
            times[i] = (time.perf_counter() - t0) * 1e3
            q[i, model.q_index(shoulder)] = float(solution.theta1)
            q[i, model.q_index(elbow_name)] = float(solution.theta2)
            reached[i] = bool(solution.reached)
        return EntrantResult(q, times, np.ones(n), reached, notes=("closed form",))


ENTRANTS = (*ENTRANTS, TwoLinkEntrant())
