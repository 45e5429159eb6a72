"""OpenSim 4.6 as a peer: its InverseKinematicsTool and forward kinematics, run in a subprocess.

casmocap's IK is compared side by side with OpenSim's on the same model and data. OpenSim's Python
wheel bundles its own CasADi, so it cannot be imported next to casmocap: it lives in a virtual
environment of its own, and every call here starts that environment's interpreter on
``_opensim_worker.py`` in a scratch directory (OpenSim writes ``opensim.log`` into its working
directory; a data folder is never written to). Requests and answers travel as JSON files; a failure
on the OpenSim side comes back as a typed casmocap error carrying OpenSim's own message.

Environment: :func:`find_opensim_python` looks at ``$CASMOCAP_OPENSIM_PYTHON``, then at the default
venv ``~/.cache/casmocap/opensim-venv`` (``$XDG_CACHE_HOME`` honoured); :func:`ensure_opensim_env`
creates that venv and ``pip install``\\ s ``opensim`` into it.

Marker errors are defined as OpenSim's IK tool reports them (see the worker's docstring for the
sources): unweighted squared distances summed over the markers in use, RMS divided by the fixed
number of markers in use (a NaN marker counts as a zero error), max as the largest distance.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import (
    CasmocapError,
    CoordinateError,
    FileFormatError,
    MarkerError,
    SolverError,
)
from casmocap.motion import Motion

OPENSIM_PYTHON_ENV = "CASMOCAP_OPENSIM_PYTHON"
OPENSIM_REQUIREMENT = "opensim==4.6"  # the peer the benchmarks are stated against
_WORKER = Path(__file__).with_name("_opensim_worker.py")
_TAIL_CHARS = 3000


class OpenSimPeerError(CasmocapError, ValueError):
    """A request to the OpenSim peer that cannot be served as given (bad option, no OpenSim)."""


def default_opensim_venv() -> Path:
    """Where :func:`ensure_opensim_env` puts the OpenSim venv when given no path."""
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "casmocap" / "opensim-venv"


def _venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def find_opensim_python() -> Path | None:
    """The interpreter of the OpenSim venv, or None when there is none.

    Raises:
        OpenSimPeerError: ``$CASMOCAP_OPENSIM_PYTHON`` is set but names no file.
    """
    configured = os.environ.get(OPENSIM_PYTHON_ENV)
    if configured:
        python = Path(configured).expanduser()
        if not python.is_file():
            raise OpenSimPeerError(
                f"${OPENSIM_PYTHON_ENV} = '{configured}' is not a file: point it at the python "
                "of a venv where `pip install opensim` was run, or unset it"
            )
        return python
    python = _venv_python(default_opensim_venv())
    return python if python.is_file() else None


def _require_python(python: Path | None) -> Path:
    found = python or find_opensim_python()
    if found is None:
        raise OpenSimPeerError(
            f"no OpenSim environment: run solvers.opensim_peer.ensure_opensim_env() once, or set "
            f"${OPENSIM_PYTHON_ENV} to the python of a venv with `pip install opensim`"
        )
    return found


def ensure_opensim_env(path: Path | None = None, *, timeout_s: float = 1800.0) -> Path:
    """Create the OpenSim venv and ``pip install opensim==4.6`` there, unless it already works.

    Args:
        path: venv folder; default :func:`default_opensim_venv`.
        timeout_s: limit for the whole installation [s].

    Returns:
        The venv's python, checked to import opensim.

    Raises:
        SolverError: the venv could not be created, the install failed, or opensim does not import.
    """
    venv = Path(path) if path is not None else default_opensim_venv()
    python = _venv_python(venv)
    if python.is_file():
        try:
            opensim_version(python)
            return python
        except SolverError:
            pass  # an unfinished venv: (re)install below
    steps = [[sys.executable, "-m", "venv", str(venv)]] if not python.is_file() else []
    steps.append([str(python), "-m", "pip", "install", OPENSIM_REQUIREMENT])
    for step in steps:
        done = subprocess.run(step, capture_output=True, text=True, timeout=timeout_s)
        if done.returncode != 0:
            raise SolverError(
                f"'{' '.join(step)}' failed (exit {done.returncode}):\n"
                f"{(done.stdout + done.stderr)[-_TAIL_CHARS:]}",
                status="opensim-env",
            )
    opensim_version(python)
    return python


def opensim_version(python: Path | None = None, *, timeout_s: float = 120.0) -> str:
    """OpenSim's version string (``GetVersionAndDate()``) in the OpenSim venv.

    Raises:
        OpenSimPeerError: no OpenSim venv is found.
        SolverError: opensim does not import there.
    """
    response, _ = _run_worker(_require_python(python), {"command": "version"}, timeout_s)
    return str(response["opensim_version"])


@dataclass(frozen=True)
class CoordinateTask:
    """An IK coordinate task: hold a coordinate near a value.

    Attributes:
        weight: task weight; 0 switches the task off.
        value: target [rad or m]; None means the model's default value for the coordinate.
    """

    weight: float
    value: float | None = None


@dataclass(frozen=True)
class OpenSimTimings:
    """Where the time of one OpenSim IK run went [s].

    Attributes:
        wall_s: the whole subprocess, interpreter start and opensim import included.
        run_s: inside ``InverseKinematicsTool.run()`` only (its own initSystem and first assembly
            included), measured in the worker with ``time.perf_counter``.
        model_load_s: reading the .osim (``opensim.Model(path)``).
        init_system_s: one ``Model.initSystem()``.
        n_frames: frames solved.
    """

    wall_s: float
    run_s: float
    model_load_s: float
    init_system_s: float
    n_frames: int

    @property
    def per_frame_s(self) -> float:
        """``run_s / n_frames`` [s]."""
        return self.run_s / self.n_frames if self.n_frames else math.nan


@dataclass(frozen=True)
class OpenSimMarkerErrors:
    """Per-frame marker errors, as in OpenSim's ``<name>_ik_marker_errors.sto``.

    Attributes:
        times: (n_frames,) [s].
        total_squared_error: (n_frames,) unweighted sum of squared marker distances [m^2].
        rms: (n_frames,) ``sqrt(total_squared_error / n_markers_in_use)`` [m].
        max: (n_frames,) largest marker distance [m].
    """

    times: NDArray[np.float64]
    total_squared_error: NDArray[np.float64]
    rms: NDArray[np.float64]
    max: NDArray[np.float64]


@dataclass(frozen=True)
class OpenSimIKResult:
    """What one InverseKinematicsTool run produced.

    Attributes:
        motion_path: the .mot OpenSim wrote (degrees for rotational coordinates).
        marker_errors_path: the marker-errors .sto, when errors were reported.
        setup_path: the setup XML that was run, every override applied (written beside the .mot).
        opensim_version: ``GetVersionAndDate()``.
        motion: the solution in rad and m, as OpenSim converts its own .mot, every model coordinate.
        coordinate_kinds: coordinate name -> "rotational" | "translational" | "coupled".
        markers_used: markers the tool tracked, with ``marker_weights`` (same order).
        accuracy: the solver accuracy used; constraint_weight likewise (inf: strict constraints).
        timings: wall, run() and model-loading times.
        marker_errors: parsed ``marker_errors_path``, or None.
    """

    motion_path: Path
    marker_errors_path: Path | None
    setup_path: Path
    opensim_version: str
    motion: Motion
    coordinate_kinds: Mapping[str, str]
    markers_used: tuple[str, ...]
    marker_weights: tuple[float, ...]
    accuracy: float
    constraint_weight: float
    timings: OpenSimTimings
    marker_errors: OpenSimMarkerErrors | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames


@dataclass(frozen=True)
class OpenSimMarkerEvaluation:
    """Marker errors at given coordinates, computed with OpenSim's forward kinematics.

    Attributes:
        errors: per coordinates row, the errors the IK tool would report at those coordinates.
        marker_frames: (n_frames,) 0-based marker-file row paired with each coordinates row.
        markers_used: markers counted, as the IK tool picks them; ``marker_weights`` likewise.
        weighted_squared_error: (n_frames,) ``sum_i w_i d_i^2``, the IK objective's marker term
            [m^2].
        worst_marker: (n_frames,) the marker of ``errors.max``.
        n_visible: (n_frames,) markers measured (not NaN) in that frame.
        model_marker_positions: (n_frames, n_used, 3) model markers in ground [m], if asked for.
        filled_dependent_coordinates: coupler-dependent coordinates the file lacks, computed from
            their coupler functions.
        coordinates_in_degrees: whether OpenSim read the coordinates file as degrees.
        opensim_version: ``GetVersionAndDate()``.
    """

    errors: OpenSimMarkerErrors
    marker_frames: NDArray[np.int64]
    markers_used: tuple[str, ...]
    marker_weights: tuple[float, ...]
    weighted_squared_error: NDArray[np.float64]
    worst_marker: tuple[str, ...]
    n_visible: NDArray[np.int64]
    model_marker_positions: NDArray[np.float64] | None
    filled_dependent_coordinates: tuple[str, ...]
    coordinates_in_degrees: bool
    opensim_version: str


def _existing(path: str | Path, what: str) -> str:
    resolved = Path(path).expanduser().resolve()
    if not resolved.is_file():
        raise FileFormatError(resolved, f"{what} not found; check the path")
    return str(resolved)


def _common_request(
    model: str | Path,
    markers: str | Path,
    setup: str | Path | None,
    time_range: tuple[float, float] | None,
    marker_weights: Mapping[str, float] | None,
) -> dict:
    for name, weight in (marker_weights or {}).items():
        if not (math.isfinite(weight) and weight >= 0.0):
            raise MarkerError(
                f"marker '{name}': weight {weight} must be finite and >= 0 (0 leaves it out)",
                markers=(name,),
            )
    if time_range is not None and not time_range[0] <= time_range[1]:
        raise OpenSimPeerError(f"time_range {time_range}: the start must not follow the end")
    return {
        "model": _existing(model, "model file"),
        "markers": _existing(markers, "marker file"),
        "setup": None if setup is None else _existing(setup, "IK setup file"),
        "time_range": None if time_range is None else [float(t) for t in time_range],
        "marker_weights": {str(k): float(v) for k, v in (marker_weights or {}).items()},
    }


def run_opensim_ik(
    model: str | Path,
    markers: str | Path,
    *,
    output_dir: str | Path,
    setup: str | Path | None = None,
    time_range: tuple[float, float] | None = None,
    accuracy: float | None = None,
    constraint_weight: float | None = None,
    marker_weights: Mapping[str, float] | None = None,
    coordinate_tasks: Mapping[str, CoordinateTask] | None = None,
    report_errors: bool = True,
    python: Path | None = None,
    timeout_s: float = 600.0,
) -> OpenSimIKResult:
    """Run OpenSim's InverseKinematicsTool on a model and a marker file, in a subprocess.

    With ``setup``, the setup's tasks and options are used and the arguments given here override
    them (in the worker, through OpenSim's API; the setup file is only read). Without it, every
    marker of the file that the model has is tracked at weight 1, with OpenSim's defaults
    (accuracy 1e-5, strict constraints, the whole file).

    Args:
        model: .osim file (always used, whatever the setup names).
        markers: .trc marker file (always used, whatever the setup names).
        output_dir: folder receiving the .mot, the errors .sto and the setup that was run.
        setup: an InverseKinematicsTool setup XML.
        time_range: (start, end) [s]; OpenSim snaps them to the nearest marker frames.
        accuracy: solver accuracy (OpenSim's ``accuracy``).
        constraint_weight: weight of model constraints; ``math.inf`` enforces them strictly.
        marker_weights: marker name -> weight, adding or replacing tasks; 0 leaves a marker out.
        coordinate_tasks: coordinate name -> :class:`CoordinateTask`, adding or replacing tasks.
        report_errors: have OpenSim write and return its per-frame marker errors.
        python: the OpenSim venv's interpreter; default :func:`find_opensim_python`.
        timeout_s: limit for the whole subprocess [s].

    Returns:
        The paths written, the solution in rad/m, OpenSim's marker errors and the timings.

    Raises:
        FileFormatError: an input file is missing.
        MarkerError: a weighted marker is not in both the model and the marker file.
        CoordinateError: a coordinate task names a coordinate the model lacks.
        OpenSimPeerError: an option is out of range, or no OpenSim venv is found.
        SolverError: OpenSim failed (its message and the output tail are in the text).
    """
    request = _common_request(model, markers, setup, time_range, marker_weights)
    for option, value in (("accuracy", accuracy), ("constraint_weight", constraint_weight)):
        if value is not None and not value > 0.0:
            raise OpenSimPeerError(f"{option} = {value}: it must be > 0")
    for name, task in (coordinate_tasks or {}).items():
        if not (math.isfinite(task.weight) and task.weight >= 0.0):
            raise CoordinateError(
                f"coordinate task '{name}': weight {task.weight} must be finite and >= 0",
                coordinate=name,
            )
    output = Path(output_dir).expanduser().resolve()
    request.update(
        command="ik",
        output_dir=str(output),
        accuracy=accuracy,
        constraint_weight=None if constraint_weight is None else float(constraint_weight),
        coordinate_tasks={
            name: {"weight": float(t.weight), "value": t.value}
            for name, t in (coordinate_tasks or {}).items()
        },
        report_errors=bool(report_errors),
    )
    response, wall_s = _run_worker(_require_python(python), request, timeout_s)
    motion_path = Path(response["motion_path"])
    names = tuple(response["coordinates"])
    motion = Motion(
        names,
        np.asarray(response["times"], dtype=float),
        np.column_stack([response["coordinates"][n] for n in names]),
        source=str(motion_path),
    )
    errors_path = response["marker_errors_path"]
    errors = read_marker_errors(errors_path) if errors_path else None
    if errors is not None and len(errors.times) != motion.n_frames:
        raise SolverError(
            f"{errors_path}: {len(errors.times)} error rows for {motion.n_frames} solved frames",
            status="opensim",
        )
    return OpenSimIKResult(
        motion_path=motion_path,
        marker_errors_path=None if errors_path is None else Path(errors_path),
        setup_path=Path(response["setup_path"]),
        opensim_version=response["opensim_version"],
        motion=motion,
        coordinate_kinds=dict(response["coordinate_kinds"]),
        markers_used=tuple(response["markers_used"]),
        marker_weights=tuple(response["marker_weights"]),
        accuracy=float(response["accuracy"]),
        constraint_weight=float(response["constraint_weight"]),
        timings=OpenSimTimings(
            wall_s=wall_s,
            run_s=float(response["run_s"]),
            model_load_s=float(response["model_load_s"]),
            init_system_s=float(response["init_system_s"]),
            n_frames=motion.n_frames,
        ),
        marker_errors=errors,
    )


def evaluate_opensim_marker_errors(
    model: str | Path,
    markers: str | Path,
    coordinates: str | Path,
    *,
    setup: str | Path | None = None,
    marker_weights: Mapping[str, float] | None = None,
    time_range: tuple[float, float] | None = None,
    include_positions: bool = False,
    python: Path | None = None,
    timeout_s: float = 600.0,
) -> OpenSimMarkerEvaluation:
    """Marker errors at given coordinates, with OpenSim's own model and forward kinematics.

    Each row of the coordinates file (in ``time_range``, default all) is set on the model as the
    file gives it (OpenSim decides degrees or radians from the header); a coupler-dependent
    coordinate the file lacks is computed from its coupler function. Markers and weights are chosen
    as the IK tool would with the same setup and ``marker_weights`` (see :func:`run_opensim_ik`).
    Each row is paired with the marker frame nearest in time (within a quarter sample).

    Args:
        model: .osim file.
        markers: .trc marker file.
        coordinates: .mot/.sto with the coordinates to evaluate.
        setup: IK setup XML whose marker tasks pick the markers and weights.
        marker_weights: marker name -> weight overrides; 0 leaves a marker out.
        time_range: (start, end) [s] of coordinate rows to evaluate.
        include_positions: also return the model marker positions.
        python: the OpenSim venv's interpreter; default :func:`find_opensim_python`.
        timeout_s: limit for the subprocess [s].

    Raises:
        FileFormatError: a file is missing, or a coordinates time has no marker frame.
        MarkerError, CoordinateError: as for :func:`run_opensim_ik`; also a model coordinate
            missing from the coordinates file.
        SolverError: OpenSim failed.
    """
    request = _common_request(model, markers, setup, time_range, marker_weights)
    request.update(
        command="evaluate",
        coordinates=_existing(coordinates, "coordinates file"),
        include_positions=bool(include_positions),
    )
    response, _ = _run_worker(_require_python(python), request, timeout_s)
    positions = response["model_marker_positions"]
    return OpenSimMarkerEvaluation(
        errors=OpenSimMarkerErrors(
            *(np.asarray(response[k], dtype=float) for k in ("times", "sse", "rms", "max"))
        ),
        marker_frames=np.asarray(response["marker_rows"], dtype=np.int64),
        markers_used=tuple(response["markers_used"]),
        marker_weights=tuple(response["marker_weights"]),
        weighted_squared_error=np.asarray(response["wsse"], dtype=float),
        worst_marker=tuple(response["worst"]),
        n_visible=np.asarray(response["n_visible"], dtype=np.int64),
        model_marker_positions=None if positions is None else np.asarray(positions, dtype=float),
        filled_dependent_coordinates=tuple(response["filled_dependent_coordinates"]),
        coordinates_in_degrees=bool(response["coordinates_in_degrees"]),
        opensim_version=response["opensim_version"],
    )


def _tail(path: Path) -> str:
    return path.read_text(errors="replace")[-_TAIL_CHARS:] if path.is_file() else ""


def _run_worker(python: Path, request: dict, timeout_s: float) -> tuple[dict, float]:
    """Run one worker command in a scratch directory; (response, wall time [s])."""
    with tempfile.TemporaryDirectory(prefix="casmocap-opensim-") as scratch:
        folder = Path(scratch)
        (folder / "request.json").write_text(json.dumps(request))
        command = [str(python), str(_WORKER), "request.json", "response.json"]
        log = folder / "worker_output.txt"
        started = time.perf_counter()
        try:
            with log.open("w") as sink:
                done = subprocess.run(
                    command, cwd=folder, stdout=sink, stderr=subprocess.STDOUT, timeout=timeout_s
                )
        except subprocess.TimeoutExpired:
            raise SolverError(
                f"OpenSim '{request['command']}' ran past {timeout_s} s; output tail:\n"
                f"{_tail(log)}",
                status="timeout",
            ) from None
        wall_s = time.perf_counter() - started
        answer = folder / "response.json"
        if not answer.is_file():
            raise SolverError(
                f"OpenSim worker ({python}) exited with {done.returncode} and no answer; "
                f"output tail:\n{_tail(log)}",
                status="opensim",
            )
        response = json.loads(answer.read_text())
        if not response["ok"]:
            _raise_worker_error(response, _tail(log))
        return response, wall_s


def _raise_worker_error(response: dict, output_tail: str) -> None:
    kind, message, names = response["kind"], response["message"], tuple(response["names"])
    if kind == "marker":
        raise MarkerError(message, markers=names)
    if kind == "coordinate":
        raise CoordinateError(message, coordinate=names[0] if names else None)
    if kind == "file" and names:
        raise FileFormatError(names[0], message)
    raise SolverError(f"OpenSim failed: {message}\noutput tail:\n{output_tail}", status="opensim")


@dataclass(frozen=True)
class OpenSimTable:
    """A .mot/.sto table as written, numbers untouched.

    Attributes:
        names: column labels after ``time`` (n_columns,).
        times: (n_rows,) [s].
        values: (n_rows, n_columns), in the file's units.
        in_degrees: the header's ``inDegrees`` (None when the header does not say).
        source: the file.
    """

    names: tuple[str, ...]
    times: NDArray[np.float64]
    values: NDArray[np.float64]
    in_degrees: bool | None
    source: str

    def column(self, name: str) -> NDArray[np.float64]:
        if name not in self.names:
            raise CoordinateError(f"{self.source}: no column '{name}'", coordinate=name)
        return self.values[:, self.names.index(name)]


def read_opensim_table(path: str | Path) -> OpenSimTable:
    """Read an OpenSim .mot/.sto (header up to ``endheader``, a label line, numeric rows).

    Raises:
        FileFormatError: no ``endheader``, no ``time`` column, a row of the wrong width or a
            value that is not a number (the message names the line).
    """
    source = Path(path)
    if not source.is_file():
        raise FileFormatError(source, "file not found; check the path")
    lines = source.read_text(errors="replace").splitlines()
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise FileFormatError(source, "no 'endheader' line: not an OpenSim .mot/.sto") from None
    header = dict(line.split("=", 1) for line in lines[:end] if "=" in line)
    flag = header.get("inDegrees", "").strip().lower()
    in_degrees = {"yes": True, "no": False}.get(flag)
    body = [(i + 1, line) for i, line in enumerate(lines[end + 1 :], start=end + 1) if line.strip()]
    if not body or body[0][1].split("\t")[0].strip().lower() != "time":
        raise FileFormatError(
            source, "the line after 'endheader' must start with 'time'", line=end + 2
        )
    labels = [label.strip() for label in body[0][1].split("\t") if label.strip()]
    rows = []
    for number, line in body[1:]:
        fields = line.split()
        if len(fields) != len(labels):
            raise FileFormatError(
                source, f"{len(fields)} values where the labels give {len(labels)}", line=number
            )
        try:
            rows.append([float(v) for v in fields])
        except ValueError:
            raise FileFormatError(
                source, f"a value is not a number: {line[:80]!r}", line=number
            ) from None
    table = np.array(rows, dtype=float).reshape(len(rows), len(labels))
    return OpenSimTable(tuple(labels[1:]), table[:, 0], table[:, 1:], in_degrees, str(source))


def read_marker_errors(path: str | Path) -> OpenSimMarkerErrors:
    """Parse the ``*_ik_marker_errors.sto`` written by OpenSim's IK tool (metres)."""
    table = read_opensim_table(path)
    return OpenSimMarkerErrors(
        times=table.times,
        total_squared_error=table.column("total_squared_error"),
        rms=table.column("marker_error_RMS"),
        max=table.column("marker_error_max"),
    )


def _shared_times(
    times: NDArray[np.float64], reference: NDArray[np.float64], tolerance: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows of ``times`` and of ``reference`` (sorted) whose time stamps agree within tolerance."""
    if len(reference) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    right = np.searchsorted(reference, times).clip(0, len(reference) - 1)
    left = (right - 1).clip(0, len(reference) - 1)
    nearest = np.where(
        np.abs(reference[left] - times) <= np.abs(reference[right] - times), left, right
    )
    keep = np.abs(reference[nearest] - times) <= tolerance
    return np.flatnonzero(keep), nearest[keep]


def coordinate_rms_errors(
    estimate: Motion, truth: Motion, names: Sequence[str] | None = None
) -> dict[str, float]:
    """RMS difference per coordinate over the time stamps both motions share (within 1e-6 s).

    Args:
        estimate, truth: motions in the same units (rad and m for casmocap Motions).
        names: coordinates to compare; default every coordinate both motions have.

    Returns:
        name -> RMS difference over the shared frames, in the motions' units.

    Raises:
        OpenSimPeerError: the motions share no time stamp.
        CoordinateError: a requested coordinate is missing from one motion.
    """
    rows, truth_rows = _shared_times(estimate.times, truth.times, 1e-6)
    if len(rows) == 0:
        raise OpenSimPeerError(
            f"{estimate.source or 'estimate'} and {truth.source or 'truth'} share no time stamp"
        )
    chosen = names if names is not None else [n for n in estimate.names if n in truth.names]
    return {
        n: float(np.sqrt(np.mean((estimate.column(n)[rows] - truth.column(n)[truth_rows]) ** 2)))
        for n in chosen
    }
