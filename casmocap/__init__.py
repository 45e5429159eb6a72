"""casmocap: skeleton posture reconstruction from optical motion capture.

The public API: load a model, read markers, build a hierarchy, reconstruct a trial.
"""

from casmocap.errors import (
    CasmocapError,
    CoordinateError,
    FileFormatError,
    HierarchyError,
    MarkerError,
    ModelError,
    SolverError,
    UnitsError,
    UnsupportedElementError,
    UnsupportedProblem,
)
from casmocap.hierarchy import (
    HardConstraints,
    Hierarchy,
    Inequality,
    Level,
    default_marker_hierarchy,
    load_hierarchy,
    single_level,
)
from casmocap.ik.base import IKResult, Solver
from casmocap.ik.gauss_newton import GaussNewtonSettings, HierarchicalGaussNewton
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.model.loading import load_model
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion
from casmocap.reconstruct import FrameRecord, Reconstruction, TrialReconstructor, reconstruct
from casmocap.tasks import (
    CenterOfMassTask,
    CoordinateTask,
    CustomTask,
    FrameData,
    FramePoseTask,
    GazeTask,
    MarkerTask,
    PointTask,
    PostureTask,
)
from casmocap.tracker import Tracker, TrackerResult

__version__ = "0.1.0"

__all__ = [
    "CasmocapError",
    "CenterOfMassTask",
    "CoordinateError",
    "CoordinateTask",
    "CustomTask",
    "FileFormatError",
    "FrameData",
    "FramePoseTask",
    "FrameRecord",
    "GaussNewtonSettings",
    "GazeTask",
    "HardConstraints",
    "HierarchicalGaussNewton",
    "Hierarchy",
    "HierarchyError",
    "IKResult",
    "Inequality",
    "IpoptSettings",
    "Kinematics",
    "Level",
    "LexicographicSolver",
    "MarkerError",
    "MarkerTask",
    "MarkerTrajectories",
    "Model",
    "ModelError",
    "Motion",
    "PointTask",
    "PostureTask",
    "Reconstruction",
    "Solver",
    "SolverError",
    "Tracker",
    "TrackerResult",
    "TrialReconstructor",
    "UnitsError",
    "UnsupportedElementError",
    "UnsupportedProblem",
    "__version__",
    "default_marker_hierarchy",
    "load_hierarchy",
    "load_model",
    "reconstruct",
    "single_level",
]
