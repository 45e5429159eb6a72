"""Import of OpenSim models (.osim) with OpenSim's exact kinematics.

An OpenSim model is a tree of bodies connected by joints, plus coordinates, markers and
constraints. Two document layouts exist:

- **Version 4** (``<OpenSimDocument Version="40000">`` and later): a ``<JointSet>`` whose joints
  name their parent and child frames through sockets (``<socket_parent_frame>``); frames are bodies,
  ``/ground`` or ``PhysicalOffsetFrame`` components (a translation and body-fixed x-y-z angles in a
  parent frame) found by their component path (``/bodyset/femur_r``, ``femur_r_offset`` relative to
  the joint, ``..`` for the owner; :mod:`casmocap.model.osim_frames`). Markers and constraints also
  refer to frames by path.
- **Version 3** (``Version="30000"`` and the 2.x documents before it): each body nests its joint
  (``<Body><Joint><CustomJoint>``) with ``<parent_body>``, ``<location_in_parent>``,
  ``<orientation_in_parent>`` (F in the parent) and ``<location>``, ``<orientation>`` (M in the
  child); markers name their ``<body>``.

Only kinematic content is read: bodies (mass, centre of mass, inertia), joints
(:mod:`casmocap.model.osim_joints`), coordinates, markers, CoordinateCouplerConstraints (the dependent
coordinate is substituted, chains of couplers composed) and PointConstraints (kept for IK level 0).
Forces, muscles, controllers, contact and display geometry are skipped. A kinematic element casmocap
cannot represent (an unknown joint type, an enforced constraint of another type, a function type it
does not evaluate) raises :class:`~casmocap.errors.UnsupportedElementError` naming the element, its
line and the file. Numbers are used as written (a scaled model is read as scaled); OpenSim models are
Y-up and in metres.

Measured against OpenSim 4.6 (posing each model at random coordinates and comparing marker positions
in ground): version-4 documents agree to 1e-15 m. For version-3 documents OpenSim 4.6 keeps only six
significant digits of the joint offsets when it upgrades them (``-0.072437806`` becomes
``-0.0724378``), so its markers differ from the file's numbers, which are used here, by up to 2e-7 m.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import ModelError
from casmocap.function_cache import load_or_read
from casmocap.model.elements import (
    GROUND,
    Body,
    Coordinate,
    CoordinateCoupler,
    Joint,
    Marker,
    PointConstraint,
)
from casmocap.model.functions import CouplingFunction, Scaled
from casmocap.model.model import Model
from casmocap.model.osim_frames import FrameResolver, Located
from casmocap.model.osim_functions import Composed, find_function, function_from_xml
from casmocap.model.osim_joints import joint_from_xml
from casmocap.model.osim_xml import (
    XmlDocument,
    boolean,
    child_or_self,
    child_text,
    components,
    floats,
    names,
    number,
    read_xml,
)
from casmocap.spatial import Transform

#: Oldest document version read: earlier ones describe joints without a SpatialTransform.
OLDEST_VERSION = 20000
#: First version with the JointSet / socket layout.
SOCKETS_VERSION = 40000

_NON_KINEMATIC_SETS = frozenset(
    {"ForceSet", "ControllerSet", "ContactGeometrySet", "ProbeSet", "WrapObjectSet", "AnalysisSet"}
)
_KINEMATIC_SETS = frozenset({"Ground", "BodySet", "JointSet", "ConstraintSet", "MarkerSet"})


def load_osim(path: str | Path) -> Model:
    """Read an OpenSim model file (kept in casmocap's cache, keyed by the file's bytes and path:
    see :func:`casmocap.function_cache.load_or_read`).

    Args:
        path: ``.osim`` file (document version 4.x, or 3.x/2.x with joints nested in bodies).

    Returns:
        The model, ``source`` set to ``path``, ``up_axis`` ``"y"``.

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: not XML, or a malformed number/property (file and line named).
        UnsupportedElementError: a kinematic element casmocap cannot represent exactly.
        ModelError: an inconsistent model (unknown parent, bad range, cycle, ...).
    """
    try:
        data = Path(path).read_bytes()
    except OSError:
        return _read_osim(path)  # the reader names the file and what is wrong with it
    key = hashlib.sha256(data).hexdigest() + "|" + str(path)
    return load_or_read("osim_model", key, lambda: _read_osim(path))


def _read_osim(path: str | Path) -> Model:
    doc = read_xml(path)
    model_el = doc.root if doc.root.tag == "Model" else doc.root.find("Model")
    if model_el is None:
        raise doc.model_error(doc.root, "no <Model> element: this is not an OpenSim model file")
    version = _version(doc)
    _check_model_children(doc, model_el)
    if model_el.find("JointSet") is not None or version >= SOCKETS_VERSION:
        reader: _Reader = _SocketReader(doc, model_el)
    else:
        reader = _NestedReader(doc, model_el)
    reader.read()
    return Model(
        name=model_el.get("name") or doc.path.stem,
        bodies=tuple(reader.bodies),
        joints=tuple(reader.joints),
        coordinates=tuple(reader.coordinates),
        markers=tuple(reader.markers),
        couplers=_resolve_coupler_chains(doc, reader.couplers),
        point_constraints=tuple(reader.point_constraints),
        up_axis="y",
        source=str(path),
        notes=tuple(
            f"coordinate '{c.name}': rotational range ({c.range[0]:g}, {c.range[1]:g}) is wider than a turn; "
            "kept as radians, as OpenSim reads it (if it was meant in degrees, correct the model)"
            for c in reader.coordinates if c.range_looks_like_degrees),
    )


def _version(doc: XmlDocument) -> int:
    text = doc.root.get("Version") if doc.root.tag == "OpenSimDocument" else None
    if text is None:
        return SOCKETS_VERSION if doc.root.find(".//JointSet") is not None else OLDEST_VERSION
    try:
        version = int(text)
    except ValueError:
        raise doc.format_error(doc.root, f"document Version '{text}' is not a number") from None
    if version < OLDEST_VERSION:
        raise doc.model_error(
            doc.root,
            f"document version {version} predates OpenSim's SpatialTransform; open and save the "
            "model with OpenSim 4 to update it",
            unsupported=True,
        )
    return version


def _check_model_children(doc: XmlDocument, model_el: ET.Element) -> None:
    units = child_text(model_el, "length_units")
    if units and units.lower() not in ("meters", "m", "meter", "metres"):
        raise doc.model_error(
            child_or_self(model_el, "length_units"),
            f"length_units '{units}': casmocap reads OpenSim models in meters; rescale the model",
            unsupported=True,
        )
    for child in model_el:
        tag = child.tag
        if not isinstance(tag, str) or not tag[:1].isupper():
            continue  # properties: credits, gravity, units, assembly accuracy, ...
        if tag in _KINEMATIC_SETS or tag in _NON_KINEMATIC_SETS:
            continue
        if tag == "ComponentSet":
            for component in components(child):
                _reject_kinematic_component(doc, component)
            continue
        raise doc.model_error(
            child,
            f"model element '{tag}' is not read by casmocap, which cannot tell whether it changes "
            "the kinematics; remove it from a copy of the model if it does not",
            unsupported=True,
        )
    listed = model_el.find("components")
    if listed is not None:
        for component in components(listed):
            _reject_kinematic_component(doc, component)


def _reject_kinematic_component(doc: XmlDocument, element: ET.Element) -> None:
    if element.tag.endswith(("Joint", "Constraint")):
        raise doc.model_error(
            element,
            f"a {element.tag} outside the JointSet/ConstraintSet is not supported; move it there",
            name=element.get("name"),
            unsupported=True,
        )


@dataclass
class _Reader(ABC):
    """Collects the model's elements from one document layout."""

    doc: XmlDocument
    model_el: ET.Element
    bodies: list[Body] = field(default_factory=list)
    joints: list[Joint] = field(default_factory=list)
    coordinates: list[Coordinate] = field(default_factory=list)
    markers: list[Marker] = field(default_factory=list)
    couplers: list[CoordinateCoupler] = field(default_factory=list)
    point_constraints: list[PointConstraint] = field(default_factory=list)

    def read(self) -> None:
        self.read_bodies_and_joints()
        self.read_markers()
        self.read_constraints()

    # -- layout-specific ------------------------------------------------------------------------
    @abstractmethod
    def read_bodies_and_joints(self) -> None:
        """Fill ``bodies``, ``joints`` and ``coordinates``."""

    @abstractmethod
    def marker_frame(self, element: ET.Element) -> Located:
        """The frame a ``<Marker>`` is fixed to."""

    @abstractmethod
    def constraint_frame(self, element: ET.Element, which: int) -> Located:
        """Frame ``which`` (1 or 2) of a PointConstraint."""

    # -- shared ---------------------------------------------------------------------------------
    def body_from_xml(self, element: ET.Element) -> Body:
        doc = self.doc
        name = element.get("name") or ""
        if element.find("inertia") is not None:
            xx, yy, zz, xy, xz, yz = floats(doc, element, "inertia", count=6)
        else:
            xx, yy, zz, xy, xz, yz = (
                number(doc, element, f"inertia_{k}", default=0.0)
                for k in ("xx", "yy", "zz", "xy", "xz", "yz")
            )
        try:
            return Body(
                name,
                mass=number(doc, element, "mass", default=0.0),
                com=floats(doc, element, "mass_center", count=3, default=(0.0, 0.0, 0.0)),
                inertia=_inertia_matrix(xx, yy, zz, xy, xz, yz),
            )
        except (ModelError, ValueError) as exc:
            raise doc.model_error(element, str(exc), name=name) from None

    def add_joint(
        self, element: ET.Element, parent: Located, child: Located, coords: list[ET.Element]
    ) -> None:
        joint, coordinates = joint_from_xml(
            self.doc,
            element,
            parent=parent.body,
            frame_in_parent=parent.transform_frame_to_body,
            child=child.body,
            frame_in_child=child.transform_frame_to_body,
            coordinate_elements=coords,
        )
        self.joints.append(joint)
        self.coordinates.extend(coordinates)

    def read_markers(self) -> None:
        marker_set = self.model_el.find("MarkerSet")
        if marker_set is None:
            return
        for element in components(marker_set):
            if element.tag != "Marker":
                raise self.doc.model_error(
                    element, "only <Marker> elements are read in a MarkerSet", unsupported=True
                )
            frame = self.marker_frame(element)
            location = floats(self.doc, element, "location", count=3, default=(0.0, 0.0, 0.0))
            self.markers.append(
                Marker(
                    element.get("name") or "",
                    frame.body,
                    frame.transform_frame_to_body.apply(location),
                    fixed=boolean(self.doc, element, "fixed", default=False),
                )
            )

    def read_constraints(self) -> None:
        constraint_set = self.model_el.find("ConstraintSet")
        if constraint_set is None:
            return
        for element in components(constraint_set):
            if not self.is_enforced(element):
                continue  # a disabled constraint is not part of OpenSim's kinematics either
            if element.tag == "CoordinateCouplerConstraint":
                self.couplers.append(self.coupler_from_xml(element))
            elif element.tag == "PointConstraint":
                self.point_constraints.append(self.point_constraint_from_xml(element))
            else:
                raise self.doc.model_error(
                    element,
                    f"constraint type '{element.tag}' is not supported (supported: "
                    "CoordinateCouplerConstraint, PointConstraint); disable it if IK may ignore it",
                    name=element.get("name"),
                    unsupported=True,
                )

    def is_enforced(self, element: ET.Element) -> bool:
        if element.find("isEnforced") is not None:
            return boolean(self.doc, element, "isEnforced", default=True)
        return not boolean(self.doc, element, "isDisabled", default=False)

    def coupler_from_xml(self, element: ET.Element) -> CoordinateCoupler:
        doc = self.doc
        name = element.get("name") or "coupler"
        independent = names(element, "independent_coordinate_names")
        dependent = child_text(element, "dependent_coordinate_name") or ""
        if len(independent) != 1 or not dependent:
            raise doc.model_error(
                element,
                f"a coupler needs one independent and one dependent coordinate, got "
                f"{len(independent)} independent ({', '.join(independent) or 'none'}) and "
                f"dependent '{dependent}'",
                name=name,
                unsupported=len(independent) > 1,
            )
        holder = find_function(doc, element, "coupled_coordinates_function")
        if holder is None:
            raise doc.model_error(
                element, "a coupler needs a <coupled_coordinates_function>", name=name
            )
        function: CouplingFunction = function_from_xml(doc, holder)
        scale = number(doc, element, "scale_factor", default=1.0)
        if scale != 1.0:  # OpenSim: dependent = scale_factor * f(independent)
            function = Scaled(function, scale)
        return CoordinateCoupler(name, dependent, independent, function)

    def point_constraint_from_xml(self, element: ET.Element) -> PointConstraint:
        first, second = self.constraint_frame(element, 1), self.constraint_frame(element, 2)
        point1 = floats(self.doc, element, "location_body_1", count=3, default=(0.0, 0.0, 0.0))
        point2 = floats(self.doc, element, "location_body_2", count=3, default=(0.0, 0.0, 0.0))
        return PointConstraint(
            element.get("name") or "point_constraint",
            first.body,
            first.transform_frame_to_body.apply(point1),
            second.body,
            second.transform_frame_to_body.apply(point2),
        )


