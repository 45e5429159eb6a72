"""Writing a subject model: the generic OpenSim 4 model file, scaled and with its markers placed.

The generic ``.osim`` is edited, not regenerated, so that everything casmocap does not interpret
(muscles, wrap objects, controllers, display properties) comes through unchanged. What is scaled is
what :func:`casmocap.calibration.scale_model` scales, written the way OpenSim 4.6's ``Model::scale``
writes it:

- every ``PhysicalOffsetFrame``'s translation by the factors of the body its parent frame is fixed
  to (joint frames, and any other offset frame);
- a ``CustomJoint``'s translation axes that are not a degree of freedom (not ``LinearFunction 1 0``)
  by ``|axis| . factors`` of the joint's parent body: a ``MultiplierFunction`` wraps the function,
  or its scale is multiplied where it already is one;
- bodies' ``mass``, ``mass_center``, ``inertia`` (with the mass only) and their attached geometry's
  ``scale_factors``;
- ``PointConstraint`` locations;
- the markers: locations replaced by the placed ones (in their parent frame), markers the generic
  file lacks (from a setup's marker set) added.

Muscles and other forces are passed through unscaled (OpenSim also rescales path points and fibre
and tendon lengths): scale the model in OpenSim for musculoskeletal work; the kinematics casmocap
writes are those the report gives.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import ModelError
from casmocap.io.atomic import write_text_atomic
from casmocap.model.elements import GROUND
from casmocap.model.model import Model
from casmocap.model.osim_frames import FrameResolver
from casmocap.model.osim_xml import child_text, floats, read_xml


def _fmt(values: ArrayLike) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=float).reshape(-1))


def _set_floats(element: ET.Element, tag: str, values: ArrayLike) -> None:
    child = element.find(tag)
    if child is None:
        child = ET.SubElement(element, tag)
    child.text = _fmt(values)


def write_subject_osim(
    generic: str | Path, output: str | Path, model: Model, factors: Mapping[str, ArrayLike], *, name: str | None = None,
) -> None:
    """Write ``output``: the generic model file ``generic`` scaled by ``factors`` (body -> X, Y, Z)
    with the masses and markers of ``model`` (the scaled and placed model casmocap computed from
    it), atomically.

    Raises:
        FileFormatError, ModelError: the generic file is not an OpenSim 4 model casmocap reads.
    """
    doc = read_xml(generic)
    model_el = doc.root.find("Model") if doc.root.tag != "Model" else doc.root
    if model_el is None:
        raise ModelError(f"{doc.path}: no <Model> element", source=doc.path)
    resolver = FrameResolver(doc, model_el)
    ones = np.ones(3)

    def _floats(element: ET.Element, tag: str, default: tuple[float, ...]) -> NDArray[np.float64]:
        return floats(doc, element, tag, default=default)

    def s(body: str) -> NDArray[np.float64]:
        return ones if body == GROUND else np.asarray(factors.get(body, ones), dtype=float)

    if name:
        model_el.set("name", name)
    for frame in model_el.iter("PhysicalOffsetFrame"):
        located = resolver.socket_frame(frame, "socket_parent") if frame.find("socket_parent") is not None else None
        body = located.body if located is not None else GROUND
        _set_floats(frame, "translation", _floats(frame, "translation", (0.0, 0.0, 0.0)) * s(body))
    for joint in model_el.iter("CustomJoint"):
        parent = resolver.socket_frame(joint, "socket_parent_frame").body
        transform = joint.find("SpatialTransform")
        for axis_el in transform.findall("TransformAxis") if transform is not None else []:
            if not (axis_el.get("name") or "").startswith("translation"):
                continue
            function = next((c for c in axis_el if isinstance(c.tag, str) and c.get("name") == "function"), None)
            if function is None:
                continue
            if function.tag == "LinearFunction" and _floats(function, "coefficients", (1.0, 0.0)).tolist() == [1.0, 0.0]:
                continue  # a degree of freedom
            factor = float(np.abs(_floats(axis_el, "axis", (1.0, 0.0, 0.0))) @ s(parent))
            if function.tag == "MultiplierFunction":
                _set_floats(function, "scale", _floats(function, "scale", (1.0,)) * factor)
                continue
            index = list(axis_el).index(function)
            axis_el.remove(function)
            wrapper = ET.Element("MultiplierFunction", name="function")
            function.attrib.pop("name", None)
            inner = ET.SubElement(wrapper, "function")
            inner.append(function)
            ET.SubElement(wrapper, "scale").text = repr(factor)
            axis_el.insert(index, wrapper)
    bodies = {b.name: b for b in model.bodies}
    body_set = model_el.find("BodySet")
    for body_el in body_set.iter("Body") if body_set is not None else []:
        bname = body_el.get("name") or ""
        if bname not in bodies:
            continue
        old_mass = float(child_text(body_el, "mass") or 0.0)
        new = bodies[bname]
        _set_floats(body_el, "mass", [new.mass])
        _set_floats(body_el, "mass_center", _floats(body_el, "mass_center", (0.0, 0.0, 0.0)) * s(bname))
        if body_el.find("inertia") is not None and old_mass > 0:
            _set_floats(body_el, "inertia", _floats(body_el, "inertia", (0.0,) * 6) * (new.mass / old_mass))
        geometry = body_el.find("attached_geometry")
        for g in list(geometry) if geometry is not None else []:
            if isinstance(g.tag, str) and g.find("scale_factors") is not None:
                _set_floats(g, "scale_factors", _floats(g, "scale_factors", (1.0, 1.0, 1.0)) * s(bname))
    for constraint in model_el.iter("PointConstraint"):
        for which in ("1", "2"):
            body = resolver.socket_frame(constraint, f"socket_body_{which}").body
            tag = f"location_body_{which}"
            if constraint.find(tag) is not None:
                _set_floats(constraint, tag, _floats(constraint, tag, (0.0, 0.0, 0.0)) * s(body))
    _write_markers(model_el, resolver, model)
    ET.indent(doc.root, space="\t")
    text = '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(doc.root, encoding="unicode") + "\n"
    write_text_atomic(output, text)


def _write_markers(model_el: ET.Element, resolver: FrameResolver, model: Model) -> None:
    marker_set = model_el.find("MarkerSet")
    if marker_set is None:
        marker_set = ET.SubElement(model_el, "MarkerSet", name="markerset")
    objects = marker_set.find("objects")
    if objects is None:
        objects = ET.SubElement(marker_set, "objects")
    existing = {m.get("name"): m for m in objects.iter("Marker")}
    for marker in model.markers:
        element = existing.get(marker.name)
        if element is None:
            element = ET.SubElement(objects, "Marker", name=marker.name)
            ET.SubElement(element, "socket_parent_frame").text = (
                "/ground" if marker.body == GROUND else f"/bodyset/{marker.body}")
            ET.SubElement(element, "location")
            ET.SubElement(element, "fixed").text = "true" if marker.fixed else "false"
        located = resolver.socket_frame(element, "socket_parent_frame") if element.find("socket_parent_frame") is not None else None
        if located is not None and located.body != marker.body:
            raise ModelError(f"marker '{marker.name}' is on '{located.body}' in the file and on '{marker.body}' in the model",
                             element=marker.name)
        location = marker.offset
        if located is not None:  # in the marker's parent frame (an offset frame of its body, maybe)
            t = located.transform_frame_to_body
            location = t.rotation.T @ (marker.offset - t.translation)
        _set_floats(element, "location", location)
