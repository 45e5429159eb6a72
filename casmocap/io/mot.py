"""OpenSim motion and storage files (.mot, .sto): coordinate values over time.

Both are text: a header closed by a line ``endheader``, then a line of tab-separated column labels
starting with ``time``, then one row of numbers per sample. Header variants accepted:

- version 1 (``.mot`` from OpenSim's tools): a name line, ``version=1``, ``nRows``, ``nColumns``,
  ``inDegrees=yes|no``, optional comment lines;
- version 3 (``.sto`` from OpenSim 4's STOFileAdapter): ``DataType=double``, ``version=3``,
  ``OpenSimVersion=...`` and usually no ``inDegrees`` line;
- the legacy SIMM motion header (``# SIMM Motion File Header:``, ``datacolumns``, ``range``) of
  OpenSim 1-2 outputs, without ``inDegrees``.

Line endings LF, CRLF or CR; numbers padded with spaces; trailing tabs.

Degrees or radians: ``in_degrees=`` decides when given; else the header's ``inDegrees``; without
one, a version >= 2 header (OpenSim 4's STO) means radians (so are the ground-truth
``coordinates.sto`` files of the shared data, whose README states this rule), and a SIMM motion
header means degrees (SIMM motion files hold angles in degrees; the OpenSim IK reference
``std_subject01_walk1_ik.mot`` is one). Anything else is ambiguous and raises, unless no column is
rotational.

Which columns are rotational, hence converted: the ``rotational=`` argument, as described in
:mod:`casmocap.io.angles` (a Model, a set of names, a predicate, or the default name rule).

Repeated column labels (the Gait2392 reference ``ik.mot`` names both feet's ground reactions
``ground_force_vx``...) are kept: the second one is renamed ``ground_force_vx#2`` and a warning
says so.

All numeric columns except ``time`` are returned (marker-location columns included); ``columns=``
selects some by name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from casmocap.errors import CoordinateError, FileFormatError
from casmocap.io.angles import RotationalSpec, rotational_rule
from casmocap.io.atomic import write_text_atomic
from casmocap.io.text import is_blank, parse_number, read_lines, split_fields
from casmocap.motion import Motion

if TYPE_CHECKING:
    from casmocap.model.model import Model


class DegreesSource(Enum):
    """Where the degrees-or-radians decision of a read came from."""

    ARGUMENT = "in_degrees argument"
    HEADER = "inDegrees header line"
    VERSION_DEFAULT = "no inDegrees in a version >= 2 header: radians"
    SIMM_HEADER = "SIMM motion header: degrees"
    NO_ROTATIONAL_COLUMN = "no rotational column: nothing to convert"


@dataclass(frozen=True)
class MotionReadReport:
    """What :func:`read_mot_with_report` found and did.

    Attributes:
        path: the file.
        header: header ``key=value`` pairs, in file order.
        in_degrees: whether rotational columns were read as degrees.
        degrees_source: what decided ``in_degrees``.
        rotational_columns: columns treated as rotational (converted when ``in_degrees``).
        declared_rows: the header's nRows, or None.
        warnings: anything surprising that did not stop the read.
    """

    path: str
    header: tuple[tuple[str, str], ...]
    in_degrees: bool
    degrees_source: DegreesSource
    rotational_columns: tuple[str, ...]
    declared_rows: int | None
    warnings: tuple[str, ...] = ()


class MotionRead(NamedTuple):
    """A motion read from a file, with the report of how it was read."""

    motion: Motion
    report: MotionReadReport


def read_mot(
    path: str | Path,
    *,
    in_degrees: bool | None = None,
    rotational: RotationalSpec = None,
    model: Model | None = None,
    columns: Sequence[str] | None = None,
    check_row_count: bool = True,
) -> Motion:
    """Read a .mot or .sto file into a Motion in SI units (rotations in radians).

    Args:
        path: the file.
        in_degrees: whether rotational columns are in degrees; None decides from the header (see
            the module documentation).
        rotational: which columns are rotational: a Model, a set of names or a predicate; None uses
            the default rule (see :mod:`casmocap.io.angles`).
        model: shorthand for ``rotational=model``.
        columns: names of the columns to return, in that order; None returns all but ``time``.
        check_row_count: raise when the header's nRows disagrees with the rows present.

    Returns:
        The motion: names, times [s], values (n_frames, n_columns) in rad or m.

    Raises:
        FileFormatError: no ``endheader``, no ``time`` column, wrong field count, non-numeric field,
            nRows mismatch, ambiguous degrees/radians.
        CoordinateError: a name of ``columns`` is not in the file.
    """
    return read_mot_with_report(
        path,
        in_degrees=in_degrees,
        rotational=rotational,
        model=model,
        columns=columns,
        check_row_count=check_row_count,
    ).motion


def read_mot_with_report(
    path: str | Path,
    *,
    in_degrees: bool | None = None,
    rotational: RotationalSpec = None,
    model: Model | None = None,
    columns: Sequence[str] | None = None,
    check_row_count: bool = True,
) -> MotionRead:
    """Like :func:`read_mot`, also returning the :class:`MotionReadReport`."""
    lines = read_lines(path)
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise FileFormatError(path, "no 'endheader' line: not an OpenSim .mot/.sto file")
    header = _header_pairs(lines[:end])
    labels, label_line = _column_labels(lines, end + 1, path)
    times, values = _rows(lines, label_line, len(labels), path)
    unique, warnings = _unique_labels(labels)
    names = tuple(unique[1:])

    declared_rows = _header_int(header, "nrows", path)
    if declared_rows is not None and declared_rows != len(times):
        message = f"header nRows is {declared_rows} but the file holds {len(times)} data rows"
        if check_row_count:
            raise FileFormatError(
                path, f"{message} (truncated file?); pass check_row_count=False to accept"
            )
        warnings.append(message)
    declared_columns = _header_int(header, "ncolumns", path)
    if declared_columns is not None and declared_columns != len(labels):
        warnings.append(
            f"header nColumns is {declared_columns} but {len(labels)} labels are present"
        )

    is_rotational = rotational_rule(_rotational_or_model(rotational, model, path))
    rotational_columns = tuple(n for n in names if is_rotational(n))
    simm_header = any("simm motion file header" in line.lower() for line in lines[:end])
    degrees, source = _degrees_decision(
        header,
        in_degrees,
        simm_header=simm_header,
        has_rotational=bool(rotational_columns),
        path=path,
    )
    if degrees and rotational_columns:
        index = [names.index(n) for n in rotational_columns]
        values[:, index] = np.radians(values[:, index])
    motion = Motion(names, times, values, source=str(path))
    if columns is not None:
        motion = _select(motion, columns, path)
    report = MotionReadReport(
        path=str(path),
        header=tuple(header),
        in_degrees=degrees,
        degrees_source=source,
        rotational_columns=rotational_columns,
        declared_rows=declared_rows,
        warnings=tuple(warnings),
    )
    return MotionRead(motion, report)


def _rotational_or_model(
    rotational: RotationalSpec, model: Model | None, path: str | Path
) -> RotationalSpec:
    if model is None:
        return rotational
    if rotational is not None:  # a call mistake, not a data problem
        raise TypeError(f"{path}: give either rotational= or model=, not both")
    return model


def _header_pairs(lines: Sequence[str]) -> list[tuple[str, str]]:
    pairs = []
    for line in lines:
        text = line.strip()
        if "=" in text:
            key, _, value = text.partition("=")
            pairs.append((key.strip(), value.strip()))
    return pairs


def _header_value(header: Sequence[tuple[str, str]], key: str) -> str | None:
    for k, v in header:
        if k.lower() == key:
            return v
    return None


def _header_int(header: Sequence[tuple[str, str]], key: str, path: str | Path) -> int | None:
    text = _header_value(header, key)
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise FileFormatError(path, f"header {key} value {text!r} is not a whole number") from None


def _degrees_decision(
    header: Sequence[tuple[str, str]],
    in_degrees: bool | None,
    *,
    simm_header: bool,
    has_rotational: bool,
    path: str | Path,
) -> tuple[bool, DegreesSource]:
    if in_degrees is not None:
        return bool(in_degrees), DegreesSource.ARGUMENT
    flag = _header_value(header, "indegrees")
    if flag is not None:
        if flag.lower() in ("yes", "true", "1"):
            return True, DegreesSource.HEADER
        if flag.lower() in ("no", "false", "0"):
            return False, DegreesSource.HEADER
        raise FileFormatError(path, f"header inDegrees={flag!r}: expected yes or no")
    version = _header_int(header, "version", path)
    if version is not None and version >= 2:
        return False, DegreesSource.VERSION_DEFAULT
    if simm_header:
        return True, DegreesSource.SIMM_HEADER
    if not has_rotational:
        return False, DegreesSource.NO_ROTATIONAL_COLUMN
    raise FileFormatError(
        path,
        "the header does not say whether angles are in degrees (no inDegrees line, no version >= 2,"
        " not a SIMM motion header): pass in_degrees=True or in_degrees=False",
    )


def _column_labels(lines: Sequence[str], start: int, path: str | Path) -> tuple[list[str], int]:
    index = start
    while index < len(lines) and is_blank(lines[index]):
        index += 1
    if index >= len(lines):
        raise FileFormatError(path, "no column labels after 'endheader'", line=index)
    labels = split_fields(lines[index])
    while labels and not labels[-1]:
        labels.pop()
    number = index + 1
    if not labels or labels[0].lower() != "time":
        raise FileFormatError(path, "the first column label must be 'time'", line=number)
    if any(not label for label in labels):
        raise FileFormatError(path, "an empty column label among the labels", line=number)
    return labels, index + 1


def _unique_labels(labels: Sequence[str]) -> tuple[list[str], list[str]]:
    """Rename repeated labels ``name#2``, ``name#3``...; also return the warnings to report."""
    seen: dict[str, int] = {}
    unique: list[str] = []
    renamed: list[str] = []
    for label in labels:
        count = seen.get(label, 0) + 1
        seen[label] = count
        if count == 1:
            unique.append(label)
            continue
        new = f"{label}#{count}"
        while new in labels or new in unique:
            count += 1
            new = f"{label}#{count}"
        unique.append(new)
        renamed.append(new)
    warnings = [f"repeated column labels renamed: {', '.join(renamed)}"] if renamed else []
    return unique, warnings


