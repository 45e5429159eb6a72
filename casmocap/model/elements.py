"""The elements of an articulated model: coordinates, bodies, joints, markers and constraints.

All elements are frozen dataclasses validated at construction. A joint moves its child body
relative to its parent through a *spatial transform*: an ordered list of rotation axes composed as
body-fixed (intrinsic) rotations, and translation axes summed in the joint's parent frame. Each axis
is driven by a coupling function of (at most) one coordinate. Every joint type (free, ball, hinge,
universal, slider, weld, planar, custom) is this one structure with different axes; see
:mod:`casmocap.model.joints` for the constructors.

Given the transform ``X_FM(q)`` of a joint, the child body's pose is::

    transform_child_to_parent = frame_in_parent @ X_FM(q) @ frame_in_child.inverse()
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import ModelError
from casmocap.model.functions import CouplingFunction
from casmocap.spatial import Transform

GROUND = "ground"

#: A rotational range bound beyond this [rad], up to 360, looks like degrees given as radians (a
#: note, never a refusal: OpenSim loads such models, e.g. its examples' +-10 rad arm ranges).
#: Larger bounds (OpenSim writes +-99999.9 for "no range") are sentinels, not degrees.
MAX_PLAUSIBLE_ROTATION_BOUND = 2.0 * np.pi + 1e-3


class MotionType(Enum):
    """What a coordinate measures: an angle [rad] or a length [m]."""

    ROTATIONAL = "rotational"
    TRANSLATIONAL = "translational"


class JointType(Enum):
    """The family a joint belongs to (informative; the axes define its motion)."""

    FREE = "free"
    BALL = "ball"
    HINGE = "hinge"
    UNIVERSAL = "universal"
    SLIDER = "slider"
    WELD = "weld"
    PLANAR = "planar"
    CUSTOM = "custom"
    ELLIPSOID = "ellipsoid"


class AxisKind(Enum):
    ROTATION = "rotation"
    TRANSLATION = "translation"


def _vec3(value: ArrayLike, what: str) -> NDArray[np.float64]:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be 3 finite numbers, got {value!r}")
    v = v.copy()
    v.setflags(write=False)
    return v


@dataclass(frozen=True)
class Coordinate:
    """A generalised coordinate.

    Attributes:
        name: unique name (e.g. ``knee_angle_r``).
        range: (lower, upper) [rad] or [m].
        default: default value, within range.
        motion_type: rotational [rad] or translational [m].
        locked: held at ``default`` by IK.
        clamped: IK keeps it within ``range``.
    """

    name: str
    range: tuple[float, float]
    default: float = 0.0
    motion_type: MotionType = MotionType.ROTATIONAL
    locked: bool = False
    clamped: bool = True

    def __post_init__(self) -> None:
        lo, hi = (float(v) for v in self.range)
        object.__setattr__(self, "range", (lo, hi))
        if not lo <= hi:
            raise ModelError(f"range lower {lo} > upper {hi}: swap the bounds", element=self.name)
        if not (lo - 1e-9 <= float(self.default) <= hi + 1e-9):
            raise ModelError(
                f"default {self.default} outside its range ({lo}, {hi})", element=self.name
            )

    @property
    def is_rotational(self) -> bool:
        return self.motion_type is MotionType.ROTATIONAL

    @property
    def range_looks_like_degrees(self) -> bool:
        """A rotational range wider than a turn but within 360: perhaps degrees given as radians."""
        widest = max(abs(self.range[0]), abs(self.range[1]))
        return self.is_rotational and MAX_PLAUSIBLE_ROTATION_BOUND < widest <= 360.0


@dataclass(frozen=True)
class TransformAxis:
    """One axis of a joint's spatial transform.

    Attributes:
        kind: rotation about ``axis`` or translation along it.
        axis: (3,) direction in the joint's parent frame (translations) or in the frame rotated by
            the preceding rotations of the same joint (rotations); normalised here.
        coordinates: the coordinate driving this axis (empty for a constant axis).
        function: maps the coordinate value to the angle [rad] or displacement [m]; ``None`` means
            identity.
    """

    kind: AxisKind
    axis: NDArray[np.float64]
    coordinates: tuple[str, ...] = ()
    function: CouplingFunction | None = None

    def __post_init__(self) -> None:
        a = np.asarray(self.axis, dtype=float)
        n = np.linalg.norm(a)
        if a.shape != (3,) or not np.isfinite(n) or n < 1e-12:
            raise ValueError(f"transform axis must be a non-zero 3-vector, got {self.axis!r}")
        object.__setattr__(self, "axis", _vec3(a / n, "axis"))
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        if len(self.coordinates) > 1:
            raise ValueError("a transform axis is driven by at most one coordinate")
        if not self.coordinates and self.function is None:
            raise ValueError("a transform axis without a coordinate needs a (constant) function")


@dataclass(frozen=True)
class Ellipsoid:
    """Parameters of an ellipsoidal (scapulothoracic-type) joint; interpreted by kinematics.

    Attributes:
        radii: (3,) ellipsoid radii [m] in the parent offset frame.
        winging_origin: (2,) location of the winging axis in the child frame [m].
        winging_direction: orientation of the winging axis [rad] (OpenSim's ``thoracic_wing_direction``).
    """

    radii: NDArray[np.float64]
    winging_origin: tuple[float, float] = (0.0, 0.0)
    winging_direction: float = 1.0


@dataclass(frozen=True)
class Joint:
    """A joint between a parent body (or ``ground``) and its child body.

    Attributes:
        name: unique name.
        parent: parent body name, or ``"ground"``.
        child: child body name.
        type: the joint family.
        axes: the spatial transform, see the module docstring.
        frame_in_parent: pose of the joint frame F in the parent body frame.
        frame_in_child: pose of the joint frame M in the child body frame.
        coordinates: the coordinates this joint owns, in order.
        ellipsoid: parameters when ``type`` is ELLIPSOID (then ``axes`` is unused).
    """

    name: str
    parent: str
    child: str
    type: JointType
    axes: tuple[TransformAxis, ...] = ()
    frame_in_parent: Transform = field(default_factory=Transform.identity)
    frame_in_child: Transform = field(default_factory=Transform.identity)
    coordinates: tuple[str, ...] = ()
    ellipsoid: Ellipsoid | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "axes", tuple(self.axes))
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        used = {c for ax in self.axes for c in ax.coordinates}
        unknown = used - set(self.coordinates)
        if unknown:
            raise ModelError(
                f"axes use coordinates {sorted(unknown)} the joint does not own", element=self.name
            )
        if self.type is JointType.ELLIPSOID and self.ellipsoid is None:
            raise ModelError("an ellipsoid joint needs its ellipsoid parameters", element=self.name)


@dataclass(frozen=True)
class Capsule:
    """A collision proxy fixed to a body: segment ``start``-``end`` [m] (body frame), ``radius`` [m]."""

    start: NDArray[np.float64]
    end: NDArray[np.float64]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec3(self.start, "capsule start"))
        object.__setattr__(self, "end", _vec3(self.end, "capsule end"))
        if not self.radius > 0:
            raise ValueError(f"capsule radius must be > 0, got {self.radius}")


@dataclass(frozen=True)
class Body:
    """A rigid segment.

    Attributes:
        name: unique name (``ground`` is reserved).
        mass: [kg].
        com: (3,) centre of mass in the body frame [m].
        inertia: (3, 3) inertia about the centre of mass [kg m^2], optional.
        proxies: collision capsules attached to the body.
    """

    name: str
    mass: float = 0.0
    com: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    inertia: NDArray[np.float64] | None = None
    proxies: tuple[Capsule, ...] = ()

    def __post_init__(self) -> None:
        if self.name == GROUND:
            raise ModelError("'ground' is reserved for the world frame", element=self.name)
        if not (np.isfinite(self.mass) and self.mass >= 0):
            raise ModelError(f"mass must be >= 0, got {self.mass}", element=self.name)
        object.__setattr__(self, "com", _vec3(self.com, f"centre of mass of {self.name}"))
        object.__setattr__(self, "proxies", tuple(self.proxies))


@dataclass(frozen=True)
class Marker:
    """A skin or cluster marker fixed to a body.

    Attributes:
        name: unique name, as in the marker files.
        body: the body it is attached to (or ``ground``).
        offset: (3,) its position in the body frame [m].
        fixed: excluded from subject calibration's offset adjustment.
    """

    name: str
    body: str
    offset: NDArray[np.float64]
    fixed: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", _vec3(self.offset, f"offset of marker {self.name}"))


@dataclass(frozen=True)
class CoordinateCoupler:
    """A dependent coordinate written as a function of an independent one.

    The dependent coordinate is substituted into the kinematics: it is not a free variable of IK.
    """

    name: str
    dependent: str
    independent: tuple[str, ...]
    function: CouplingFunction

    def __post_init__(self) -> None:
        object.__setattr__(self, "independent", tuple(self.independent))
        if len(self.independent) != 1:
            raise ModelError(
                "only single-coordinate couplers are supported", element=self.name
            )


@dataclass(frozen=True)
class PointConstraint:
    """Point ``point_in_body1`` of ``body1`` coincides with ``point_in_body2`` of ``body2``."""

    name: str
    body1: str
    point_in_body1: NDArray[np.float64]
    body2: str
    point_in_body2: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_in_body1", _vec3(self.point_in_body1, "point"))
        object.__setattr__(self, "point_in_body2", _vec3(self.point_in_body2, "point"))
