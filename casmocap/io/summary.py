"""A JSON-ready description of marker trajectories, as printed by ``casmocap info``."""

from __future__ import annotations

import math
from typing import Any

from casmocap.io.samples import MarkerReadReport
from casmocap.motion import MarkerTrajectories


def marker_summary(
    trajectories: MarkerTrajectories, report: MarkerReadReport | None = None
) -> dict[str, Any]:
    """Describe trajectories: counts, rate, units, time span, missing data per marker.

    Args:
        trajectories: the markers.
        report: the reader's report, for what only the file knows (its units, format, rules).

    Returns:
        A dict of plain JSON types: ``markers`` (count), ``frames``, ``rate`` [Hz] (None if
        unknown), ``units`` (as declared by the file, else the unit read in; ``'m'`` without a
        report), ``start``, ``end`` [s] (None without frames), ``marker_names``,
        ``missing_fraction`` (marker name -> fraction of frames missing), ``missing_overall``;
        with a report also ``source``, ``format``, ``units_read``, ``axes``, ``declared_frames``,
        ``zeros_as_missing``, ``zero_samples_converted``, ``skipped_labels``, ``warnings``.
    """
    missing = trajectories.missing_fraction()
    rate = trajectories.rate
    summary: dict[str, Any] = {
        "source": trajectories.source,
        "markers": trajectories.n_markers,
        "frames": trajectories.n_frames,
        "rate": None if rate is None or not math.isfinite(rate) else float(rate),
        "units": "m",
        "start": float(trajectories.times[0]) if trajectories.n_frames else None,
        "end": float(trajectories.times[-1]) if trajectories.n_frames else None,
        "marker_names": list(trajectories.names),
        "missing_fraction": {n: float(f) for n, f in zip(trajectories.names, missing)},
        "missing_overall": float(missing.mean()) if trajectories.n_markers else 0.0,
    }
    if report is not None:
        summary.update(
            {
                "source": report.path,
                "format": report.file_format.value,
                "units": report.declared_units or report.units,
                "units_read": report.units,
                "axes": report.axes,
                "declared_frames": report.declared_frames,
                "zeros_as_missing": report.zeros_as_missing,
                "zero_samples_converted": report.zero_samples_converted,
                "skipped_labels": list(report.skipped_labels),
                "warnings": list(report.warnings),
            }
        )
    return summary
