"""Subject calibration: scaling a generic model to a subject."""

from casmocap.calibration.placement import MarkerPlacement, average_static_frames, place_markers
from casmocap.calibration.scaling import (
    MeasurementFactor,
    PairMeasure,
    ScaleFactors,
    frame_range,
    measurement_factors,
    merge_markers,
    scale_factors,
    scale_model,
)

__all__ = [
    "MarkerPlacement",
    "MeasurementFactor",
    "PairMeasure",
    "ScaleFactors",
    "average_static_frames",
    "frame_range",
    "measurement_factors",
    "merge_markers",
    "place_markers",
    "scale_factors",
    "scale_model",
]
