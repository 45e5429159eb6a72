"""Priority hierarchies: level 0 hard constraints, then levels 1..K of tasks.

Level ``k`` solves::

    F_k* = min_q  F_k(q) + rho * ||q - q_prev||^2
           s.t.   lb <= q <= ub                     (joint limits, level 0)
                  h(q) = 0                          (model point constraints, level 0)
                  c(q) >= margin                    (inequality hooks, level 0: e.g. non-penetration)
                  F_j(q) <= F_j* + delta_j          for every j < k

with ``delta_j = max(absolute_tolerance_j, relative_tolerance_j * F_j*)``. So a lower level never
raises a higher level's objective by more than that level's tolerance: the tolerance rule. The
tiny regularisation ``rho`` [1/rad^2 in objective units] only picks one posture among equally good
ones (it holds DOF that no task of the level observes); it is the same at every level and is
reported.

Hierarchies are built in Python or read from TOML (see :func:`load_hierarchy`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.errors import FileFormatError, HierarchyError
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import (
    CenterOfMassTask,
    CoordinateTask,
    FrameData,
    FramePoseTask,
    GazeTask,
    MarkerTask,
    PointTask,
    PostureTask,
    Task,
    TaskTerms,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


#: ``relinearise(q, p_old) -> (p_new, settled)`` of a parameterised inequality (see
#: :class:`Inequality`); ``p_old`` is None before the first solve of a frame.
Relinearise = Callable[[NDArray[np.float64], "NDArray[np.float64] | None"], "tuple[NDArray[np.float64], bool]"]


@dataclass(frozen=True)
class Inequality:
    """A level-0 inequality ``function(kin, q) >= lower`` (element-wise).

    This is the hook through which non-penetration (signed distances of body proxies to
    environment meshes) enters every level.

    A **parameterised** inequality (``n_params > 0``) is ``function(kin, q, p) >= lower`` with
    per-frame parameters ``p`` (n_params,) that depend on the posture: e.g. the separating planes
    of the closest features of a proxy and a mesh, exact at the posture they were taken at. The
    NLP is built once; ``relinearise(q, p_old)`` gives the parameters at posture ``q`` and whether
    the constraint evaluated with ``p_old`` already agrees with the exact one there (the frame is
    then solved; otherwise it is solved again from ``q`` with the new parameters). The parameters
    travel in :attr:`casmocap.tasks.FrameData.constraint_parameters` under the inequality's name.
    ``conservative(p)``, where given, says whether the constraint with parameters ``p`` may be
    stricter than the exact one away from the posture it was taken at (a safe half-space in
    place of a curved boundary): a frame settled on such parameters is solved once more from its
    solution with parameters taken afresh there (see
    :meth:`casmocap.reconstruct.TrialReconstructor._solve_settled`).
    """

    name: str
    function: Callable[..., ca.SX]
    lower: float = 0.0
    n_params: int = 0
    relinearise: Relinearise | None = None
    conservative: Callable[[NDArray[np.float64]], bool] | None = None
    #: ``jacobian(kin, q[, p])``: the Jacobian of ``function`` with respect to q (n_rows, n_q),
    #: where an expression cheaper to evaluate than CasADi's differentiation of ``function`` is
    #: known (the chain rule through points of the bodies: see
    #: :mod:`casmocap.collision.constraints`); None: CasADi differentiates ``function``
    jacobian: Callable[..., ca.SX] | None = None

    def __post_init__(self) -> None:
        if self.n_params < 0 or (self.n_params > 0) != (self.relinearise is not None):
            raise HierarchyError(
                f"inequality '{self.name}': a parameterised inequality needs n_params > 0 and relinearise"
            )

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> ca.SX:
        """``function - lower`` as a column (p: this inequality's parameter symbols)."""
        value = self.function(kin, q, p) if self.n_params else self.function(kin, q)
        return ca.vec(value) - self.lower

    def build_jacobian(self, kin: Kinematics, q: ca.SX, p: ca.SX, rows: ca.SX) -> ca.SX:
        """The Jacobian of :meth:`build`'s ``rows`` with respect to q (n_rows, n_q)."""
        if self.jacobian is None:
            return ca.jacobian(rows, q)
        return self.jacobian(kin, q, p) if self.n_params else self.jacobian(kin, q)


@dataclass(frozen=True)
class HardConstraints:
    """Level 0.

    Attributes:
        joint_limits: bound q by the ranges of clamped coordinates (locked ones at their default).
        point_constraints: enforce the model's point constraints as equalities.
        inequalities: further inequality constraints.
    """

    joint_limits: bool = True
    point_constraints: bool = True
    inequalities: tuple[Inequality, ...] = ()


@dataclass(frozen=True)
class Level:
    """One priority level.

    Attributes:
        tasks: the tasks minimised together.
        name: label used in reports (``objective_<name>`` is not used; records number levels).
        absolute_tolerance: floor of delta [objective units: weighted m^2 for marker tasks].
        relative_tolerance: delta as a fraction of the level's optimum.
    """

    tasks: tuple[Task, ...]
    name: str = ""
    absolute_tolerance: float = 1e-10
    relative_tolerance: float = 1e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        if not self.tasks:
            raise HierarchyError(f"level '{self.name}' has no tasks")
        if self.absolute_tolerance < 0 or self.relative_tolerance < 0:
            raise HierarchyError(f"level '{self.name}': tolerances must be >= 0")

    def delta(self, optimum: float) -> float:
        """Allowed increase of this level's objective above its optimum."""
        return max(self.absolute_tolerance, self.relative_tolerance * max(optimum, 0.0))


@dataclass(frozen=True)
class Hierarchy:
    """Level 0 constraints and levels 1..K, highest priority first.

    ``regularization`` is the weight rho of ``||q - q_prev||^2`` in every level. Its default, 1e-8,
    was measured on the human-effectors problem (two ankle points at level 1 leave most of a 47-DOF
    body free): at 1e-10 IPOPT needed about 90 iterations per frame and failed on the first frames,
    at 1e-8 about 22. The marker hierarchies choose their own (see their constructors).
    """

    levels: tuple[Level, ...]
    constraints: HardConstraints = field(default_factory=HardConstraints)
    regularization: float = 1e-8

    def __post_init__(self) -> None:
        object.__setattr__(self, "levels", tuple(self.levels))
        if not self.levels:
            raise HierarchyError("a hierarchy needs at least one level")
        names = [t.name for lv in self.levels for t in lv.tasks]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise HierarchyError(f"task names must be unique, repeated: {sorted(dup)}")

    @property
    def tasks(self) -> tuple[Task, ...]:
        return tuple(t for lv in self.levels for t in lv.tasks)

    def validate(self, model: Model) -> None:
        for t in self.tasks:
            t.validate(model)

    def marker_names(self) -> tuple[str, ...]:
        """All markers any marker or frame task uses, in first-use order."""
        seen: dict[str, None] = {}
        for t in self.tasks:
            if isinstance(t, (MarkerTask, FramePoseTask)):
                seen.update(dict.fromkeys(t.markers))
        return tuple(seen)


@dataclass(frozen=True)
class SymbolicLevels:
    """The tasks of a hierarchy as CasADi expressions of one q and one parameter vector.

    Attributes:
        q: (n_q,) symbol.
        p: (n_p,) symbol: every task's parameters, in hierarchy order.
        terms: per level, the residual/weight terms of its tasks.
        level_param_end: per level, the end of its tasks' parameters in ``p``.
        p_constraints: the parameterised level-0 inequalities' parameters, in hierarchy order.
        inequalities: every level-0 inequality ``c(q, p_constraints) - lower`` (>= 0), stacked.
        inequality_parts: per inequality, (it, its parameter symbols, its rows).
    """

    q: ca.SX
    p: ca.SX
    terms: tuple[tuple[TaskTerms, ...], ...]
    level_param_end: tuple[int, ...]
    p_constraints: ca.SX
    inequalities: ca.SX
    inequality_parts: tuple[tuple[Inequality, ca.SX, ca.SX], ...] = ()

    def inequality_jacobian(self, kin: Kinematics) -> ca.SX:
        """The Jacobian of :attr:`inequalities` with respect to q (n_rows, n_q), each
        inequality's by its own expression where it gives one (:attr:`Inequality.jacobian`)."""
        parts = [c.build_jacobian(kin, self.q, pc, rows) for c, pc, rows in self.inequality_parts]
        return ca.vertcat(*parts) if parts else ca.jacobian(self.inequalities, self.q)


def symbolic_levels(kin: Kinematics, hierarchy: Hierarchy) -> SymbolicLevels:
    """Build every task's residual once, for any solver of the hierarchy."""
    model = kin.model
    q = ca.SX.sym("q", model.n_q)
    syms: list[ca.SX] = []
    terms: list[tuple[TaskTerms, ...]] = []
    ends: list[int] = []
    size = 0
    for lv in hierarchy.levels:
        level_terms = []
        for t in lv.tasks:
            n = t.n_params(model)
            ps = ca.SX.sym(f"p_{t.name}", n)
            syms.append(ps)
            size += n
            level_terms.append(t.build(kin, q, ps))
        terms.append(tuple(level_terms))
        ends.append(size)
    p = ca.vertcat(*syms) if syms else ca.SX(0, 1)
    c_syms, rows = [], []
    for c in hierarchy.constraints.inequalities:
        pc = ca.SX.sym(f"p_{c.name}", c.n_params)
        c_syms.append(pc)
        rows.append(c.build(kin, q, pc))
    p_c = ca.vertcat(*c_syms) if c_syms else ca.SX(0, 1)
    c_all = ca.vertcat(*rows) if rows else ca.SX(0, 1)
    parts = tuple(zip(hierarchy.constraints.inequalities, c_syms, rows))
    return SymbolicLevels(q, p, tuple(terms), tuple(ends), p_c, c_all, parts)


def task_parameters(model: Model, hierarchy: Hierarchy, frame: FrameData) -> np.ndarray:
    """Numeric parameters of every task for one frame, in hierarchy order."""
    parts = [t.values(model, frame) for t in hierarchy.tasks]
    return np.concatenate(parts) if parts else np.zeros(0)


class TaskParameters:
    """:func:`task_parameters` of one model and hierarchy, frame after frame (each task's
    :meth:`~casmocap.tasks.Task.parameter_function` built once)."""

    def __init__(self, model: Model, hierarchy: Hierarchy):
        self._parts = [t.parameter_function(model) for t in hierarchy.tasks]

    def __call__(self, frame: FrameData) -> np.ndarray:
        return np.concatenate([f(frame) for f in self._parts]) if self._parts else np.zeros(0)


def parameterised(hierarchy: Hierarchy) -> tuple[Inequality, ...]:
    """The level-0 inequalities with per-frame parameters."""
    return tuple(c for c in hierarchy.constraints.inequalities if c.n_params)


def constraint_parameters(hierarchy: Hierarchy, frame: FrameData, q: NDArray[np.float64]) -> np.ndarray:
    """Numeric parameters of the parameterised inequalities for one frame: those the frame
    carries, else their linearisation at posture ``q``.

    Raises:
        HierarchyError: a frame's parameters of the wrong size.
    """
    parts = []
    for c in parameterised(hierarchy):
        value = frame.constraint_parameters.get(c.name)
        if value is None:
            assert c.relinearise is not None
            value = c.relinearise(np.asarray(q, dtype=float), None)[0]
        value = np.asarray(value, dtype=float).reshape(-1)
        if value.size != c.n_params:
            raise HierarchyError(f"inequality '{c.name}': {value.size} parameters given, {c.n_params} expected")
        parts.append(value)
    return np.concatenate(parts) if parts else np.zeros(0)


# -- defaults ---------------------------------------------------------------------------------
def _bodies_below(model: Model, roots: Iterable[str]) -> set[str]:
    children: dict[str, list[str]] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j.child)
    out: set[str] = set()
    stack = list(roots)
    while stack:
        b = stack.pop()
        out.add(b)
        stack.extend(children.get(b, []))
    return out