def _rows(
    lines: Sequence[str], start: int, n_columns: int, path: str | Path
) -> tuple[np.ndarray, np.ndarray]:
    rows: list[list[float]] = []
    row_lines: list[int] = []
    for index in range(start, len(lines)):
        if is_blank(lines[index]):
            continue
        number = index + 1
        fields = split_fields(lines[index])
        while fields and not fields[-1]:
            fields.pop()
        if len(fields) != n_columns:
            raise FileFormatError(
                path,
                f"{len(fields)} fields where the labels name {n_columns} columns "
                "(truncated line or missing values?)",
                line=number,
            )
        if any(not f for f in fields):
            raise FileFormatError(path, "a blank field; write NaN for a missing value", line=number)
        try:
            if "_" in lines[index]:
                raise ValueError
            rows.append([float(f) for f in fields])
        except ValueError:
            rows.append(
                [parse_number(f, path, number, f"column {k + 1}") for k, f in enumerate(fields)]
            )
        row_lines.append(number)
    if not rows:
        raise FileFormatError(path, "no data rows after the column labels", line=len(lines))
    data = np.array(rows)
    infinite = np.argwhere(np.isinf(data))
    if len(infinite):
        row, col = infinite[0]
        raise FileFormatError(path, f"column {col + 1} is infinite", line=row_lines[row])
    times = data[:, 0]
    if not np.isfinite(times).all():
        raise FileFormatError(
            path, "time is NaN", line=row_lines[int(np.flatnonzero(~np.isfinite(times))[0])]
        )
    back = np.flatnonzero(np.diff(times) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise FileFormatError(
            path, f"time {times[k]!r} does not increase after {times[k - 1]!r}", line=row_lines[k]
        )
    return times, data[:, 1:]


def _select(motion: Motion, columns: Sequence[str], path: str | Path) -> Motion:
    missing = [c for c in columns if c not in motion.names]
    if missing:
        raise CoordinateError(
            f"{path}: no column {missing[0]!r} (the file has {len(motion.names)} columns: "
            f"{', '.join(motion.names[:8])}{', ...' if len(motion.names) > 8 else ''})",
            coordinate=missing[0],
        )
    index = [motion.names.index(c) for c in columns]
    return Motion(tuple(columns), motion.times, motion.values[:, index], source=motion.source)


def write_mot(
    path: str | Path,
    motion: Motion,
    *,
    in_degrees: bool = True,
    rotational: RotationalSpec = None,
    model: Model | None = None,
    name: str = "Coordinates",
    info: Sequence[tuple[str, str]] = (),
) -> None:
    """Write a motion as an OpenSim version-1 .mot file, atomically.

    Args:
        path: the file to write (replaced if it exists).
        motion: values in rad / m.
        in_degrees: write rotational columns in degrees and ``inDegrees=yes`` (OpenSim's habit);
            False writes radians and ``inDegrees=no``.
        rotational: which columns are rotational (as for :func:`read_mot`).
        model: shorthand for ``rotational=model``.
        name: the first header line.
        info: more ``key=value`` header lines (after OpenSim's own; OpenSim ignores keys it does
            not know), e.g. the settings of the solve that made the motion.

    Raises:
        FileFormatError: a column name is empty, holds a tab or line break, or is ``time``; an
            ``info`` key is empty or holds ``=`` or a line break, or a value holds a line break.
    """
    for key, value in info:
        if not key or "=" in key or any(c in key + value for c in "\r\n") or key.strip().lower() == "endheader":
            raise FileFormatError(path, f"header line {key!r}={value!r} cannot be written")
    for column in motion.names:
        if not column or any(c in column for c in "\t\r\n") or column.lower() == "time":
            raise FileFormatError(path, f"column name {column!r} cannot be written")
    values = np.array(motion.values, dtype=float)
    if in_degrees:
        is_rotational = rotational_rule(_rotational_or_model(rotational, model, path))
        index = [k for k, n in enumerate(motion.names) if is_rotational(n)]
        values[:, index] = np.degrees(values[:, index])
    header = [
        name.replace("\n", " "),
        "version=1",
        f"nRows={motion.n_frames}",
        f"nColumns={len(motion.names) + 1}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        *(f"{key}={value}" for key, value in info),
        "endheader",
        "\t".join(("time", *motion.names)),
    ]
    body = [
        "\t".join(map(_number, (t, *row))) for t, row in zip(motion.times.tolist(), values.tolist())
    ]
    write_text_atomic(path, "\n".join(header + body) + "\n")


def _number(value: float) -> str:
    """Shortest text that reads back as exactly ``value``; ``NaN`` for a missing value."""
    return "NaN" if value != value else repr(value)
