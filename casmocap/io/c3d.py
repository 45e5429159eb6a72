"""C3D marker files: reading the labelled markers of a trial, writing markers, via ezc3d.

Reading (:func:`read_c3d`):

- markers are the POINT entries with a label; unlabelled points (blank labels, Vicon's ``*12``)
  are skipped, and so are points listed by POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS
  (model outputs stored as points) unless ``include_computed=True``. Skipped labels are reported.
- a sample is missing when ezc3d gives NaN or its residual is negative; (0, 0, 0) samples follow
  ``zeros_as_missing`` (see :mod:`casmocap.io.samples`).
- lengths: POINT:UNITS (or ``units=``) to metres; axes: the caller's axes string. C3D files from
  lab systems are often Z-up while OpenSim models are Y-up: a lab with X forward, Y left, Z up
  reads into an OpenSim world (X forward, Y up, Z right) with ``axes="XZ-Y"``. Only the caller
  knows the lab's convention: casmocap never guesses.
- rate: POINT:RATE. Times: ``(first_frame - 1 + i) / rate`` where ``first_frame`` is
  TRIAL:ACTUAL_START_FIELD (1-based) when the file has it, else times start at 0.
- a malformed file raises :class:`~casmocap.errors.FileFormatError`. ezc3d is native code that may
  crash the process on some malformed files: ``isolate=True`` parses in a child process
  (:mod:`casmocap.io.c3d_isolated`) and turns a crash into a FileFormatError naming the file.
  A file with fewer frames than its header declares is refused as truncated.

Writing (:func:`write_c3d`): one POINT entry per marker, 32-bit floats (so a round trip keeps ~7
significant digits: ~1e-4 mm on a 2 m lab), invalid samples stored as (0, 0, 0) with residual -1,
POINT:UNITS ``mm`` (default) or ``m``, TRIAL:ACTUAL_START_FIELD and the header's first frame set from
the first time stamp. Times must be evenly spaced at the rate and start on a whole frame.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from casmocap.errors import FileFormatError
from casmocap.io.atomic import atomic_output
from casmocap.io.axes import AxisMap
from casmocap.io.c3d_isolated import EXIT_FORMAT_ERROR, EXIT_MEMORY, MEMORY_ENV
from casmocap.io.c3d_points import RawC3DPoints, extract_points
from casmocap.io.samples import (
    MarkerFileFormat,
    MarkerRead,
    MarkerReadReport,
    condition_marker_samples,
    file_values_from_positions,
)
from casmocap.io.units import LengthUnit, parse_length_unit
from casmocap.motion import MarkerTrajectories

_UNLABELLED = re.compile(r"^\*\d+$")
_WORD = 65536


def read_c3d(
    path: str | Path,
    *,
    units: str | LengthUnit | None = None,
    axes: str | AxisMap = "XYZ",
    zeros_as_missing: bool = True,
    check_units: bool = True,
    include_computed: bool = False,
    isolate: bool = False,
    timeout_s: float | None = None,
) -> MarkerTrajectories:
    """Read the labelled markers of a C3D file, in metres and world axes.

    Args:
        path: the .c3d file.
        units: unit of the stored numbers, overriding POINT:UNITS; None uses the file's.
        axes: file axes -> world axes (see :mod:`casmocap.io.axes`).
        zeros_as_missing: read (0, 0, 0) samples as missing.
        check_units: raise UnitsError when the unit makes the marker cloud implausible.
        include_computed: also read points listed as angles/forces/moments/powers/scalars.
        isolate: parse in a child process, so that a crash of the native parser becomes a
            FileFormatError instead of killing this process.
        timeout_s: with ``isolate``, give up after this many seconds [s] (default: by the file's size).

    Returns:
        Trajectories: positions (n_frames, n_markers, 3) [m], NaN where missing; rate POINT:RATE.

    Raises:
        FileFormatError: unreadable, truncated or malformed file; duplicate marker labels.
        UnitsError: unknown unit, or a unit that contradicts the data.
    """
    return read_c3d_with_report(
        path,
        units=units,
        axes=axes,
        zeros_as_missing=zeros_as_missing,
        check_units=check_units,
        include_computed=include_computed,
        isolate=isolate,
        timeout_s=timeout_s,
    ).trajectories


def read_c3d_with_report(
    path: str | Path,
    *,
    units: str | LengthUnit | None = None,
    axes: str | AxisMap = "XYZ",
    zeros_as_missing: bool = True,
    check_units: bool = True,
    include_computed: bool = False,
    isolate: bool = False,
    timeout_s: float | None = None,
) -> MarkerRead:
    """Like :func:`read_c3d`, also returning the :class:`~casmocap.io.samples.MarkerReadReport`."""
    raw = extract_points_isolated(path, timeout_s) if isolate else extract_points(path)
    computed = set(raw.computed_labels)
    keep: list[int] = []
    skipped: list[str] = []
    for index, label in enumerate(raw.labels):
        if not label or _UNLABELLED.match(label) or (label in computed and not include_computed):
            skipped.append(label)
        else:
            keep.append(index)
    names = tuple(raw.labels[k] for k in keep)
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise FileFormatError(path, f"duplicate POINT labels {duplicates}: relabel the markers")

    if units is not None:
        unit, unit_declared = parse_length_unit(units, path), False
    elif raw.units:
        unit, unit_declared = parse_length_unit(raw.units, path), True
    else:
        raise FileFormatError(path, "POINT:UNITS is missing: pass units='mm' (or 'm', 'cm')")
    axis_map = AxisMap.parse(axes)
    conditioned = condition_marker_samples(
        raw.values[:, keep],
        unit=unit,
        unit_declared=unit_declared,
        axes=axis_map,
        zeros_as_missing=zeros_as_missing,
        check_units=check_units,
        path=path,
    )
    n_frames = raw.values.shape[0]
    first_index = raw.first_frame - 1 if raw.first_frame > 0 else 0
    times = (first_index + np.arange(n_frames)) / raw.rate
    trajectories = MarkerTrajectories(
        names, times, conditioned.positions_in_world, source=str(path), rate=raw.rate
    )
    report = MarkerReadReport(
        path=str(path),
        file_format=MarkerFileFormat.C3D,
        declared_units=raw.units or None,
        units=unit.symbol,
        axes=axis_map.spec,
        rate=raw.rate,
        frames=n_frames,
        declared_frames=raw.declared_frames if raw.declared_frames >= 0 else None,
        markers=len(names),
        missing_in_file=conditioned.missing_in_file,
        zeros_as_missing=zeros_as_missing,
        zero_samples_converted=conditioned.zero_samples_converted,
        skipped_labels=tuple(skipped),
    )
    return MarkerRead(trajectories, report)


#: the isolated parser's limits: address space of the child (a base for the interpreter and
#: numpy, plus room proportional to the file), and time (a base plus a rate per megabyte). The
#: child's start-up and the parse of a shared trial (0.8 MB) take 0.35 s; ezc3d reads tens of MB
#: per second: 10 s plus 5 s per MB leaves a margin of ten or more for a busy machine, and refuses a
#: file that sets the parser spinning (one mutated 0.6 MB trial in 1e4) in 13 s, not a minute.
MEMORY_BASE_BYTES = 3 << 30
MEMORY_PER_FILE_BYTE = 64
TIME_BASE_S = 10.0
TIME_PER_MB_S = 5.0


def isolation_limits(path: str | Path) -> tuple[int, float]:
    """(memory [bytes], time [s]) the isolated parser is given for this file."""
    try:
        size = Path(path).stat().st_size
    except OSError:
        size = 0
    return MEMORY_BASE_BYTES + MEMORY_PER_FILE_BYTE * size, TIME_BASE_S + TIME_PER_MB_S * size / 1e6


def extract_points_isolated(path: str | Path, timeout_s: float | None = None) -> RawC3DPoints:
    """:func:`~casmocap.io.c3d_points.extract_points` run in a child Python process, with a
    memory limit and a time limit proportional to the file's size (:func:`isolation_limits`;
    ``timeout_s`` overrides the time limit).

    Raises:
        FileFormatError: the file was refused, or the parser crashed, ran out of its memory,
            failed or timed out.
    """
    memory, default_time = isolation_limits(path)
    timeout_s = default_time if timeout_s is None else timeout_s
    with tempfile.TemporaryDirectory(prefix="casmocap-c3d-") as folder:
        out = Path(folder) / "points.npz"
        command = [sys.executable, "-c", "import sys; from casmocap.io.c3d_isolated import main; sys.exit(main(sys.argv[1:]))",
                   str(path), str(out)]
        env = dict(os.environ)  # the child must import this very casmocap, installed or not
        if sys.platform.startswith("linux"):
            env[MEMORY_ENV] = str(memory)
        package_root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=timeout_s, check=False, env=env
            )
        except subprocess.TimeoutExpired:
            raise FileFormatError(
                path, f"the C3D parser did not finish within {timeout_s:g} s"
            ) from None
        if done.returncode == 0 and out.is_file():
            return RawC3DPoints.load_npz(out)
        last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
        if done.returncode == EXIT_MEMORY:
            raise FileFormatError(
                path, f"the C3D parser needed more than {memory / 2**30:.1f} GiB for this file: its header or "
                "parameters claim far more data than it holds (a malformed file)")
        if done.returncode == EXIT_FORMAT_ERROR:
            prefix = f"{path}: "
            raise FileFormatError(path, last[len(prefix) :] if last.startswith(prefix) else last)
        if done.returncode < 0:
            name = signal.Signals(-done.returncode).name
            raise FileFormatError(
                path, f"the C3D parser (ezc3d) crashed on this file ({name}): the file is malformed"
            )
        raise FileFormatError(
            path, f"the C3D parser failed (exit status {done.returncode}): {last or 'no message'}"
        )


def write_c3d(
    path: str | Path,
    trajectories: MarkerTrajectories,
    *,
    units: str | LengthUnit = "mm",
    axes: str | AxisMap = "XYZ",
    rate: float | None = None,
) -> None:
    """Write marker trajectories to a C3D file (float points), atomically.

    Args:
        path: the .c3d file to write (replaced if it exists).
        trajectories: positions [m] in world axes, NaN where missing; times evenly spaced at the
            rate, starting on a whole frame (``times[0] * rate`` an integer >= 0).
        units: POINT:UNITS of the file: ``'mm'`` (default, what most software expects) or ``'m'``.
        axes: world axes -> file axes, same meaning as for :func:`read_c3d`.
        rate: POINT:RATE [Hz]; None uses ``trajectories.rate``.

    Raises:
        FileFormatError: no rate, uneven times, or a start off the frame grid.
        UnitsError: unknown unit.
    """
    import ezc3d

    unit = parse_length_unit(units, path)
    axis_map = AxisMap.parse(axes)
    point_rate = float(rate if rate is not None else (trajectories.rate or 0.0))
    if not (np.isfinite(point_rate) and point_rate > 0):
        raise FileFormatError(path, "no positive sampling rate known: pass rate=... [Hz]")
    first_frame = _first_frame(trajectories.times, point_rate, path)

    values = file_values_from_positions(trajectories.positions, unit=unit, axes=axis_map)
    missing = np.isnan(values).any(axis=2)  # (n_frames, n_markers)
    values[missing] = 0.0
    n_frames, n_markers = missing.shape
    points = np.ones((4, n_markers, n_frames))
    points[:3] = values.transpose(2, 1, 0)
    residuals = np.where(missing.T, -1.0, 0.0)[np.newaxis]

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [point_rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(trajectories.names)
    c3d.add_parameter("POINT", "UNITS", [unit.symbol])
    # ezc3d stores integer lists as floats; readers take the two words as numbers either way
    c3d.add_parameter("TRIAL", "ACTUAL_START_FIELD", [first_frame % _WORD, first_frame // _WORD])
    c3d["header"]["points"]["first_frame"] = first_frame - 1
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, n_markers, n_frames), dtype=bool),
    }
    with atomic_output(path) as tmp_path:
        c3d.write(str(tmp_path))


def _first_frame(times: np.ndarray, rate: float, path: str | Path) -> int:
    """The 1-based frame number of ``times[0]``, checking the times sit on the frame grid."""
    if len(times) == 0:
        raise FileFormatError(path, "no frames to write")
    start = float(times[0]) * rate
    grid_tolerance = 1e-6  # [frames]
    if start < -grid_tolerance or abs(start - round(start)) > grid_tolerance:
        raise FileFormatError(
            path,
            f"the first time {times[0]!r} s is not a whole frame at {rate:g} Hz (C3D stores the "
            "first frame number): shift the times",
        )
    first_index = round(start)
    offsets = (np.asarray(times) * rate) - (first_index + np.arange(len(times)))
    if np.max(np.abs(offsets)) > grid_tolerance:
        raise FileFormatError(
            path, f"times are not evenly spaced at {rate:g} Hz: resample before writing a C3D"
        )
    return first_index + 1
