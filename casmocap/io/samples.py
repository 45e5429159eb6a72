"""From the numbers in a marker file to positions in metres in the model's world: the shared rules.

Every marker reader (TRC, C3D) ends the same way, in :func:`condition_marker_samples`:

1. A sample is missing when any of its coordinates is NaN (NaN, blank field, C3D residual < 0).
2. With ``zeros_as_missing`` (the default), a sample whose three coordinates are exactly 0 is also
   missing: several vendors and converters write (0, 0, 0) for "not seen" (the TRC twin of
   ``test_walking.c3d`` in OpenSim's tests does). A real marker at the exact lab origin to the last
   bit is far less likely than a gap; the count of converted samples is reported so a caller can see
   the rule acted, and ``zeros_as_missing=False`` keeps such samples.
3. Numbers are scaled to metres with the declared unit, or with the caller's ``units=`` override,
   and the result is checked for plausibility (:func:`casmocap.io.units.check_length_units`).
4. Axes are re-expressed in world axes with the caller's explicit axes string (never guessed).

What was done is returned as a :class:`MarkerReadReport` next to the trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from casmocap.io.axes import AxisMap
from casmocap.io.units import LengthUnit, check_length_units
from casmocap.motion import MarkerTrajectories


class MarkerFileFormat(Enum):
    """Marker file formats casmocap reads and writes."""

    TRC = "trc"
    C3D = "c3d"


@dataclass(frozen=True)
class MarkerReadReport:
    """What a marker reader found and did.

    Attributes:
        path: the file read.
        file_format: TRC or C3D.
        declared_units: the unit symbol the file declares (``'mm'``, ``'m'``, ...), or None.
        units: the unit the numbers were read in (declared, or the ``units=`` override).
        axes: the axes string applied (``'XYZ'`` = none).
        rate: sampling rate [Hz] as declared by the file.
        frames: data frames read.
        declared_frames: frame count the header declares (TRC NumFrames, C3D header), or None.
        markers: markers read.
        missing_in_file: samples (frame, marker) the file marks missing (NaN, blank, residual < 0).
        zeros_as_missing: whether the (0, 0, 0) rule was on.
        zero_samples_converted: samples (0, 0, 0) turned into missing by that rule.
        skipped_labels: C3D point labels not read as markers (computed angles/forces/..., blank).
        warnings: anything surprising that did not stop the read (e.g. NumFrames disagrees).
    """

    path: str
    file_format: MarkerFileFormat
    declared_units: str | None
    units: str
    axes: str
    rate: float
    frames: int
    declared_frames: int | None
    markers: int
    missing_in_file: int
    zeros_as_missing: bool
    zero_samples_converted: int
    skipped_labels: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


class MarkerRead(NamedTuple):
    """Trajectories read from a file, with the report of how they were read."""

    trajectories: MarkerTrajectories
    report: MarkerReadReport


@dataclass(frozen=True)
class ConditionedSamples:
    """Positions in metres and world axes, with the counts of :func:`condition_marker_samples`.

    Attributes:
        positions_in_world: (n_frames, n_markers, 3) [m], NaN where missing.
        missing_in_file: samples already missing in the file.
        zero_samples_converted: (0, 0, 0) samples turned into missing.
    """

    positions_in_world: NDArray[np.float64]
    missing_in_file: int
    zero_samples_converted: int


def condition_marker_samples(
    values_in_file: NDArray[np.float64],
    *,
    unit: LengthUnit,
    unit_declared: bool,
    axes: AxisMap,
    zeros_as_missing: bool,
    check_units: bool,
    path: str | Path,
) -> ConditionedSamples:
    """Apply the missing-sample rules, the length unit and the axes to a file's marker numbers.

    Args:
        values_in_file: (n_frames, n_markers, 3) numbers as stored, in ``unit``; NaN where missing.
        unit: the unit of the numbers.
        unit_declared: True when ``unit`` is the file's declaration (for the error message).
        axes: file axes -> world axes.
        zeros_as_missing: turn exact (0, 0, 0) samples into missing ones.
        check_units: check the converted cloud is plausible for a capture volume.
        path: the file, for error messages.

    Returns:
        The conditioned positions and the counts.

    Raises:
        UnitsError: ``check_units`` and the unit contradicts the data.
    """
    values = np.array(values_in_file, dtype=float)
    missing = ~np.isfinite(values).all(axis=2)  # NaN or +-inf: a missing sample, never a value
    values[missing] = np.nan
    zeros = (values == 0.0).all(axis=2) if zeros_as_missing else np.zeros(missing.shape, bool)
    values[zeros] = np.nan
    positions = unit.to_metres(values)
    if check_units:
        check_length_units(positions, unit, path, declared=unit_declared)
    return ConditionedSamples(
        positions_in_world=axes.points_file_to_world(positions),
        missing_in_file=int(missing.sum()),
        zero_samples_converted=int(zeros.sum()),
    )


def file_values_from_positions(
    positions_in_world: NDArray[np.float64], *, unit: LengthUnit, axes: AxisMap
) -> NDArray[np.float64]:
    """Inverse of the unit and axes steps: world positions [m] (..., 3) to file numbers in ``unit``."""
    return unit.from_metres(axes.points_world_to_file(positions_in_world))
