"""Subject calibration: scaling a generic model to a subject."""

from casmocap.calibration.osim_subject import write_subject_osim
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
from casmocap.calibration.subject import (
    SubjectCalibration,
    calibrate_from_setup,
    calibrate_from_trials,
)

__all__ = [
    "MarkerPlacement",
    "MeasurementFactor",
    "PairMeasure",
    "ScaleFactors",
    "SubjectCalibration",
    "average_static_frames",
    "calibrate_from_setup",
    "calibrate_from_trials",
    "frame_range",
    "measurement_factors",
    "merge_markers",
    "place_markers",
    "scale_factors",
    "scale_model",
    "write_subject_osim",
]
