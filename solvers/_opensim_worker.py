"""OpenSim side of the OpenSim peer: runs inside the OpenSim virtual environment, never in casmocap's.

OpenSim's Python wheel bundles its own CasADi, so it cannot share a process with casmocap. The peer
(:mod:`solvers.opensim_peer`) starts this script with the OpenSim venv's interpreter, in a scratch
working directory (OpenSim writes ``opensim.log`` into its working directory), as::

    python _opensim_worker.py request.json response.json

The request names a command: ``version``, ``ik`` (run OpenSim's InverseKinematicsTool) or
``evaluate`` (OpenSim's own forward kinematics at given coordinates, and the marker errors the IK
tool would report there). The response is JSON: ``{"ok": true, ...}`` or ``{"ok": false, "kind":
..., "message": ..., "names": [...]}``. The script imports only the standard library and opensim.

Definitions follow OpenSim 4.6's sources (opensim-core, OpenSim/Tools/InverseKinematicsTool.cpp
``run()`` and ``populateReferences()``, OpenSim/Simulation/MarkersReference.cpp,
OpenSim/Simulation/InverseKinematicsSolver.cpp, and Simbody's AssemblyCondition_Markers.h):

- The markers the tool uses are those with an *applied* IKMarkerTask (any weight, zero included),
  present in the marker file and in the model; with no applied marker task at all, every marker of
  the file that the model has, at weight 1.
- Per frame, ``total_squared_error`` is the *unweighted* sum over those markers of the squared
  distance between model marker and measured marker; a marker whose measurement is NaN in that frame
  contributes 0 but still counts (opensim-core issue #2058).
- ``marker_error_RMS = sqrt(total_squared_error / n_used)`` with ``n_used`` the fixed number of
  markers in use, and ``marker_error_max`` the largest single distance.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

# a coordinates row is paired with the marker row nearest in time; farther than this fraction of
# the marker sampling interval, the pairing is refused
_MAX_TIME_MISMATCH = 0.25
_SCRATCH_TOOL_NAME = "casmocap_opensim_ik"


class RequestError(Exception):
    """A request that OpenSim cannot serve as given (unknown marker, missing file, ...)."""

    def __init__(self, kind: str, message: str, names: list[str] | None = None):
        super().__init__(message)
        self.kind = kind
        self.names = names or []


def _existing_file(path: str, what: str) -> str:
    resolved = os.path.abspath(path)
    if not os.path.isfile(resolved):
        raise RequestError("file", f"{what} '{resolved}' does not exist", [resolved])
    return resolved


def _model_marker_names(model) -> list[str]:
    markers = model.getMarkerSet()
    return [markers.get(i).getName() for i in range(markers.getSize())]


def _coordinate_kinds(osim, model) -> dict[str, str]:
    kinds = {
        osim.Coordinate.Rotational: "rotational",
        osim.Coordinate.Translational: "translational",
        osim.Coordinate.Coupled: "coupled",
    }
    coords = model.getCoordinateSet()
    return {
        coords.get(i).getName(): kinds.get(coords.get(i).getMotionType(), "other")
        for i in range(coords.getSize())
    }


def _load_model(osim, model_file: str):
    started = time.perf_counter()
    model = osim.Model(model_file)
    loaded = time.perf_counter()
    state = model.initSystem()
    initialised = time.perf_counter()
    return model, state, loaded - started, initialised - loaded


def _task(osim, tasks, name: str, kind):
    """The task of that name and kind in the set, appended when absent."""
    index = tasks.getIndex(name)
    task = kind.safeDownCast(tasks.get(index)) if index >= 0 else None
    if task is None:
        task = kind()
        task.setName(name)
        tasks.cloneAndAppend(task)
        task = kind.safeDownCast(tasks.get(tasks.getIndex(name)))
    return task


def _apply_marker_weights(osim, tool, request: dict, model, table, marker_file: str) -> None:
    file_markers = list(table.getColumnLabels())
    usable = set(file_markers) & set(_model_marker_names(model))
    weights = dict(request.get("marker_weights") or {})
    unknown = sorted(set(weights) - usable)
    if unknown:
        raise RequestError(
            "marker",
            f"markers {unknown} are given a weight but are not both in the model "
            f"'{request['model']}' and in the marker file '{marker_file}'",
            unknown,
        )
    if not request.get("setup"):  # from scratch: every shared marker at weight 1
        for name in file_markers:
            if name in usable:
                weights.setdefault(name, 1.0)
    for name, weight in weights.items():
        task = _task(osim, tool.getIKTaskSet(), name, osim.IKMarkerTask)
        task.setWeight(float(weight))
        task.setApply(float(weight) > 0.0)


def _apply_coordinate_tasks(osim, tool, request: dict, model) -> None:
    coordinate_tasks = request.get("coordinate_tasks") or {}
    coords = model.getCoordinateSet()
    unknown = sorted(name for name in coordinate_tasks if not coords.contains(name))
    if unknown:
        raise RequestError(
            "coordinate", f"model '{request['model']}' has no coordinates {unknown}", unknown
        )
    for name, spec in coordinate_tasks.items():
        task = _task(osim, tool.getIKTaskSet(), name, osim.IKCoordinateTask)
        task.setWeight(float(spec["weight"]))
        task.setApply(float(spec["weight"]) > 0.0)
        if spec.get("value") is None:
            task.setValueType(osim.IKCoordinateTask.DefaultValue)
        else:
            task.setValueType(osim.IKCoordinateTask.ManualValue)
            task.setValue(float(spec["value"]))


def _apply_options(tool, request: dict, table) -> None:
    if request.get("accuracy") is not None:
        tool.set_accuracy(float(request["accuracy"]))
    if request.get("constraint_weight") is not None:
        tool.set_constraint_weight(float(request["constraint_weight"]))
    if request.get("time_range") is not None:
        start, end = request["time_range"]
    elif not request.get("setup"):
        # a default-constructed tool does not span the whole file: say so explicitly
        times = table.getIndependentColumn()
        start, end = times[0], times[len(times) - 1]
    else:
        return
    tool.setStartTime(float(start))
    tool.setEndTime(float(end))


def _configure_tool(osim, request: dict, model, marker_file: str):
    """The IK tool from the setup file (or from scratch), with the request's overrides applied."""
    setup = request.get("setup")
    if setup:
        setup = _existing_file(setup, "IK setup file")
        tool = osim.InverseKinematicsTool(setup)
        coordinate_file = tool.get_coordinate_file()
        if coordinate_file and coordinate_file != "Unassigned":
            tool.set_coordinate_file(os.path.join(os.path.dirname(setup), coordinate_file))
    else:
        tool = osim.InverseKinematicsTool()
        tool.setName(_SCRATCH_TOOL_NAME)
    tool.set_model_file(request["model"])
    tool.set_marker_file(marker_file)
    table = osim.TimeSeriesTableVec3(marker_file)
    _apply_marker_weights(osim, tool, request, model, table, marker_file)
    _apply_coordinate_tasks(osim, tool, request, model)
    _apply_options(tool, request, table)
    return tool