def root_and_feet_bodies(model: Model) -> set[str]:
    """The root body (child of ground) and the distal segments of the legs.

    Leg bodies are found by name (foot, calcn, talus, toes, ankle; OpenSim and built-in names);
    when none match, only the root is returned.
    """
    roots = {j.child for j in model.joints if j.parent == "ground"}
    keys = ("foot", "calcn", "talus", "toe", "ankle", "heel")
    feet = {b for b in model.body_names if any(k in b.lower() for k in keys)}
    return roots | _bodies_below(model, feet)


def single_level(
    model: Model,
    markers: Sequence[str] | None = None,
    marker_weights: dict[str, float] | None = None,
    coordinate_tasks: Sequence[CoordinateTask] = (),
    regularization: float = 1e-10,
) -> Hierarchy:
    """One level of marker tasks (and coordinate tasks), as OpenSim's IK tool solves.

    Args:
        regularization: weight of ``||q - q_prev||^2``; tiny, since every marker is in the one
            level and determines the posture (1e-8 already moved pro_sup by 2e-5 deg on
            Arnold2013).
    """
    names = tuple(markers if markers is not None else model.marker_names)
    weights = {k: v for k, v in (marker_weights or {}).items() if k in names}
    tasks: list[Task] = [MarkerTask("markers", names, 1.0, weights)]
    tasks.extend(coordinate_tasks)
    return Hierarchy((Level(tuple(tasks), "markers"),), regularization=regularization)


