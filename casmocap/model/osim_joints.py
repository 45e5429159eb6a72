"""OpenSim joints and their coordinates read from XML, as casmocap spatial transforms.

Every OpenSim joint moves its child frame M relative to its parent frame F; here each becomes a
:class:`~casmocap.model.elements.Joint` whose axes give the same ``X_FM(q)``:

- **CustomJoint**: the SpatialTransform's rotation1..3 and translation1..3, in that order. Simbody's
  function-based mobilizer (``MobilizedBody::FunctionBased``) composes
  ``R = R(f1, a1) R(f2, a2) R(f3, a3)`` (body-fixed) and ``p = f4 a4 + f5 a5 + f6 a6`` in F, with each
  ``f`` the axis' function of its coordinate (opensim-core ``CustomJoint.cpp``, simbody
  ``MobilizedBody.cpp``, ``FunctionBasedImpl::calcMobilizerTransformFromQ``); an axis without a
  function is the identity of its coordinate, or zero without one (``SpatialTransform.cpp``).
- **PinJoint** rotates about z; **SliderJoint** slides along x; **UniversalJoint** rotates about x
  then the new y; **GimbalJoint** and **BallJoint** are body-fixed x-y-z rotations (OpenSim asks
  Simbody for Euler angles instead of quaternions); **FreeJoint** is the same three rotations then
  translations x, y, z in F (coordinates in that order, ``FreeJoint.h``); **PlanarJoint** is a
  rotation about z and translations along x and y; **WeldJoint** has no motion.
- **ScapulothoracicJoint** (Seth et al. 2016): an ellipsoid mobilizer for abduction, elevation and
  upward rotation, then winging; evaluated by
  :func:`casmocap.kinematics.ellipsoid_joint_transform`.

Coordinate motion types follow OpenSim 4 (``CustomJoint::constructCoordinates``): a coordinate that
some axis uses through a LinearFunction of slope +-1 is rotational or translational by that axis;
one used only through other functions is OpenSim's *Coupled* type. OpenSim converts only rotational
coordinates between degrees and radians in motion files and checks no unit on coupled ones, so a
coupled coordinate is given :attr:`MotionType.TRANSLATIONAL` here (no conversion, no range check in
radians); the model has no separate coupled type.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np

from casmocap.errors import ModelError
from casmocap.model.elements import (
    AxisKind,
    Coordinate,
    Ellipsoid,
    Joint,
    JointType,
    MotionType,
    TransformAxis,
)
from casmocap.model.functions import Constant, CouplingFunction, Linear
from casmocap.model.osim_functions import find_function, function_from_xml
from casmocap.model.osim_xml import XmlDocument, boolean, floats, names, number
from casmocap.spatial import Transform, axis_vector

#: How a coordinate used only through non-identity functions is typed (see the module docstring).
COUPLED_MOTION_TYPE = MotionType.TRANSLATIONAL

_ROTATION = AxisKind.ROTATION
_TRANSLATION = AxisKind.TRANSLATION

#: Fixed-axis joint types: their family and their axes, one per coordinate, in coordinate order.
_FIXED_AXES: dict[str, tuple[JointType, tuple[tuple[AxisKind, str], ...]]] = {
    "PinJoint": (JointType.HINGE, ((_ROTATION, "z"),)),
    "SliderJoint": (JointType.SLIDER, ((_TRANSLATION, "x"),)),
    "UniversalJoint": (JointType.UNIVERSAL, ((_ROTATION, "x"), (_ROTATION, "y"))),
    "GimbalJoint": (JointType.BALL, ((_ROTATION, "x"), (_ROTATION, "y"), (_ROTATION, "z"))),
    "BallJoint": (JointType.BALL, ((_ROTATION, "x"), (_ROTATION, "y"), (_ROTATION, "z"))),
    "FreeJoint": (
        JointType.FREE,
        (
            (_ROTATION, "x"),
            (_ROTATION, "y"),
            (_ROTATION, "z"),
            (_TRANSLATION, "x"),
            (_TRANSLATION, "y"),
            (_TRANSLATION, "z"),
        ),
    ),
    "PlanarJoint": (JointType.PLANAR, ((_ROTATION, "z"), (_TRANSLATION, "x"), (_TRANSLATION, "y"))),
    "WeldJoint": (JointType.WELD, ()),
}
_SPATIAL_AXES = (
    ("rotation1", _ROTATION),
    ("rotation2", _ROTATION),
    ("rotation3", _ROTATION),
    ("translation1", _TRANSLATION),
    ("translation2", _TRANSLATION),
    ("translation3", _TRANSLATION),
)
_SCAPULOTHORACIC_COORDINATES = 4

#: Joint tags this module reads.
SUPPORTED_JOINTS = (*_FIXED_AXES, "CustomJoint", "ScapulothoracicJoint")


def joint_from_xml(
    doc: XmlDocument,
    element: ET.Element,
    *,
    parent: str,
    frame_in_parent: Transform,
    child: str,
    frame_in_child: Transform,
    coordinate_elements: Sequence[ET.Element],
) -> tuple[Joint, tuple[Coordinate, ...]]:
    """The joint described by an OpenSim joint element, with its coordinates.

    Args:
        element: the joint element (``<CustomJoint>``, ``<PinJoint>``, ...).
        parent: parent body name (or ``ground``); ``frame_in_parent`` is F in that body.
        child: child body name; ``frame_in_child`` is M in that body.
        coordinate_elements: the joint's ``<Coordinate>`` elements, in file order.

    Raises:
        UnsupportedElementError: a joint type, reversed joint, prescribed coordinate or
            multi-coordinate axis casmocap does not represent.
        ModelError: inconsistent joint (wrong number of coordinates, unknown coordinate, bad range).
    """
    name = element.get("name") or f"{child}_joint"
    tag = element.tag
    if boolean(doc, element, "reverse", default=False):
        raise doc.model_error(
            element,
            "reversed joints (<reverse>true</reverse>) are not supported; swap parent and child "
            "in the model instead",
            name=name,
            unsupported=True,
        )
    coordinate_names = tuple(_coordinate_name(doc, c) for c in coordinate_elements)
    ellipsoid = None
    if tag == "CustomJoint":
        joint_type = JointType.CUSTOM
        axes = _spatial_transform(doc, element, name, coordinate_names)
        motion = _custom_motion_types(doc, element, coordinate_names)
    elif tag in _FIXED_AXES:
        joint_type, spec = _FIXED_AXES[tag]
        _check_count(doc, element, name, coordinate_names, len(spec))
        axes = tuple(
            TransformAxis(kind, axis_vector(letter), (coordinate,))
            for (kind, letter), coordinate in zip(spec, coordinate_names)
        )
        motion = {
            c: MotionType.ROTATIONAL if kind is _ROTATION else MotionType.TRANSLATIONAL
            for (kind, _), c in zip(spec, coordinate_names)
        }
    elif tag == "ScapulothoracicJoint":
        joint_type = JointType.ELLIPSOID
        _check_count(doc, element, name, coordinate_names, _SCAPULOTHORACIC_COORDINATES)
        axes = ()
        motion = dict.fromkeys(coordinate_names, MotionType.ROTATIONAL)
        winging_origin = floats(doc, element, "scapula_winging_axis_origin", count=2)
        ellipsoid = Ellipsoid(
            radii=floats(doc, element, "thoracic_ellipsoid_radii_x_y_z", count=3),
            winging_origin=(float(winging_origin[0]), float(winging_origin[1])),
            winging_direction=number(doc, element, "scapula_winging_axis_direction"),
        )
        if not np.all(ellipsoid.radii > 0):
            raise doc.model_error(element, "ellipsoid radii must be > 0", name=name)
    else:
        raise doc.model_error(
            element,
            f"joint type '{tag}' is not supported (supported: {', '.join(SUPPORTED_JOINTS)})",
            name=name,
            unsupported=True,
        )
    coordinates = tuple(
        _coordinate(doc, c, n, motion[n]) for c, n in zip(coordinate_elements, coordinate_names)
    )
    try:
        joint = Joint(
            name, parent, child, joint_type, axes, frame_in_parent, frame_in_child,
            coordinate_names, ellipsoid,
        )  # fmt: skip
    except ModelError as exc:
        raise doc.model_error(element, str(exc), name=name) from None
    return joint, coordinates


def _coordinate_name(doc: XmlDocument, element: ET.Element) -> str:
    name = element.get("name")
    if not name:
        raise doc.model_error(element, "a coordinate needs a name attribute")
    return name


def _check_count(
    doc: XmlDocument, element: ET.Element, name: str, coordinates: tuple[str, ...], expected: int
) -> None:
    if len(coordinates) != expected:
        raise doc.model_error(
            element,
            f"a {element.tag} has {expected} coordinates, the file defines {len(coordinates)} "
            f"({', '.join(coordinates) or 'none'}); define each in the joint's coordinate list",
            name=name,
        )


def _coordinate(doc: XmlDocument, element: ET.Element, name: str, motion: MotionType) -> Coordinate:
    """A coordinate from its element; OpenSim's defaults: value 0, range (-10, 10), unclamped."""
    if boolean(doc, element, "prescribed", default=False) and _has_prescribed_function(element):
        raise doc.model_error(
            element,
            "prescribed coordinates (a function of time) are not supported; lock it instead, or "
            "set <prescribed>false</prescribed>",
            name=name,
            unsupported=True,
        )
    lo, hi = floats(doc, element, "range", count=2, default=(-10.0, 10.0), finite=False)
    try:
        return Coordinate(
            name,
            (float(lo), float(hi)),
            number(doc, element, "default_value", default=0.0),
            motion,
            locked=boolean(doc, element, "locked", default=False),
            clamped=boolean(doc, element, "clamped", default=False),
        )
    except ModelError as exc:
        raise doc.model_error(element, str(exc), name=name) from None


