"""Closed-form geometry of a spherical-revolute-spherical limb (shoulder, elbow, wrist).

A limb is a proximal joint centre ``S`` (3 rotations), a hinge with centre ``E`` on its axis, and a
distal centre ``W`` about which the distal joints rotate. The hinge alone sets the distance
``|W - S|``: with ``a = E - S`` and ``b = W - E`` (at hinge angle 0) in the upper segment frame and
``n`` the hinge axis,

    |a + R(n, t) b|^2 = |a|^2 + |b|^2 + 2 (a . b_par + B cos t + C sin t)

with ``B = a . b_perp`` and ``C = a . (n x b_perp)``: Paden-Kahan subproblem 3, two roots (the two
elbow branches). For a given hinge angle the elbow may still turn about the line ``S -> W``: the
swivel angle (Korein 1985, "A geometric investigation of reach", PhD thesis, U. Pennsylvania;
Tolani, Goswami & Badler 2000, "Real-time inverse kinematics techniques for anthropomorphic
limbs", Graphical Models 62:353; Kallmann 2008, "Analytical inverse kinematics with body posture
control", Computer Animation and Virtual Worlds 19:79). It is measured about ``u = (W - S)/|W - S|``
from the projection of a reference direction to the projection of ``E - S``, right-handed.

For point methods (FABRIK) that place the joint centres first and the segment orientations after,
:func:`twist_for_hinge` turns the upper segment about its own bone so that the hinge axis is normal
to the plane of the two bones, choosing between the two such twists (opposite bending directions)
by the ranges of the hinge and of the proximal joint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.ik.baselines._chains import RotationGroup
from casmocap.ik.baselines._rotations import (
    angle_about_axis,
    cross,
    euler_angles,
    minimal_rotation,
    rotation_matrices,
    solve_trig,
)


@dataclass(frozen=True)
class LimbGeometry:
    """The constant geometry of a limb, in the upper segment frame.

    Attributes:
        upper: ``E - S`` (3,) [m].
        lower: ``W - E`` (3,) at hinge angle 0 [m].
        hinge_axis: unit hinge axis (3,).
        hinge_tail: rotation (3, 3) with ``rotation_lower = rotation_upper @ R(n, t) @ hinge_tail``.
    """

    upper: NDArray[np.float64]
    lower: NDArray[np.float64]
    hinge_axis: NDArray[np.float64]
    hinge_tail: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))

    @staticmethod
    def canonical(upper_len: float, lower_len: float) -> LimbGeometry:
        """Both segments along -y of their frames at angle 0, hinge about +z (flexion forward, +x)."""
        if not (upper_len > 0 and lower_len > 0):
            raise ValueError(f"segment lengths must be > 0, got {upper_len}, {lower_len}")
        return LimbGeometry(np.array([0.0, -upper_len, 0.0]), np.array([0.0, -lower_len, 0.0]),
                            np.array([0.0, 0.0, 1.0]))  # fmt: skip

    def _coefficients(self) -> tuple[float, float, float]:
        """(B, C, base) with |W - S|^2 = base + 2 (B cos t + C sin t)."""
        a, b, n = self.upper, self.lower, self.hinge_axis
        b_par = (n @ b) * n
        b_perp = b - b_par
        base = a @ a + b @ b + 2.0 * (a @ b_par)
        return float(a @ b_perp), float(a @ np.cross(n, b_perp)), float(base)

    def distance(self, hinge_angle: ArrayLike) -> NDArray[np.float64]:
        """|W - S| [m] at hinge angles [rad] (...)."""
        big_b, big_c, base = self._coefficients()
        t = np.asarray(hinge_angle, dtype=float)
        return np.sqrt(np.maximum(base + 2.0 * (big_b * np.cos(t) + big_c * np.sin(t)), 0.0))

    def distance_range(self, lower: float = -np.inf, upper: float = np.inf) -> tuple[float, float]:
        """Smallest and largest |W - S| [m] with the hinge angle in [lower, upper] [rad]."""
        big_b, big_c, _ = self._coefficients()
        peak = np.arctan2(big_c, big_b)
        if not (np.isfinite(lower) and np.isfinite(upper)) or upper - lower >= 2 * np.pi:
            candidates = np.array([peak, peak + np.pi])
        else:
            extremes = np.array([peak, peak + np.pi])
            shifted = lower + np.mod(extremes - lower, 2 * np.pi)  # first occurrence above lower
            candidates = np.concatenate([[lower, upper], shifted[shifted <= upper]])
        d = self.distance(candidates)
        return float(d.min()), float(d.max())

    def hinge_angles(self, distance: float) -> tuple[NDArray[np.float64], bool]:
        """Both hinge angles (2,) [rad] giving |W - S| = distance [m], and whether they exist."""
        big_b, big_c, base = self._coefficients()
        t_plus, t_minus, feasible = solve_trig(big_b, big_c, (distance**2 - base) / 2.0)
        return np.array([t_plus, t_minus]), bool(feasible)

    def upper_rotations(
        self, shoulder_pos: ArrayLike, wrist_pos: ArrayLike, hinge_angle: float,
        swivel: ArrayLike, reference: ArrayLike,
    ) -> NDArray[np.float64]:  # fmt: skip
        """Rotations (upper frame -> world) (..., 3, 3) that put W at ``wrist_pos`` for swivels (...).

        ``wrist_pos`` must be at the distance the hinge angle gives (see :meth:`hinge_angles`).
        """
        s = np.asarray(shoulder_pos, dtype=float)
        w = np.asarray(wrist_pos, dtype=float) - s
        u = w / np.linalg.norm(w)
        v = self.upper + rotation_matrices(self.hinge_axis, hinge_angle) @ self.lower
        rotation_0 = minimal_rotation(v, w)
        swivel_0 = angle_about_axis(u, np.asarray(reference, dtype=float), rotation_0 @ self.upper)
        turn = rotation_matrices(u, np.asarray(swivel, dtype=float) - swivel_0)
        return turn @ rotation_0


def swivel_angle(
    shoulder_pos: ArrayLike, elbow_pos: ArrayLike, wrist_pos: ArrayLike, reference: ArrayLike
) -> NDArray[np.float64]:
    """Swivel angle [rad] of the elbow about the shoulder-wrist line, (...) for points (..., 3).

    Zero where the elbow lies on the side of ``reference`` (3,), positive turning right-handed about
    ``wrist - shoulder``. Undefined (returned as 0) for a straight limb or a reference along the line.
    """
    s = np.asarray(shoulder_pos, dtype=float)
    line = np.asarray(wrist_pos, dtype=float) - s
    u = line / np.linalg.norm(line, axis=-1, keepdims=True)
    ref = np.broadcast_to(np.asarray(reference, dtype=float), u.shape)
    return angle_about_axis(u, ref, np.asarray(elbow_pos, dtype=float) - s)


@dataclass(frozen=True)
class HingeBelow:
    """The hinge at the end of a 3-rotation body's bone, and the bone of the hinge's child."""

    group: RotationGroup
    bone_in_child: NDArray[np.float64]  # (3,) in the hinge's child body frame [m]


def limit_excess(group: RotationGroup, relative: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smallest summed range excess (...,) [rad] of the angles that write ``relative`` (..., 3, 3),
    over both Euler branches."""
    angles = np.stack([euler_angles(group.axes, relative, branch) for branch in (1, -1)])
    excess = np.maximum(group.lower - angles, 0.0) + np.maximum(angles - group.upper, 0.0)
    return np.min(np.sum(excess, axis=-1), axis=0)