def _markers_in_use(osim, tool, model, marker_file: str, state):
    """Names and weights of the markers the IK tool tracks, as its populateReferences() picks them."""
    weight_set = osim.SetMarkerWeights()
    tasks = tool.getIKTaskSet()
    for i in range(tasks.getSize()):
        task = osim.IKMarkerTask.safeDownCast(tasks.get(i))
        if task is not None and task.getApply():
            weight_set.cloneAndAppend(osim.MarkerWeight(task.getName(), task.getWeight()))
    reference = osim.MarkersReference()
    reference.initializeFromMarkersFile(marker_file, weight_set)
    names = reference.getNames()
    weights = osim.SimTKArrayDouble()
    reference.getWeights(state, weights)
    model_markers = model.getMarkerSet()
    used = [
        (names.getElt(i), weights.getElt(i))
        for i in range(names.size())
        if model_markers.contains(names.getElt(i))
    ]
    if not used:
        raise RequestError(
            "marker", f"no marker of '{marker_file}' is both tracked and in the model", []
        )
    # a copy: the reference owns the table it hands out, and is gone when this returns
    return used, osim.TimeSeriesTableVec3(reference.getMarkerTable())


def _storage_columns(osim, storage) -> tuple[list[float], dict[str, list[float]]]:
    times = osim.ArrayDouble()
    storage.getTimeColumn(times)
    labels = storage.getColumnLabels()
    columns = {}
    for j in range(1, labels.getSize()):
        column = osim.ArrayDouble()
        storage.getDataColumn(labels.get(j), column)
        columns[labels.get(j)] = [column.get(k) for k in range(column.getSize())]
    return [times.get(k) for k in range(times.getSize())], columns


def _read_coordinates(osim, model, path: str) -> tuple[list[float], dict[str, list[float]], bool]:
    """Coordinates of a .mot/.sto in rad and m, converted as OpenSim reads the file."""
    storage = osim.Storage(path)
    in_degrees = bool(storage.isInDegrees())
    if in_degrees:
        model.getSimbodyEngine().convertDegreesToRadians(storage)
    times, columns = _storage_columns(osim, storage)
    return times, columns, in_degrees


def command_version(osim, request: dict) -> dict:
    return {"opensim_version": osim.GetVersionAndDate(), "python": sys.version.split()[0]}