def default_marker_hierarchy(
    model: Model,
    markers: Sequence[str] | None = None,
    marker_weights: dict[str, float] | None = None,
    posture_weight: float = 1e-4,
    regularization: float = 1e-10,
) -> Hierarchy:
    """The default for marker reconstruction: 1 every marker, 2 hold the previous posture.

    Level 2 acts only where the markers leave freedom (a segment whose markers are missing, a
    weakly observed DOF): it holds such a coordinate where it was in the previous frame (the rest
    posture on the first frame), and it cannot spoil the marker fit beyond level 1's tolerance.

    This replaces the pelvis/feet-first hierarchy (:func:`pelvis_feet_hierarchy`) as the default
    on measurement (benchmarks/robustness.py, Arnold2013 subject01, 120 frames, IPOPT): with 1 mm
    noise, 0.38 deg joint RMS for this hierarchy against 0.58 deg for pelvis/feet first; with 20 %
    of marker samples missing, 0.02 deg against 1.26 deg. A lowest level that pulls unobserved
    coordinates to the rest posture instead of holding them gave 2.8 deg at 20 % missing.

    Args:
        markers: markers to use (default: every model marker).
        marker_weights: per-marker weights.
        posture_weight: weight of the hold task [1/rad^2].
        regularization: weight of ``||q - q_prev||^2`` in every level.
    """
    names = tuple(markers if markers is not None else model.marker_names)
    weights = {m: w for m, w in (marker_weights or {}).items() if m in names}
    return Hierarchy(
        (
            Level((MarkerTask("markers", names, 1.0, weights),), "markers"),
            Level((PostureTask("hold_posture", weight=posture_weight, reference="previous"),), "hold_posture"),
        ),
        regularization=regularization,
    )