def twist_for_hinge(
    rotation: NDArray[np.float64],
    bone: NDArray[np.float64],
    toward: NDArray[np.float64],
    hinge: HingeBelow,
    group: RotationGroup,
    rotation_parent: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``rotation`` (3, 3) of a 3-rotation body turned about its unit ``bone`` so that the hinge
    below can bend its child bone along ``toward`` (3,).

    The two twists that make the hinge axis normal to ``toward`` bend the hinge in opposite
    directions. The one taken puts the hinge angle and the body's own joint angles (``group``,
    below the parent body's ``rotation_parent``) within their ranges, or closest to them (summed
    excess [rad]); on a tie the smaller twist. Returns ``rotation`` when ``toward`` is along the
    bone (any twist serves).
    """
    axis = rotation @ hinge.group.axes[0]
    par = (bone @ axis) * bone
    plus, minus, feasible = solve_trig(
        (axis - par) @ toward, cross(bone, axis) @ toward, -(par @ toward)
    )
    if not feasible:
        return rotation
    twists = np.array([float(plus), float(minus)])
    turned = rotation_matrices(bone, twists) @ rotation  # (2, 3, 3)
    hinge_axes = turned @ hinge.group.axes[0]
    at_zero = turned @ (hinge.group.tail @ hinge.bone_in_child)
    angles = angle_about_axis(hinge_axes, at_zero, np.broadcast_to(toward, at_zero.shape))
    excess = np.maximum(hinge.group.lower[0] - angles, 0.0)
    excess += np.maximum(angles - hinge.group.upper[0], 0.0)
    excess += limit_excess(group, rotation_parent.T @ turned @ group.tail.T)
    best = min(range(2), key=lambda k: (float(excess[k]), abs(float(twists[k]))))
    return turned[best]
