"""Rotation primitives of the geometric IK methods (analytic limb IK, FABRIK, CCD).

The subproblems of Paden and Kahan (Paden 1985, "Kinematics and control of robot manipulators",
PhD thesis, UC Berkeley): the angle about an axis taking one vector to another, and the
trigonometric equation ``b cos t + c sin t = k`` to which a distance or an axis angle constraint
reduces; Rodrigues' rotation matrices, the shortest-arc rotation and Euler-angle decompositions
about arbitrary axes. All are vectorised over leading array dimensions, with direct paths for a
single vector where the geometric methods call them one bone at a time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Solutions of the trigonometric equation are accepted this far beyond its amplitude (round-off).
TRIG_FEASIBILITY_RTOL = 1e-12


def rotation_matrices(axis: ArrayLike, angles: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues' rotation about unit axes: axis (..., 3), angles (...) [rad] -> (..., 3, 3)."""
    a = np.asarray(axis, dtype=float)
    t = np.asarray(angles, dtype=float)
    if a.ndim == 1 and t.ndim == 0:  # one rotation: the expanded formula, without broadcasting
        return _rotation_matrix(a, float(t))
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    shape = np.broadcast_shapes(a.shape[:-1], t.shape)
    a = np.broadcast_to(a, (*shape, 3))
    t = np.broadcast_to(t, shape)
    k = np.zeros((*shape, 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    s, c = np.sin(t)[..., None, None], np.cos(t)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _rotation_matrix(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rodrigues' formula expanded for one axis (3,) and angle [rad]: (3, 3)."""
    x, y, z = axis / np.sqrt(axis @ axis)
    s, c = np.sin(angle), np.cos(angle)
    v = 1.0 - c
    return np.array([
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
    ])  # fmt: skip


def cross(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cross`` over the last axis, with a direct path for two single vectors (3,)."""
    if u.ndim == 1 and v.ndim == 1:
        return np.array(
            [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
        )
    return np.cross(u, v)


def solve_trig(
    b: ArrayLike, c: ArrayLike, k: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Both solutions of ``b cos t + c sin t = k``, element-wise.

    Returns:
        ``(t_plus, t_minus, feasible)`` [rad]: the two roots ``atan2(c, b) +- acos(k / hypot(b, c))``
        in (-2 pi, 2 pi) wrapped to (-pi, pi]. Where ``|k|`` exceeds the amplitude (``feasible``
        false) both are the angle that comes closest, ``atan2(c, b)`` or its opposite.
    """
    b, c, k = (np.asarray(v, dtype=float) for v in (b, c, k))
    amplitude = np.hypot(b, c)
    phase = np.arctan2(c, b)
    ratio = np.divide(k, amplitude, out=np.zeros(np.broadcast_shapes(k.shape, amplitude.shape)),
                      where=amplitude > 0)  # fmt: skip
    feasible = np.abs(k) <= amplitude * (1.0 + TRIG_FEASIBILITY_RTOL)
    delta = np.arccos(np.clip(ratio, -1.0, 1.0))
    return wrap_angle(phase + delta), wrap_angle(phase - delta), feasible


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Angles [rad] wrapped to (-pi, pi]."""
    a = np.asarray(angle, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def angle_about_axis(
    axis: ArrayLike, u: ArrayLike, v: ArrayLike, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The rotation angle about ``axis`` that best takes vectors ``u`` onto ``v`` [rad].

    It maximises ``sum_i w_i v_i . R(axis, t) u_i`` over the last-but-one dimension of ``u``/``v``
    when ``weights`` (n,) is given (several points rotated together), else element-wise:
    ``t = atan2(sum w n.(u x v), sum w (u_perp . v_perp))``. Exact when ``v`` is a rotation of ``u``.

    Args:
        axis: unit axis (..., 3).
        u, v: vectors (..., 3), or (..., n, 3) with ``weights``.
    """
    n = np.asarray(axis, dtype=float)
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    if weights is not None:
        n = n[..., None, :]
    if weights is None and n.ndim == u.ndim == v.ndim == 1:  # one pair of vectors
        n_u, n_v = float(n @ u), float(n @ v)
        return np.arctan2(n @ cross(u, v), u @ v - n_u * n_v)
    sin_part = np.einsum("...i,...i->...", n, np.cross(u, v))
    cos_part = np.einsum("...i,...i->...", u, v) - np.einsum("...i,...i->...", n, u) * np.einsum(
        "...i,...i->...", n, v
    )
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        sin_part, cos_part = sin_part @ w, cos_part @ w
    return np.arctan2(sin_part, cos_part)


def minimal_rotation(u: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """The shortest-arc rotation (3, 3) taking the direction of ``u`` (3,) to that of ``v`` (3,)."""
    a = np.asarray(u, dtype=float) / np.linalg.norm(u)
    b = np.asarray(v, dtype=float) / np.linalg.norm(v)
    axis = cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        helper = np.eye(3)[np.argmin(np.abs(a))]
        perpendicular = cross(a, helper)
        return rotation_matrices(perpendicular, np.pi)
    return rotation_matrices(axis / s, np.arctan2(s, c))


def euler_angles(axes: ArrayLike, rotation: ArrayLike, branch: int = 1) -> NDArray[np.float64]:
    """Angles ``t`` with ``prod_i R(axes[i], t_i) = rotation`` (body-fixed), for 1 to 3 axes.

    With 3 axes the decomposition is exact (away from gimbal lock: the middle angle is found from
    ``a1 . R a3 = a1 . R(a2, t2) a3``, then ``t1`` and ``t3`` by single-axis angles); ``branch``
    +1 gives the solution whose middle angle is smaller in magnitude (|t2| <= pi/2 for orthogonal
    axes), -1 the other one. With fewer axes the result is a projection: 1 axis
    maximises ``trace(R(a1, t)' rotation)``; 2 axes map ``a2`` exactly where ``rotation`` maps
    it (when reachable) and then the best angle about ``a2``.

    Args:
        axes: unit axes (k, 3), k in 1..3, in the frame in which ``rotation`` is expressed.
        rotation: (..., 3, 3).

    Returns:
        (..., k) [rad].
    """
    e = np.asarray(axes, dtype=float)
    r = np.asarray(rotation, dtype=float)
    k = e.shape[0]
    if k == 1:
        a = e[0]
        vee = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                        r[..., 1, 0] - r[..., 0, 1]], axis=-1)  # fmt: skip
        s = vee @ a
        c = np.einsum("i,...ij,j->...", a, r, a) - np.trace(r, axis1=-2, axis2=-1)
        return np.arctan2(s, -c)[..., None]
    if k == 2:
        a1, a2 = e
        target = r @ a2  # where a2 goes: R(a1, t1) a2 must equal it
        t1 = angle_about_axis(a1, np.broadcast_to(a2, target.shape), target)
        rest = np.swapaxes(rotation_matrices(a1, t1), -1, -2) @ r
        return np.stack([t1, euler_angles(a2[None], rest)[..., 0]], axis=-1)
    if k != 3:
        raise ValueError(f"euler_angles handles 1 to 3 axes, got {k}")
    a1, a2, a3 = e
    # a1 . R(a2, t) a3 = a1 . (a3_par + cos t a3_perp + sin t a2 x a3)
    a3_par = (a2 @ a3) * a2
    b, c = a1 @ (a3 - a3_par), a1 @ cross(a2, a3)
    rhs = np.einsum("i,...ij,j->...", a1, r, a3) - a1 @ a3_par
    t_plus, t_minus, _ = solve_trig(b, c, rhs)
    principal = np.abs(t_plus) <= np.abs(t_minus)
    t2 = (
        np.where(principal, t_plus, t_minus)
        if branch >= 0
        else np.where(principal, t_minus, t_plus)
    )
    r2 = rotation_matrices(a2, t2)
    t1 = angle_about_axis(a1, r2 @ a3, r @ a3)
    rest = np.swapaxes(rotation_matrices(a1, t1) @ r2, -1, -2) @ r
    t3 = euler_angles(a3[None], rest)[..., 0]
    return np.stack([t1, t2, t3], axis=-1)
