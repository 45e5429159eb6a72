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
what that costs).
"""

from __future__ import annotations

import importlib
import inspect
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from casmocap.benchmark import EntrantResult, ProblemData, solve_frames
from casmocap.hierarchy import Hierarchy

Scope = Literal["all-levels", "top-level"]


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
    """

    name: str
    module: str
    class_name: str
    scope: Scope = "all-levels"
    settings_class: str | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)

    def _build(self, problem: ProblemData) -> tuple[Any, float]:
        """(solver, construction time [s]); ImportError / UnsupportedProblem pass through."""
        module = importlib.import_module(self.module)
        cls = getattr(module, self.class_name)
        hierarchy = problem.hierarchy
        if self.scope == "top-level":
            hierarchy = replace(hierarchy, levels=hierarchy.levels[:1])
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
        note = "level 1 only" if self.scope == "top-level" and levels > 1 else f"{self.scope}"
        return replace(result, notes=(note,))


ENTRANTS = (
    BaselineEntrant("analytic-limb", "casmocap.ik.analytic", "AnalyticLimbSolver", "top-level"),
    BaselineEntrant("fabrik", "casmocap.ik.fabrik", "FabrikSolver"),
    BaselineEntrant("ccd", "casmocap.ik.ccd", "CCDSolver"),
    BaselineEntrant("dls-priorities", "casmocap.ik.jacobian", "DampedLeastSquaresSolver"),
)
