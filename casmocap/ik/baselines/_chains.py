"""Kinematic chains of a Model and the rotation primitives of the geometric IK methods.

The geometric baselines (analytic limb IK, FABRIK, CCD) do not work on the model's CasADi graph
but on its joints as axes in space. This module extracts them:

- :class:`RotationGroup`: consecutive rotation-only joints written as one product
  ``rotation_last_child_to_world = rotation_first_parent_to_world @ prod_i R(axes[i], q_i) @ tail``
  (constant frame rotations moved to the right, ``C R(a, t) = R(C a, t) C``), with the axes'
  coordinates and limits. A joint it cannot write so (a coupling function on an axis, a translation
  driven by a coordinate, an ellipsoid joint) raises :class:`~casmocap.errors.UnsupportedProblem`.
- :class:`AxisSet`: every elementary axis (one coordinate each) of a set of joints, with a compiled
  CasADi Function ``q -> (directions, pivots)`` in world and which axis moves which.

- :func:`periodic_coordinates`: full-turn hinge coordinates, which wrap instead of stopping.

The rotation primitives are in :mod:`casmocap.ik.baselines._rotations`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.ik.baselines._rotations import rotation_matrices
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind, Joint, JointType, MotionType
from casmocap.model.functions import Constant, Linear, Scaled
from casmocap.model.model import Model
from casmocap.spatial import rotation_about_axis_sx

FULL_TURN_RAD = 2.0 * np.pi


# -- chains of a model ------------------------------------------------------------------------
def joints_between(model: Model, ancestor: str, body: str) -> tuple[Joint, ...]:
    """Joints from ``ancestor`` (exclusive, a body or ``ground``) down to ``body`` (inclusive).

    Raises:
        UnsupportedProblem: ``ancestor`` is not an ancestor of ``body``.
    """
    path: list[Joint] = []
    node = body
    while node != ancestor:
        if node == GROUND:
            raise UnsupportedProblem(
                f"body '{ancestor}' is not an ancestor of '{body}' in model '{model.name}'"
            )
        joint = model.joint_of_body(node)
        path.append(joint)
        node = joint.parent
    return tuple(reversed(path))


def _is_zero_constant(function: object) -> bool:
    return isinstance(function, Constant) and float(function.value) == 0.0


def axis_sign(function: object) -> float | None:
    """+1 or -1 when an axis function is the identity or its negative (OpenSim writes the identity
    as a LinearFunction with slope 1 and intercept 0); None for any other function."""
    if function is None:
        return 1.0
    if (
        isinstance(function, Linear)
        and float(function.intercept) == 0.0
        and abs(function.slope) == 1.0
    ):
        return float(function.slope)
    if isinstance(function, Scaled) and abs(function.scale) == 1.0:
        inner = axis_sign(function.inner)
        return None if inner is None else inner * float(function.scale)
    return None


def _identity_sign(joint: Joint, index: int, purpose: str) -> float:
    """The :func:`axis_sign` of axis ``index`` of a joint that :func:`_check_axes` accepted.

    Raises:
        UnsupportedProblem: the axis function is not the identity or its negative.
    """
    sign = axis_sign(joint.axes[index].function)
    if sign is None:
        raise UnsupportedProblem(
            f"{purpose}: joint '{joint.name}' axis {index} is driven by a coupling function "
            f"({type(joint.axes[index].function).__name__}); this method needs one coordinate "
            "per axis: use the lexicographic or Jacobian solver"
        )
    return sign


def _check_axes(model: Model, joint: Joint, purpose: str) -> None:
    """Only rotations driven one-to-one by independent coordinates (and zero constants)."""
    if joint.type is JointType.ELLIPSOID:
        raise UnsupportedProblem(
            f"{purpose}: joint '{joint.name}' is an ellipsoid (scapulothoracic) joint, not axes"
        )
    for i, axis in enumerate(joint.axes):
        if axis.kind is AxisKind.TRANSLATION:
            if axis.coordinates and axis_sign(axis.function) is not None:
                continue  # a prismatic coordinate: only AxisSet accepts it
            if not axis.coordinates and _is_zero_constant(axis.function):
                continue
            raise UnsupportedProblem(
                f"{purpose}: joint '{joint.name}' translates along axis {i} by a coupling function "
                f"({type(axis.function).__name__}) or a constant offset; this method needs joints "
                "that rotate about fixed centres: use the lexicographic or Jacobian solver"
            )
        if axis.coordinates and axis_sign(axis.function) is None:
            raise UnsupportedProblem(
                f"{purpose}: joint '{joint.name}' rotates about axis {i} by a coupling function "
                f"({type(axis.function).__name__}) of '{axis.coordinates[0]}'; this method needs "
                "one coordinate per rotation: use the lexicographic or Jacobian solver"
            )
        if axis.coordinates and axis.coordinates[0] not in model.q_names:
            raise UnsupportedProblem(
                f"{purpose}: joint '{joint.name}' axis {i} is driven by the dependent coordinate "
                f"'{axis.coordinates[0]}'"
            )


@dataclass(frozen=True)
class RotationGroup:
    """Consecutive rotation-only joints as one product of axis rotations.

    ``rotation_child_to_world = rotation_parent_to_world @ rotation(angles) @ tail``, with
    ``parent`` the parent body of the first joint and ``child`` the child body of the last.

    Attributes:
        joints: joint names, parent first.
        coordinates: the k coordinates, in product order.
        q_indices: their positions in q (k,).
        axes: unit axes (k, 3), in the parent body frame.
        tail: constant rotation (3, 3).
        lower, upper: bounds of the coordinates (k,) [rad] (infinite where unclamped).
    """

    joints: tuple[str, ...]
    coordinates: tuple[str, ...]
    q_indices: NDArray[np.intp]
    axes: NDArray[np.float64]
    tail: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    @property
    def size(self) -> int:
        return len(self.coordinates)

    def rotation(self, angles: ArrayLike) -> NDArray[np.float64]:
        """``prod_i R(axes[i], angles[..., i])`` (..., 3, 3), without the tail."""
        t = np.asarray(angles, dtype=float)
        out = np.broadcast_to(np.eye(3), (*t.shape[:-1], 3, 3))
        for i in range(self.size):  # k <= 3 factors of a product
            out = out @ rotation_matrices(self.axes[i], t[..., i])
        return out

    def within_limits(self, angles: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        t = np.asarray(angles, dtype=float)
        return np.all((t >= self.lower - tol) & (t <= self.upper + tol), axis=-1)


def rotation_group(model: Model, joints: Sequence[Joint], purpose: str) -> RotationGroup:
    """The :class:`RotationGroup` of consecutive joints (parent first).

    Args:
        purpose: names the method and task, for error messages.

    Raises:
        UnsupportedProblem: a joint has translations, couplings or an ellipsoid.
    """
    lower_q, upper_q = model.q_bounds()
    accumulated = np.eye(3)
    axes: list[NDArray[np.float64]] = []
    names: list[str] = []
    for joint in joints:
        _check_axes(model, joint, purpose)
        if any(ax.kind is AxisKind.TRANSLATION and ax.coordinates for ax in joint.axes):
            raise UnsupportedProblem(
                f"{purpose}: joint '{joint.name}' translates; this method needs rotations only"
            )
        accumulated = accumulated @ joint.frame_in_parent.rotation
        for index, axis in enumerate(joint.axes):
            if axis.kind is AxisKind.ROTATION:
                if axis.coordinates:
                    axes.append(accumulated @ axis.axis * _identity_sign(joint, index, purpose))
                    names.append(axis.coordinates[0])
                else:  # a constant rotation folds into the accumulated frame
                    value = (
                        float(axis.function.value) if isinstance(axis.function, Constant) else 0.0
                    )
                    accumulated = accumulated @ rotation_matrices(axis.axis, value)
        accumulated = accumulated @ joint.frame_in_child.rotation.T
    idx = np.array([model.q_index(n) for n in names], dtype=np.intp)
    return RotationGroup(
        tuple(j.name for j in joints), tuple(names), idx,
        np.array(axes).reshape(-1, 3), accumulated, lower_q[idx], upper_q[idx],
    )  # fmt: skip


# -- elementary axes with compiled world directions -------------------------------------------
@dataclass(frozen=True)
class AxisSet:
    """Every elementary axis (one coordinate each) of a set of joints, in kinematic order.

    Attributes:
        q_indices: coordinate of each axis in q (n,).
        is_rotation: rotation (True) or translation axis (n,).
        child_bodies: the child body of each axis's joint (n,).
        moves_axis: (n, n) ``[j, m]``: moving axis j displaces axis m.
        function: q (n_q,) -> (directions (3, n), pivots (3, n)) in world [m]; a pivot is a point
            of the axis line (the joint centre, translations included).
    """

    q_indices: NDArray[np.intp]
    is_rotation: NDArray[np.bool_]
    child_bodies: tuple[str, ...]
    moves_axis: NDArray[np.bool_]
    function: ca.Function

    @property
    def size(self) -> int:
        return len(self.q_indices)


def descendants(model: Model, body: str) -> set[str]:
    """``body`` and every body below it."""
    children: dict[str, list[str]] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j.child)
    out, stack = set(), [body]
    while stack:
        b = stack.pop()
        out.add(b)
        stack.extend(children.get(b, []))
    return out


def axis_set(kin: Kinematics, joints: Sequence[Joint], purpose: str) -> AxisSet:
    """The :class:`AxisSet` of joints given parent first (translations of a joint before its rotations).

    Raises:
        UnsupportedProblem: a joint with couplings or an ellipsoid.
    """
    model = kin.model
    q = ca.SX.sym("q", model.n_q)
    directions, pivots, indices, rotation_flags, bodies = [], [], [], [], []
    for joint in joints:
        _check_axes(model, joint, purpose)
        rotation_parent, origin_parent = kin.frame_function(joint.parent)(q)
        rotation_f = rotation_parent @ ca.DM(joint.frame_in_parent.rotation)
        centre = origin_parent + rotation_parent @ ca.DM(joint.frame_in_parent.translation)
        for index, axis in enumerate(joint.axes):
            if axis.kind is AxisKind.TRANSLATION and axis.coordinates:
                d = rotation_f @ ca.DM(axis.axis * _identity_sign(joint, index, purpose))
                directions.append(d)
                pivots.append(centre)
                indices.append(model.q_index(axis.coordinates[0]))
                rotation_flags.append(False)
                bodies.append(joint.child)
                centre = centre + d * q[model.q_index(axis.coordinates[0])]
        accumulated = rotation_f
        for index, axis in enumerate(joint.axes):
            if axis.kind is not AxisKind.ROTATION:
                continue
            if not axis.coordinates:
                value = float(axis.function.value) if isinstance(axis.function, Constant) else 0.0
                accumulated = accumulated @ ca.DM(rotation_matrices(axis.axis, value))
                continue
            i = model.q_index(axis.coordinates[0])
            signed = axis.axis * _identity_sign(joint, index, purpose)
            directions.append(accumulated @ ca.DM(signed))
            pivots.append(centre)
            indices.append(i)
            rotation_flags.append(True)
            bodies.append(joint.child)
            accumulated = accumulated @ rotation_about_axis_sx(signed, q[i])
    n = len(indices)
    moves = np.zeros((n, n), dtype=bool)
    below = {b: descendants(model, b) for b in set(bodies)}
    for j in range(n):
        for m in range(j + 1, n):
            same_joint = bodies[m] == bodies[j]
            moves[j, m] = (same_joint and rotation_flags[m]) or (
                not same_joint and model.joint_of_body(bodies[m]).parent in below[bodies[j]]
            )
    dirs = ca.horzcat(*directions) if n else ca.SX(3, 0)
    pivs = ca.horzcat(*pivots) if n else ca.SX(3, 0)
    function = ca.Function("axes_in_world", [q], [dirs, pivs], ["q"], ["directions", "pivots"])
    return AxisSet(np.array(indices, dtype=np.intp), np.array(rotation_flags, dtype=bool),
                   tuple(bodies), moves, function)  # fmt: skip


def periodic_coordinates(model: Model) -> NDArray[np.bool_]:
    """Coordinates (n_q,) whose range spans a full turn and that only drive rotation axes one to one.

    For such a coordinate ``q`` and ``q + 2 pi`` give the same posture.
    """
    lower, upper = model.q_bounds()
    full_turn = np.isfinite(lower) & np.isfinite(upper)
    full_turn &= upper - lower >= FULL_TURN_RAD * (1.0 - 1e-12)
    rotational = np.array(
        [model.coordinate(n).motion_type is MotionType.ROTATIONAL for n in model.q_names],
        dtype=bool,
    )
    one_to_one = np.ones(model.n_q, dtype=bool)
    coupled = {name for cp in model.couplers for name in cp.independent}
    for joint in model.joints:
        for axis in joint.axes:
            for name in axis.coordinates:
                if name not in model.q_names:
                    continue
                if (
                    axis.kind is not AxisKind.ROTATION
                    or len(axis.coordinates) != 1
                    or axis_sign(axis.function) is None
                    or name in coupled
                ):
                    one_to_one[model.q_index(name)] = False
    return full_turn & rotational & one_to_one


def wrap_periodic(
    q: NDArray[np.float64], lower: NDArray[np.float64], periodic: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """q (n,) with its periodic coordinates wrapped into ``[lower, lower + 2 pi)`` [rad]."""
    turns = np.floor((q - lower) / FULL_TURN_RAD)
    return np.where(periodic, q - turns * FULL_TURN_RAD, q)
