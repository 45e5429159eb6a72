"""OpenSim inverse-kinematics setups (``InverseKinematicsTool`` XML) as casmocap objects.

An IK setup names a model, a marker file (TRC), an optional coordinate file, a time range, the
solver's accuracy and constraint weight, and an *IKTaskSet*: one ``IKMarkerTask`` per tracked
marker (weight, apply flag) and ``IKCoordinateTask`` entries that pull a coordinate towards its
default value, a manual value or the value read from the coordinate file.

:func:`read_ik_setup` reads documents written by OpenSim 2.x to 4.x (including the historical
``InverseKinemtaticsTool`` spelling and task sets kept in another file, ``<IKTaskSet file=...>``).
Paths are resolved against the setup file's folder, as OpenSim does when it runs the tool. Defaults
are OpenSim's (``InverseKinematicsTool.cpp``, ``IKTask.cpp``, ``IKCoordinateTask.cpp``): accuracy
1e-5, constraint weight infinite (constraints enforced exactly), unlimited time range, tasks applied
with weight 0, coordinate tasks holding the default value. A manual coordinate value is in the
model's units (rad or m): OpenSim uses it without conversion.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from casmocap.model.osim_xml import (
    XmlDocument,
    boolean,
    child_or_self,
    child_text,
    components,
    floats,
    number,
    read_xml,
)

#: Root element tags of an IK setup (OpenSim 2.x wrote the misspelled one).
TOOL_TAGS = ("InverseKinematicsTool", "InverseKinemtaticsTool")
#: OpenSim 2.x's IK setup tag; OpenSim 4 converts it (InverseKinematicsTool.cpp, for document
#: versions <= 20201): the tool renamed, optimizer_algorithm dropped, the first IKTrial's
#: children moved into the tool, constraint_weight 100 and accuracy 1e-5 appended
LEGACY_TOOL_TAG = "IKTool"
_UNASSIGNED = frozenset({"", "unassigned"})


class CoordinateValueType(Enum):
    """Where an IKCoordinateTask takes its target value from."""

    DEFAULT_VALUE = "default_value"
    MANUAL_VALUE = "manual_value"
    FROM_FILE = "from_file"


@dataclass(frozen=True)
class IKMarkerTask:
    """Track one marker.

    Attributes:
        name: marker name (in the model and the marker file).
        weight: weight of its squared distance [1/m^2 relative].
        apply: whether IK uses it.
    """

    name: str
    weight: float = 0.0
    apply: bool = True


@dataclass(frozen=True)
class IKCoordinateTask:
    """Pull one coordinate towards a target value.

    Attributes:
        name: coordinate name.
        weight: weight of its squared error.
        apply: whether IK uses it.
        value_type: the source of the target.
        value: the target for ``MANUAL_VALUE`` [rad] or [m].
    """

    name: str
    weight: float = 0.0
    apply: bool = True
    value_type: CoordinateValueType = CoordinateValueType.DEFAULT_VALUE
    value: float = 0.0


@dataclass(frozen=True)
class IKSetup:
    """An OpenSim InverseKinematicsTool setup with absolute paths.

    Attributes:
        name: the tool's name (OpenSim prefixes its output files with it).
        source: the setup file.
        model_file: the model (.osim), or None when the setup names none.
        marker_file: the marker trajectories (.trc), or None.
        coordinate_file: coordinate values for FROM_FILE tasks (.mot/.sto), or None.
        output_motion_file: where OpenSim writes the IK result, or None.
        results_directory: where OpenSim writes marker errors and locations.
        time_range: (start, end) [s]; infinite bounds mean the whole marker file.
        accuracy: the solver's accuracy.
        constraint_weight: weight of constraint violations; ``inf`` enforces them exactly.
        marker_tasks: marker tasks in file order (applied or not).
        coordinate_tasks: coordinate tasks in file order (applied or not).
        report_errors: OpenSim writes per-frame marker errors.
        report_marker_locations: OpenSim writes model marker locations.
    """

    name: str
    source: Path
    model_file: Path | None
    marker_file: Path | None
    coordinate_file: Path | None
    output_motion_file: Path | None
    results_directory: Path
    time_range: tuple[float, float]
    accuracy: float
    constraint_weight: float
    marker_tasks: tuple[IKMarkerTask, ...]
    coordinate_tasks: tuple[IKCoordinateTask, ...]
    report_errors: bool = True
    report_marker_locations: bool = False

    @property
    def marker_weights(self) -> dict[str, float]:
        """Weights of the applied marker tasks, by marker name, in file order."""
        return {t.name: t.weight for t in self.marker_tasks if t.apply}

    @property
    def applied_coordinate_tasks(self) -> tuple[IKCoordinateTask, ...]:
        """The coordinate tasks IK uses."""
        return tuple(t for t in self.coordinate_tasks if t.apply)

    @property
    def constraints_enforced(self) -> bool:
        """True when the constraint weight is infinite (constraints are hard)."""
        return math.isinf(self.constraint_weight)


def read_ik_setup(path: str | Path) -> IKSetup:
    """Read an OpenSim IK setup file.

    Args:
        path: the setup XML.

    Returns:
        The setup, with paths made absolute against the setup file's folder.

    Raises:
        FileNotFoundError: no such setup file, or a task-set file it names is absent.
        FileFormatError: not an InverseKinematicsTool setup, malformed XML or numbers, an unknown
            task type or value type, a time range that is not two increasing numbers, a task listed
            twice (file and line named).
    """
    doc = read_xml(path)
    tool = _tool_element(doc)
    folder = doc.path.resolve().parent
    time_range = floats(
        doc, tool, "time_range", count=2, default=(-math.inf, math.inf), finite=False
    )
    if not time_range[0] <= time_range[1]:
        raise doc.format_error(
            child_or_self(tool, "time_range"),
            f"time_range {time_range[0]} {time_range[1]}: the start must not follow the end",
        )
    marker_tasks, coordinate_tasks = _tasks(doc, tool, folder)
    accuracy = number(doc, tool, "accuracy", default=1e-5)
    constraint_weight = number(doc, tool, "constraint_weight", default=math.inf, finite=False)
    for tag, value in (("accuracy", accuracy), ("constraint_weight", constraint_weight)):
        if not value > 0:
            raise doc.format_error(child_or_self(tool, tag), f"<{tag}> must be > 0, got {value}")
    return IKSetup(
        name=tool.get("name") or doc.path.stem,
        source=doc.path.resolve(),
        model_file=_path(tool, "model_file", folder),
        marker_file=_path(tool, "marker_file", folder),
        coordinate_file=_path(tool, "coordinate_file", folder),
        output_motion_file=_path(tool, "output_motion_file", folder),
        results_directory=_path(tool, "results_directory", folder) or folder,
        time_range=(float(time_range[0]), float(time_range[1])),
        accuracy=accuracy,
        constraint_weight=constraint_weight,
        marker_tasks=marker_tasks,
        coordinate_tasks=coordinate_tasks,
        report_errors=boolean(doc, tool, "report_errors", default=True),
        report_marker_locations=boolean(doc, tool, "report_marker_locations", default=False),
    )


def _converted_legacy(tool: ET.Element) -> ET.Element:
    """An OpenSim 2.x ``<IKTool>`` as OpenSim 4 reads it (see :data:`LEGACY_TOOL_TAG`)."""
    out = ET.Element("InverseKinematicsTool", dict(tool.attrib))
    trial = None
    for child in tool:
        if child.tag == "IKTrialSet":
            trial = next(iter(child.iter("IKTrial")), None)
        elif child.tag != "optimizer_algorithm":
            out.append(child)
    if trial is not None:
        for child in trial:
            existing = out.find(child.tag)
            if existing is not None:
                out.remove(existing)
            out.append(child)
    for tag, value in (("constraint_weight", "100"), ("accuracy", "1e-05")):
        if out.find(tag) is None:
            extra = ET.SubElement(out, tag)
            extra.text = value
    return out


def _tool_element(doc: XmlDocument) -> ET.Element:
    root = doc.root
    if root.tag in TOOL_TAGS:
        return root
    if root.tag == LEGACY_TOOL_TAG:
        return _converted_legacy(root)
    for child in root:
        if child.tag in TOOL_TAGS:
            return child
        if child.tag == LEGACY_TOOL_TAG:
            return _converted_legacy(child)
    found = (
        [c.tag for c in root if isinstance(c.tag, str)]
        if root.tag == "OpenSimDocument"
        else [root.tag]
    )
    raise doc.format_error(
        root,
        f"not an OpenSim IK setup: expected an <InverseKinematicsTool>, found "
        f"{', '.join(f'<{t}>' for t in found) or 'nothing'}",
    )


def _path(tool: ET.Element, tag: str, folder: Path) -> Path | None:
    text = child_text(tool, tag)
    if text is None or text.lower() in _UNASSIGNED:
        return None
    path = Path(text).expanduser()
    return (path if path.is_absolute() else folder / path).resolve()


def _task_set(
    doc: XmlDocument, tool: ET.Element, folder: Path
) -> tuple[XmlDocument, ET.Element] | None:
    """The IKTaskSet element, possibly read from the file its ``file`` attribute names."""
    element = tool.find("IKTaskSet")
    if element is None:
        return None
    referenced = element.get("file")
    if not referenced:
        return doc, element
    other = read_xml(folder / referenced)
    root = other.root
    task_set = root if root.tag == "IKTaskSet" else root.find("IKTaskSet")
    if task_set is None:
        raise other.format_error(root, "expected an <IKTaskSet> (referenced by the IK setup)")
    return other, task_set


def _tasks(
    doc: XmlDocument, tool: ET.Element, folder: Path
) -> tuple[tuple[IKMarkerTask, ...], tuple[IKCoordinateTask, ...]]:
    found = _task_set(doc, tool, folder)
    if found is None:
        return (), ()
    task_doc, task_set = found
    markers: list[IKMarkerTask] = []
    coordinates: list[IKCoordinateTask] = []
    seen: set[tuple[str, str]] = set()
    for element in components(task_set):
        name = element.get("name") or ""
        if (element.tag, name) in seen:
            raise task_doc.format_error(element, f"task '{name}' is listed twice; keep one")
        seen.add((element.tag, name))
        apply = boolean(task_doc, element, "apply", default=True)
        weight = number(task_doc, element, "weight", default=0.0)
        if not weight >= 0:
            raise task_doc.format_error(element, f"task weight must be >= 0, got {weight}")
        if element.tag == "IKMarkerTask":
            markers.append(IKMarkerTask(name, weight, apply))
        elif element.tag == "IKCoordinateTask":
            value_type = _value_type(task_doc, element)
            value = number(task_doc, element, "value", default=0.0)
            coordinates.append(IKCoordinateTask(name, weight, apply, value_type, value))
        else:
            raise task_doc.format_error(
                element,
                f"unknown IK task type '{element.tag}': use IKMarkerTask or IKCoordinateTask",
            )
    return tuple(markers), tuple(coordinates)


def _value_type(doc: XmlDocument, element: ET.Element) -> CoordinateValueType:
    text = child_text(element, "value_type")
    if text:
        try:
            return CoordinateValueType(text.lower())
        except ValueError:
            choices = ", ".join(v.value for v in CoordinateValueType)
            raise doc.format_error(
                element, f"value_type '{text}' is not one of {choices}"
            ) from None
    # OpenSim 2.x: <from_file>true</from_file>, else the task's <value> when it has one
    if boolean(doc, element, "from_file", default=False):
        return CoordinateValueType.FROM_FILE
    if element.find("value") is not None:
        return CoordinateValueType.MANUAL_VALUE
    return CoordinateValueType.DEFAULT_VALUE