def _inertia_matrix(
    xx: float, yy: float, zz: float, xy: float, xz: float, yz: float
) -> NDArray[np.float64]:
    """(3, 3) inertia [kg m^2] from OpenSim's six moments and products."""
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], dtype=float)


class _SocketReader(_Reader):
    """Version 4 layout: JointSet, sockets and component paths."""

    def read(self) -> None:
        self.frames = FrameResolver(self.doc, self.model_el)
        super().read()

    def read_bodies_and_joints(self) -> None:
        doc = self.doc
        body_set = self.model_el.find("BodySet")
        for element in components(body_set) if body_set is not None else []:
            if element.tag != "Body":
                raise doc.model_error(element, "only <Body> is read in a BodySet", unsupported=True)
            if element.get("name") == GROUND:
                raise doc.model_error(
                    element, "'ground' is reserved for the Ground; rename the body"
                )
            self.bodies.append(self.body_from_xml(element))
        joint_set = self.model_el.find("JointSet")
        for element in components(joint_set) if joint_set is not None else []:
            parent = self.frames.socket_frame(element, "socket_parent_frame")
            child = self.frames.socket_frame(element, "socket_child_frame")
            listed = element.find("coordinates")
            self.add_joint(element, parent, child, components(listed) if listed is not None else [])

    def marker_frame(self, element: ET.Element) -> Located:
        return self.frames.socket_frame(element, "socket_parent_frame")

    def constraint_frame(self, element: ET.Element, which: int) -> Located:
        return self.frames.socket_frame(element, f"socket_body_{which}")


