"""Typed errors of casmocap.

Every error a user can trigger derives from :class:`CasmocapError`. Messages name the file, frame,
marker, joint or coordinate concerned and say what to do about it; the same facts are kept as
attributes so that scripts can react without parsing text.
"""

from __future__ import annotations

from pathlib import Path


class CasmocapError(Exception):
    """Base class of all casmocap errors."""


class ModelError(CasmocapError, ValueError):
    """An articulated model is inconsistent (cycle, unknown parent, bad range, ...).

    Attributes:
        element: name of the offending body, joint, coordinate or marker.
        source: file the model came from, when known.
    """

    def __init__(self, message: str, *, element: str | None = None, source: str | Path | None = None):
        where = f"{source}: " if source is not None else ""
        what = f"'{element}': " if element is not None else ""
        super().__init__(f"{where}{what}{message}")
        self.element = element
        self.source = None if source is None else str(source)


class UnsupportedElementError(ModelError):
    """A model file contains a kinematic element casmocap cannot represent exactly."""


class FileFormatError(CasmocapError, ValueError):
    """A data file is malformed: bad header, truncated data, unparsable numbers.

    Attributes:
        path: the file.
        line: 1-based line number when the problem is tied to a line.
    """

    def __init__(self, path: str | Path, message: str, *, line: int | None = None):
        at = f":{line}" if line is not None else ""
        super().__init__(f"{path}{at}: {message}")
        self.path = str(path)
        self.line = line


class UnitsError(FileFormatError):
    """Declared units contradict the data (e.g. 'mm' but markers spread over a few units)."""


class MeshError(FileFormatError):
    """A mesh whose inside cannot be trusted (open, inconsistently wound, degenerate).

    Attributes:
        defect: what is wrong, e.g. ``not watertight``.
    """

    def __init__(self, path: str | Path, message: str, *, defect: str):
        super().__init__(path, message)
        self.defect = defect


class MarkerError(CasmocapError, KeyError):
    """Markers named by the user or a model are absent from the data, or vice versa."""

    def __init__(self, message: str, *, markers: tuple[str, ...] = ()):
        super().__init__(message)
        self.markers = markers

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class CoordinateError(CasmocapError, KeyError):
    """A coordinate name is unknown to the model."""

    def __init__(self, message: str, *, coordinate: str | None = None):
        super().__init__(message)
        self.coordinate = coordinate

    def __str__(self) -> str:
        return str(self.args[0])


class HierarchyError(CasmocapError, ValueError):
    """A task hierarchy is ill-formed (empty level, unknown task target, bad tolerance)."""


class UnsupportedProblem(CasmocapError):
    """A solver cannot express this problem (e.g. FABRIK given an orientation-only task)."""


class SolverError(CasmocapError):
    """A numerical solve failed and no valid result can be returned.

    Attributes:
        status: the backend's status string (e.g. IPOPT's ``return_status``).
        frame: frame index, when the failure is tied to one.
    """

    def __init__(self, message: str, *, status: str | None = None, frame: int | None = None):
        super().__init__(message)
        self.status = status
        self.frame = frame
