"""TRC marker files (Motion Analysis "Track Row Column", as read and written by OpenSim).

A TRC file is tab-separated text: five header lines, then one row per frame::

    PathFileType  4  (X/Y/Z)  <name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    <values of those keys>
    Frame#  Time  <marker 1>  <blank>  <blank>  <marker 2> ...
    <blank> <blank> X1  Y1  Z1  X2  Y2  Z2 ...
    <optional blank line>
    1  0.000  x1  y1  z1  x2 ...

Dialects met in practice and accepted here: CRLF or CR line endings; header values padded with
spaces; marker names separated by one, two or three tabs, with or without a leading extra tab;
trailing tabs and empty trailing columns; numbers in E-format; missing samples written as blank
fields, as ``NaN``/``nan``/``NAN`` (possibly padded with spaces), or as (0, 0, 0) (see
:mod:`casmocap.io.samples`); a NumFrames that disagrees with the rows present (the rows are
authoritative; the disagreement is reported as a warning).

The sampling rate is the header's DataRate; times are the file's Time column. Lengths are converted
from the header's Units (or the caller's ``units=``) to metres; axes are re-expressed with the
caller's axes string (:mod:`casmocap.io.axes`).

The writer follows the layout of OpenSim 4's own TRC writer (``TRCFileAdapter::extendWrite``:
tab-separated, the five header lines, a blank line, ``Frame#`` counted from 1). Missing samples are
written ``NaN``: OpenSim 4 reads each field with ``std::stod``, which accepts ``NaN`` in any case,
and its own writer prints missing samples as ``nan``. Numbers are written with Python's shortest
round-trip representation, so a file written in metres reads back bit for bit and one written in
millimetres to within one rounding of the unit scaling (~1e-16 m).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from casmocap.errors import FileFormatError
from casmocap.io.atomic import write_text_atomic
from casmocap.io.axes import AxisMap
from casmocap.io.samples import (
    MarkerFileFormat,
    MarkerRead,
    MarkerReadReport,
    condition_marker_samples,
    file_values_from_positions,
)
from casmocap.io.text import is_blank, parse_number, read_lines, split_fields
from casmocap.io.units import LengthUnit, parse_length_unit
from casmocap.motion import MarkerTrajectories

#: Header keys of TRC line 2, in order (OpenSim requires exactly these).
HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)
_HEADER_LINES = 5
_LEADING_COLUMNS = 2  # Frame#, Time


def read_trc(
    path: str | Path,
    *,
    units: str | LengthUnit | None = None,
    axes: str | AxisMap = "XYZ",
    zeros_as_missing: bool = True,
    check_units: bool = True,
) -> MarkerTrajectories:
    """Read a TRC file into marker trajectories in metres and world axes.

    Args:
        path: the .trc file.
        units: length unit of the numbers, overriding the header's Units (``'mm'``, ``'cm'``,
            ``'m'``); None uses the header.
        axes: file axes -> world axes (see :mod:`casmocap.io.axes`); ``'XYZ'`` keeps them.
        zeros_as_missing: read (0, 0, 0) samples as missing (see :mod:`casmocap.io.samples`).
        check_units: raise UnitsError when the unit makes the marker cloud implausibly small or
            large.

    Returns:
        Trajectories: positions (n_frames, n_markers, 3) [m], NaN where missing; ``rate`` = DataRate.

    Raises:
        FileFormatError: malformed header, wrong column count, non-numeric field, truncated file.
        UnitsError: unknown unit, or a unit that contradicts the data.
    """
    return read_trc_with_report(
        path, units=units, axes=axes, zeros_as_missing=zeros_as_missing, check_units=check_units
    ).trajectories


def read_trc_with_report(
    path: str | Path,
    *,
    units: str | LengthUnit | None = None,
    axes: str | AxisMap = "XYZ",
    zeros_as_missing: bool = True,
    check_units: bool = True,
) -> MarkerRead:
    """Like :func:`read_trc`, also returning the :class:`~casmocap.io.samples.MarkerReadReport`."""
    lines = read_lines(path)
    header = _parse_header(lines, path)
    names = _parse_marker_names(lines, path, header.num_markers)
    times, values = _parse_rows(lines, path, len(names))

    declared_units = header.fields.get("Units")
    if units is not None:
        unit, unit_declared = parse_length_unit(units, path), False
    elif declared_units:
        unit, unit_declared = parse_length_unit(declared_units, path), True
    else:
        raise FileFormatError(
            path, "the header has no Units value: pass units='mm' (or 'm', 'cm')", line=3
        )
    axis_map = AxisMap.parse(axes)
    conditioned = condition_marker_samples(
        values,
        unit=unit,
        unit_declared=unit_declared,
        axes=axis_map,
        zeros_as_missing=zeros_as_missing,
        check_units=check_units,
        path=path,
    )
    warnings: list[str] = []
    if header.num_frames is not None and header.num_frames != len(times):
        warnings.append(
            f"header NumFrames is {header.num_frames} but the file holds {len(times)} data rows; "
            "the rows were read"
        )
    trajectories = MarkerTrajectories(
        names, times, conditioned.positions_in_world, source=str(path), rate=header.rate
    )
    report = MarkerReadReport(
        path=str(path),
        file_format=MarkerFileFormat.TRC,
        declared_units=declared_units or None,
        units=unit.symbol,
        axes=axis_map.spec,
        rate=header.rate,
        frames=len(times),
        declared_frames=header.num_frames,
        markers=len(names),
        missing_in_file=conditioned.missing_in_file,
        zeros_as_missing=zeros_as_missing,
        zero_samples_converted=conditioned.zero_samples_converted,
        warnings=tuple(warnings),
    )
    return MarkerRead(trajectories, report)


@dataclass(frozen=True)
class _Header:
    """Parsed TRC header lines 1-3: key -> value, DataRate [Hz], NumMarkers, NumFrames."""

    fields: dict[str, str]
    rate: float
    num_markers: int
    num_frames: int | None


def _header_tokens(line: str) -> list[str]:
    return [t for t in re.split(r"[\t ]+", line.strip()) if t]


def _parse_header(lines: Sequence[str], path: str | Path) -> _Header:
    if not lines[0].strip().startswith("PathFileType"):
        raise FileFormatError(
            path, "not a TRC file: the first line must start with 'PathFileType'", line=1
        )
    if len(lines) < _HEADER_LINES:
        raise FileFormatError(
            path, "truncated header: a TRC file has 5 header lines", line=len(lines)
        )
    keys = _header_tokens(lines[1])
    values = _header_tokens(lines[2])
    if len(keys) != len(values):
        raise FileFormatError(
            path, f"{len(keys)} header keys on line 2 but {len(values)} values on line 3", line=3
        )
    fields = dict(zip(keys, values))
    for key in ("DataRate", "NumMarkers"):
        if key not in fields:
            raise FileFormatError(
                path,
                f"header key '{key}' is missing from line 2 (expected {' '.join(HEADER_KEYS)})",
                line=2,
            )
    rate = parse_number(fields["DataRate"], path, 3, "DataRate")
    if not (math.isfinite(rate) and rate > 0):
        raise FileFormatError(
            path, f"DataRate {fields['DataRate']!r} must be a positive number", line=3
        )
    num_markers = _parse_count(fields["NumMarkers"], path, "NumMarkers")
    num_frames = (
        _parse_count(fields["NumFrames"], path, "NumFrames") if "NumFrames" in fields else None
    )
    return _Header(fields, rate, num_markers, num_frames)


def _parse_count(text: str, path: str | Path, key: str) -> int:
    try:
        count = int(text)
    except ValueError:
        raise FileFormatError(path, f"{key} {text!r} is not a whole number", line=3) from None
    if count < 0:
        raise FileFormatError(path, f"{key} {count} is negative", line=3)
    return count


def _parse_marker_names(
    lines: Sequence[str], path: str | Path, num_markers: int
) -> tuple[str, ...]:
    labels = [t for t in split_fields(lines[3]) if t]
    if (
        len(labels) < _LEADING_COLUMNS
        or labels[0].lower() != "frame#"
        or labels[1].lower() != "time"
    ):
        raise FileFormatError(
            path, "line 4 must start with the column labels 'Frame#' and 'Time'", line=4
        )
    names = tuple(labels[_LEADING_COLUMNS:])
    if len(names) != num_markers:
        raise FileFormatError(
            path,
            f"header NumMarkers is {num_markers} but line 4 names {len(names)} markers; "
            "fix NumMarkers or the marker labels",
            line=4,
        )
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise FileFormatError(path, f"duplicate marker names {duplicates}; rename them", line=4)
    components = [t for t in split_fields(lines[4]) if t]
    if len(components) != 3 * num_markers:
        raise FileFormatError(
            path,
            f"line 5 has {len(components)} coordinate labels (X1 Y1 Z1 ...) for {num_markers} "
            f"markers; expected {3 * num_markers}",
            line=5,
        )
    return names


def _parse_rows(
    lines: Sequence[str], path: str | Path, num_markers: int
) -> tuple[np.ndarray, np.ndarray]:
    expected = _LEADING_COLUMNS + 3 * num_markers
    times: list[float] = []
    rows: list[list[float]] = []
    row_lines: list[int] = []
    nan = float("nan")
    for index in range(_HEADER_LINES, len(lines)):
        line = lines[index]
        if is_blank(line):
            continue
        number = index + 1
        fields = split_fields(line)
        if len(fields) < expected:
            raise FileFormatError(
                path,
                f"{len(fields)} fields where Frame#, Time and 3 x {num_markers} coordinates make "
                f"{expected}: truncated line or missing columns",
                line=number,
            )
        if any(fields[expected:]):
            raise FileFormatError(
                path,
                f"{len(fields)} fields where Frame#, Time and 3 x {num_markers} coordinates make "
                f"{expected}: more data than markers named in the header",
                line=number,
            )
        times.append(parse_number(fields[1], path, number, "Time"))
        coordinates = fields[_LEADING_COLUMNS:expected]
        try:
            if "_" in line:
                raise ValueError
            rows.append([float(t) if t else nan for t in coordinates])
        except ValueError:
            rows.append([_field_value(t, path, number, k) for k, t in enumerate(coordinates)])
        row_lines.append(number)
    if not rows:
        raise FileFormatError(
            path, "no data rows after the header (truncated file?)", line=len(lines)
        )
    time_array = np.array(times)
    values = np.array(rows).reshape(len(rows), num_markers, 3)
    _check_times(time_array, row_lines, path)
    infinite = np.isinf(values)
    if infinite.any():
        frame, marker, _ = np.argwhere(infinite)[0]
        raise FileFormatError(
            path,
            f"marker {marker + 1}: infinite coordinate; write NaN if missing",
            line=row_lines[frame],
        )
    return time_array, values


def _field_value(text: str, path: str | Path, line: int, index: int) -> float:
    if not text:
        return float("nan")
    what = f"marker {index // 3 + 1} coordinate {'XYZ'[index % 3]}"
    return parse_number(text, path, line, what)


def _check_times(times: np.ndarray, row_lines: Sequence[int], path: str | Path) -> None:
    bad = np.flatnonzero(~np.isfinite(times))
    if len(bad):
        raise FileFormatError(path, "the Time field is NaN or blank", line=row_lines[bad[0]])
    steps = np.diff(times)
    not_increasing = np.flatnonzero(steps <= 0)
    if len(not_increasing):
        k = not_increasing[0] + 1
        raise FileFormatError(
            path,
            f"Time {times[k]!r} does not increase after {times[k - 1]!r}; times must increase "
            "strictly (write them with more digits)",
            line=row_lines[k],
        )


def write_trc(
    path: str | Path,
    trajectories: MarkerTrajectories,
    *,
    units: str | LengthUnit = "m",
    axes: str | AxisMap = "XYZ",
    rate: float | None = None,
) -> None:
    """Write marker trajectories to a TRC file that OpenSim 4 reads, atomically.

    Args:
        path: the .trc file to write (replaced if it exists).
        trajectories: positions [m] in world axes; NaN samples are written ``NaN`` (a sample at
            exactly (0, 0, 0) is written as such, and reads back as missing unless the reader is
            given ``zeros_as_missing=False``).
        units: unit of the numbers in the file (``'m'`` default, or ``'mm'``, ``'cm'``); written
            to the header's Units.
        axes: world axes -> file axes, with the same meaning as for :func:`read_trc` (the file's
            axes as seen from the world), so that reading with the same string gives back the
            trajectories.
        rate: DataRate [Hz] to declare; None uses ``trajectories.rate``.

    Raises:
        FileFormatError: no rate known (a single frame without ``rate=``), or a marker name holds
            a tab or line break.
        UnitsError: unknown unit.
    """
    unit = parse_length_unit(units, path)
    axis_map = AxisMap.parse(axes)
    data_rate = rate if rate is not None else trajectories.rate
    if data_rate is None or not (math.isfinite(data_rate) and data_rate > 0):
        raise FileFormatError(path, "no positive sampling rate known: pass rate=... [Hz]")
    for name in trajectories.names:
        if not name or any(c in name for c in "\t\r\n"):
            raise FileFormatError(path, f"marker name {name!r} is empty or holds a tab/line break")
    values = file_values_from_positions(trajectories.positions, unit=unit, axes=axis_map)
    n_frames, n_markers = trajectories.n_frames, trajectories.n_markers
    rate_text = _number(float(data_rate))
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(HEADER_KEYS),
        "\t".join(
            (rate_text, rate_text, str(n_frames), str(n_markers), unit.symbol, rate_text, "1")
        )
        + f"\t{n_frames}",
        "\t".join(["Frame#", "Time", *(f"{name}\t\t" for name in trajectories.names)]),
        "\t\t" + "\t".join(f"{c}{k + 1}" for k in range(n_markers) for c in "XYZ"),
        "",
    ]
    body = []
    flat = values.reshape(n_frames, 3 * n_markers).tolist()
    for frame, (time, row) in enumerate(zip(trajectories.times.tolist(), flat)):
        body.append("\t".join([str(frame + 1), _number(time), *map(_number, row)]))
    write_text_atomic(path, "\n".join(header + body) + "\n")


def _number(value: float) -> str:
    """Shortest text that reads back as exactly ``value``; ``NaN`` for missing."""
    return "NaN" if value != value else repr(value)
