"""Environment scenes: obstacles with exact signed distances, read from TOML.

Scene file (lengths in the file's ``units``; paths relative to the file)::

    units = "m"                 # or "mm"
    margin = 0.0                # clearance required between a proxy and an obstacle
    [[obstacle]]
    name = "floor"
    plane = { point = [0, 0, 0], normal = [0, 1, 0] }   # the side the normal points to is free
    [[obstacle]]
    name = "ball"
    sphere = { center = [0.5, 1.0, 0.0], radius = 0.2 }

Signed distances are positive outside an obstacle and negative inside.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import FileFormatError, UnsupportedElementError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_UNITS = {"m": 1.0, "mm": 1e-3}
_NOT_YET = ("box", "capsule", "mesh")


@dataclass(frozen=True)
class HalfSpace:
    """The half-space behind a plane: ``sdf(x) = n . (x - point)`` (n the unit normal) [m]."""

    name: str
    point: NDArray[np.float64]
    normal: NDArray[np.float64]

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n,) signed distances of (n, 3) points [m]."""
        return (np.atleast_2d(np.asarray(points, dtype=float)) - self.point) @ self.normal

    def segment_clearance(self, a: ca.SX, b: ca.SX, radius: float) -> ca.SX:
        """Exact clearance of the capsule a-b (3,) of ``radius``: one entry per end (the minimum
        of a linear function over a segment is at an end) [m]."""
        n = ca.DM(self.normal)
        return ca.vertcat(ca.dot(n, a - self.point) - radius, ca.dot(n, b - self.point) - radius)


@dataclass(frozen=True)
class Sphere:
    """A ball: ``sdf(x) = |x - center| - radius`` [m]."""

    name: str
    center: NDArray[np.float64]
    radius: float

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n,) signed distances of (n, 3) points [m]."""
        return np.linalg.norm(np.atleast_2d(np.asarray(points, dtype=float)) - self.center, axis=1) - self.radius

    def segment_clearance(self, a: ca.SX, b: ca.SX, radius: float) -> ca.SX:
        """Exact clearance of the capsule a-b (3,) of ``radius``: distance from the centre to the
        nearest point of the segment, minus both radii [m]. (A tiny floor under the square root
        keeps its derivative finite where the centre lies on the core, deep inside.)"""
        c = ca.DM(self.center)
        ab = b - a
        t = ca.fmin(ca.fmax(ca.dot(c - a, ab) / ca.fmax(ca.dot(ab, ab), 1e-300), 0.0), 1.0)
        nearest = a + t * ab
        return ca.sqrt(ca.sumsqr(nearest - c) + 1e-24) - self.radius - radius


Obstacle = HalfSpace | Sphere


@dataclass(frozen=True)
class Scene:
    """Obstacles [m] and the default clearance ``margin`` [m] required from them."""

    obstacles: tuple[Obstacle, ...]
    margin: float = 0.0
    source: str | None = None

    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise KeyError(f"no obstacle '{name}' in the scene ({', '.join(o.name for o in self.obstacles)})")


def _vector(path: Path, where: str, value: Any, scale: float) -> NDArray[np.float64]:
    try:
        v = np.asarray(value, dtype=float).reshape(3) * scale
    except (TypeError, ValueError) as exc:
        raise FileFormatError(path, f"{where}: expected three numbers, got {value!r}") from exc
    if not np.all(np.isfinite(v)):
        raise FileFormatError(path, f"{where}: not finite: {value!r}")
    return v


def _obstacle(path: Path, table: dict[str, Any], index: int, scale: float) -> Obstacle:
    name = str(table.get("name", f"obstacle{index}"))
    where = f"obstacle '{name}'"
    kinds = [k for k in ("plane", "sphere", *_NOT_YET) if k in table]
    if len(kinds) != 1:
        raise FileFormatError(path, f"{where}: give exactly one of plane, sphere, box, capsule, mesh (got {kinds or 'none'})")
    kind = kinds[0]
    if kind in _NOT_YET:
        raise UnsupportedElementError(
            f"{path}: {where}: {kind} obstacles are not supported yet (their exact signed distances are "
            "not implemented); use planes and spheres"
        )
    spec = table[kind]
    if not isinstance(spec, dict):
        raise FileFormatError(path, f"{where}: {kind} must be a table, got {spec!r}")
    if kind == "plane":
        normal = _vector(path, f"{where} normal", spec.get("normal"), 1.0)
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise FileFormatError(path, f"{where}: the plane normal is zero")
        return HalfSpace(name, _vector(path, f"{where} point", spec.get("point", [0, 0, 0]), scale), normal / length)
    radius = spec.get("radius")
    if not isinstance(radius, (int, float)) or not radius > 0:
        raise FileFormatError(path, f"{where}: sphere radius must be a number > 0, got {radius!r}")
    return Sphere(name, _vector(path, f"{where} center", spec.get("center"), scale), float(radius) * scale)


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file (see the module docstring).

    Raises:
        FileFormatError: not TOML, unknown units, malformed obstacle (names the file and obstacle).
        UnsupportedElementError: an obstacle kind whose exact distance is not implemented yet.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FileFormatError(path, f"cannot read scene TOML: {exc}") from exc
    units = doc.get("units")
    if units not in _UNITS:
        raise FileFormatError(path, f"units must be one of {sorted(_UNITS)} (explicit, never guessed), got {units!r}")
    scale = _UNITS[units]
    margin = doc.get("margin", 0.0)
    if not isinstance(margin, (int, float)) or not np.isfinite(margin) or margin < 0:
        raise FileFormatError(path, f"margin must be a number >= 0, got {margin!r}")
    tables = doc.get("obstacle", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise FileFormatError(path, "obstacles must be [[obstacle]] tables")
    obstacles = tuple(_obstacle(path, t, i, scale) for i, t in enumerate(tables, start=1))
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        raise FileFormatError(path, f"obstacle names must be unique: {names}")
    return Scene(obstacles, float(margin) * scale, str(path))
