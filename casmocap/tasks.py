"""Tasks: weighted residuals of the posture q that a priority level minimises.

A task contributes ``sum_i w_i * r_i(q, p)**2`` to the objective of its level, where ``r`` is its
residual vector and ``w`` its per-component weights. Everything that may change from frame to frame
(marker targets, visibility masks, weights, target points) is a *parameter* ``p`` of the task, so a
level's NLP is built once and solved for every frame with new parameter values. A missing marker
gets weight 0 through the mask; the graph is never rebuilt.

Each task implements:

- :meth:`Task.n_params`: the size of its parameter vector;
- :meth:`Task.build`: given the kinematics, the symbol ``q`` and the symbol ``p`` of its parameters,
  the residual ``r`` and weights ``w`` as CasADi expressions;
- :meth:`Task.values`: the numeric parameter vector of one frame from a :class:`FrameData`.

Squared residuals are used throughout, never norms: the gradient of a norm is NaN at an exact fit
(casadi#3598), which noise-free synthetic data reach.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import HierarchyError, MarkerError
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.spatial import axis_vector, rigid_fit, rotation_error_vector_sx

PostureReference = Literal["rest", "previous"]


class MarkerPositions(Mapping[str, NDArray[np.float64]]):
    """Marker positions by name over one (n_markers, 3) array [m] (NaN = missing): a read-only
    mapping that the trial loop builds per frame without a copy per marker; marker tasks read
    their rows from the array directly (one indexing instead of a lookup per marker).

    ``index`` maps each name to its row; it is built once per model and shared by every frame,
    so that a task can keep its rows from one frame to the next.
    """

    def __init__(self, index: Mapping[str, int], positions: NDArray[np.float64]):
        self.index = index
        self.positions = positions

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.positions[self.index[name]]

    def __iter__(self) -> Iterator[str]:
        return iter(self.index)

    def __len__(self) -> int:
        return len(self.index)


@dataclass(frozen=True)
class FrameData:
    """What one frame offers the tasks.

    Attributes:
        markers: measured marker positions by name, (3,) [m]; NaN or absent = missing.
        targets: explicit per-task targets by task name (points, values, rotations).
        q_previous: the posture of the previous frame (n_q,), or None.
        constraint_parameters: parameters of parameterised level-0 inequalities by name (see
            :class:`casmocap.hierarchy.Inequality`); absent ones are linearised at the start.
    """

    markers: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    targets: Mapping[str, Any] = field(default_factory=dict)
    q_previous: NDArray[np.float64] | None = None
    constraint_parameters: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)

    def marker(self, name: str) -> NDArray[np.float64]:
        value = self.markers.get(name)
        return np.full(3, np.nan) if value is None else np.asarray(value, dtype=float)


@dataclass(frozen=True)
class TaskTerms:
    """Symbolic residual ``r`` (m,) and weights ``w`` (m,) of a task."""

    residual: ca.SX
    weights: ca.SX


class Task(ABC):
    """Abstract task. Subclasses are frozen dataclasses with a unique ``name``."""

    name: str
    weight: float

    @abstractmethod
    def n_params(self, model: Model) -> int:
        """Number of per-frame parameters."""

    @abstractmethod
    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        """Residual and weights as expressions of q (n_q,) and p (n_params,)."""

    @abstractmethod
    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        """Numeric parameter vector of one frame."""

    def parameter_function(self, model: Model) -> Callable[[FrameData], NDArray[np.float64]]:
        """``values`` with what does not change between frames worked out once (per-frame solvers
        call it on every frame)."""
        return lambda frame: self.values(model, frame)

    def validate(self, model: Model) -> None:  # noqa: B027 - optional hook
        """Raise a typed error if the task does not fit the model."""


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MarkerTask(Task):
    """Model markers follow measured markers: r_i = FK_i(q) - m_i [m], weight w_i * visible_i.

    Attributes:
        name: task name.
        markers: model marker names this task uses.
        weight: multiplies every marker weight.
        marker_weights: per-marker weights (default 1).
    """

    name: str
    markers: tuple[str, ...]
    weight: float = 1.0
    marker_weights: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        if not self.markers:
            raise HierarchyError(f"marker task '{self.name}' has no markers")
        unknown = set(self.marker_weights) - set(self.markers)
        if unknown:
            raise HierarchyError(f"task '{self.name}': weights for markers it does not use {sorted(unknown)}")

    def validate(self, model: Model) -> None:
        missing = [m for m in self.markers if m not in model.marker_names]
        if missing:
            raise MarkerError(
                f"task '{self.name}' uses markers the model '{model.name}' lacks: {missing}",
                markers=tuple(missing),
            )

    def n_params(self, model: Model) -> int:
        return 4 * len(self.markers)  # targets (3n) then weights (n)

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        n = len(self.markers)
        idx = [kin.model.marker_names.index(m) for m in self.markers]
        positions = kin.marker_positions(q)[idx, :]  # (n, 3)
        target = ca.reshape(p[: 3 * n], 3, n).T
        residual = ca.reshape((positions - target).T, -1, 1)
        w = p[3 * n :]
        weights = ca.vertcat(*[ca.repmat(w[i], 3, 1) for i in range(n)])
        return TaskTerms(residual, weights)

    def marker_weight_vector(self) -> NDArray[np.float64]:
        return self.weight * np.array([self.marker_weights.get(m, 1.0) for m in self.markers])

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return self.parameter_function(model)(frame)

    def parameter_function(self, model: Model) -> Callable[[FrameData], NDArray[np.float64]]:
        names, weights, missing = self.markers, self.marker_weight_vector(), np.full(3, np.nan)
        rows: list[Any] = [None, None, None]  # the index they were found in, their rows, the absent

        def values(frame: FrameData) -> NDArray[np.float64]:
            markers = frame.markers
            if isinstance(markers, MarkerPositions):
                if rows[0] is not markers.index:
                    found = np.array([markers.index.get(m, -1) for m in names], dtype=int)
                    rows[:] = [markers.index, np.maximum(found, 0), found < 0]
                targets = markers.positions[rows[1]].astype(float, copy=False)  # (n, 3), a copy
                targets[rows[2]] = np.nan
            else:
                get = markers.get
                targets = np.array([get(m, missing) for m in names], dtype=float)  # (n, 3)
            visible = ~np.isnan(targets).any(axis=1)
            targets[~visible] = 0.0  # weight 0 below; NaN * 0 would still be NaN
            return np.concatenate([targets.reshape(-1), weights * visible])

        return values


@dataclass(frozen=True)
class FramePoseTask(Task):
    """A body frame follows the rigid frame of a marker cluster (>= 3 markers on the body).

    The target pose is the least-squares rigid fit of the cluster's model offsets onto the measured
    markers; position (body origin, [m]) and orientation (smooth residual, see
    :func:`casmocap.spatial.rotation_error_vector_sx`) are weighted separately. When fewer than 3
    cluster markers are visible, the task weights are 0 for that frame.
    """

    name: str
    body: str
    markers: tuple[str, ...]
    weight: float = 1.0
    position_weight: float = 1.0
    orientation_weight: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        if len(self.markers) < 3:
            raise HierarchyError(f"frame task '{self.name}' needs at least 3 cluster markers")

    def validate(self, model: Model) -> None:
        model.body(self.body)
        for m in self.markers:
            if model.marker(m).body != self.body:
                raise HierarchyError(
                    f"frame task '{self.name}': marker '{m}' is not on body '{self.body}'"
                )

    def n_params(self, model: Model) -> int:
        return 3 + 9 + 2

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        rotation, origin = kin.frame_function(self.body)(q)
        target_rotation = ca.reshape(p[3:12], 3, 3)
        e_pos = origin - p[0:3]
        e_rot = rotation_error_vector_sx(rotation, target_rotation)
        weights = ca.vertcat(ca.repmat(p[12], 3, 1), ca.repmat(p[13], 3, 1))
        return TaskTerms(ca.vertcat(e_pos, e_rot), weights)

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        offsets = np.array([model.marker(m).offset for m in self.markers])
        measured = np.array([frame.marker(m) for m in self.markers])
        try:
            rotation, origin = rigid_fit(offsets, measured)
            w = np.array([self.position_weight, self.orientation_weight]) * self.weight
        except ValueError:
            rotation, origin, w = np.eye(3), np.zeros(3), np.zeros(2)
        return np.concatenate([origin, rotation.reshape(-1, order="F"), w])


def _point_target(
    name: str, default: tuple[float, float, float] | None, weight: float, frame: FrameData
) -> NDArray[np.float64]:
    """Parameters (target point (3,) [m], weight) of a task aiming at a point; weight 0 when the
    frame gives no target or a NaN one (a missing target is not a target at the origin)."""
    target = frame.targets.get(name, default)
    if target is None or np.isnan(np.asarray(target, dtype=float)).any():
        return np.zeros(4)
    return np.concatenate([np.asarray(target, dtype=float).reshape(3), [weight]])


@dataclass(frozen=True)
class PointTask(Task):
    """A point fixed in a body reaches a target point [m] given per frame in ``FrameData.targets``."""

    name: str
    body: str
    point_in_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: tuple[float, float, float] | None = None
    weight: float = 1.0

    def n_params(self, model: Model) -> int:
        return 4

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        point = kin.point_function(self.body, self.point_in_body)(q)
        return TaskTerms(point - p[0:3], ca.repmat(p[3], 3, 1))

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return _point_target(self.name, self.target, self.weight, frame)


@dataclass(frozen=True)
class CenterOfMassTask(Task):
    """Balance: the ground projection of the whole-body centre of mass at a target point [m].

    Only the horizontal components (those orthogonal to the model's up axis) are residuals.
    """

    name: str
    target: tuple[float, float, float] | None = None
    weight: float = 1.0

    def n_params(self, model: Model) -> int:
        return 4

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        up = axis_vector(kin.model.up_axis)
        horizontal = [i for i in range(3) if up[i] == 0]
        e = kin.center_of_mass(q) - p[0:3]
        return TaskTerms(e[horizontal], ca.repmat(p[3], 2, 1))

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return _point_target(self.name, self.target, self.weight, frame)


@dataclass(frozen=True)
class GazeTask(Task):
    """A body axis (e.g. the head's forward axis) points at a 3D target [m].

    Residual: ``axis_in_world - unit(target - eye)`` (3,), smooth while target != eye.
    """

    name: str
    body: str
    axis_in_body: tuple[float, float, float] = (1.0, 0.0, 0.0)
    eye_in_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: tuple[float, float, float] | None = None
    weight: float = 1.0

    def n_params(self, model: Model) -> int:
        return 4

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        rotation, origin = kin.frame_function(self.body)(q)
        axis = ca.DM(np.asarray(self.axis_in_body, dtype=float) / np.linalg.norm(self.axis_in_body))
        eye = rotation @ ca.DM(self.eye_in_body) + origin
        d = p[0:3] - eye
        direction = d / ca.sqrt(ca.sumsqr(d) + 1e-12)
        return TaskTerms(rotation @ axis - direction, ca.repmat(p[3], 3, 1))

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return _point_target(self.name, self.target, self.weight, frame)


@dataclass(frozen=True)
class CoordinateTask(Task):
    """A coordinate follows a value [rad or m] (OpenSim's IKCoordinateTask).

    The value comes from ``FrameData.targets[name]`` when given, else ``value``, else the
    coordinate's default.
    """

    name: str
    coordinate: str
    value: float | None = None
    weight: float = 1.0

    def validate(self, model: Model) -> None:
        model.q_index(self.coordinate)

    def n_params(self, model: Model) -> int:
        return 2

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        i = kin.model.q_index(self.coordinate)
        return TaskTerms(q[i] - p[0], p[1])

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        value = frame.targets.get(self.name, self.value)
        if value is None:
            value = model.coordinate(self.coordinate).default
        if not np.isfinite(value):
            return np.zeros(2)
        return np.array([float(value), self.weight])


@dataclass(frozen=True)
class PostureTask(Task):
    """Attraction to a reference posture: r = q - q_ref over the chosen coordinates.

    Attributes:
        coordinates: coordinates attracted (default: every rotational independent coordinate
            except the root's, i.e. those of joints whose parent is not ground).
        rest: rest values by name (default: the model defaults).
        reference: ``"rest"``: attract to ``rest``; ``"previous"``: attract to the previous
            frame's posture (``FrameData.q_previous``; the rest posture when there is none). As the
            lowest priority of marker reconstruction, ``"previous"`` holds a coordinate whose
            markers are missing where it last was, instead of pulling it to the rest posture.
    """

    name: str
    coordinates: tuple[str, ...] | None = None
    rest: Mapping[str, float] = field(default_factory=dict)
    weight: float = 1.0
    reference: PostureReference = "rest"

    def __post_init__(self) -> None:
        if self.reference not in ("rest", "previous"):
            raise HierarchyError(
                f"posture task '{self.name}': reference {self.reference!r} is not 'rest' or 'previous'"
            )

    def selected(self, model: Model) -> tuple[str, ...]:
        if self.coordinates is not None:
            return tuple(self.coordinates)
        root_coords = {c for j in model.joints if j.parent == "ground" for c in j.coordinates}
        return tuple(
            n for n in model.q_names if n not in root_coords and model.coordinate(n).is_rotational
        )

    def validate(self, model: Model) -> None:
        for n in self.selected(model):
            model.q_index(n)

    def n_params(self, model: Model) -> int:
        return 2 * len(self.selected(model))

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        names = self.selected(kin.model)
        idx = [kin.model.q_index(n) for n in names]
        n = len(idx)
        if n == 0:
            return TaskTerms(ca.SX(0, 1), ca.SX(0, 1))
        return TaskTerms(q[idx] - p[:n], p[n:])

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return self.parameter_function(model)(frame)

    def parameter_function(self, model: Model) -> Callable[[FrameData], NDArray[np.float64]]:
        names = self.selected(model)
        idx = np.array([model.q_index(n) for n in names], dtype=int)
        defaults = {n: model.coordinate(n).default for n in names}
        weights = np.full(len(names), self.weight)

        def values(frame: FrameData) -> NDArray[np.float64]:
            if self.reference == "previous" and frame.q_previous is not None:
                return np.concatenate([np.asarray(frame.q_previous, dtype=float)[idx], weights])
            rest = frame.targets.get(self.name, self.rest)
            return np.concatenate([[float(rest.get(n, defaults[n])) for n in names], weights])

        return values


@dataclass(frozen=True)
class CustomTask(Task):
    """Any residual written as a CasADi expression of q: ``residual(kin, q) -> SX (m,)``."""

    name: str
    residual: Callable[[Kinematics, ca.SX], ca.SX]
    weight: float = 1.0

    def n_params(self, model: Model) -> int:
        return 1

    def build(self, kin: Kinematics, q: ca.SX, p: ca.SX) -> TaskTerms:
        r = ca.vec(self.residual(kin, q))
        return TaskTerms(r, ca.repmat(p[0], r.shape[0], 1))

    def values(self, model: Model, frame: FrameData) -> NDArray[np.float64]:
        return np.array([self.weight])


def objective_of(terms: Sequence[TaskTerms]) -> ca.SX:
    """sum over tasks of sum_i w_i r_i^2."""
    total = ca.SX(0.0)
    for t in terms:
        if t.residual.numel():
            total = total + ca.dot(t.weights, t.residual**2)
    return total


def frame_data_from_markers(
    names: Sequence[str], positions: ArrayLike, targets: Mapping[str, Any] | None = None,
    q_previous: NDArray[np.float64] | None = None,
) -> FrameData:
    """FrameData of one frame of marker data: names (n,), positions (n, 3) [m], NaN = missing."""
    pos = np.asarray(positions, dtype=float)
    return FrameData(dict(zip(names, pos)), dict(targets or {}), q_previous)
