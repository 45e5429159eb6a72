"""OpenSim subject-scaling setups (``ScaleTool`` XML), marker sets and scale sets.

A ScaleTool setup names the generic model and an extra marker set (``GenericModelMaker``), how to
scale it (``ModelScaler``: the order of ``measurements`` and ``manualScale``, a MeasurementSet of
marker pairs and the bodies and axes each measurement scales, a ScaleSet of manual factors, the
marker file and time range the measurements average over, whether to preserve the mass
distribution, output files) and how to place the markers afterwards (``MarkerPlacer``: an
IKTaskSet, the static trial and its time range, an optional coordinate file, the largest marker
movement allowed, output files), with the subject's mass and height.

:func:`read_scale_setup` reads documents written by OpenSim 2.x to 4.x. Paths are resolved
against the setup file's folder, as OpenSim does when it runs the tool. Defaults are OpenSim's
(``ScaleTool.cpp``, ``ModelScaler.cpp``, ``MarkerPlacer.cpp``): mass -1 (keep the model's),
scaler and placer applied, time ranges -1 -1 (then OpenSim uses the file's first frame: the last
frame at or before the start time, see :func:`casmocap.calibration.frame_range`), mass
distribution preserved, max_marker_movement -1 (unlimited).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.io.atomic import write_text_atomic
from casmocap.io.opensim_setup import IKCoordinateTask, IKMarkerTask, _path, _tasks
from casmocap.model.elements import Marker
from casmocap.model.model import Model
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

SCALING_STEPS = ("measurements", "manualScale")


@dataclass(frozen=True)
class MarkerPair:
    """Two markers whose distance measures a segment."""

    first: str
    second: str


@dataclass(frozen=True)
class Measurement:
    """One measurement: the average ratio of experimental to model distance over its marker pairs
    scales the listed bodies along the listed axes.

    Attributes:
        name: the measurement's name.
        apply: whether the scaler uses it.
        pairs: marker pairs, in file order.
        bodies: body name -> axes it scales (a subset of (0, 1, 2) for X, Y, Z).
    """

    name: str
    apply: bool
    pairs: tuple[MarkerPair, ...]
    bodies: tuple[tuple[str, tuple[int, ...]], ...]


@dataclass(frozen=True)
class ManualScale:
    """Scale factors (X, Y, Z) of one body given by hand."""

    body: str
    factors: tuple[float, float, float]
    apply: bool = True


@dataclass(frozen=True)
class ModelScalerSetup:
    """The ``ModelScaler`` part of a ScaleTool setup (paths absolute)."""

    apply: bool
    scaling_order: tuple[str, ...]
    measurements: tuple[Measurement, ...]
    manual: tuple[ManualScale, ...]
    marker_file: Path | None
    time_range: tuple[float, float]
    preserve_mass_distribution: bool
    output_model_file: Path | None
    output_scale_file: Path | None


@dataclass(frozen=True)
class MarkerPlacerSetup:
    """The ``MarkerPlacer`` part of a ScaleTool setup (paths absolute)."""

    apply: bool
    marker_tasks: tuple[IKMarkerTask, ...]
    coordinate_tasks: tuple[IKCoordinateTask, ...]
    marker_file: Path | None
    coordinate_file: Path | None
    time_range: tuple[float, float]
    output_model_file: Path | None
    output_motion_file: Path | None
    output_marker_file: Path | None
    max_marker_movement: float


@dataclass(frozen=True)
class ScaleSetup:
    """An OpenSim ScaleTool setup.

    Attributes:
        name: the tool's name (the subject model's name).
        source: the setup file.
        mass: the subject's mass [kg]; -1: keep the model's.
        height: the subject's height [mm] (OpenSim does not use it).
        model_file: the generic model, or None.
        marker_set_file: markers added to (or replacing those of) the generic model, or None.
        scaler: the model scaler.
        placer: the marker placer.
    """

    name: str
    source: Path
    mass: float
    height: float
    model_file: Path | None
    marker_set_file: Path | None
    scaler: ModelScalerSetup
    placer: MarkerPlacerSetup


def read_scale_setup(path: str | Path) -> ScaleSetup:
    """Read an OpenSim ScaleTool setup file.

    Raises:
        FileNotFoundError: no such setup file (or task-set file it names).
        FileFormatError: not a ScaleTool setup, malformed XML or numbers, an unknown scaling step,
            a marker pair that is not two names, axes other than X, Y, Z, a time range whose start
            follows its end, a subject mass that is neither -1 (keep the model's) nor positive
            (file and line named).
    """
    doc = read_xml(path)
    tool = _tool(doc)
    folder = doc.path.resolve().parent
    maker = tool.find("GenericModelMaker")
    scaler_el = tool.find("ModelScaler")
    placer_el = tool.find("MarkerPlacer")
    mass = number(doc, tool, "mass", default=-1.0)
    if mass != -1.0 and not mass > 0:
        raise doc.format_error(
            child_or_self(tool, "mass"), f"subject mass {mass:g} kg: give the subject's mass in kg, or -1 to keep the model's"
        )
    return ScaleSetup(
        name=tool.get("name") or doc.path.stem,
        source=doc.path.resolve(),
        mass=mass,
        height=number(doc, tool, "height", default=-1.0),
        model_file=None if maker is None else _path(maker, "model_file", folder),
        marker_set_file=None if maker is None else _path(maker, "marker_set_file", folder),
        scaler=_scaler(doc, scaler_el, folder),
        placer=_placer(doc, placer_el, folder),
    )


def _tool(doc: XmlDocument) -> ET.Element:
    root = doc.root
    if root.tag == "ScaleTool":
        return root
    for child in root:
        if child.tag == "ScaleTool":
            return child
    found = [c.tag for c in root if isinstance(c.tag, str)] if root.tag == "OpenSimDocument" else [root.tag]
    raise doc.format_error(
        root, f"not an OpenSim scale setup: expected a <ScaleTool>, found {', '.join(f'<{t}>' for t in found) or 'nothing'}"
    )


def _time_range(doc: XmlDocument, element: ET.Element) -> tuple[float, float]:
    values = floats(doc, element, "time_range", count=2, default=(-1.0, -1.0), finite=False)
    if not values[0] <= values[1]:
        raise doc.format_error(
            child_or_self(element, "time_range"), f"time_range {values[0]} {values[1]}: the start must not follow the end"
        )
    return float(values[0]), float(values[1])


def _axes(doc: XmlDocument, element: ET.Element) -> tuple[int, ...]:
    out = []
    for word in names(element, "axes"):
        axis = "XYZ".find(word.upper())
        if len(word) != 1 or axis < 0:
            raise doc.format_error(child_or_self(element, "axes"), f"axes must be X, Y or Z, got '{word}'")
        out.append(axis)
    return tuple(sorted(set(out)))


def _measurement(doc: XmlDocument, element: ET.Element) -> Measurement:
    pairs = []
    pair_set = element.find("MarkerPairSet")
    for pair in components(pair_set) if pair_set is not None else []:
        markers = names(pair, "markers")
        if len(markers) != 2:
            raise doc.format_error(
                child_or_self(pair, "markers"),
                f"measurement '{element.get('name')}': a marker pair names two markers, got {len(markers)}",
            )
        pairs.append(MarkerPair(*markers))
    bodies = []
    body_set = element.find("BodyScaleSet")
    for body in components(body_set) if body_set is not None else []:
        bodies.append((body.get("name") or "", _axes(doc, body)))
    return Measurement(element.get("name") or "", boolean(doc, element, "apply", default=True), tuple(pairs), tuple(bodies))


def _scaler(doc: XmlDocument, element: ET.Element | None, folder: Path) -> ModelScalerSetup:
    if element is None:
        return ModelScalerSetup(False, (), (), (), None, (-1.0, -1.0), True, None, None)
    order = names(element, "scaling_order")
    for step in order:
        if step not in SCALING_STEPS:
            raise doc.format_error(
                child_or_self(element, "scaling_order"),
                f"unknown scaling step '{step}': use 'measurements' and/or 'manualScale'",
            )
    measurement_set = element.find("MeasurementSet")
    measurements = tuple(
        _measurement(doc, m) for m in (components(measurement_set) if measurement_set is not None else [])
    )
    manual = []
    scale_set = element.find("ScaleSet")
    for scale in components(scale_set) if scale_set is not None else []:
        factors = floats(doc, scale, "scales", count=3)
        body = child_text(scale, "segment") or ""
        if not body:
            raise doc.format_error(scale, "a manual <Scale> names its <segment>")
        manual.append(ManualScale(body, (float(factors[0]), float(factors[1]), float(factors[2])),
                                  boolean(doc, scale, "apply", default=True)))
    return ModelScalerSetup(
        apply=boolean(doc, element, "apply", default=True),
        scaling_order=order,
        measurements=measurements,
        manual=tuple(manual),
        marker_file=_path(element, "marker_file", folder),
        time_range=_time_range(doc, element),
        preserve_mass_distribution=boolean(doc, element, "preserve_mass_distribution", default=True),
        output_model_file=_path(element, "output_model_file", folder),
        output_scale_file=_path(element, "output_scale_file", folder),
    )


def _placer(doc: XmlDocument, element: ET.Element | None, folder: Path) -> MarkerPlacerSetup:
    if element is None:
        return MarkerPlacerSetup(False, (), (), None, None, (-1.0, -1.0), None, None, None, -1.0)
    marker_tasks, coordinate_tasks = _tasks(doc, element, folder)
    return MarkerPlacerSetup(
        apply=boolean(doc, element, "apply", default=True),
        marker_tasks=marker_tasks,
        coordinate_tasks=coordinate_tasks,
        marker_file=_path(element, "marker_file", folder),
        coordinate_file=_path(element, "coordinate_file", folder),
        time_range=_time_range(doc, element),
        output_model_file=_path(element, "output_model_file", folder),
        output_motion_file=_path(element, "output_motion_file", folder),
        output_marker_file=_path(element, "output_marker_file", folder),
        max_marker_movement=number(doc, element, "max_marker_movement", default=-1.0),
    )


def read_marker_set(path: str | Path, model: Model) -> tuple[Marker, ...]:
    """The markers of an OpenSim MarkerSet file (``<Marker>`` with ``<body>`` as OpenSim 3.x
    wrote, or ``<socket_parent_frame>`` naming a body as 4.x does), each at its location in its
    body's frame.

    Raises:
        FileFormatError: not a MarkerSet, a marker without a body or location (file and line).
        ModelError: a marker on a body ``model`` lacks (its name and the file).
    """
    doc = read_xml(path)
    root = doc.root
    marker_set = root if root.tag == "MarkerSet" else root.find("MarkerSet")
    if marker_set is None:
        raise doc.format_error(root, "expected a <MarkerSet>")
    bodies = {b.name for b in model.bodies}
    out = []
    for element in components(marker_set):
        if element.tag != "Marker":
            raise doc.format_error(element, "only <Marker> elements are read in a MarkerSet")
        name = element.get("name") or ""
        body = child_text(element, "body")
        if body is None:
            frame = child_text(element, "socket_parent_frame")
            body = frame.rstrip("/").split("/")[-1] if frame else None
        if not body:
            raise doc.format_error(element, f"marker '{name}' names no body (<body> or <socket_parent_frame>)")
        if body not in bodies:
            raise doc.model_error(element, f"marker '{name}' is on body '{body}', which model '{model.name}' lacks", name=body)
        location = floats(doc, element, "location", count=3)
        out.append(Marker(name, body, np.asarray(location, dtype=float), fixed=boolean(doc, element, "fixed", default=False)))
    return tuple(out)


def read_scale_set(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """The factors (X, Y, Z) by body of an OpenSim ScaleSet file (e.g. a scale tool's
    ``output_scale_file``).

    Raises:
        FileFormatError: not a ScaleSet, a scale without a segment or three factors.
    """
    doc = read_xml(path)
    root = doc.root
    scale_set = root if root.tag == "ScaleSet" else root.find("ScaleSet")
    if scale_set is None:
        raise doc.format_error(root, "expected a <ScaleSet>")
    out: dict[str, NDArray[np.float64]] = {}
    for scale in components(scale_set):
        body = child_text(scale, "segment")
        if not body:
            raise doc.format_error(scale, "a <Scale> names its <segment>")
        out[body] = np.asarray(floats(doc, scale, "scales", count=3), dtype=float)
    return out


def write_scale_set(path: str | Path, bodies: dict[str, NDArray[np.float64]]) -> None:
    """Write per-body factors (X, Y, Z) as an OpenSim ScaleSet file (what the ScaleTool writes as
    its ``output_scale_file``), atomically."""
    document = ET.Element("OpenSimDocument", Version="40000")
    scale_set = ET.SubElement(document, "ScaleSet", name="ScaleSet")
    objects = ET.SubElement(scale_set, "objects")
    for body, factors in bodies.items():
        scale = ET.SubElement(objects, "Scale")
        ET.SubElement(scale, "scales").text = " ".join(f"{float(f):.12g}" for f in factors)
        ET.SubElement(scale, "segment").text = body
        ET.SubElement(scale, "apply").text = "true"
    ET.SubElement(scale_set, "groups")
    ET.indent(document, space="\t")
    write_text_atomic(path, '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(document, encoding="unicode") + "\n")


__all__ = [
    "ManualScale",
    "MarkerPair",
    "MarkerPlacerSetup",
    "Measurement",
    "ModelScalerSetup",
    "ScaleSetup",
    "read_marker_set",
    "read_scale_set",
    "read_scale_setup",
    "write_scale_set",
]