def command_ik(osim, request: dict) -> dict:
    model_file = _existing_file(request["model"], "model file")
    marker_file = _existing_file(request["markers"], "marker file")
    request = {**request, "model": model_file}
    output_dir = os.path.abspath(request["output_dir"])
    os.makedirs(output_dir, exist_ok=True)
    model, _, load_s, init_s = _load_model(osim, model_file)
    tool = _configure_tool(osim, request, model, marker_file)
    name = tool.getName()
    motion_file = os.path.join(output_dir, f"{name}_ik.mot")
    tool.setResultsDir(output_dir)
    tool.setOutputMotionFileName(motion_file)
    tool.set_report_errors(bool(request["report_errors"]))
    tool.set_report_marker_locations(False)
    # Run from a copy of the setup written into the output folder: the tool changes directory to
    # its setup file's folder, and the data folder must never receive its outputs.
    setup_used = os.path.join(output_dir, f"{name}_setup_ik.xml")
    tool.printToXML(setup_used)
    tool = osim.InverseKinematicsTool(setup_used)
    tool.setModel(model)
    started = time.perf_counter()
    succeeded = tool.run()
    run_s = time.perf_counter() - started
    if not succeeded or not os.path.isfile(motion_file):
        raise RequestError("opensim", f"InverseKinematicsTool.run() wrote no '{motion_file}'")
    errors_file = os.path.join(output_dir, f"{name}_ik_marker_errors.sto")
    if request["report_errors"] and not os.path.isfile(errors_file):
        raise RequestError("opensim", f"InverseKinematicsTool.run() wrote no '{errors_file}'")
    times, columns, _ = _read_coordinates(osim, model, motion_file)
    used, _ = _markers_in_use(osim, tool, model, marker_file, model.initSystem())
    return {
        "opensim_version": osim.GetVersionAndDate(),
        "motion_path": motion_file,
        "marker_errors_path": errors_file if request["report_errors"] else None,
        "setup_path": setup_used,
        "times": times,
        "coordinates": columns,
        "coordinate_kinds": _coordinate_kinds(osim, model),
        "markers_used": [n for n, _ in used],
        "marker_weights": [w for _, w in used],
        "accuracy": tool.get_accuracy(),
        "constraint_weight": tool.get_constraint_weight(),
        "model_load_s": load_s,
        "init_system_s": init_s,
        "run_s": run_s,
    }


def _dependent_coordinate_rules(osim, model) -> dict[str, tuple[list[str], object]]:
    """Enforced CoordinateCouplerConstraints: dependent name -> (independent names, constraint)."""
    rules = {}
    constraints = model.getConstraintSet()
    for i in range(constraints.getSize()):
        coupler = osim.CoordinateCouplerConstraint.safeDownCast(constraints.get(i))
        if coupler is None or not coupler.get_isEnforced():
            continue
        independents = coupler.getIndependentCoordinateNames()
        names = [independents.get(k) for k in range(independents.getSize())]
        rules[coupler.getDependentCoordinateName()] = (names, coupler)
    return rules


def _coupled_value(osim, coupler, independent_values: list[float]) -> float:
    arguments = osim.Vector(len(independent_values), 0.0)
    for k, value in enumerate(independent_values):
        arguments.set(k, value)
    # the Python bindings have no get_scale_factor(); the property holds it
    scale = osim.PropertyHelper.getValueDouble(coupler.getPropertyByName("scale_factor"))
    return coupler.getFunction().calcValue(arguments) * scale


def _coordinate_rows(osim, model, request: dict) -> tuple[list[float], list[list[float]], dict]:
    """Per selected row of the coordinates file, a value [rad or m] for every model coordinate."""
    coordinates_file = _existing_file(request["coordinates"], "coordinates file")
    times, columns, in_degrees = _read_coordinates(osim, model, coordinates_file)
    coords = model.getCoordinateSet()
    names = [coords.get(i).getName() for i in range(coords.getSize())]
    rules = _dependent_coordinate_rules(osim, model)
    filled = [n for n in names if n not in columns and n in rules]
    missing = [n for n in names if n not in columns and n not in rules]
    missing += [i for n in filled for i in rules[n][0] if i not in columns]
    if missing:
        raise RequestError(
            "coordinate",
            f"coordinates file '{coordinates_file}' lacks model coordinates {sorted(set(missing))}",
            sorted(set(missing)),
        )
    keep = range(len(times))
    if request.get("time_range") is not None:
        start, end = request["time_range"]
        keep = [k for k in keep if start - 1e-9 <= times[k] <= end + 1e-9]
    rows = []
    for k in keep:
        values = {n: columns[n][k] for n in names if n in columns}
        for n in filled:
            independents, coupler = rules[n]
            values[n] = _coupled_value(osim, coupler, [values[i] for i in independents])
        rows.append([values[n] for n in names])
    info = {
        "coordinate_names": names,
        "coordinates_in_degrees": in_degrees,
        "filled_dependent_coordinates": filled,
        "ignored_columns": sorted(set(columns) - set(names)),
    }
    return [times[k] for k in keep], rows, info


