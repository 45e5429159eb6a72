"""Environment scenes: obstacles with exact signed distances, read from TOML.

Scene file (lengths in the file's ``units``, mesh vertices included; paths relative to the file)::

    units = "m"                 # or "mm"
    margin = 0.0                # clearance required between a proxy and an obstacle
    [[obstacle]]
    name = "floor"
    plane = { point = [0, 0, 0], normal = [0, 1, 0] }   # the side the normal points to is free
    [[obstacle]]
    name = "ball"
    sphere = { center = [0.5, 1.0, 0.0], radius = 0.2 }
    [[obstacle]]
    name = "stool"
    box = { center = [0.4, 0.25, 0.3], size = [0.4, 0.5, 0.4] }
    [[obstacle]]
    name = "rail"
    capsule = { a = [0, 1, -1], b = [0, 1, 1], radius = 0.03 }
    [[obstacle]]
    name = "table"
    mesh = "table.stl"          # anything trimesh loads: STL, OBJ, PLY, OFF, GLB/GLTF
    translation = [0.6, 0.0, 0.0]
    rotation_xyz_deg = [0, 90, 0]   # body-fixed X, then Y, then Z; or matrix = 3x3

The optional placement (``translation``, then ``rotation_xyz_deg`` or ``matrix``) maps the
obstacle's own coordinates ``x`` to the scene's: ``R x + translation``; it applies to every kind.

Signed distances are positive outside an obstacle and negative inside, for every kind (trimesh's
own convention is the opposite: it is not used for signs here; meshes use the winding number).

Meshes are validated when loaded: vertices merged, degenerate and duplicate faces removed,
winding made consistent, inward-wound meshes inverted, simple holes filled; each repair is noted
in :attr:`Scene.notes`. A mesh still open or inconsistently wound afterwards is refused
(:class:`casmocap.errors.MeshError`): its inside is not defined, so no constraint is built on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from casmocap.collision._toml import positive, read_toml, vector3
from casmocap.collision.geometry import (
    closest_segment_segment,
    closest_segment_triangle,
    segment_over_face,
    winding_number,
)
from casmocap.errors import FileFormatError, MeshError

_KINDS = ("plane", "sphere", "box", "capsule", "mesh")
#: penetration depth of a segment into a mesh is taken at this many points along it (only
#: while the segment is inside: clear of the mesh the distance is exact)
_DEPTH_SAMPLES = 33
#: faces meeting at less than this angle are coplanar: their edge is no feature of its own [rad]
_FLAT_RAD = 1e-4
#: a barycentric coordinate below this is zero: the point lies on the opposite edge
_BARY_EPS = 1e-9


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

    def segment_distance(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """(n,) smallest signed distance over each segment a-b (n, 3) [m]."""
        return np.minimum(self.signed_distance(a), self.signed_distance(b))

    def extent(self) -> float:
        return 0.0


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

    def segment_distance(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """(n,) smallest signed distance over each segment a-b (n, 3) [m]: from the centre's
        projection on the segment, clamped to its ends (as :meth:`segment_clearance`)."""
        ab = b - a
        to_centre = self.center - a
        t = np.clip(np.einsum("ij,ij->i", to_centre, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
        d = to_centre - t[:, None] * ab
        return np.sqrt(np.einsum("ij,ij->i", d, d)) - self.radius

    def extent(self) -> float:
        return 2.0 * self.radius


#: kinds of closest obstacle feature (:class:`Features`)
PLANE, LINE, POINT = 0, 1, 2
#: a segment whose core is this close to an obstacle (or inside it) is held by the separating
#: plane, whatever its closest feature: the direction to an edge or vertex is ill-defined there [m]
PLANE_BELOW_M = 1e-3
#: a second feature of a box or a mesh (see :meth:`Box.second_features`) has its closest point at
#: least this far from the first's: nearer, it is the same contact (an edge meeting the first at
#: its vertex) [m]
SECOND_APART_M = 1e-2
#: an edge's closest point within this fraction of its length of an end is at the vertex
_EDGE_T = 1e-9


class Features(NamedTuple):
    """The closest features of segments (n of them) and an obstacle.

    ``sd``, ``p``, ``normal``: as :meth:`_Linearised.segment_closest`. ``kind``: per segment, what
    the obstacle's closest point lies on: :data:`PLANE` (a face, or any feature where the segment
    is within :data:`PLANE_BELOW_M` or inside), :data:`LINE` (an edge, or a capsule's axis) or
    :data:`POINT` (a vertex, or an end of a capsule's axis). ``y``: a point of that feature (the
    closest surface point for a plane; on the edge's line, or the vertex, otherwise), ``u``: the
    plane's normal or the edge's unit direction (zero for a point), ``offset``: what the distance
    to the feature exceeds the signed distance by (a capsule obstacle's radius, else 0).
    """

    sd: NDArray[np.float64]
    p: NDArray[np.float64]
    normal: NDArray[np.float64]
    kind: NDArray[np.intp]
    y: NDArray[np.float64]
    u: NDArray[np.float64]
    offset: NDArray[np.float64]

    @classmethod
    def none(cls, n: int) -> Features:
        """Of n segments, none found: ``sd`` inf, the rest zero (``kind`` PLANE)."""
        return cls(np.full(n, np.inf), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, PLANE),
                   np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))

    def of(self, idx: NDArray[np.intp]) -> Features:
        """The features of the segments ``idx``."""
        return Features(self.sd[idx], self.p[idx], self.normal[idx], self.kind[idx], self.y[idx], self.u[idx],
                        self.offset[idx])

    def among(self, n: int, idx: NDArray[np.intp]) -> Features:
        """These features, of the segments ``idx`` of n, with none for the others."""
        out = Features.none(n)
        for mine, theirs in zip(out, self):
            mine[idx] = theirs
        return out


def _plane_features(sd: NDArray, p: NDArray, normal: NDArray) -> Features:
    n = len(sd)
    return Features(sd, p, normal, np.full(n, PLANE), p - sd[:, None] * normal, normal.copy(), np.zeros(n))


class _Linearised:
    """An obstacle whose clearance enters the NLP through its closest features, re-taken at each
    solution until the contact settles (see :mod:`casmocap.collision.constraints`)."""

    name: str

    @property
    def bounds(self) -> NDArray[np.float64]:
        """(2, 3) axis-aligned bounding box [m]."""
        raise NotImplementedError

    def extent(self) -> float:
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        raise NotImplementedError

    def segment_closest(self, a: NDArray, b: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """For segments a-b (n, 3): their smallest signed distance (n,), the point of each segment
        where it is reached (n, 3) and the outward unit normal of the separating plane there."""
        raise NotImplementedError

    def segment_distance(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        return self.segment_closest(a, b)[0]

    def segment_features(self, a: NDArray, b: NDArray) -> Features:
        """The closest features of segments a-b (n, 3): see :class:`Features`."""
        return _plane_features(*self.segment_closest(a, b))


def _normals(p: NDArray, y: NDArray, sd: NDArray, fallback: NDArray) -> NDArray:
    """Outward unit normals from the segment's point p to its closest surface point y."""
    v = (p - y) * np.where(sd < 0, -1.0, 1.0)[:, None]
    length = np.linalg.norm(v, axis=1)
    ok = length > 1e-12
    out = fallback.copy()
    out[ok] = v[ok] / length[ok, None]
    return out


@dataclass(frozen=True, eq=False)
class _Convex(_Linearised):
    """A convex solid with an analytic signed distance and an exact closest point of a segment."""

    def _closest_surface(self, points: NDArray) -> tuple[NDArray, NDArray]:
        """(closest surface points, outward normal there) of (n, 3) points."""
        raise NotImplementedError

    def _segment_minimum(self, a: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
        """(smallest signed distance (n,), its parameter t in [0, 1] (n,)) along segments a-b."""
        raise NotImplementedError

    def segment_closest(self, a: NDArray, b: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        sd, t = self._segment_minimum(a, b)
        p = a + t[:, None] * (b - a)
        y, normal = self._closest_surface(p)
        return sd, p, _normals(p, y, sd, normal)


def _box_edge_signs() -> tuple[NDArray, NDArray]:
    starts, ends = [], []
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                u = np.zeros(3)
                u[others[0]], u[others[1]] = s1, s2
                v = u.copy()
                u[axis], v[axis] = -1.0, 1.0
                starts.append(u)
                ends.append(v)
    return np.array(starts), np.array(ends)


#: the box's 12 edges in its own frame, as signs of the half sizes at their two ends
_BOX_EDGE_STARTS, _BOX_EDGE_ENDS = _box_edge_signs()
#: the 15 pairs of the 6 face functions +-x_i - h_i
_FACE_PAIRS = np.array([(k, m) for k in range(6) for m in range(k + 1, 6)])


@dataclass(frozen=True, eq=False)
class Box(_Convex):
    """A box: ``center`` [m], edge lengths ``size`` [m] along the columns of ``rotation``."""

    name: str
    center: NDArray[np.float64]
    size: NDArray[np.float64]
    rotation: NDArray[np.float64]

    def _local(self, points: ArrayLike) -> NDArray:
        return (np.atleast_2d(np.asarray(points, dtype=float)) - self.center) @ self.rotation

    @property
    def bounds(self) -> NDArray[np.float64]:
        half = np.abs(self.rotation) @ (self.size / 2)
        return np.array([self.center - half, self.center + half])

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        x = np.abs(self._local(points)) - self.size / 2
        return np.linalg.norm(np.maximum(x, 0.0), axis=1) + np.minimum(np.max(x, axis=1), 0.0)

    def _segment_minimum(self, a: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
        """Exact, in closed form. Everywhere sdf(x) >= max_k f_k(x), the six face functions
        f = +-x_i - h_i (affine along the segment), with equality inside the box. Their maximum is
        convex piecewise-linear in t: its minimum is at an end or where two pieces cross. Where
        that minimum is negative the segment enters the box and it is the signed distance's
        minimum; otherwise the segment is clear and its distance to the box is reached at one of
        its ends or against one of the 12 edges (a point of a face nearer than both is reached
        along a direction parallel to the face, so also at an end or an edge)."""
        n = len(a)
        la, lb = self._local(a), self._local(b)
        h = self.size / 2
        slope = np.concatenate([lb - la, la - lb], axis=1)  # (n, 6)
        icpt = np.concatenate([la - h, -la - h], axis=1)
        k, m = _FACE_PAIRS[:, 0], _FACE_PAIRS[:, 1]
        ds = slope[:, k] - slope[:, m]
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = np.where(np.abs(ds) > 1e-300, (icpt[:, m] - icpt[:, k]) / ds, 0.0)
        # (NaN to 0 and clipped to [0, 1]: fmax drops a NaN; NumPy's nan_to_num costs 30 us a call)
        tc = np.concatenate([np.zeros((n, 1)), np.ones((n, 1)), np.minimum(np.fmax(tc, 0.0), 1.0)], axis=1)
        inner = np.max(icpt[:, None, :] + tc[:, :, None] * slope[:, None, :], axis=2)  # (n, 17)
        best = np.argmin(inner, axis=1)
        rows = np.arange(n)
        value, t = inner[rows, best], tc[rows, best]
        clear = value >= 0.0
        if np.any(clear):
            ca_, cb_ = la[clear], lb[clear]
            c = len(ca_)
            e0 = np.tile(_BOX_EDGE_STARTS * h, (c, 1))
            e1 = np.tile(_BOX_EDGE_ENDS * h, (c, 1))
            s_, tau, p1, p2 = closest_segment_segment(np.repeat(ca_, 12, axis=0), np.repeat(cb_, 12, axis=0), e0, e1)
            edge = np.linalg.norm(p1 - p2, axis=1).reshape(c, 12)
            # kept for :meth:`second_features`, which asks next for the same segments
            object.__setattr__(self, "_edges_seen", (a.tobytes() + b.tobytes(), clear, tau, p1, p2, edge))
            ends = np.stack([np.linalg.norm(np.maximum(np.abs(ca_) - h, 0.0), axis=1),
                             np.linalg.norm(np.maximum(np.abs(cb_) - h, 0.0), axis=1)], axis=1)
            cand = np.concatenate([ends, edge], axis=1)
            cand_t = np.concatenate([np.zeros((c, 1)), np.ones((c, 1)), s_.reshape(c, 12)], axis=1)
            j = np.argmin(cand, axis=1)
            r = np.arange(c)
            value[clear], t[clear] = cand[r, j], cand_t[r, j]
        return value, t

    def segment_features(self, a: NDArray, b: NDArray) -> Features:
        """Where a segment's closest point lies outside the box across one of its faces' planes,
        the feature is that face; across two, the edge between them; across three, the vertex."""
        sd, p, normal = self.segment_closest(a, b)
        x = self._local(p)
        h = self.size / 2
        inside = sd < 0.0
        if inside.any():
            # a core inside the box is held by the face whose plane both its ends are farthest out
            # of (the separating axis of least penetration among the faces' normals): the face
            # nearest its deepest point can be one that its ends are far behind (a shank through
            # a box corner, deepest at a tie of two faces: the plane of the other would move the
            # knee 30 cm), and ties flip with round-off
            la, lb = self._local(a[inside]), self._local(b[inside])
            out_of = np.minimum(np.concatenate([la - h, -la - h], axis=1), np.concatenate([lb - h, -lb - h], axis=1))
            face = np.argmax(out_of, axis=1)
            axis, sign = face % 3, np.where(face < 3, 1.0, -1.0)
            rows = np.arange(len(face))
            n_local = np.zeros((len(face), 3))
            n_local[rows, axis] = sign
            y_local = x[inside].copy()
            y_local[rows, axis] = sign * h[axis]
            normal = normal.copy()
            normal[inside] = n_local @ self.rotation.T
        out = _plane_features(sd, p, normal)
        if inside.any():
            # (the plane through the face: y on it, whatever the signed distance)
            out.y[inside] = y_local @ self.rotation.T + self.center
        beyond = np.abs(x) > h
        count = beyond.sum(axis=1)
        clear = sd > PLANE_BELOW_M
        corner = np.clip(x, -h, h) @ self.rotation.T + self.center
        line = clear & (count == 2)
        if line.any():
            axis = np.argmin(beyond[line], axis=1)  # the one coordinate within the box
            out.kind[line] = LINE
            out.y[line] = corner[line]
            out.u[line] = self.rotation.T[axis]
        point = clear & (count == 3)
        if point.any():
            out.kind[point] = POINT
            out.y[point] = corner[point]
            out.u[point] = 0.0
        return out

    def second_features(self, a: NDArray, b: NDArray, first: Features, band: float) -> Features:
        """For segments a-b (n, 3) held off an edge or a vertex (``first.kind`` LINE or POINT, clear
        of the box), the nearest other edge or vertex: the box's closest point on it at least
        :data:`SECOND_APART_M` from the first's, the segment's distance to it within ``band`` of the
        first's (``sd`` inf where there is none). A core nearly parallel to a face and spanning it
        is closest to one of the face's two edges or to the other as it tilts by a hair (the
        shank alongside a box): held off one of them only, each solve tilts it into the other.

        ``p``: the segment's closest point to that feature; ``kind``: LINE (the edge's interior)
        or POINT (a vertex); ``y``: a point of the edge's line, or the vertex; ``u``: the edge's
        unit direction (zero for a vertex); ``normal`` zero, ``offset`` zero."""
        n = len(a)
        out = Features.none(n)
        idx = np.flatnonzero((first.kind != PLANE) & np.isfinite(first.sd))
        if not idx.size:
            return out
        h = self.size / 2
        c = len(idx)
        seen = getattr(self, "_edges_seen", None)
        if seen is not None and seen[0] == a.tobytes() + b.tobytes() and bool(seen[1][idx].all()):
            # the segments' distances to the edges, as the closest points computed them
            rows = ((np.cumsum(seen[1]) - 1)[idx][:, None] * 12 + np.arange(12)).ravel()
            tau, p_core, p_box, dist = seen[2][rows], seen[3][rows], seen[4][rows], seen[5].ravel()[rows].reshape(c, 12)
        else:
            la, lb = self._local(a[idx]), self._local(b[idx])
            e0 = np.tile(_BOX_EDGE_STARTS * h, (c, 1))
            e1 = np.tile(_BOX_EDGE_ENDS * h, (c, 1))
            _, tau, p_core, p_box = closest_segment_segment(np.repeat(la, 12, axis=0), np.repeat(lb, 12, axis=0), e0, e1)
            dist = np.linalg.norm(p_core - p_box, axis=1).reshape(c, 12)
        # the first feature's closest box point: the closest point of the segment clipped to the box
        y_first = np.minimum(np.maximum(self._local(first.p[idx]), -h), h)
        apart = np.linalg.norm(p_box.reshape(c, 12, 3) - y_first[:, None, :], axis=2) > SECOND_APART_M
        dist = np.where(apart, dist, np.inf)
        k = np.argmin(dist, axis=1)
        rows = np.arange(c)
        best = dist[rows, k]
        ok = best <= first.sd[idx] + band
        if not ok.any():
            return out
        sel, kk = idx[ok], rows[ok] * 12 + k[ok]
        t_edge = tau[kk]
        on_line = (t_edge > _EDGE_T) & (t_edge < 1.0 - _EDGE_T)
        axis = kk % 12 // 4  # the edges run along x (0-3), y (4-7), z (8-11) in the box's frame
        out.sd[sel] = best[ok]
        out.p[sel] = p_core[kk] @ self.rotation.T + self.center
        out.y[sel] = p_box[kk] @ self.rotation.T + self.center
        out.kind[sel] = np.where(on_line, LINE, POINT)
        out.u[sel] = np.where(on_line[:, None], self.rotation.T[axis], 0.0)
        return out

    def _closest_surface(self, points: NDArray) -> tuple[NDArray, NDArray]:
        x = self._local(points)
        h = self.size / 2
        y = np.clip(x, -h, h)
        inside = np.all(np.abs(x) <= h, axis=1)
        axis = np.argmax(np.abs(x) - h, axis=1)
        rows = np.arange(len(x))
        sign = np.where(x[rows, axis] >= 0, 1.0, -1.0)
        y[inside, axis[inside]] = (sign * h[axis])[inside]
        normal = np.zeros_like(x)
        normal[rows, axis] = sign
        return y @ self.rotation.T + self.center, normal @ self.rotation.T


@dataclass(frozen=True, eq=False)
class CapsuleObstacle(_Convex):
    """A capsule: the points within ``radius`` [m] of the segment ``a``-``b`` [m]."""

    name: str
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    radius: float

    @property
    def bounds(self) -> NDArray[np.float64]:
        return np.array([np.minimum(self.a, self.b) - self.radius, np.maximum(self.a, self.b) + self.radius])

    def _axis(self, points: NDArray) -> NDArray:
        n = len(points)
        _, _, _, c = closest_segment_segment(points, points, np.broadcast_to(self.a, (n, 3)), np.broadcast_to(self.b, (n, 3)))
        return c

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        x = np.atleast_2d(np.asarray(points, dtype=float))
        return np.linalg.norm(x - self._axis(x), axis=1) - self.radius

    def segment_features(self, a: NDArray, b: NDArray) -> Features:
        """The feature is the capsule's axis (a line, offset by the radius) where the closest
        point of the axis is inside it, else the end of the axis (a point)."""
        n = len(a)
        _, s_axis, p, c = closest_segment_segment(a, b, np.broadcast_to(self.a, (n, 3)), np.broadcast_to(self.b, (n, 3)))
        core = np.linalg.norm(p - c, axis=1)
        sd = core - self.radius
        y, normal = self._closest_surface(p)
        normal = _normals(p, y, sd, normal)
        out = _plane_features(sd, p, normal)
        clear = core > PLANE_BELOW_M
        length = float(np.linalg.norm(self.b - self.a))
        interior = clear & (s_axis > 0.0) & (s_axis < 1.0) & (length > 0)
        ends = clear & ~interior
        out.kind[interior], out.kind[ends] = LINE, POINT
        out.y[clear] = c[clear]
        out.u[interior] = (self.b - self.a) / max(length, 1e-300)
        out.u[ends] = 0.0
        out.offset[clear] = self.radius
        return out

    def _segment_minimum(self, a: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
        """Exact: the distance between the segment and the capsule's axis, minus its radius."""
        n = len(a)
        t, _, p1, p2 = closest_segment_segment(a, b, np.broadcast_to(self.a, (n, 3)), np.broadcast_to(self.b, (n, 3)))
        return np.linalg.norm(p1 - p2, axis=1) - self.radius, t

    def _closest_surface(self, points: NDArray) -> tuple[NDArray, NDArray]:
        c = self._axis(points)
        v = points - c
        length = np.linalg.norm(v, axis=1)
        ortho = np.cross(self.b - self.a if np.linalg.norm(self.b - self.a) > 0 else [1.0, 0, 0], [0.0, 0.0, 1.0])
        if np.linalg.norm(ortho) < 1e-12:
            ortho = np.array([1.0, 0.0, 0.0])
        u = np.where(length[:, None] > 1e-12, v / np.maximum(length, 1e-300)[:, None], ortho / np.linalg.norm(ortho))
        return c + self.radius * u, u


@dataclass(frozen=True, eq=False)
class MeshObstacle(_Linearised):
    """A closed, consistently wound triangle mesh [m] (validated by :func:`load_scene`)."""

    name: str
    mesh: trimesh.Trimesh
    source: str = ""

    # The mesh is validated at load and not changed after: its arrays are taken once (each access
    # of a trimesh attribute checks the mesh's data against its cache: 50-60 us a time, several
    # times per frame near a mesh)
    @property
    def bounds(self) -> NDArray[np.float64]:
        return self._bounds

    @cached_property
    def _bounds(self) -> NDArray[np.float64]:
        out = np.array(self.mesh.bounds, dtype=float)
        out.setflags(write=False)
        return out

    @cached_property
    def _faces(self) -> NDArray[np.int64]:
        return np.asarray(self.mesh.faces, dtype=np.int64)

    @cached_property
    def _vertices(self) -> NDArray[np.float64]:
        return np.asarray(self.mesh.vertices, dtype=float)

    @cached_property
    def _face_normals(self) -> NDArray[np.float64]:
        return np.asarray(self.mesh.face_normals, dtype=float)

    @cached_property
    def _triangles(self) -> NDArray:
        return np.asarray(self.mesh.triangles, dtype=float)

    @cached_property
    def _triangle_bounds(self) -> tuple[NDArray, NDArray]:
        tri = self._triangles
        return tri.min(axis=1), tri.max(axis=1)

    def inside(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Points inside the mesh (winding number > 1/2)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        lo, hi = self.bounds
        within = ((x[:, 0] >= lo[0]) & (x[:, 0] <= hi[0]) & (x[:, 1] >= lo[1]) & (x[:, 1] <= hi[1])
                  & (x[:, 2] >= lo[2]) & (x[:, 2] <= hi[2]))
        out = np.zeros(len(x), dtype=bool)
        if within.any():
            out[within] = winding_number(x[within], self._triangles) > 0.5
        return out

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n,) exact signed distances of (n, 3) points [m] (trimesh's closest points, the sign
        from the winding number)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        _, dist, _ = trimesh.proximity.closest_point(self.mesh, x)
        return np.where(self.inside(x), -1.0, 1.0) * np.asarray(dist, dtype=float)

    @cached_property
    def _sharp_edges(self) -> frozenset[tuple[int, int]]:
        """Edges (sorted vertex pairs) whose two faces meet at an angle (not coplanar)."""
        edges = np.sort(np.asarray(self.mesh.face_adjacency_edges), axis=1)
        angles = np.asarray(self.mesh.face_adjacency_angles)
        return frozenset(map(tuple, edges[angles > _FLAT_RAD].tolist()))

    @cached_property
    def _sharp_vertices(self) -> NDArray[np.bool_]:
        """Vertices whose faces are not all coplanar."""
        normals = np.asarray(self.mesh.face_normals)
        out = np.zeros(len(self.mesh.vertices), dtype=bool)
        for v, faces in enumerate(np.asarray(self.mesh.vertex_faces)):
            f = faces[faces >= 0]
            if f.size:
                out[v] = bool(np.any(normals[f] @ normals[f[0]] < np.cos(_FLAT_RAD)))
        return out

    def segment_closest(
        self, a: NDArray, b: NDArray, search: float | NDArray = 0.1
    ) -> tuple[NDArray, NDArray, NDArray]:
        """As for other obstacles; exact where a segment is clear of the mesh. Segments farther
        than ``search`` [m] (per segment or one value) from every triangle get the lower bound
        ``search`` (outside) without a closest point. Inside, the depth is that of the deepest of
        33 points along the segment."""
        f = self.segment_features(a, b, search)
        return f.sd, f.p, f.normal

    def segment_features(self, a: NDArray, b: NDArray, search: float | NDArray = 0.1) -> Features:  # type: ignore[override]
        """As :meth:`segment_closest`, with the features: the closest point of the mesh on the
        inside of a triangle is on a face; on an edge between two faces at an angle, on that edge
        (a line); on a vertex where faces meet at an angle, on that vertex; an edge or vertex
        among coplanar faces is part of their face."""
        n = len(a)
        closest_tri = np.full(n, -1)
        closest_y = np.zeros((n, 3))
        # (NumPy's broadcast_to, tile and r_ cost 20-40 us a call: a few calls per frame near a mesh)
        sd = np.full(n, float(search)) if np.ndim(search) == 0 else np.array(search, dtype=float).reshape(n)
        reach = sd.copy()
        p = (a + b) / 2
        normal = np.zeros((n, 3))
        normal[:, 2] = 1.0
        lo_t, hi_t = self._triangle_bounds
        tri = self._triangles
        deep: list[int] = []
        # candidate triangles of every segment (boxes within ``search``), then one batch of exact
        # segment-triangle closest points for all of them
        lo = np.minimum(a, b) - reach[:, None]
        hi = np.maximum(a, b) + reach[:, None]
        overlap = (hi_t[None, :, 0] >= lo[:, None, 0]) & (lo_t[None, :, 0] <= hi[:, None, 0])
        for axis in (1, 2):
            overlap &= (hi_t[None, :, axis] >= lo[:, None, axis]) & (lo_t[None, :, axis] <= hi[:, None, axis])
        si, ti = np.nonzero(overlap)  # (n, n_triangles): by segment, then triangle
        face_interior = np.zeros(n, dtype=bool)  # the closest point inside a triangle, the segment over it
        if si.size:
            # a segment wholly over a triangle, its nearer end projecting inside it, is nearest
            # there (exact); a triangle no nearer than the best of those even at its plane cannot
            # be the nearest: only the other pairs need the full segment-triangle computation
            # (a foot over a floor: none of them)
            a_s, b_s, tri_s, normals_s = a[si], b[si], tri[ti], self._face_normals[ti]
            over, dist_over, ps, lower = segment_over_face(a_s, b_s, tri_s, normals_s, _BARY_EPS)
            best_over = np.full(n, np.inf)
            np.minimum.at(best_over, si[over], dist_over[over])
            full = ~over & (lower < best_over[si])
            dist = np.where(over, dist_over, np.inf)
            ys = ps - dist_over[:, None] * normals_s
            if full.any():
                dist[full], ps[full], ys[full] = closest_segment_triangle(a_s[full], b_s[full], tri_s[full])
            order = np.lexsort((dist, si))  # by segment, nearest first
            first = order[np.concatenate(([True], si[order][1:] != si[order][:-1]))]
            has = si[first]
            best_d, best_p, best_y = dist[first], ps[first], ys[first]
            # (a point whose closest surface point is inside a face, on its outer side, is outside)
            inside = np.zeros(len(first), dtype=bool)
            check = ~over[first]
            if check.any():
                inside[check] = self.inside(best_p[check])
            face_interior[has[over[first]]] = True
            for k, i in enumerate(has):
                if best_d[k] <= 1e-12 or inside[k]:
                    deep.append(int(i))
                    continue
                sd[i], p[i] = best_d[k], best_p[k]
                normal[i] = (best_p[k] - best_y[k]) / best_d[k]
                closest_tri[i], closest_y[i] = ti[first][k], best_y[k]
            found = np.zeros(n, dtype=bool)
            found[has] = True
        else:
            found = np.zeros(n, dtype=bool)
        missing = np.flatnonzero(~found)
        if missing.size:  # nothing within reach: outside, or deep inside a large mesh
            deep += [int(i) for i in missing[self.inside(a[missing])]]
        if deep:
            t = np.linspace(0.0, 1.0, _DEPTH_SAMPLES)
            for i in deep:
                pts = a[i] + t[:, None] * (b[i] - a[i])
                closest, dist, face = trimesh.proximity.closest_point(self.mesh, pts)
                signed = np.where(self.inside(pts), -1.0, 1.0) * dist
                k = int(np.argmin(signed))
                sd[i], p[i] = signed[k], pts[k]
                v = closest[k] - pts[k] if signed[k] < 0 else pts[k] - closest[k]
                length = float(np.linalg.norm(v))
                normal[i] = v / length if length > 1e-12 else self._face_normals[face[k]]
        out = _plane_features(sd, p, normal)
        sharp = np.flatnonzero((closest_tri >= 0) & (sd > PLANE_BELOW_M) & ~face_interior)
        if sharp.size:
            faces = self._faces[closest_tri[sharp]]
            bary = trimesh.triangles.points_to_barycentric(tri[closest_tri[sharp]], closest_y[sharp])
            on = bary > _BARY_EPS  # the triangle's vertices the point depends on
            verts = self._vertices
            for k, m in enumerate(sharp):
                used = faces[k][on[k]]
                if used.size == 2 and tuple(sorted(used.tolist())) in self._sharp_edges:
                    d = verts[used[1]] - verts[used[0]]
                    out.kind[m], out.y[m], out.u[m] = LINE, closest_y[m], d / np.linalg.norm(d)
                elif used.size == 1 and self._sharp_vertices[used[0]]:
                    out.kind[m], out.y[m], out.u[m] = POINT, verts[used[0]], 0.0
        return out

    @cached_property
    def _sharp_edge_ends(self) -> tuple[NDArray, NDArray]:
        """The two ends (each (E, 3)) of every sharp edge (:attr:`_sharp_edges`)."""
        edges = np.array(sorted(self._sharp_edges), dtype=np.int64).reshape(-1, 2)
        return self._vertices[edges[:, 0]], self._vertices[edges[:, 1]]

    def second_features(self, a: NDArray, b: NDArray, first: Features, band: float) -> Features:
        """As :meth:`Box.second_features`: for segments held off a sharp edge or vertex, the
        nearest other sharp edge or vertex (its closest point at least :data:`SECOND_APART_M`
        from the first's, the segment within ``band`` of it beyond its distance from the first)."""
        n = len(a)
        out = Features.none(n)
        idx = np.flatnonzero((first.kind != PLANE) & np.isfinite(first.sd))
        e0, e1 = self._sharp_edge_ends
        if not (idx.size and len(e0)):
            return out
        reach = first.sd[idx] + band
        lo = np.minimum(a[idx], b[idx]) - reach[:, None]
        hi = np.maximum(a[idx], b[idx]) + reach[:, None]
        lo_e, hi_e = np.minimum(e0, e1), np.maximum(e0, e1)
        overlap = np.all((hi_e[None, :, :] >= lo[:, None, :]) & (lo_e[None, :, :] <= hi[:, None, :]), axis=2)
        si, ei = np.nonzero(overlap)
        if not si.size:
            return out
        _, tau, p_core, p_mesh = closest_segment_segment(a[idx[si]], b[idx[si]], e0[ei], e1[ei])
        dist = np.linalg.norm(p_core - p_mesh, axis=1)
        apart = np.linalg.norm(p_mesh - first.y[idx[si]], axis=1) > SECOND_APART_M
        dist = np.where(apart & (dist <= reach[si]), dist, np.inf)
        order = np.lexsort((dist, si))
        best = order[np.concatenate(([True], si[order][1:] != si[order][:-1]))]
        best = best[np.isfinite(dist[best])]
        if not best.size:
            return out
        sel = idx[si[best]]
        on_line = (tau[best] > _EDGE_T) & (tau[best] < 1.0 - _EDGE_T)
        direction = e1[ei[best]] - e0[ei[best]]
        out.sd[sel] = dist[best]
        out.p[sel] = p_core[best]
        out.y[sel] = p_mesh[best]
        out.kind[sel] = np.where(on_line, LINE, POINT)
        out.u[sel] = np.where(on_line[:, None], direction / np.linalg.norm(direction, axis=1)[:, None], 0.0)
        return out


Obstacle = HalfSpace | Sphere | Box | CapsuleObstacle | MeshObstacle


@dataclass(frozen=True)
class Scene:
    """Obstacles [m] and the default clearance ``margin`` [m] required from them.

    ``notes``: what the loader repaired in the meshes (one line each).
    """

    obstacles: tuple[Obstacle, ...]
    margin: float = 0.0
    source: str | None = None
    notes: tuple[str, ...] = ()

    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise KeyError(f"no obstacle '{name}' in the scene ({', '.join(o.name for o in self.obstacles)})")

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(n,) whether each of (n, 3) points lies inside an obstacle (meshes: only points within
        their bounding box are tested, by winding number)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.zeros(len(x), dtype=bool)
        if not len(x):
            return out
        lo, hi = x.min(axis=0).tolist(), x.max(axis=0).tolist()
        for o, bounds in zip(self.obstacles, self._bound_lists):
            if bounds is not None and not all(h >= b0 and l_ <= b1 for l_, h, b0, b1 in zip(lo, hi, *bounds)):
                continue  # no point within the obstacle's bounding box
            out |= o.inside(x) if isinstance(o, MeshObstacle) else o.signed_distance(x) < 0
        return out

    @cached_property
    def _bound_lists(self) -> tuple[tuple[list[float], list[float]] | None, ...]:
        """:attr:`_bounds` as lists of floats (a few comparisons of numbers cost less than the
        array operations of the same test)."""
        return tuple(None if b is None else (b[0].tolist(), b[1].tolist()) for b in self._bounds)

    @cached_property
    def _bounds(self) -> tuple[NDArray[np.float64] | None, ...]:
        """Each obstacle's (2, 3) bounding box [m] (None: a half-space)."""
        return tuple(
            None if isinstance(o, HalfSpace)
            else np.array([o.center - o.radius, o.center + o.radius]) if isinstance(o, Sphere)
            else np.asarray(o.bounds, dtype=float)
            for o in self.obstacles
        )

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n,) smallest signed distance of (n, 3) points to any obstacle [m] (+inf: none)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.full(len(x), np.inf)
        for o in self.obstacles:
            out = np.minimum(out, o.signed_distance(x))
        return out


def _placement(path: Path, table: dict[str, Any], where: str, scale: float) -> tuple[NDArray, NDArray]:
    """(R, t) of the obstacle's optional placement."""
    t = vector3(path, f"{where} translation", table.get("translation", [0, 0, 0]), scale)
    if "rotation_xyz_deg" in table and "matrix" in table:
        raise FileFormatError(path, f"{where}: give rotation_xyz_deg or matrix, not both")
    if "rotation_xyz_deg" in table:
        from scipy.spatial.transform import Rotation

        angles = vector3(path, f"{where} rotation_xyz_deg", table["rotation_xyz_deg"], 1.0)
        return Rotation.from_euler("XYZ", angles, degrees=True).as_matrix(), t
    if "matrix" in table:
        try:
            r = np.asarray(table["matrix"], dtype=float).reshape(3, 3)
        except (TypeError, ValueError) as exc:
            raise FileFormatError(path, f"{where}: matrix must be 3x3 numbers") from exc
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise FileFormatError(path, f"{where}: matrix is not a rotation (orthonormal, det +1)")
        return r, t
    return np.eye(3), t


def _load_mesh(path: Path, file: str, where: str, scale: float, notes: list[str]) -> trimesh.Trimesh:
    mesh_path = (path.parent / file).resolve()
    if not mesh_path.is_file():
        raise FileFormatError(path, f"{where}: mesh file {mesh_path} not found (paths are relative to the scene file)")
    try:
        loaded = trimesh.load(str(mesh_path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise FileFormatError(mesh_path, f"{where}: trimesh cannot read this mesh: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(mesh_path, f"{where}: no triangles in the mesh", defect="empty")
    mesh = loaded.copy()
    label = f"{where} ({mesh_path.name})"
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(mesh_path, f"{where}: non-finite vertex coordinates", defect="non-finite vertices")
    n_vertices = len(mesh.vertices)
    mesh.merge_vertices()
    if len(mesh.vertices) < n_vertices:
        notes.append(f"{label}: merged {n_vertices - len(mesh.vertices)} duplicate vertices")
    keep = mesh.nondegenerate_faces(height=1e-9 * max(mesh.scale, 1e-300)) & mesh.unique_faces()
    if not keep.all():
        mesh.update_faces(keep)
        mesh.remove_unreferenced_vertices()
        notes.append(f"{label}: removed {int((~keep).sum())} degenerate or duplicate faces")
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
        if not mesh.is_winding_consistent:
            raise MeshError(mesh_path, f"{where}: faces are inconsistently wound and cannot be made consistent "
                            "(non-manifold edges?); its inside is undefined", defect="inconsistent winding")
        notes.append(f"{label}: made the winding of its faces consistent")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        if not mesh.is_watertight:
            open_edges = int(np.sum(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1).shape[0]))
            raise MeshError(
                mesh_path, f"{where}: the mesh is not watertight ({open_edges} open edges); its inside is "
                "undefined: close it (e.g. in Blender, 3D-Print toolbox) or use box/capsule obstacles",
                defect="not watertight",
            )
        notes.append(f"{label}: filled holes to make it watertight")
    if mesh.volume < 0:
        mesh.invert()
        notes.append(f"{label}: faces were wound inward (normals flipped): inverted")
    if not mesh.volume > 0:
        raise MeshError(mesh_path, f"{where}: the mesh encloses no volume", defect="zero volume")
    mesh.apply_scale(scale)
    return mesh


def _obstacle(path: Path, table: dict[str, Any], index: int, scale: float, notes: list[str]) -> Obstacle:
    name = str(table.get("name", f"obstacle{index}"))
    where = f"obstacle '{name}'"
    kinds = [k for k in _KINDS if k in table]
    if len(kinds) != 1:
        raise FileFormatError(path, f"{where}: give exactly one of {', '.join(_KINDS)} (got {kinds or 'none'})")
    kind = kinds[0]
    rot, shift = _placement(path, table, where, scale)
    spec = table[kind]
    if kind == "mesh":
        if not isinstance(spec, str):
            raise FileFormatError(path, f"{where}: mesh must be a file name, got {spec!r}")
        mesh = _load_mesh(path, spec, where, scale, notes)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rot, shift
        mesh.apply_transform(transform)
        return MeshObstacle(name, mesh, str((path.parent / spec).resolve()))
    if not isinstance(spec, dict):
        raise FileFormatError(path, f"{where}: {kind} must be a table, got {spec!r}")
    if kind == "plane":
        normal = vector3(path, f"{where} normal", spec.get("normal"), 1.0)
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise FileFormatError(path, f"{where}: the plane normal is zero")
        point = vector3(path, f"{where} point", spec.get("point", [0, 0, 0]), scale)
        return HalfSpace(name, rot @ point + shift, rot @ normal / length)
    if kind == "sphere":
        radius = positive(path, f"{where}: sphere radius", spec.get("radius"), scale)
        return Sphere(name, rot @ vector3(path, f"{where} center", spec.get("center"), scale) + shift, radius)
    if kind == "capsule":
        radius = positive(path, f"{where}: capsule radius", spec.get("radius"), scale)
        a = rot @ vector3(path, f"{where} a", spec.get("a"), scale) + shift
        b = rot @ vector3(path, f"{where} b", spec.get("b"), scale) + shift
        return CapsuleObstacle(name, a, b, radius)
    size = vector3(path, f"{where} size", spec.get("size"), scale)
    if not np.all(size > 0):
        raise FileFormatError(path, f"{where}: box size must be three numbers > 0, got {spec.get('size')!r}")
    center = rot @ vector3(path, f"{where} center", spec.get("center", [0, 0, 0]), scale) + shift
    return Box(name, center, size, rot)


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file (see the module docstring).

    Raises:
        FileFormatError: not TOML, unknown units, malformed obstacle (names the file and obstacle).
        MeshError: a mesh whose inside cannot be trusted (names the mesh file and the defect).
    """
    path = Path(path)
    doc, scale = read_toml(path, "scene")
    margin = doc.get("margin", 0.0)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not np.isfinite(margin) or margin < 0:
        raise FileFormatError(path, f"margin must be a number >= 0, got {margin!r}")
    tables = doc.get("obstacle", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise FileFormatError(path, "obstacles must be [[obstacle]] tables")
    if not tables:
        raise FileFormatError(path, "the scene has no [[obstacle]]: nothing to keep the body out of")
    notes: list[str] = []
    obstacles = tuple(_obstacle(path, t, i, scale, notes) for i, t in enumerate(tables, start=1))
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        raise FileFormatError(path, f"obstacle names must be unique: {names}")
    return Scene(obstacles, float(margin) * scale, str(path), tuple(notes))
