"""Rotations and rigid transforms with NumPy and CasADi twins of the same signature.

Conventions: a rotation matrix ``rotation_a_to_b`` maps coordinates of a vector expressed in frame
``a`` to frame ``b``; a rigid transform is the pair ``(rotation, translation)`` with
``p_in_b = rotation @ p_in_a + translation``. Quaternions are written ``quat_wxyz``.

Functions whose name ends in ``_sx`` take and return CasADi expressions (SX or MX) and are used to
build symbolic graphs; the others take NumPy arrays. Both follow the same formulas so that tests can
compare them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec3 = NDArray[np.float64]  # shape (3,)
Mat3 = NDArray[np.float64]  # shape (3, 3)

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def axis_vector(name: str) -> Vec3:
    """Unit vector of a named axis: ``'x'``, ``'y'`` or ``'z'`` (case-insensitive)."""
    try:
        return np.array(_AXES[name.lower()])
    except KeyError as exc:
        raise ValueError(f"unknown axis '{name}': use one of x, y, z") from exc


def rotation_about_axis(axis: ArrayLike, angle: float) -> Mat3:
    """Rotation matrix of ``angle`` [rad] about the unit ``axis`` (3,) (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = skew(a)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rotation_about_axis_sx(axis: ArrayLike, angle: ca.SX) -> ca.SX:
    """CasADi twin of :func:`rotation_about_axis` for a constant unit axis and symbolic angle."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = ca.DM(skew(a))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1.0 - ca.cos(angle)) * (k @ k)


def skew(v: ArrayLike) -> Mat3:
    """Cross-product matrix of a 3-vector: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_body_fixed_xyz(angles: ArrayLike) -> Mat3:
    """Rotation of body-fixed X-Y-Z Euler angles [rad] (OpenSim's frame ``orientation``)."""
    ax, ay, az = np.asarray(angles, dtype=float)
    return (
        rotation_about_axis(_AXES["x"], ax)
        @ rotation_about_axis(_AXES["y"], ay)
        @ rotation_about_axis(_AXES["z"], az)
    )


def rotation_from_sequence(sequence: str, angles: ArrayLike) -> Mat3:
    """Body-fixed (intrinsic) rotation sequence such as ``'zxy'`` with angles [rad] (3,)."""
    result = np.eye(3)
    for name, angle in zip(sequence, np.asarray(angles, dtype=float)):
        result = result @ rotation_about_axis(axis_vector(name), angle)
    return result


def quat_wxyz_from_matrix(rotation: Mat3) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return quat if quat[0] >= 0 else -quat


def rotation_angle_between(rotation_a: Mat3, rotation_b: Mat3) -> float:
    """Geodesic angle [rad] between two rotation matrices, in [0, pi]."""
    c = (np.trace(np.asarray(rotation_a).T @ np.asarray(rotation_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_error_vector_sx(rotation: ca.SX, target: ca.SX) -> ca.SX:
    """Smooth orientation residual (3,): the vee of the skew part of ``target' rotation``.

    It is zero at the target, its norm is ``sin(angle)`` and its squared norm has no NaN gradient at
    zero (unlike the angle itself), which is why orientation tasks use it.
    """
    e = target.T @ rotation
    return 0.5 * ca.vertcat(e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1])


def rigid_fit(points_in_a: ArrayLike, points_in_b: ArrayLike) -> tuple[Mat3, Vec3]:
    """Least-squares rigid transform a->b from paired points (n >= 3, n x 3), Kabsch/Horn.

    Rows with NaN in either set are ignored.

    Returns:
        ``(rotation_a_to_b, translation)`` with ``b ~= rotation @ a + translation``.

    Raises:
        ValueError: fewer than 3 valid, non-collinear pairs.
    """
    from casmocap.rigid import fit_poses  # the batched fit, here on one frame

    a = np.asarray(points_in_a, dtype=float).reshape(-1, 3)
    b = np.asarray(points_in_b, dtype=float).reshape(-1, 3)
    a_ok = ~np.isnan(a).any(axis=1)
    if int((a_ok & ~np.isnan(b).any(axis=1)).sum()) < 3:
        raise ValueError(f"a rigid fit needs at least 3 valid points, got {int((a_ok & ~np.isnan(b).any(axis=1)).sum())}")
    fit = fit_poses(a[a_ok], b[a_ok][None])
    if not fit.valid[0]:
        raise ValueError(f"a rigid fit needs non-collinear points ({fit.flags[0]})")
    return fit.rotations[0], fit.translations[0]


@dataclass(frozen=True)
class Transform:
    """A rigid transform ``child -> parent``: ``p_in_parent = rotation @ p_in_child + translation``.

    Attributes:
        rotation: (3, 3) rotation matrix.
        translation: (3,) translation [m].
    """

    rotation: Mat3
    translation: Vec3

    @staticmethod
    def identity() -> Transform:
        return Transform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_xyz(translation: ArrayLike = (0.0, 0.0, 0.0), orientation_xyz: ArrayLike = (0.0, 0.0, 0.0)) -> Transform:
        """Transform from a translation [m] and body-fixed XYZ angles [rad] (OpenSim style)."""
        return Transform(
            rotation_from_body_fixed_xyz(orientation_xyz), np.asarray(translation, dtype=float).copy()
        )

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=float)
        t = np.asarray(self.translation, dtype=float).reshape(3)
        if r.shape != (3, 3) or not np.allclose(r.T @ r, np.eye(3), atol=1e-8):
            raise ValueError("Transform.rotation must be a proper 3x3 rotation matrix")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(
            self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
        )

    def inverse(self) -> Transform:
        rt = self.rotation.T
        return Transform(rt, -rt @ self.translation)

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Map points (..., 3) expressed in the child frame to the parent frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def is_identity(self) -> bool:
        return bool(np.allclose(self.rotation, np.eye(3)) and np.allclose(self.translation, 0.0))