def pelvis_feet_hierarchy(
    model: Model,
    markers: Sequence[str] | None = None,
    marker_weights: dict[str, float] | None = None,
    posture_weight: float = 1e-4,
    first_level_tolerance: float | None = None,
    regularization: float = 1e-6,
) -> Hierarchy:
    """1 pelvis and feet markers, 2 all other markers, 3 hold the previous posture.

    The classic "root and contacts first" order. Every level keeps the strict default tolerance.
    ``first_level_tolerance`` [m] loosens level 1: its absolute tolerance becomes
    ``first_level_tolerance**2 * sum of its weights``, so that the thigh and shank markers of
    level 2 may trade up to that much error per pelvis/foot marker (the pelvis and feet alone
    nearly determine each leg, 6 constraints on about 6 DOF, and a straight knee makes them
    singular). Measured on Arnold2013 it costs accuracy, since the lowest level then also moves
    within that allowance (0.08 deg mean, 0.66 deg at an ankle, against 0.002 deg strict); it is
    off by default.

    Args:
        markers: markers to use (default: every model marker).
        marker_weights: per-marker weights.
        posture_weight: weight of the hold task [1/rad^2].
        first_level_tolerance: marker-error equivalent of level 1's tolerance [m]; None: strict.
        regularization: weight of ``||q - q_prev||^2`` [objective units/rad^2]: it keeps the DOF
            that level 1 leaves nearly free from jumping between IK branches (measured on the
            Gait2392 walk: 1e-10 let a hip reach -181 rad on an unclamped model; 1e-6 keeps every
            coordinate within its physiological range).
    """
    names = tuple(markers if markers is not None else model.marker_names)
    weights = marker_weights or {}
    key_bodies = root_and_feet_bodies(model)
    first = tuple(m for m in names if model.marker(m).body in key_bodies)
    rest = tuple(m for m in names if m not in first)
    levels: list[Level] = []
    if first:
        w_first = {m: weights[m] for m in first if m in weights}
        total = sum(w_first.get(m, 1.0) for m in first)
        tol = Level.absolute_tolerance if first_level_tolerance is None else first_level_tolerance**2 * total
        levels.append(
            Level((MarkerTask("pelvis_feet", first, 1.0, w_first),), "pelvis_feet", absolute_tolerance=tol)
        )
    if rest:
        w_rest = {m: weights[m] for m in rest if m in weights}
        levels.append(Level((MarkerTask("other_markers", rest, 1.0, w_rest),), "other_markers"))
    levels.append(
        Level((PostureTask("hold_posture", weight=posture_weight, reference="previous"),), "hold_posture")
    )
    return Hierarchy(tuple(levels), regularization=regularization)


