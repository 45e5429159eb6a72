"""Constructors of the common joint types, all expressed as a spatial transform.

Each returns a :class:`~casmocap.model.elements.Joint` together with the coordinates it owns, so a
model can be assembled joint by joint::

    joint, coords = hinge("knee_r", "femur_r", "tibia_r", "knee_angle_r", axis="z",
                          range=(-2.09, 0.17), frame_in_parent=Transform.from_xyz((0, -0.4, 0)))
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from casmocap.model.elements import (
    AxisKind,
    Coordinate,
    Joint,
    JointType,
    MotionType,
    TransformAxis,
)
from casmocap.spatial import Transform, axis_vector

Range = tuple[float, float]
JointAndCoordinates = tuple[Joint, tuple[Coordinate, ...]]


def _axis(a: str | ArrayLike) -> np.ndarray:
    return axis_vector(a) if isinstance(a, str) else np.asarray(a, dtype=float)


def _rot(coord: str, axis: str | ArrayLike) -> TransformAxis:
    return TransformAxis(AxisKind.ROTATION, _axis(axis), (coord,))


def _trans(coord: str, axis: str | ArrayLike) -> TransformAxis:
    return TransformAxis(AxisKind.TRANSLATION, _axis(axis), (coord,))


def _coords(
    names: Sequence[str],
    ranges: Sequence[Range],
    defaults: Sequence[float] | None,
    motion: Sequence[MotionType],
) -> tuple[Coordinate, ...]:
    defaults = defaults if defaults is not None else [0.0] * len(names)
    return tuple(
        Coordinate(n, r, d, m) for n, r, d, m in zip(names, ranges, defaults, motion, strict=True)
    )


def free(
    name: str,
    parent: str,
    child: str,
    coordinates: Sequence[str],
    *,
    rotation_sequence: str = "zxy",
    rotation_ranges: Sequence[Range] = ((-np.pi, np.pi),) * 3,
    translation_ranges: Sequence[Range] = ((-10.0, 10.0),) * 3,
    defaults: Sequence[float] | None = None,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """6-DOF joint: 3 rotations (body-fixed ``rotation_sequence``) then translations x, y, z in F.

    Args:
        coordinates: 6 names: the three rotations in sequence order, then tx, ty, tz.
    """
    if len(coordinates) != 6 or len(rotation_sequence) != 3:
        raise ValueError("a free joint needs 6 coordinate names and a 3-letter rotation sequence")
    rots = [_rot(c, a) for c, a in zip(coordinates[:3], rotation_sequence)]
    trans = [_trans(c, a) for c, a in zip(coordinates[3:], "xyz")]
    coords = _coords(
        coordinates,
        [*rotation_ranges, *translation_ranges],
        defaults,
        [MotionType.ROTATIONAL] * 3 + [MotionType.TRANSLATIONAL] * 3,
    )
    joint = Joint(
        name, parent, child, JointType.FREE, (*rots, *trans),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        tuple(coordinates),
    )
    return joint, coords


def ball(
    name: str,
    parent: str,
    child: str,
    coordinates: Sequence[str],
    *,
    sequence: str = "zxy",
    ranges: Sequence[Range] = ((-np.pi, np.pi),) * 3,
    defaults: Sequence[float] | None = None,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """3 rotations as a body-fixed Euler sequence (e.g. ``'zxy'``: flexion, adduction, rotation)."""
    if len(coordinates) != 3 or len(sequence) != 3:
        raise ValueError("a ball joint needs 3 coordinate names and a 3-letter axis sequence")
    axes = tuple(_rot(c, a) for c, a in zip(coordinates, sequence))
    coords = _coords(coordinates, ranges, defaults, [MotionType.ROTATIONAL] * 3)
    joint = Joint(
        name, parent, child, JointType.BALL, axes,
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        tuple(coordinates),
    )
    return joint, coords


def hinge(
    name: str,
    parent: str,
    child: str,
    coordinate: str,
    *,
    axis: str | ArrayLike = "z",
    range: Range = (-np.pi, np.pi),
    default: float = 0.0,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """1 rotation about ``axis`` (a pin joint)."""
    coords = (Coordinate(coordinate, range, default, MotionType.ROTATIONAL),)
    joint = Joint(
        name, parent, child, JointType.HINGE, (_rot(coordinate, axis),),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        (coordinate,),
    )
    return joint, coords


def universal(
    name: str,
    parent: str,
    child: str,
    coordinates: Sequence[str],
    *,
    axes: tuple[str | ArrayLike, str | ArrayLike] = ("x", "y"),
    ranges: Sequence[Range] = ((-np.pi, np.pi),) * 2,
    defaults: Sequence[float] | None = None,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """2 successive body-fixed rotations (e.g. wrist flexion then deviation)."""
    if len(coordinates) != 2:
        raise ValueError("a universal joint needs 2 coordinate names")
    coords = _coords(coordinates, ranges, defaults, [MotionType.ROTATIONAL] * 2)
    joint = Joint(
        name, parent, child, JointType.UNIVERSAL,
        (_rot(coordinates[0], axes[0]), _rot(coordinates[1], axes[1])),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        tuple(coordinates),
    )
    return joint, coords


def slider(
    name: str,
    parent: str,
    child: str,
    coordinate: str,
    *,
    axis: str | ArrayLike = "x",
    range: Range = (-1.0, 1.0),
    default: float = 0.0,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """1 translation along ``axis`` [m]."""
    coords = (Coordinate(coordinate, range, default, MotionType.TRANSLATIONAL),)
    joint = Joint(
        name, parent, child, JointType.SLIDER, (_trans(coordinate, axis),),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        (coordinate,),
    )
    return joint, coords


def weld(
    name: str,
    parent: str,
    child: str,
    *,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """0 DOF: the child is fixed to the parent."""
    joint = Joint(
        name, parent, child, JointType.WELD, (),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(), (),
    )
    return joint, ()


def planar(
    name: str,
    parent: str,
    child: str,
    coordinates: Sequence[str],
    *,
    ranges: Sequence[Range] = ((-np.pi, np.pi), (-10.0, 10.0), (-10.0, 10.0)),
    defaults: Sequence[float] | None = None,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """3 DOF in the x-y plane: rotation about z, translations along x and y of F."""
    if len(coordinates) != 3:
        raise ValueError("a planar joint needs 3 coordinate names (rz, tx, ty)")
    coords = _coords(
        coordinates, ranges, defaults,
        [MotionType.ROTATIONAL, MotionType.TRANSLATIONAL, MotionType.TRANSLATIONAL],
    )
    joint = Joint(
        name, parent, child, JointType.PLANAR,
        (_rot(coordinates[0], "z"), _trans(coordinates[1], "x"), _trans(coordinates[2], "y")),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        tuple(coordinates),
    )
    return joint, coords


def custom(
    name: str,
    parent: str,
    child: str,
    axes: Sequence[TransformAxis],
    coordinates: Sequence[Coordinate],
    *,
    frame_in_parent: Transform | None = None,
    frame_in_child: Transform | None = None,
) -> JointAndCoordinates:
    """General joint: up to 3 rotation and 3 translation axes, each a function of a coordinate."""
    n_rot = sum(a.kind is AxisKind.ROTATION for a in axes)
    n_tr = len(axes) - n_rot
    if n_rot > 3 or n_tr > 3:
        raise ValueError("a custom joint has at most 3 rotation and 3 translation axes")
    joint = Joint(
        name, parent, child, JointType.CUSTOM, tuple(axes),
        frame_in_parent or Transform.identity(), frame_in_child or Transform.identity(),
        tuple(c.name for c in coordinates),
    )
    return joint, tuple(coordinates)
