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

The primitives are the subproblems of Paden and Kahan (Paden 1985, "Kinematics and control of
robot manipulators", PhD thesis, UC Berkeley): the angle about an axis taking one vector to
another, and the trigonometric equation ``b cos t + c sin t = k`` to which a distance or an axis
angle constraint reduces. All are vectorised over leading array dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind, Joint, JointType, MotionType
from casmocap.model.functions import Constant, Linear, Scaled
from casmocap.model.model import Model
from casmocap.spatial import rotation_about_axis_sx

#: Solutions of the trigonometric equation are accepted this far beyond its amplitude (round-off).
TRIG_FEASIBILITY_RTOL = 1e-12
FULL_TURN_RAD = 2.0 * np.pi


# -- primitives -------------------------------------------------------------------------------
def rotation_matrices(axis: ArrayLike, angles: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues' rotation about unit axes: axis (..., 3), angles (...) [rad] -> (..., 3, 3)."""
    a = np.asarray(axis, dtype=float)
    t = np.asarray(angles, dtype=float)
    if a.ndim == 1 and t.ndim == 0:  # one rotation: the expanded formula, without broadcasting
        return _rotation_matrix(a, float(t))
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    shape = np.broadcast_shapes(a.shape[:-1], t.shape)
    a = np.broadcast_to(a, (*shape, 3))
    t = np.broadcast_to(t, shape)
    k = np.zeros((*shape, 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    s, c = np.sin(t)[..., None, None], np.cos(t)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _rotation_matrix(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rodrigues' formula expanded for one axis (3,) and angle [rad]: (3, 3)."""
    x, y, z = axis / np.sqrt(axis @ axis)
    s, c = np.sin(angle), np.cos(angle)
    v = 1.0 - c
    return np.array([
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
    ])  # fmt: skip


def cross(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cross`` over the last axis, with a direct path for two single vectors (3,)."""
    if u.ndim == 1 and v.ndim == 1:
        return np.array(
            [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
        )
    return np.cross(u, v)


def solve_trig(
    b: ArrayLike, c: ArrayLike, k: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Both solutions of ``b cos t + c sin t = k``, element-wise.

    Returns:
        ``(t_plus, t_minus, feasible)`` [rad]: the two roots ``atan2(c, b) +- acos(k / hypot(b, c))``
        in (-2 pi, 2 pi) wrapped to (-pi, pi]. Where ``|k|`` exceeds the amplitude (``feasible``
        false) both are the angle that comes closest, ``atan2(c, b)`` or its opposite.
    """
    b, c, k = (np.asarray(v, dtype=float) for v in (b, c, k))
    amplitude = np.hypot(b, c)
    phase = np.arctan2(c, b)
    ratio = np.divide(k, amplitude, out=np.zeros(np.broadcast_shapes(k.shape, amplitude.shape)),
                      where=amplitude > 0)  # fmt: skip
    feasible = np.abs(k) <= amplitude * (1.0 + TRIG_FEASIBILITY_RTOL)
    delta = np.arccos(np.clip(ratio, -1.0, 1.0))
    return wrap_angle(phase + delta), wrap_angle(phase - delta), feasible


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Angles [rad] wrapped to (-pi, pi]."""
    a = np.asarray(angle, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def angle_about_axis(
    axis: ArrayLike, u: ArrayLike, v: ArrayLike, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The rotation angle about ``axis`` that best takes vectors ``u`` onto ``v`` [rad].

    It maximises ``sum_i w_i v_i . R(axis, t) u_i`` over the last-but-one dimension of ``u``/``v``
    when ``weights`` (n,) is given (several points rotated together), else element-wise:
    ``t = atan2(sum w n.(u x v), sum w (u_perp . v_perp))``. Exact when ``v`` is a rotation of ``u``.

    Args:
        axis: unit axis (..., 3).
        u, v: vectors (..., 3), or (..., n, 3) with ``weights``.
    """
    n = np.asarray(axis, dtype=float)
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    if weights is not None:
        n = n[..., None, :]
    if weights is None and n.ndim == u.ndim == v.ndim == 1:  # one pair of vectors
        n_u, n_v = float(n @ u), float(n @ v)
        return np.arctan2(n @ cross(u, v), u @ v - n_u * n_v)
    sin_part = np.einsum("...i,...i->...", n, np.cross(u, v))
    cos_part = np.einsum("...i,...i->...", u, v) - np.einsum("...i,...i->...", n, u) * np.einsum(
        "...i,...i->...", n, v
    )
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        sin_part, cos_part = sin_part @ w, cos_part @ w
    return np.arctan2(sin_part, cos_part)


def minimal_rotation(u: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """The shortest-arc rotation (3, 3) taking the direction of ``u`` (3,) to that of ``v`` (3,)."""
    a = np.asarray(u, dtype=float) / np.linalg.norm(u)
    b = np.asarray(v, dtype=float) / np.linalg.norm(v)
    axis = cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        helper = np.eye(3)[np.argmin(np.abs(a))]
        perpendicular = cross(a, helper)
        return rotation_matrices(perpendicular, np.pi)
    return rotation_matrices(axis / s, np.arctan2(s, c))


def euler_angles(axes: ArrayLike, rotation: ArrayLike, branch: int = 1) -> NDArray[np.float64]:
    """Angles ``t`` with ``prod_i R(axes[i], t_i) = rotation`` (body-fixed), for 1 to 3 axes.

    With 3 axes the decomposition is exact (away from gimbal lock: the middle angle is found from
    ``a1 . R a3 = a1 . R(a2, t2) a3``, then ``t1`` and ``t3`` by single-axis angles); ``branch``
    +1 gives the solution whose middle angle is smaller in magnitude (|t2| <= pi/2 for orthogonal
    axes), -1 the other one. With fewer axes the result is a projection: 1 axis
    maximises ``trace(R(a1, t)' rotation)``; 2 axes map ``a2`` exactly where ``rotation`` maps
    it (when reachable) and then the best angle about ``a2``.

    Args:
        axes: unit axes (k, 3), k in 1..3, in the frame in which ``rotation`` is expressed.
        rotation: (..., 3, 3).

    Returns:
        (..., k) [rad].
    """
    e = np.asarray(axes, dtype=float)
    r = np.asarray(rotation, dtype=float)
    k = e.shape[0]
    if k == 1:
        a = e[0]
        vee = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                        r[..., 1, 0] - r[..., 0, 1]], axis=-1)  # fmt: skip
        s = vee @ a
        c = np.einsum("i,...ij,j->...", a, r, a) - np.trace(r, axis1=-2, axis2=-1)
        return np.arctan2(s, -c)[..., None]
    if k == 2:
        a1, a2 = e
        target = r @ a2  # where a2 goes: R(a1, t1) a2 must equal it
        t1 = angle_about_axis(a1, np.broadcast_to(a2, target.shape), target)
        rest = np.swapaxes(rotation_matrices(a1, t1), -1, -2) @ r
        return np.stack([t1, euler_angles(a2[None], rest)[..., 0]], axis=-1)
    if k != 3:
        raise ValueError(f"euler_angles handles 1 to 3 axes, got {k}")
    a1, a2, a3 = e
    # a1 . R(a2, t) a3 = a1 . (a3_par + cos t a3_perp + sin t a2 x a3)
    a3_par = (a2 @ a3) * a2
    b, c = a1 @ (a3 - a3_par), a1 @ cross(a2, a3)
    rhs = np.einsum("i,...ij,j->...", a1, r, a3) - a1 @ a3_par
    t_plus, t_minus, _ = solve_trig(b, c, rhs)
    principal = np.abs(t_plus) <= np.abs(t_minus)
    t2 = (
        np.where(principal, t_plus, t_minus)
        if branch >= 0
        else np.where(principal, t_minus, t_plus)
    )
    r2 = rotation_matrices(a2, t2)
    t1 = angle_about_axis(a1, r2 @ a3, r @ a3)
    rest = np.swapaxes(rotation_matrices(a1, t1) @ r2, -1, -2) @ r
    t3 = euler_angles(a3[None], rest)[..., 0]
    return np.stack([t1, t2, t3], axis=-1)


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
