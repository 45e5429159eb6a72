"""Axis conventions: re-expressing file coordinates in the model's world axes.

Capture systems and file formats do not agree on which axis is up: OpenSim models are Y-up, most lab
systems and C3D files are Z-up, Pose2Sim writes TRC files whose (X, Y, Z) are its calibration
world's (Y, Z, X). casmocap never guesses: a reader is told, with an axes string, which file axis
becomes each world axis.

An axes string has three signed letters, one per world axis in the order world x, world y, world z;
each letter names the file axis (X, Y or Z, any case) that becomes that world axis, and a leading
``-`` reverses it:

- ``"XYZ"``: identity, the file's axes are the world's.
- ``"ZXY"``: world x = file Z, world y = file X, world z = file Y (undoes Pose2Sim's reordering and
  gives back its Z-up calibration world).
- ``"X-ZY"``: world x = file X, world y = -file Z, world z = file Y (a Y-up file to a Z-up world:
  a +90 deg turn about x).

Every file axis is used exactly once and the map must be a rotation: a mirror image (determinant
-1, e.g. ``"-XYZ"``) would turn a right-handed world into a left-handed one and is refused. Writers
take the same string and apply the inverse rotation, so that reading a written file with the same
string gives back the same world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import CasmocapError


class AxesError(CasmocapError, ValueError):
    """An axes string is malformed or describes a mirror image instead of a rotation."""


@dataclass(frozen=True)
class AxisMap:
    """A signed permutation of axes, from file axes to world axes.

    Attributes:
        spec: the normalised axes string (e.g. ``"X-ZY"``).
        rotation_file_to_world: (3, 3) rotation with ``point_in_world = R @ point_in_file``.
    """

    spec: str
    rotation_file_to_world: NDArray[np.float64]

    @classmethod
    def parse(cls, text: str | AxisMap) -> AxisMap:
        """Parse an axes string (see the module documentation).

        Args:
            text: three signed axis letters, e.g. ``"XYZ"``, ``"ZXY"``, ``"X-ZY"``; or an AxisMap.

        Returns:
            The axis map.

        Raises:
            AxesError: not three distinct signed letters X/Y/Z, or a mirror image.
        """
        if isinstance(text, AxisMap):
            return text
        letters = "XYZ"
        rotation = np.zeros((3, 3))
        spec = str(text).strip().upper().replace("+", "")
        world_axis = 0
        sign = 1.0
        used: list[str] = []
        for char in spec:
            if char == "-":
                sign = -sign
                continue
            if char not in letters or world_axis > 2:
                raise AxesError(
                    f"axes {text!r}: expected three signed letters X, Y, Z naming, for world x, y "
                    "and z in turn, the file axis that becomes it (e.g. 'XYZ', 'ZXY', 'X-ZY')"
                )
            rotation[world_axis, letters.index(char)] = sign
            used.append(char)
            world_axis += 1
            sign = 1.0
        if sorted(used) != list(letters) or sign != 1.0:
            raise AxesError(
                f"axes {text!r}: each of X, Y, Z must appear exactly once (e.g. 'XYZ', 'ZXY', "
                "'X-ZY')"
            )
        if np.linalg.det(rotation) < 0:
            raise AxesError(
                f"axes {text!r} is a mirror image (determinant -1) and would make the world "
                "left-handed; flip the sign of one more axis (e.g. '-X-YZ' instead of '-XYZ')"
            )
        rotation.setflags(write=False)
        normalised = "".join(
            ("-" if rotation[i].sum() < 0 else "") + letters[int(np.argmax(np.abs(rotation[i])))]
            for i in range(3)
        )
        return cls(normalised, rotation)

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.rotation_file_to_world, np.eye(3)))

    def points_file_to_world(self, points_in_file: NDArray[np.float64]) -> NDArray[np.float64]:
        """Re-express points (..., 3) given in file axes in world axes (NaN stays NaN)."""
        if self.is_identity:
            return np.array(points_in_file, dtype=float)
        return _apply(self.rotation_file_to_world, points_in_file)

    def points_world_to_file(self, points_in_world: NDArray[np.float64]) -> NDArray[np.float64]:
        """Re-express points (..., 3) given in world axes in file axes (NaN stays NaN)."""
        if self.is_identity:
            return np.array(points_in_world, dtype=float)
        return _apply(self.rotation_file_to_world.T, points_in_world)


def _apply(rotation: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
    # a signed permutation: pick and negate columns instead of multiplying, so NaN and values are
    # carried bit for bit
    pts = np.asarray(points, dtype=float)
    out = np.empty_like(pts)
    for row in range(3):
        col = int(np.argmax(np.abs(rotation[row])))
        out[..., row] = pts[..., col] * rotation[row, col]
    return out
