"""Length and angle units of data files, and the plausibility check of declared length units.

Inside casmocap every length is in metres and every angle in radians. Files declare their own
units: a TRC header has ``Units`` (``mm``, ``cm`` or ``m``), a C3D file has ``POINT:UNITS``, an
OpenSim ``.mot``/``.sto`` says ``inDegrees=yes|no``. The readers in :mod:`casmocap.io` convert with
the factors defined here, and nowhere else.

A declared unit can be wrong (a file exported in metres whose header still says ``mm``). Such a file
would silently give a subject one thousand times too small, so :func:`check_length_units` compares
the extent of the marker cloud, once converted, with the range a motion-capture volume can have and
raises :class:`~casmocap.errors.UnitsError` when they contradict each other.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import UnitsError

#: Smallest plausible extent [m] of a marker cloud (largest of its x, y, z ranges and of its largest
#: absolute coordinate): below it the data are evidently in a larger unit than declared.
MIN_PLAUSIBLE_EXTENT = 0.02
#: Largest plausible extent [m] of the marker cloud of one capture volume: above it the data are
#: evidently in a smaller unit than declared.
MAX_PLAUSIBLE_EXTENT = 100.0


class LengthUnit(Enum):
    """A length unit of marker data; the value is the symbol written in file headers."""

    MILLIMETRE = "mm"
    CENTIMETRE = "cm"
    METRE = "m"

    @property
    def symbol(self) -> str:
        """The symbol written in file headers: ``'mm'``, ``'cm'`` or ``'m'``."""
        return str(self.value)

    @property
    def per_metre(self) -> float:
        """How many of this unit make one metre (1000, 100 or 1; exact in floating point)."""
        return {LengthUnit.MILLIMETRE: 1000.0, LengthUnit.CENTIMETRE: 100.0, LengthUnit.METRE: 1.0}[
            self
        ]

    def to_metres(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Numbers in this unit to metres (a division by an exact integer: correctly rounded)."""
        return np.asarray(values, dtype=float) / self.per_metre

    def from_metres(self, values_in_metres: NDArray[np.float64]) -> NDArray[np.float64]:
        """Metres to numbers in this unit."""
        return np.asarray(values_in_metres, dtype=float) * self.per_metre


def parse_length_unit(text: str | LengthUnit, path: str | Path | None = None) -> LengthUnit:
    """The length unit named by ``text``.

    Args:
        text: ``'mm'``, ``'cm'``, ``'m'`` (also ``'millimeters'``, ``'metres'``, ..., any case), or a
            :class:`LengthUnit`.
        path: the file the text comes from, for the error message.

    Returns:
        The unit.

    Raises:
        UnitsError: the text names no supported length unit.
    """
    if isinstance(text, LengthUnit):
        return text
    key = str(text).strip().lower()
    aliases = {
        "mm": LengthUnit.MILLIMETRE,
        "millimeter": LengthUnit.MILLIMETRE,
        "millimeters": LengthUnit.MILLIMETRE,
        "millimetre": LengthUnit.MILLIMETRE,
        "millimetres": LengthUnit.MILLIMETRE,
        "cm": LengthUnit.CENTIMETRE,
        "centimeter": LengthUnit.CENTIMETRE,
        "centimeters": LengthUnit.CENTIMETRE,
        "centimetre": LengthUnit.CENTIMETRE,
        "centimetres": LengthUnit.CENTIMETRE,
        "m": LengthUnit.METRE,
        "meter": LengthUnit.METRE,
        "meters": LengthUnit.METRE,
        "metre": LengthUnit.METRE,
        "metres": LengthUnit.METRE,
    }
    try:
        return aliases[key]
    except KeyError:
        raise UnitsError(
            path if path is not None else "<units>",
            f"unknown length unit {text!r}: use 'mm', 'cm' or 'm' (pass units=... to override "
            "what the file declares)",
        ) from None


def marker_cloud_extent(points_in_metres: NDArray[np.float64]) -> float | None:
    """Size [m] of a marker cloud: the largest of its x, y, z ranges and its largest |coordinate|.

    Args:
        points_in_metres: (..., 3) [m]; NaN samples are ignored.

    Returns:
        The extent [m], or None when no sample is finite.
    """
    pts = np.asarray(points_in_metres, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return None
    ranges = pts.max(axis=0) - pts.min(axis=0)
    return float(max(ranges.max(), np.abs(pts).max()))


def check_length_units(
    points_in_metres: NDArray[np.float64],
    unit: LengthUnit,
    path: str | Path,
    *,
    declared: bool,
) -> None:
    """Raise when the converted marker cloud is too small or too large for a capture volume.

    Args:
        points_in_metres: (n_frames, n_markers, 3) [m], converted with ``unit``; NaN where missing.
        unit: the unit the file's numbers were taken to be in.
        path: the file, for the error message.
        declared: True when ``unit`` is what the file declares, False when the caller chose it.

    Raises:
        UnitsError: the extent lies outside
            [:data:`MIN_PLAUSIBLE_EXTENT`, :data:`MAX_PLAUSIBLE_EXTENT`].
    """
    extent = marker_cloud_extent(points_in_metres)
    if extent is None:
        return
    origin = "declared by the file" if declared else "given by units="
    raw = extent * unit.per_metre
    if extent < MIN_PLAUSIBLE_EXTENT:
        guess = _closest_plausible_unit(raw)
        raise UnitsError(
            path,
            f"units '{unit.symbol}' ({origin}) make the marker cloud only {extent:.3g} m across "
            f"(its numbers span {raw:.3g} units): the data look like they are in '{guess}'. "
            f"Pass units='{guess}' to read them as such, or check_units=False to keep "
            f"'{unit.symbol}'.",
        )
    if extent > MAX_PLAUSIBLE_EXTENT:
        guess = _closest_plausible_unit(raw)
        raise UnitsError(
            path,
            f"units '{unit.symbol}' ({origin}) make the marker cloud {extent:.3g} m across "
            f"(its numbers span {raw:.3g} units): the data look like they are in '{guess}'. "
            f"Pass units='{guess}' to read them as such, or check_units=False to keep "
            f"'{unit.symbol}'.",
        )


def _closest_plausible_unit(raw_extent: float) -> str:
    """The unit that would put a cloud spanning ``raw_extent`` file units nearest 2 m across."""
    typical_extent = 2.0  # [m] a person walking through a lab volume
    best = min(
        LengthUnit,
        key=lambda u: abs(np.log10(max(raw_extent / u.per_metre, 1e-300) / typical_extent)),
    )
    return best.symbol
