"""Forward kinematics of a Model compiled into CasADi SX Functions.

The graph is built once per model: all body frames, all marker positions, the whole-body centre of
mass, point-constraint residuals and their Jacobians with respect to ``q`` (the independent
coordinates, :attr:`Model.q_names`; coupler-dependent coordinates are substituted). Numeric evaluation
is one call per frame for all markers; evaluating many frames at once uses CasADi's ``map``.

Symbolic use (building NLPs) goes through the same Functions: calling ``kin.marker_positions`` on an
SX/MX symbol returns the inlined expression.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.buffered import BufferedFunction
from casmocap.errors import ModelError
from casmocap.function_cache import load_or_build, structure_key
from casmocap.model.elements import GROUND, AxisKind, Joint, JointType
from casmocap.model.model import Model
from casmocap.spatial import Transform, rotation_about_axis, rotation_about_axis_sx

Pose = tuple[ca.SX, ca.SX]  # (rotation 3x3, translation 3x1), body frame -> world


def _compose(a: Pose, b: Pose) -> Pose:
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _const(t: Transform) -> Pose:
    return ca.SX(ca.DM(t.rotation)), ca.SX(ca.DM(t.translation.reshape(3, 1)))


def ellipsoid_joint_transform(joint: Joint, values: Sequence[ca.SX]) -> Pose:
    """X_FM of an ellipsoid (scapulothoracic) joint from its 4 coordinate values [rad].

    Coordinates: abduction, elevation (the two ellipsoid surface parameters), upward rotation and
    winging. Follows Seth et al. 2016 (PLoS ONE 11(3): e0150858, "A biomechanical model of the
    scapulothoracic joint...") exactly as OpenSim 4's ScapulothoracicJoint builds it
    (opensim-core ``ScapulothoracicJoint.cpp``) from three Simbody mobilizers in series:

    1. an ellipsoid mobilizer whose frame is the parent frame F turned by +90 deg about z (so that
       abduction and elevation are positive), with radii (r_y, r_x, r_z) in that turned frame. Its
       orientation is the body-fixed x-y-z sequence of (abduction, elevation, upward rotation), and
       its origin is ``radii * n`` (component-wise) with ``n`` the mobilizer's z axis (simbody
       ``RigidBodyNodeSpec_Ellipsoid.h``, ``calcX_FM``); its outboard frame is turned by +90 deg
       about z too;
    2. a pin for winging, about the axis ``(-sin a, cos a, 0)`` through ``(o_x, o_y, 0)`` of that
       outboard frame, with ``a`` the winging direction and ``o`` the winging origin;
    3. a weld to the child frame M.
    """
    ellipsoid = joint.ellipsoid
    if ellipsoid is None or len(values) != 4:
        raise ModelError(
            "an ellipsoid joint needs its ellipsoid parameters and 4 coordinates "
            "(abduction, elevation, upward rotation, winging)",
            element=joint.name,
        )
    abduction, elevation, upward_rotation, winging = values
    quarter_turn = ca.DM(rotation_about_axis((0.0, 0.0, 1.0), np.pi / 2))
    rx, ry, rz = (float(r) for r in ellipsoid.radii)
    rotation_on_ellipsoid = (
        rotation_about_axis_sx((1.0, 0.0, 0.0), abduction)
        @ rotation_about_axis_sx((0.0, 1.0, 0.0), elevation)
        @ rotation_about_axis_sx((0.0, 0.0, 1.0), upward_rotation)
    )
    normal = rotation_on_ellipsoid[:, 2]
    point_on_ellipsoid = ca.vertcat(ry * normal[0], rx * normal[1], rz * normal[2])
    direction = ellipsoid.winging_direction
    winging_axis = (-np.sin(direction), np.cos(direction), 0.0)
    winging_origin = ca.DM([ellipsoid.winging_origin[0], ellipsoid.winging_origin[1], 0.0])
    rotation_winging = rotation_about_axis_sx(winging_axis, winging)
    translation_winging = winging_origin - rotation_winging @ winging_origin
    ellipsoid_pose: Pose = (
        quarter_turn @ rotation_on_ellipsoid @ quarter_turn.T,
        quarter_turn @ point_on_ellipsoid,
    )
    return _compose(ellipsoid_pose, (rotation_winging, translation_winging))


def joint_transform(joint: Joint, coordinate_values: dict[str, ca.SX]) -> Pose:
    """Symbolic X_FM(q) of a joint: rotations composed body-fixed, translations summed in F."""
    if joint.type is JointType.ELLIPSOID:
        return ellipsoid_joint_transform(joint, [coordinate_values[c] for c in joint.coordinates])
    rotation = ca.SX.eye(3)
    translation = ca.SX.zeros(3, 1)
    for axis in joint.axes:
        x = coordinate_values[axis.coordinates[0]] if axis.coordinates else ca.SX(0.0)
        value = x if axis.function is None else axis.function.expression(x)
        if axis.kind is AxisKind.ROTATION:
            rotation = rotation @ rotation_about_axis_sx(axis.axis, value)
        else:
            translation = translation + ca.DM(axis.axis.reshape(3, 1)) * value
    return rotation, translation


class Kinematics:
    """Compiled forward kinematics of one model.

    Attributes:
        model: the model.
        n_q: number of independent coordinates.
    """

    def __init__(self, model: Model, *, cache: bool = True):
        self.model = model
        self.n_q = model.n_q
        # the marker, Jacobian and coordinate Functions come from the on-disk cache when it has
        # them: the symbolic graph below is then built only if something else needs it
        self._key = structure_key("kinematics", model) if cache else None

    @cached_property
    def _graph(self) -> tuple[ca.SX, dict[str, ca.SX], dict[str, Pose]]:
        model = self.model
        q = ca.SX.sym("q", self.n_q)
        values: dict[str, ca.SX] = {name: q[i] for i, name in enumerate(model.q_names)}
        for cp in model.couplers:
            values[cp.dependent] = cp.function.expression(values[cp.independent[0]])
        poses: dict[str, Pose] = {GROUND: (ca.SX.eye(3), ca.SX.zeros(3, 1))}
        for joint in model.joints_in_order:
            x_pf = _const(joint.frame_in_parent)
            x_mb = _const(joint.frame_in_child.inverse())
            x_fm = joint_transform(joint, values)
            poses[joint.child] = _compose(_compose(_compose(poses[joint.parent], x_pf), x_fm), x_mb)
        return q, values, poses

    @property
    def _q(self) -> ca.SX:
        return self._graph[0]

    @property
    def _coordinate_values(self) -> dict[str, ca.SX]:
        return self._graph[1]

    @property
    def _poses(self) -> dict[str, Pose]:
        return self._graph[2]

    @cached_property
    def _cached(self) -> dict[str, ca.Function]:
        names = ("coordinates", "marker_positions", "marker_jacobian")

        def build() -> tuple[list[ca.Function], dict[str, Any]]:
            flat = ca.reshape(self._marker_expr.T, -1, 1)  # x0 y0 z0 x1 ...
            return [
                ca.Function("coordinates", [self._q], [self._all_coordinates_expr], ["q"], ["values"]),
                ca.Function("marker_positions", [self._q], [self._marker_expr], ["q"], ["markers"]),
                ca.Function("marker_jacobian", [self._q], [ca.jacobian(flat, self._q)], ["q"], ["J"]),
            ], {}

        functions, _ = load_or_build("kinematics", self._key, build)
        return dict(zip(names, functions))

    # -- symbolic building blocks -----------------------------------------------------------------
    @cached_property
    def _all_coordinates_expr(self) -> ca.SX:
        return ca.vertcat(*[self._coordinate_values[c.name] for c in self.model.coordinates])

    def _point_expr(self, body: str, offset: ArrayLike) -> ca.SX:
        rotation, translation = self._poses[body]
        return rotation @ ca.DM(np.asarray(offset, dtype=float).reshape(3, 1)) + translation

    @cached_property
    def _marker_expr(self) -> ca.SX:
        """(n_markers, 3) marker positions."""
        if not self.model.markers:
            return ca.SX(0, 3)
        cols = [self._point_expr(m.body, m.offset).T for m in self.model.markers]
        return ca.vertcat(*cols)

    # -- compiled Functions -----------------------------------------------------------------------
    @property
    def coordinates(self) -> ca.Function:
        """q (n_q,) -> all coordinate values (n_coordinates,), couplers evaluated."""
        return self._cached["coordinates"]

    @property
    def marker_positions(self) -> ca.Function:
        """q (n_q,) -> marker positions (n_markers, 3) [m] in world."""
        return self._cached["marker_positions"]

    @property
    def marker_jacobian(self) -> ca.Function:
        """q -> d vec(markers row-major) / dq, shape (3 n_markers, n_q)."""
        return self._cached["marker_jacobian"]

    @cached_property
    def _marker_buffer(self) -> BufferedFunction:
        """``marker_positions`` evaluated in place (one frame's markers in a few microseconds)."""
        return BufferedFunction(self.marker_positions)

    @cached_property
    def body_frames(self) -> ca.Function:
        """q -> (rotations (3, 3 n_bodies) side by side, origins (n_bodies, 3)) in world."""
        names = self.model.body_names
        rot = ca.horzcat(*[self._poses[b][0] for b in names]) if names else ca.SX(3, 0)
        org = ca.vertcat(*[self._poses[b][1].T for b in names]) if names else ca.SX(0, 3)
        return ca.Function("body_frames", [self._q], [rot, org], ["q"], ["rotations", "origins"])

    @cached_property
    def _com_expr(self) -> ca.SX:
        total = sum(b.mass for b in self.model.bodies)
        if total <= 0:
            return ca.SX.nan(3, 1)
        acc = ca.SX.zeros(3, 1)
        for b in self.model.bodies:
            if b.mass > 0:
                acc = acc + b.mass * self._point_expr(b.name, b.com)
        return acc / total

    @cached_property
    def center_of_mass(self) -> ca.Function:
        """q -> whole-body centre of mass (3,) [m]; NaN for a massless model."""
        return ca.Function("center_of_mass", [self._q], [self._com_expr], ["q"], ["com"])

    @cached_property
    def com_jacobian(self) -> ca.Function:
        """q -> d com / dq (3, n_q)."""
        return ca.Function(
            "com_jacobian", [self._q], [ca.jacobian(self._com_expr, self._q)], ["q"], ["J"]
        )

    @cached_property
    def point_constraint_residuals(self) -> ca.Function:
        """q -> stacked (3 n_constraints,) differences of the constrained point pairs [m]."""
        res = [
            self._point_expr(pc.body1, pc.point_in_body1) - self._point_expr(pc.body2, pc.point_in_body2)
            for pc in self.model.point_constraints
        ]
        expr = ca.vertcat(*res) if res else ca.SX(0, 1)
        return ca.Function("point_constraints", [self._q], [expr], ["q"], ["residual"])

    def point_function(self, body: str, offset: ArrayLike) -> ca.Function:
        """q -> position (3,) [m] of a point fixed in ``body``."""
        return ca.Function("point", [self._q], [self._point_expr(body, offset)])

    def points_function(self, points: list[tuple[str, ArrayLike]]) -> ca.Function:
        """q (n_q,) -> positions (3, n) [m] of n points, each fixed in a body: one graph for all,
        so that the bodies' poses are computed once (calling :meth:`point_function` per point
        inside an expression repeats each chain's transforms for every point)."""
        exprs = [self._point_expr(body, offset) for body, offset in points]
        return ca.Function("points", [self._q], [ca.horzcat(*exprs) if exprs else ca.SX(3, 0)])

    def frame_function(self, body: str) -> ca.Function:
        """q -> (rotation body->world (3, 3), origin (3,)) of one body."""
        if body == GROUND:
            return ca.Function("frame", [self._q], [ca.SX.eye(3), ca.SX.zeros(3, 1)])
        self.model.body(body)  # raises with a clear message when unknown
        rotation, origin = self._poses[body]
        return ca.Function("frame", [self._q], [rotation, origin])

    # -- numeric convenience ----------------------------------------------------------------------
    def _check_q(self, q: ArrayLike) -> NDArray[np.float64]:
        qa = np.asarray(q, dtype=float)
        if qa.shape[-1] != self.n_q:
            raise ValueError(f"q has {qa.shape[-1]} entries, the model has {self.n_q} ({self.model.name})")
        return qa

    def markers(self, q: ArrayLike) -> NDArray[np.float64]:
        """Marker positions (n_markers, 3) [m] at q (n_q,), or (n_frames, n_markers, 3) at (n_frames, n_q)."""
        qa = self._check_q(q)
        if qa.ndim == 1:
            return self._marker_buffer(qa)[0]
        n = qa.shape[0]
        q = ca.SX.sym("q", self.n_q)
        flat = ca.Function("m", [q], [ca.reshape(self.marker_positions(q).T, -1, 1)])
        out = np.asarray(flat.map(n)(qa.T))  # (3 n_markers, n)
        return out.T.reshape(n, -1, 3)

    def all_coordinates(self, q: ArrayLike) -> NDArray[np.float64]:
        """All coordinate values (..., n_coordinates), couplers evaluated, from q (..., n_q)."""
        qa = self._check_q(q)
        if qa.ndim == 1:
            return np.asarray(self.coordinates(qa)).reshape(-1)
        return np.asarray(self.coordinates.map(qa.shape[0])(qa.T)).T

    def body_poses(self, q: ArrayLike) -> dict[str, Transform]:
        """World pose of every body at q, by name."""
        rots_dm, origins_dm = self.body_frames(self._check_q(q))
        rots, origins = np.asarray(rots_dm), np.asarray(origins_dm)
        return {
            b: Transform(rots[:, 3 * i : 3 * i + 3], origins[i]) for i, b in enumerate(self.model.body_names)
        }

    def com(self, q: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.center_of_mass(self._check_q(q))).reshape(3)
