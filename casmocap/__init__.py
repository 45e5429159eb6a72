"""casmocap: skeleton posture reconstruction from optical motion capture.

The public API: load a model, read markers, build a hierarchy, reconstruct a trial.
"""

from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:  # the names, for type checkers and editors; imported on first use
    from casmocap.batch import run_batch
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


#: public name -> the module that defines it (imported on first use: ``import casmocap``
#: stays cheap for tools that need only a part, e.g. the isolated C3D parser's child process)
_LAZY = {
    "run_batch": "casmocap.batch",
    "HardConstraints": "casmocap.hierarchy",
    "Hierarchy": "casmocap.hierarchy",
    "Inequality": "casmocap.hierarchy",
    "Level": "casmocap.hierarchy",
    "default_marker_hierarchy": "casmocap.hierarchy",
    "load_hierarchy": "casmocap.hierarchy",
    "single_level": "casmocap.hierarchy",
    "IKResult": "casmocap.ik.base",
    "Solver": "casmocap.ik.base",
    "GaussNewtonSettings": "casmocap.ik.gauss_newton",
    "HierarchicalGaussNewton": "casmocap.ik.gauss_newton",
    "IpoptSettings": "casmocap.ik.lexicographic",
    "LexicographicSolver": "casmocap.ik.lexicographic",
    "Kinematics": "casmocap.kinematics",
    "load_model": "casmocap.model.loading",
    "Model": "casmocap.model.model",
    "MarkerTrajectories": "casmocap.motion",
    "Motion": "casmocap.motion",
    "FrameRecord": "casmocap.reconstruct",
    "Reconstruction": "casmocap.reconstruct",
    "TrialReconstructor": "casmocap.reconstruct",
    "reconstruct": "casmocap.reconstruct",
    "CenterOfMassTask": "casmocap.tasks",
    "CoordinateTask": "casmocap.tasks",
    "CustomTask": "casmocap.tasks",
    "FrameData": "casmocap.tasks",
    "FramePoseTask": "casmocap.tasks",
    "GazeTask": "casmocap.tasks",
    "MarkerTask": "casmocap.tasks",
    "PointTask": "casmocap.tasks",
    "PostureTask": "casmocap.tasks",
    "Tracker": "casmocap.tracker",
    "TrackerResult": "casmocap.tracker",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'casmocap' has no attribute '{name}'")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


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
    "run_batch",
    "single_level",
]
