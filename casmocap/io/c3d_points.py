"""The 3D points of a C3D file, as stored, extracted with ezc3d.

C3D is the binary exchange format of motion-capture systems (https://www.c3d.org). Its POINT group
describes the 3D points: ``RATE`` [Hz], ``UNITS`` (``mm`` mostly), ``LABELS`` (255 at most per
parameter, continued in ``LABELS2``, ``LABELS3``... for larger sets), and optionally ``ANGLES``,
``FORCES``, ``MOMENTS``, ``POWERS``, ``SCALARS``, ``REACTIONS`` that list the labels of points which
are model outputs (joint angles, moments...) stored as points but not markers. Each point sample
has a residual, and the format marks an invalid sample with a negative residual. ``TRIAL:ACTUAL_START_FIELD`` holds the number of the first
frame (1-based, as two 16-bit words: low, high).

This module turns one file into a :class:`RawC3DPoints` of plain arrays, with no interpretation
beyond the file's own parameters, so that it can run in a separate process (ezc3d is native code
and a malformed file can crash it) and be sent back as an ``.npz`` file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import FileFormatError

#: POINT parameters that list labels of computed quantities stored as points (not markers).
COMPUTED_POINT_PARAMETERS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
_WORD = 65536  # C3D stores 32-bit frame numbers as two 16-bit words
_BLOCK = 512  # bytes per C3D block
_PROCESSOR_MIPS = 86


@dataclass(frozen=True)
class RawC3DPoints:
    """The POINT section of a C3D file.

    Attributes:
        labels: label of each stored point, stripped (n_points,); '' when the file has none.
        values: (n_frames, n_points, 3) coordinates in ``units``; NaN where ezc3d found them invalid.
        residuals: (n_frames, n_points); negative = invalid sample.
        units: POINT:UNITS, stripped, or '' when absent.
        rate: POINT:RATE [Hz].
        first_frame: TRIAL:ACTUAL_START_FIELD (1-based), or 0 when absent.
        declared_frames: frame count the file header declares (last - first + 1), or -1 when it
            cannot say (more than 65535 frames and no TRIAL fields).
        computed_labels: labels listed in POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS.
    """

    labels: tuple[str, ...]
    values: NDArray[np.float64]
    residuals: NDArray[np.float64]
    units: str
    rate: float
    first_frame: int
    declared_frames: int
    computed_labels: tuple[str, ...]

    def save_npz(self, path: str | Path) -> None:
        """Store as an ``.npz`` file (no pickles), for :meth:`load_npz`."""
        np.savez(
            path,
            labels=np.array(self.labels, dtype=str),
            values=self.values,
            residuals=self.residuals,
            units=np.array(self.units),
            rate=np.array(self.rate),
            first_frame=np.array(self.first_frame),
            declared_frames=np.array(self.declared_frames),
            computed_labels=np.array(self.computed_labels, dtype=str),
        )

    @classmethod
    def load_npz(cls, path: str | Path) -> RawC3DPoints:
        with np.load(path, allow_pickle=False) as data:
            return cls(
                labels=tuple(str(s) for s in data["labels"]),
                values=data["values"],
                residuals=data["residuals"],
                units=str(data["units"]),
                rate=float(data["rate"]),
                first_frame=int(data["first_frame"]),
                declared_frames=int(data["declared_frames"]),
                computed_labels=tuple(str(s) for s in data["computed_labels"]),
            )


def extract_points(path: str | Path) -> RawC3DPoints:
    """Parse a C3D file with ezc3d (in this process) and return its points.

    Raises:
        FileFormatError: ezc3d cannot parse the file, a POINT parameter is missing or malformed, or
            the file holds fewer frames than its header declares (truncated).
    """
    import ezc3d

    if not Path(path).is_file():
        raise FileFormatError(path, "no such file")
    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises OSError, RuntimeError, ValueError... for bad files
        raise FileFormatError(path, f"not a readable C3D file ({exc})") from None
    try:
        return _points_of(c3d, path)
    except FileFormatError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        what = f"missing parameter {exc}" if isinstance(exc, KeyError) else str(exc)
        raise FileFormatError(path, f"malformed C3D POINT section: {what}") from None


def _points_of(c3d: object, path: str | Path) -> RawC3DPoints:
    parameters = c3d["parameters"]  # type: ignore[index]
    point = parameters["POINT"]
    data = c3d["data"]  # type: ignore[index]
    stored = np.asarray(data["points"], dtype=float)  # (4, n_points, n_frames)
    n_points, n_frames = stored.shape[1], stored.shape[2]
    residuals = np.asarray(data["meta_points"]["residuals"], dtype=float).reshape(
        n_points, n_frames
    )

    labels = _labels(point, n_points)
    rate = _first_number(point, "RATE")
    if rate is None or not np.isfinite(rate) or rate <= 0:
        raise FileFormatError(path, "POINT:RATE is missing or not a positive number")
    units_value = point.get("UNITS", {}).get("value", [])
    units = str(units_value[0]).strip() if len(units_value) else ""

    declared_frames = _declared_frames(path, parameters)
    if declared_frames is not None and n_frames < declared_frames:
        raise FileFormatError(
            path,
            f"truncated: the header declares {declared_frames} frames but the file holds "
            f"{n_frames}",
        )
    computed: list[str] = []
    for name in COMPUTED_POINT_PARAMETERS:
        values = point.get(name, {}).get("value", [])
        computed.extend(str(v).strip() for v in values if str(v).strip())

    values = stored[:3].transpose(2, 1, 0).copy()
    values[(residuals < 0).T] = np.nan
    return RawC3DPoints(
        labels=labels,
        values=values,
        residuals=residuals.T.copy(),
        units=units,
        rate=float(rate),
        first_frame=_start_field(parameters),
        declared_frames=-1 if declared_frames is None else declared_frames,
        computed_labels=tuple(computed),
    )


def _declared_frames(path: str | Path, parameters: dict) -> int | None:
    """Frame count declared by the file's own header block (ezc3d adjusts its copy of the header
    to the frames it could read, so a truncated file must be judged from the bytes).

    The header block holds 16-bit words: word 4 the first frame, word 5 the last frame (1-based).
    Their byte order is the processor type of the parameter section's 4th byte (84 Intel, 85 DEC:
    little-endian; 86 MIPS: big-endian). A last frame of 65535 means "more than fits": then
    TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD tell, when present.
    """
    with open(path, "rb") as handle:
        header = handle.read(_BLOCK)
        parameter_block = header[0] if header else 0
        handle.seek(max(parameter_block - 1, 0) * _BLOCK)
        parameter_head = handle.read(4)
    if len(header) < _BLOCK or len(parameter_head) < 4:
        return None
    order: Literal["big", "little"] = "big" if parameter_head[3] == _PROCESSOR_MIPS else "little"
    first = int.from_bytes(header[6:8], order)
    last = int.from_bytes(header[8:10], order)
    if last == _WORD - 1:
        end_words = parameters.get("TRIAL", {}).get("ACTUAL_END_FIELD", {}).get("value", [])
        if len(end_words) == 0:
            return None
        last = int(end_words[0]) % _WORD + _WORD * (
            int(end_words[1]) % _WORD if len(end_words) > 1 else 0
        )
        first = _start_field(parameters) or first
    return last - first + 1


def _labels(point: dict, n_points: int) -> tuple[str, ...]:
    labels: list[str] = []
    suffix = 1
    while True:
        key = "LABELS" if suffix == 1 else f"LABELS{suffix}"
        if key not in point:
            break
        labels.extend(str(v).strip() for v in point[key]["value"])
        suffix += 1
    labels = labels[:n_points]
    return tuple(labels + [""] * (n_points - len(labels)))


def _first_number(group: dict, key: str) -> float | None:
    values = group.get(key, {}).get("value", [])
    return float(values[0]) if len(values) else None


def _start_field(parameters: dict) -> int:
    words = parameters.get("TRIAL", {}).get("ACTUAL_START_FIELD", {}).get("value", [])
    if len(words) == 0:
        return 0
    low = int(words[0]) % _WORD
    high = int(words[1]) % _WORD if len(words) > 1 else 0
    return low + _WORD * high