def _has_prescribed_function(element: ET.Element) -> bool:
    holder = element.find("prescribed_function")
    return holder is not None and any(isinstance(c.tag, str) for c in holder)


def _axis_elements(doc: XmlDocument, joint: ET.Element) -> list[tuple[ET.Element | None, AxisKind]]:
    transform = joint.find("SpatialTransform")
    if transform is None:
        raise doc.model_error(joint, "a CustomJoint needs a <SpatialTransform>")
    by_name = {a.get("name"): a for a in transform.findall("TransformAxis")}
    return [(by_name.get(axis_name), kind) for axis_name, kind in _SPATIAL_AXES]


def _axis_function(
    doc: XmlDocument, axis: ET.Element, coordinates: tuple[str, ...]
) -> CouplingFunction:
    holder = find_function(doc, axis)
    if holder is not None:
        return function_from_xml(doc, holder)
    return Linear(1.0, 0.0) if coordinates else Constant(0.0)


def _spatial_transform(
    doc: XmlDocument, joint: ET.Element, name: str, coordinate_names: tuple[str, ...]
) -> tuple[TransformAxis, ...]:
    axes: list[TransformAxis] = []
    for element, kind in _axis_elements(doc, joint):
        if element is None:
            continue  # OpenSim's default axis: no coordinate, zero
        coordinates = names(element, "coordinates")
        if len(coordinates) > 1:
            raise doc.model_error(
                element,
                f"an axis driven by several coordinates ({', '.join(coordinates)}) is not "
                "supported; couple them with a CoordinateCouplerConstraint instead",
                name=name,
                unsupported=True,
            )
        unknown = [c for c in coordinates if c not in coordinate_names]
        if unknown:
            raise doc.model_error(
                element,
                f"uses coordinate '{unknown[0]}', which the joint does not define; add it to the "
                "joint's coordinates",
                name=name,
            )
        function = _axis_function(doc, element, coordinates)
        direction = floats(doc, element, "axis", count=3)
        if not coordinates:
            value = function(0.0)
            if value == 0.0:
                continue  # a constant zero displacement
            function = Constant(value)
        if not np.linalg.norm(direction) > 0.0:
            raise doc.model_error(element, "its <axis> is zero; give a direction", name=name)
        axes.append(TransformAxis(kind, direction, coordinates, function))
    return tuple(axes)


def _custom_motion_types(
    doc: XmlDocument, joint: ET.Element, coordinate_names: tuple[str, ...]
) -> dict[str, MotionType]:
    """OpenSim 4's rule: an identity (slope +-1 LinearFunction) axis fixes the type, else coupled."""
    motion: dict[str, MotionType] = {}
    for element, kind in _axis_elements(doc, joint):
        if element is None:
            continue
        coordinates = names(element, "coordinates")
        holder = find_function(doc, element)
        function = function_from_xml(doc, holder) if holder is not None else None
        identity = holder is None or (isinstance(function, Linear) and abs(function.slope) == 1.0)
        for c in coordinates:
            if identity:
                motion[c] = MotionType.ROTATIONAL if kind is _ROTATION else MotionType.TRANSLATIONAL
            else:
                motion.setdefault(c, COUPLED_MOTION_TYPE)
    return {c: motion.get(c, COUPLED_MOTION_TYPE) for c in coordinate_names}
