"""Exact closest points between segments, triangles and convex solids (NumPy, vectorised).

Written here because neither trimesh nor SciPy offers segment-segment or segment-triangle
closest points: the segment-segment routine follows the clamped construction of C. Ericson,
*Real-Time Collision Detection* (2005), section 5.1.9; the segment-triangle intersection the
Moller-Trumbore test (1997); the inside test the generalised winding number (Jacobson et al.,
SIGGRAPH 2013) with the solid angle of a triangle of Van Oosterom and Strackee (1983). Point-
triangle closest points are trimesh's (:func:`trimesh.triangles.closest_point`).

Every function takes arrays of pairs: ``(n, 3)`` points, ``(n, 3, 3)`` triangles.
"""

from __future__ import annotations

import numpy as np
import trimesh
from numpy.typing import NDArray

_EPS = 1e-18


def _dot(u: NDArray, v: NDArray) -> NDArray:
    return np.einsum("ij,ij->i", u, v)


def _cross(u: NDArray, v: NDArray) -> NDArray:
    """Row-wise cross products of (n, 3) arrays: the products and differences NumPy's ``cross``
    forms, into a C-ordered array as its own (a third of its time at these sizes: it checks and
    broadcasts its arguments)."""
    out = np.empty(u.shape)
    u0, u1, u2 = u.T
    v0, v1, v2 = v.T
    out[:, 0] = u1 * v2 - u2 * v1
    out[:, 1] = u2 * v0 - u0 * v2
    out[:, 2] = u0 * v1 - u1 * v0
    return out


def _unit(x: NDArray) -> NDArray:
    """``x`` clipped to [0, 1] (``np.clip``'s values, without its per-call overhead)."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def closest_segment_segment(
    p1: NDArray, q1: NDArray, p2: NDArray, q2: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Closest points of segments ``p1-q1`` and ``p2-q2`` (each (n, 3)).

    Returns:
        s, t: (n,) parameters in [0, 1] on the first and second segment.
        c1, c2: (n, 3) the closest points.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    a_ok, e_ok = a > _EPS, e > _EPS
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > _EPS * np.maximum(a * e, 1.0), _unit((b * f - c * e) / denom), 0.0)
        safe_e = np.where(e_ok, e, 1.0)
        t = np.where(e_ok, (b * s + f) / safe_e, 0.0)
        safe_a = np.where(a_ok, a, 1.0)
        s_c = _unit(-c / safe_a)
        s = np.where(t < 0.0, s_c, np.where(t > 1.0, _unit((b - c) / safe_a), s))
        t = _unit(t)
        # degenerate segments (points)
        s = np.where(~a_ok, 0.0, np.where(~e_ok, s_c, s))
        t = np.where(~e_ok, 0.0, np.where(~a_ok, _unit(f / safe_e), t))
    return s, t, p1 + s[:, None] * d1, p2 + t[:, None] * d2


def segment_triangle_intersection(a: NDArray, b: NDArray, tri: NDArray) -> tuple[NDArray, NDArray]:
    """Moller-Trumbore: does segment ``a-b`` cross triangle ``tri``? (hit (n,), point (n, 3))."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = b - a
    h = _cross(d, e2)
    det = _dot(e1, h)
    ok = np.abs(det) > 1e-15
    inv = 1.0 / np.where(ok, det, 1.0)
    s = a - v0
    u = inv * _dot(s, h)
    qv = _cross(s, e1)
    v = inv * _dot(d, qv)
    t = inv * _dot(e2, qv)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
    return hit, a + _unit(t)[:, None] * d


def segment_over_face(
    a: NDArray, b: NDArray, tri: NDArray, normals: NDArray, eps: float
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Segments ``a-b`` (n, 3) against triangles (n, 3, 3) with outward unit ``normals`` (n, 3):
    where the segment lies wholly on the triangle's outer side and the projection of its end
    nearer the triangle's plane falls strictly inside it (barycentric coordinates above ``eps``),
    that end and its projection are the closest points (the segment is nowhere nearer the plane
    than that end, and the plane's nearest point to it is on the triangle).

    Returns:
        over: (n,) where that holds; distance (n,) there (the end's height over the plane);
        the segment's end (n, 3); lower bound (n,) of the segment's distance to the triangle
        everywhere (its smallest distance to the triangle's plane: 0 where it meets the plane).
    """
    v0 = tri[:, 0]
    da, db = _dot(normals, a - v0), _dot(normals, b - v0)
    nearer = da <= db
    d = np.where(nearer, da, db)
    end = np.where(nearer[:, None], a, b)
    same_side = (da > 0.0) == (db > 0.0)
    lower = np.where(same_side, np.minimum(np.abs(da), np.abs(db)), 0.0)
    proj = end - d[:, None] * normals
    e0, e1, vp = tri[:, 1] - v0, tri[:, 2] - v0, proj - v0
    d00, d01, d11 = _dot(e0, e0), _dot(e0, e1), _dot(e1, e1)
    d20, d21 = _dot(vp, e0), _dot(vp, e1)
    denom = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d11 * d20 - d01 * d21) / denom
        w = (d00 * d21 - d01 * d20) / denom
    over = (da > 0.0) & (db > 0.0) & (denom > 0.0) & (v > eps) & (w > eps) & (1.0 - v - w > eps)
    return over, d, end, lower


def closest_segment_triangle(a: NDArray, b: NDArray, tri: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Closest points of segments ``a-b`` (n, 3) and triangles (n, 3, 3).

    The closest pair is an end of the segment with a point of the triangle, a point of the
    segment with a point of an edge, or a crossing (distance 0): every candidate is computed.

    Returns:
        distance (n,), point on the segment (n, 3), point on the triangle (n, 3).
    """
    n = a.shape[0]
    # each kind of candidate in one batch over every pair (the ends with the triangle, the
    # segment with its three edges): the arrays are small, and a call costs more than its rows
    ends_y = trimesh.triangles.closest_point(np.concatenate([tri, tri]), np.concatenate([a, b]))
    edge_a, edge_b = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]]), np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]])
    _, _, c1, c2 = closest_segment_segment(np.tile(a, (3, 1)), np.tile(b, (3, 1)), edge_a, edge_b)
    hit, point = segment_triangle_intersection(a, b, tri)
    ps = np.concatenate([a[None], b[None], c1.reshape(3, n, 3), point[None]])  # (k, n, 3)
    ys = np.concatenate([ends_y.reshape(2, n, 3), c2.reshape(3, n, 3), point[None]])
    dist = np.linalg.norm(ps - ys, axis=2)
    dist[-1] = np.where(hit, 0.0, np.inf)
    best = np.argmin(dist, axis=0)
    idx = np.arange(n)
    return dist[best, idx], ps[best, idx], ys[best, idx]


def winding_number(points: NDArray, triangles: NDArray) -> NDArray:
    """Generalised winding number of (m, 3) points w.r.t. a closed mesh (k, 3, 3): about 1
    inside, 0 outside, for outward-wound faces."""
    out = np.zeros(len(points))
    for i, x in enumerate(points):
        r = triangles - x  # (k, 3, 3)
        ln = np.linalg.norm(r, axis=2)
        r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
        num = _dot(r0, np.cross(r1, r2))
        den = (ln[:, 0] * ln[:, 1] * ln[:, 2] + _dot(r0, r1) * ln[:, 2] + _dot(r1, r2) * ln[:, 0]
               + _dot(r2, r0) * ln[:, 1])
        out[i] = np.sum(np.arctan2(num, den)) * 2.0 / (4.0 * np.pi)
    return out