class _NestedReader(_Reader):
    """Version 3 (and 2.x) layout: each body nests the joint that moves it."""

    def read(self) -> None:
        self.ground_names: set[str] = {GROUND}
        super().read()

    def body_name(self, name: str) -> str:
        return GROUND if name in self.ground_names else name

    def read_bodies_and_joints(self) -> None:
        body_set = self.model_el.find("BodySet")
        elements = components(body_set) if body_set is not None else []
        jointed: list[tuple[ET.Element, ET.Element]] = []
        for element in elements:
            holder = element.find("Joint")
            joints = [] if holder is None else [j for j in holder if isinstance(j.tag, str)]
            if len(joints) > 1:
                raise self.doc.model_error(element, "a body holds several joints; keep one")
            if joints:
                jointed.append((element, joints[0]))
            else:
                self.ground_names.add(element.get("name") or GROUND)
        for element, _ in jointed:
            self.bodies.append(self.body_from_xml(element))
        for element, joint in jointed:
            parent = child_text(joint, "parent_body")
            if not parent:
                raise self.doc.model_error(joint, "missing <parent_body>", name=joint.get("name"))
            coordinate_set = joint.find("CoordinateSet")
            coords = components(coordinate_set) if coordinate_set is not None else []
            self.add_joint(
                joint,
                Located(
                    self.body_name(parent),
                    self.offset(joint, "location_in_parent", "orientation_in_parent"),
                ),
                Located(element.get("name") or "", self.offset(joint, "location", "orientation")),
                coords,
            )

    def offset(self, element: ET.Element, location: str, orientation: str) -> Transform:
        zero = (0.0, 0.0, 0.0)
        return Transform.from_xyz(
            floats(self.doc, element, location, count=3, default=zero),
            floats(self.doc, element, orientation, count=3, default=zero),
        )

    def marker_frame(self, element: ET.Element) -> Located:
        body = child_text(element, "body")
        if not body:
            raise self.doc.model_error(element, "missing <body>", name=element.get("name"))
        return Located(self.body_name(body), Transform.identity())

    def constraint_frame(self, element: ET.Element, which: int) -> Located:
        body = child_text(element, f"body_{which}")
        if not body:
            raise self.doc.model_error(element, f"missing <body_{which}>", name=element.get("name"))
        return Located(self.body_name(body), Transform.identity())


def _resolve_coupler_chains(
    doc: XmlDocument, couplers: list[CoordinateCoupler]
) -> tuple[CoordinateCoupler, ...]:
    """Rewrite couplers whose independent coordinate is itself coupled as functions of the root."""
    by_dependent = {c.dependent: c for c in couplers}
    resolved: list[CoordinateCoupler] = []
    for coupler in couplers:
        function, independent, seen = coupler.function, coupler.independent[0], {coupler.dependent}
        while independent in by_dependent:
            if independent in seen:
                raise ModelError(
                    f"coordinate couplers form a cycle through '{independent}'; break it",
                    element=coupler.name,
                    source=doc.path,
                )
            seen.add(independent)
            inner = by_dependent[independent]
            function, independent = Composed(function, inner.function), inner.independent[0]
        resolved.append(
            CoordinateCoupler(coupler.name, coupler.dependent, (independent,), function)
        )
    return tuple(resolved)
