"""File input and output: markers (TRC, C3D), motions (MOT/STO).

This package is the only place where units and axis conventions are converted: what comes out of a
reader is in metres, radians and seconds, in the model's world axes as told by the caller.
"""

from casmocap.io.axes import AxesError, AxisMap
from casmocap.io.mot import MotionRead, MotionReadReport, read_mot, read_mot_with_report, write_mot
from casmocap.io.samples import MarkerFileFormat, MarkerRead, MarkerReadReport
from casmocap.io.trc import read_trc, read_trc_with_report, write_trc
from casmocap.io.units import LengthUnit

__all__ = [
    "AxesError",
    "AxisMap",
    "LengthUnit",
    "MarkerFileFormat",
    "MarkerRead",
    "MarkerReadReport",
    "MotionRead",
    "MotionReadReport",
    "read_mot",
    "read_mot_with_report",
    "read_trc",
    "read_trc_with_report",
    "write_mot",
    "write_trc",
]
