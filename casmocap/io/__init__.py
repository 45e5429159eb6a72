"""File input and output: markers (TRC, C3D), motions (MOT/STO).

This package is the only place where units and axis conventions are converted: what comes out of a
reader is in metres, radians and seconds, in the model's world axes as told by the caller.

:func:`read_markers` / :func:`write_markers` pick the format from the file's suffix (``.trc``,
``.c3d``), :func:`read_motion` / :func:`write_motion` handle ``.mot`` and ``.sto``; the format
modules (:mod:`~casmocap.io.trc`, :mod:`~casmocap.io.c3d`, :mod:`~casmocap.io.mot`) document the
options. :func:`marker_summary` describes a marker file for ``casmocap info``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from casmocap.errors import FileFormatError
from casmocap.io.axes import AxesError, AxisMap
from casmocap.io.mot import (
    MotionRead,
    MotionReadReport,
    read_mot,
    read_mot_with_report,
    write_mot,
)
from casmocap.io.samples import MarkerFileFormat, MarkerRead, MarkerReadReport
from casmocap.io.summary import marker_summary
from casmocap.io.trc import read_trc, read_trc_with_report, write_trc
from casmocap.io.units import LengthUnit
from casmocap.motion import MarkerTrajectories, Motion

if TYPE_CHECKING:
    from casmocap.io.c3d import read_c3d, read_c3d_with_report, write_c3d

MARKER_SUFFIXES = (".trc", ".c3d")
MOTION_SUFFIXES = (".mot", ".sto")

__all__ = [
    "MARKER_SUFFIXES",
    "MOTION_SUFFIXES",
    "AxesError",
    "AxisMap",
    "LengthUnit",
    "MarkerFileFormat",
    "MarkerRead",
    "MarkerReadReport",
    "MotionRead",
    "MotionReadReport",
    "marker_summary",
    "read_c3d",
    "read_c3d_with_report",
    "read_markers",
    "read_markers_with_report",
    "read_mot",
    "read_mot_with_report",
    "read_motion",
    "read_trc",
    "read_trc_with_report",
    "write_c3d",
    "write_markers",
    "write_mot",
    "write_motion",
    "write_trc",
]


def _suffix(path: str | Path, supported: tuple[str, ...], what: str) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in supported:
        raise FileFormatError(
            path,
            f"unknown {what} file type {suffix or '(none)'!r}: supported are {', '.join(supported)}",
        )
    return suffix


def read_markers_with_report(path: str | Path, **options: Any) -> MarkerRead:
    """Read a .trc or .c3d file; ``options`` go to :func:`read_trc_with_report` or
    :func:`read_c3d_with_report`.

    Raises:
        FileFormatError: unknown suffix, or a malformed file.
    """
    if _suffix(path, MARKER_SUFFIXES, "marker") == ".trc":
        return read_trc_with_report(path, **options)
    from casmocap.io.c3d import read_c3d_with_report

    return read_c3d_with_report(path, **options)


def read_markers(path: str | Path, **options: Any) -> MarkerTrajectories:
    """Read a .trc or .c3d file into trajectories [m]; ``options`` as for the format's reader."""
    return read_markers_with_report(path, **options).trajectories


def write_markers(path: str | Path, trajectories: MarkerTrajectories, **options: Any) -> None:
    """Write a .trc or .c3d file; ``options`` go to :func:`write_trc` or :func:`write_c3d`."""
    if _suffix(path, MARKER_SUFFIXES, "marker") == ".trc":
        write_trc(path, trajectories, **options)
    else:
        from casmocap.io.c3d import write_c3d

        write_c3d(path, trajectories, **options)


def read_motion(path: str | Path, **options: Any) -> Motion:
    """Read a .mot or .sto file into a Motion in SI units; ``options`` as for :func:`read_mot`."""
    _suffix(path, MOTION_SUFFIXES, "motion")
    return read_mot(path, **options)


def write_motion(path: str | Path, motion: Motion, **options: Any) -> None:
    """Write a .mot or .sto file (OpenSim version 1); ``options`` as for :func:`write_mot`."""
    _suffix(path, MOTION_SUFFIXES, "motion")
    write_mot(path, motion, **options)


def __getattr__(name: str) -> Any:
    # the C3D reader (and ezc3d behind it) is imported when first used: a command on TRC files
    # does not pay for it at start-up
    if name in ("read_c3d", "read_c3d_with_report", "write_c3d"):
        from casmocap.io import c3d

        return getattr(c3d, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