# -- TOML -------------------------------------------------------------------------------------
_TASK_TYPES: dict[str, type[Task]] = {
    "markers": MarkerTask,
    "frame": FramePoseTask,
    "point": PointTask,
    "com": CenterOfMassTask,
    "gaze": GazeTask,
    "coordinate": CoordinateTask,
    "posture": PostureTask,
}


#: keys a level table may have
_LEVEL_KEYS = {"name", "absolute_tolerance", "relative_tolerance", "task"}
_CONSTRAINT_KEYS = {"joint_limits", "point_constraints"}
_TOP_KEYS = {"regularization", "constraints", "level"}
#: string fields and string-list fields of task tables
_STRING_KEYS = {"type", "name", "body", "reference"}
_STRING_LISTS = {"markers", "coordinates"}
_VECTORS = {"target", "point_in_body", "axis_in_body", "eye_in_body"}


def _finite(where: str, key: str, value: Any, *, positive: bool) -> float:
    """A finite number (> 0 when ``positive``, else >= 0); bools and strings refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or \
            (value <= 0 if positive else value < 0):
        need = "a finite number > 0" if positive else "a finite number >= 0"
        raise HierarchyError(f"{where}: '{key}' must be {need}, got {value!r}")
    return float(value)


def _checked_task(table: dict[str, Any], where: str) -> dict[str, Any]:
    """Type checks of a task table's values (names, lists, vectors, weights), before the task
    classes see them."""
    for key, value in table.items():
        if key in _STRING_KEYS and not isinstance(value, str):
            raise HierarchyError(f"{where}: '{key}' must be a string, got {value!r}")
        if key in _STRING_LISTS and value != "all" and (
                not isinstance(value, list) or not all(isinstance(v, str) for v in value)):
            raise HierarchyError(f"{where}: '{key}' must be a list of names (or \"all\"), got {value!r}")
        if key in _VECTORS:
            if not isinstance(value, list) or len(value) != 3:
                raise HierarchyError(f"{where}: '{key}' must be three numbers, got {value!r}")
            for v in value:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                    raise HierarchyError(f"{where}: '{key}' must be three finite numbers, got {value!r}")
        if key == "weight" or key.endswith("_weight"):
            _finite(where, key, value, positive=True)
        if key == "weights":
            if not isinstance(value, dict):
                raise HierarchyError(f"{where}: 'weights' must be a table of name = weight, got {value!r}")
            for name, w in value.items():
                _finite(where, f"weights.{name}", w, positive=True)
    return table


def _task_from_table(model: Model, table: dict[str, Any], where: str) -> Task:
    if not isinstance(table, dict):
        raise HierarchyError(f"{where}: a task must be a table ([[level.task]]), got {table!r}")
    _checked_task(table, where)
    kind = table.pop("type", None)
    if kind not in _TASK_TYPES:
        raise HierarchyError(f"{where}: task type {kind!r} unknown; use one of {sorted(_TASK_TYPES)}")
    if kind == "markers":
        sel = table.get("markers", "all")
        if sel == "all":
            table["markers"] = model.marker_names
        table.setdefault("name", "markers")
        table["marker_weights"] = table.pop("weights", {})
    table.setdefault("name", kind)
    if kind == "posture" and "reference" in table and table["reference"] not in ("rest", "previous"):
        raise HierarchyError(f"{where}: posture reference must be 'rest' or 'previous'")
    for key in ("markers", "coordinates"):
        if isinstance(table.get(key), list):
            table[key] = tuple(table[key])
    for key in ("target", "point_in_body", "axis_in_body", "eye_in_body"):
        if isinstance(table.get(key), list):
            table[key] = tuple(float(v) for v in table[key])
    try:
        return _TASK_TYPES[kind](**table)
    except TypeError as exc:
        raise HierarchyError(f"{where}: {exc}") from exc


def load_hierarchy(path: str | Path, model: Model) -> Hierarchy:
    """Read a hierarchy from TOML.

    Format::

        regularization = 1e-8            # optional
        [constraints]                    # optional, level 0
        joint_limits = true
        point_constraints = true

        [[level]]
        name = "pelvis_feet"
        absolute_tolerance = 1e-10       # optional
        relative_tolerance = 1e-4        # optional
        [[level.task]]
        type = "markers"                 # markers | frame | point | com | gaze | coordinate | posture
        name = "pelvis_feet"
        markers = ["RASI", "LASI"]       # or "all"
        weights = { RASI = 10.0 }        # optional per-marker weights
        weight = 1.0

    Raises:
        FileFormatError: not TOML.
        HierarchyError: unknown task types or fields, names the level and task.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"not UTF-8 text (TOML files are UTF-8; re-save it as UTF-8): {exc}") from exc
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise FileFormatError(path, f"cannot read hierarchy TOML: {exc}") from exc
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise HierarchyError(f"{path}: unknown keys {unknown} (expected regularization, [constraints], [[level]])")
    raw_levels = doc.get("level", [])
    if not isinstance(raw_levels, list) or not all(isinstance(lv, dict) for lv in raw_levels):
        raise HierarchyError(f"{path}: levels are an array of tables: write [[level]] (two brackets) for each level")
    levels = []
    names: dict[str, str] = {}
    for i, lv in enumerate(raw_levels, start=1):
        where = f"{path}: level {i}"
        bad = sorted(set(lv) - _LEVEL_KEYS)
        if bad:
            raise HierarchyError(f"{where}: unknown keys {bad} (a level has name, absolute_tolerance, "
                                 "relative_tolerance and [[level.task]] tables)")
        raw_tasks = lv.get("task", [])
        if not isinstance(raw_tasks, list):
            raise HierarchyError(f"{where}: tasks are an array of tables: write [[level.task]] for each task")
        tasks = []
        for k, t in enumerate(raw_tasks, start=1):
            task = _task_from_table(model, dict(t) if isinstance(t, dict) else t, f"{where} task {k}")
            if task.name in names:
                raise HierarchyError(f"{where} task {k}: a task named '{task.name}' is already {names[task.name]}: "
                                     "give each task its own name (name = \"...\")")
            names[task.name] = f"level {i} task {k}"
            tasks.append(task)
        level_name = lv.get("name", f"L{i}")
        if not isinstance(level_name, str):
            raise HierarchyError(f"{where}: 'name' must be a string, got {level_name!r}")
        levels.append(Level(
            tuple(tasks), level_name,
            _finite(where, "absolute_tolerance", lv.get("absolute_tolerance", 1e-10), positive=False),
            _finite(where, "relative_tolerance", lv.get("relative_tolerance", 1e-4), positive=False),
        ))
    cons = doc.get("constraints", {})
    if not isinstance(cons, dict) or set(cons) - _CONSTRAINT_KEYS or not all(isinstance(v, bool) for v in cons.values()):
        raise HierarchyError(f"{path}: [constraints] takes joint_limits = true|false and point_constraints = true|false, "
                             f"got {cons!r}")
    hierarchy = Hierarchy(
        tuple(levels),
        HardConstraints(bool(cons.get("joint_limits", True)), bool(cons.get("point_constraints", True))),
        _finite(str(path), "regularization", doc.get("regularization", 1e-8), positive=False),
    )
    hierarchy.validate(model)
    return hierarchy
