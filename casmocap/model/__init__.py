"""Articulated models: elements, joint constructors, coupling functions, the built-in human."""

from casmocap.model.elements import (
    GROUND,
    AxisKind,
    Body,
    Capsule,
    Coordinate,
    CoordinateCoupler,
    Ellipsoid,
    Joint,
    JointType,
    Marker,
    MotionType,
    PointConstraint,
    TransformAxis,
)
from casmocap.model.human import human
from casmocap.model.model import Model

__all__ = [
    "GROUND",
    "AxisKind",
    "Body",
    "Capsule",
    "Coordinate",
    "CoordinateCoupler",
    "Ellipsoid",
    "Joint",
    "JointType",
    "Marker",
    "Model",
    "MotionType",
    "PointConstraint",
    "TransformAxis",
    "human",
]
