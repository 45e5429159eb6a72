"""Subject calibration: scaling a generic model to a subject."""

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
    "MeasurementFactor",
    "PairMeasure",
    "ScaleFactors",
    "frame_range",
    "measurement_factors",
    "merge_markers",
    "scale_factors",
    "scale_model",
]
