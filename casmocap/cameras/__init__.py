"""Marker acquisition: calibrated cameras, their calibration files, triangulation of 2D
observations (the only package that imports OpenCV)."""

from casmocap.cameras.calibration_file import read_calibration, write_calibration
from casmocap.cameras.model import Camera, Rig
from casmocap.cameras.triangulation import Triangulation, TriangulationSettings, triangulate

__all__ = [
    "Camera",
    "Rig",
    "Triangulation",
    "TriangulationSettings",
    "read_calibration",
    "triangulate",
    "write_calibration",
]