def _nearest_rows(marker_times: list[float], times: list[float], path: str) -> list[int]:
    interval = (marker_times[-1] - marker_times[0]) / max(len(marker_times) - 1, 1)
    rows = []
    for t in times:
        right = bisect.bisect_left(marker_times, t)
        row = min(
            (r for r in (right - 1, right) if 0 <= r < len(marker_times)),
            key=lambda r: abs(marker_times[r] - t),
        )
        if abs(marker_times[row] - t) > _MAX_TIME_MISMATCH * interval:
            raise RequestError(
                "file",
                f"marker file '{path}' has no frame at t = {t:.6f} s (nearest "
                f"{marker_times[row]:.6f} s); give coordinates sampled at the marker times",
                [path],
            )
        rows.append(row)
    return rows


def command_evaluate(osim, request: dict) -> dict:
    model_file = _existing_file(request["model"], "model file")
    marker_file = _existing_file(request["markers"], "marker file")
    request = {**request, "model": model_file}
    model, state, _, _ = _load_model(osim, model_file)
    tool = _configure_tool(osim, request, model, marker_file)
    used, table = _markers_in_use(osim, tool, model, marker_file, state)
    times, rows, info = _coordinate_rows(osim, model, request)
    marker_times = list(table.getIndependentColumn())
    marker_rows = _nearest_rows(marker_times, times, marker_file)
    labels = list(table.getColumnLabels())
    columns = [labels.index(n) for n, _ in used]
    markers = [model.getMarkerSet().get(n) for n, _ in used]
    coords = model.getCoordinateSet()
    result = {k: [] for k in ("sse", "wsse", "rms", "max", "worst", "n_visible", "positions")}
    for values, row in zip(rows, marker_rows):
        for i, value in enumerate(values):
            coords.get(i).setValue(state, value, False)
        model.realizePosition(state)
        measured = table.getRowAtIndex(row)
        squared, positions, visible = [], [], 0
        for marker, column in zip(markers, columns):
            location = marker.getLocationInGround(state)
            target = measured[column]
            point = [location.get(a) for a in range(3)]
            positions.append(point)
            goal = [target.get(a) for a in range(3)]
            if any(math.isnan(g) for g in goal):
                squared.append(0.0)  # Simbody reports a missing observation's error as zero
                continue
            visible += 1
            squared.append(sum((p - g) ** 2 for p, g in zip(point, goal)))
        worst = max(range(len(squared)), key=squared.__getitem__)
        result["sse"].append(sum(squared))
        result["wsse"].append(sum(w * e for (_, w), e in zip(used, squared)))
        result["rms"].append(math.sqrt(sum(squared) / len(squared)))
        result["max"].append(math.sqrt(squared[worst]))
        result["worst"].append(used[worst][0])
        result["n_visible"].append(visible)
        if request.get("include_positions"):
            result["positions"].append(positions)
    if not request.get("include_positions"):
        result["positions"] = None
    return {
        "opensim_version": osim.GetVersionAndDate(),
        "times": times,
        "marker_rows": marker_rows,
        "markers_used": [n for n, _ in used],
        "marker_weights": [w for _, w in used],
        "model_marker_positions": result.pop("positions"),
        **result,
        **info,
    }


COMMANDS = {"version": command_version, "ik": command_ik, "evaluate": command_evaluate}


def main(argv: list[str]) -> int:
    request_path, response_path = Path(argv[1]), Path(argv[2])
    request = json.loads(request_path.read_text())
    try:
        import opensim as osim

        # OpenSim opens opensim.log lazily, in whatever folder is current at its first message,
        # and Model() changes into the model's folder while parsing: pin the log here first.
        osim.Logger.removeFileSink()
        osim.Logger.addFileSink(str(Path.cwd() / "opensim.log"))
        response = {"ok": True, **COMMANDS[request["command"]](osim, request)}
    except RequestError as error:
        response = {"ok": False, "kind": error.kind, "message": str(error), "names": error.names}
    except Exception as error:  # OpenSim raises RuntimeError with its own message text
        response = {
            "ok": False,
            "kind": "opensim",
            "message": f"{type(error).__name__}: {error}",
            "names": [],
            "traceback": traceback.format_exc(),
        }
    partial = response_path.with_suffix(".partial")
    partial.write_text(json.dumps(response))
    os.replace(partial, response_path)
    return 0 if response["ok"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
