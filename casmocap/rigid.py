"""Rigid-body frames from marker clusters (a head cap, a hand-held tool, a limb's cluster).

Two constructions, vectorised over frames:

- :func:`three_marker_frame`, the head frame of three markers: with ``v1 = x1 - x0`` and
  ``v2 = x2 - x0``, ``w1 = v1 / |v1|``, ``w3 = (w1 x v2) / |w1 x v2|``, ``w2 = w3 x w1``; the frame's
  origin is ``x0`` and its axes the columns ``(w1, w2, w3)``.
- :func:`fit_poses`, the least-squares pose of a cluster of three or more markers of known local
  shape: the rotation and translation that bring the shape closest to the seen markers (Kabsch,
  Acta Cryst. A32, 1976; with the reflection guard of Umeyama, IEEE PAMI 1991; Söderkvist &
  Wedin, J. Biomech. 1993 for marker clusters), with its RMS residual, from whatever markers a
  frame sees (at least three not on a line; else NaN and a flag).

A :class:`RigidBody` learns its shape from a trial (the clusters' mean shape after aligning the
frames that see every marker) and gives every frame's pose. The head-tracking stage of the seed:
:func:`calibrate_point` finds a point's place in the body frame (e.g. the eyes' viewpoint from a
known global viewpoint during a calibration posture), and :func:`track_point` gives its global
position at run time by composing the body's pose with it.

Written by hand (numpy): a batched 3 x 3 SVD; scipy's ``Rotation.align_vectors`` solves one frame
at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import MarkerError
from casmocap.motion import MarkerTrajectories

#: markers closer than this to the line through the others give no orientation [m]
COLLINEAR_M = 1e-3
#: flags of a frame's pose
FEW_MARKERS = "fewer_than_3_markers"
COLLINEAR = "markers_collinear"


def three_marker_frame(x0: ArrayLike, x1: ArrayLike, x2: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(rotations (n, 3, 3) whose columns are w1, w2, w3; origins (n, 3) = x0) from three
    markers' positions (n, 3) each; NaN where one is missing or the three are collinear."""
    a, b, c = (np.asarray(v, dtype=float).reshape(-1, 3) for v in (x0, x1, x2))
    v1, v2 = b - a, c - a
    with np.errstate(invalid="ignore", divide="ignore"):
        w1 = v1 / np.linalg.norm(v1, axis=1, keepdims=True)
        n3 = np.cross(w1, v2)
        w3 = n3 / np.linalg.norm(n3, axis=1, keepdims=True)
    w2 = np.cross(w3, w1)
    r = np.stack([w1, w2, w3], axis=2)
    bad = ~np.isfinite(r).all(axis=(1, 2)) | (np.linalg.norm(n3, axis=1) < COLLINEAR_M * 1e-3)
    r[bad] = np.nan
    origin = a.copy()
    origin[bad] = np.nan
    return r, origin


@dataclass(frozen=True)
class RigidPoses:
    """Poses of a rigid body over frames.

    Attributes:
        rotations: (n, 3, 3) body-to-world rotations (NaN where not determined).
        translations: (n, 3) world positions of the body frame's origin [m].
        rms_mm: (n,) RMS distance of the seen markers from the fitted shape [mm].
        n_markers: (n,) markers used.
        flags: (n,) "" or why the pose is NaN.
    """

    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    rms_mm: NDArray[np.float64]
    n_markers: NDArray[np.int_]
    flags: NDArray[np.str_]

    @property
    def valid(self) -> NDArray[np.bool_]:
        return np.asarray(np.isfinite(self.translations).all(axis=1))

    def subset(self, frames: slice | ArrayLike) -> RigidPoses:
        """The poses of some frames (a slice or indices)."""
        sel = frames if isinstance(frames, slice) else np.asarray(frames)
        return RigidPoses(self.rotations[sel], self.translations[sel], self.rms_mm[sel], self.n_markers[sel],
                          self.flags[sel])

    def to_world(self, local: ArrayLike) -> NDArray[np.float64]:
        """A point (3,) in the body frame -> (n, 3) its world positions."""
        p = np.asarray(local, dtype=float).reshape(3)
        return np.asarray(np.einsum("kij,j->ki", self.rotations, p) + self.translations)

    def to_body(self, world: ArrayLike) -> NDArray[np.float64]:
        """World points (n, 3), one per frame -> (n, 3) in the body frame."""
        w = np.asarray(world, dtype=float).reshape(-1, 3)
        return np.asarray(np.einsum("kji,kj->ki", self.rotations, w - self.translations))


def fit_poses(shape: ArrayLike, points: ArrayLike, weights: ArrayLike | None = None) -> RigidPoses:
    """Least-squares poses of a shape (m, 3) [body frame] onto points (n, m, 3) [world], NaN
    where a marker is missing; optional per-marker weights (m,) or (n, m)."""
    ref = np.asarray(shape, dtype=float).reshape(-1, 3)
    pts = np.asarray(points, dtype=float).reshape(-1, ref.shape[0], 3)
    n, m = pts.shape[:2]
    seen = np.isfinite(pts).all(axis=2)
    w = np.ones((n, m)) if weights is None else np.broadcast_to(np.asarray(weights, dtype=float), (n, m)).copy()
    w = np.where(seen, w, 0.0)
    total = w.sum(axis=1)
    p0 = np.where(seen[..., None], pts, 0.0)
    safe = np.maximum(total, 1e-300)[:, None]
    pc = (w[..., None] * p0).sum(axis=1) / safe
    rc = (w[..., None] * ref[None]).sum(axis=1) / safe
    p = (p0 - pc[:, None]) * np.sqrt(w)[..., None]
    q = (ref[None] - rc[:, None]) * np.sqrt(w)[..., None]
    h = np.einsum("kmi,kmj->kij", q, p)  # sum q p'
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("kji,klj->kil", vt, u)))  # det(V U')
    d = np.where(d == 0, 1.0, d)
    diag = np.zeros((n, 3, 3))
    diag[:, 0, 0], diag[:, 1, 1], diag[:, 2, 2] = 1.0, 1.0, d
    r = np.einsum("kji,kjl,kml->kim", vt, diag, u)  # V D U'
    t = pc - np.einsum("kij,kj->ki", r, rc)
    fitted = np.einsum("kij,mj->kmi", r, ref) + t[:, None]
    resid = np.where(seen, np.sum((fitted - np.nan_to_num(pts)) ** 2, axis=2), 0.0)
    count = seen.sum(axis=1)
    rms = np.sqrt(resid.sum(axis=1) / np.maximum(count, 1)) * 1e3
    # a shape seen along one line: its second singular value (spread off the line) vanishes
    spread = np.sqrt(np.maximum(s[:, 1], 0.0) / np.maximum(total, 1e-300))
    flags = np.full(n, "", dtype=object)
    flags[spread < COLLINEAR_M] = COLLINEAR
    flags[count < 3] = FEW_MARKERS
    bad = flags != ""
    r[bad], t[bad], rms[bad] = np.nan, np.nan, np.nan
    return RigidPoses(r, t, rms, count, flags.astype(str))


@dataclass(frozen=True)
class RigidBody:
    """A marker cluster of fixed shape.

    Attributes:
        markers: its markers.
        shape: (m, 3) their positions in the body frame [m]: the frame of :func:`three_marker_frame`
            on the first three markers, from their mean shape.
    """

    markers: tuple[str, ...]
    shape: NDArray[np.float64]

    @classmethod
    def from_trajectories(cls, trajectories: MarkerTrajectories, markers: Sequence[str], *, iterations: int = 3) -> RigidBody:
        """The cluster's shape from the frames that see all its markers (mean after alignment).

        Raises:
            MarkerError: a marker not in the data, fewer than 3, no frame seeing all, or the
                first three on a line.
        """
        names = tuple(markers)
        missing = [n for n in names if n not in trajectories.names]
        if missing:
            raise MarkerError(f"{trajectories.source or 'marker data'}: markers {missing} are not in the data",
                              markers=tuple(missing))
        if len(names) < 3:
            raise MarkerError(f"a rigid body needs at least 3 markers, got {list(names)}", markers=names)
        pos = trajectories.positions[:, [trajectories.names.index(n) for n in names]]
        complete = np.flatnonzero(np.isfinite(pos).all(axis=(1, 2)))
        if complete.size == 0:
            raise MarkerError(f"no frame sees all of {list(names)}: their shape cannot be measured", markers=names)
        shape = pos[complete[0]]
        for _ in range(iterations):
            fit = fit_poses(shape, pos[complete])
            aligned = np.einsum("kji,kmj->kmi", fit.rotations, pos[complete] - fit.translations[:, None])
            shape = np.mean(aligned, axis=0)
        r, o = three_marker_frame(shape[0], shape[1], shape[2])
        if not np.isfinite(r).all():
            raise MarkerError(f"markers {list(names[:3])} lie on a line: they define no frame", markers=names[:3])
        local = (shape - o) @ r[0]  # coordinates in the three-marker frame
        return cls(names, local)

    def poses(self, trajectories: MarkerTrajectories) -> RigidPoses:
        """The body's pose on every frame (least squares on the markers seen)."""
        cols = []
        for n in self.markers:
            if n not in trajectories.names:
                raise MarkerError(f"{trajectories.source or 'marker data'}: marker '{n}' of the rigid body is not in the data",
                                  markers=(n,))
            cols.append(trajectories.names.index(n))
        return fit_poses(self.shape, trajectories.positions[:, cols])


def calibrate_point(poses: RigidPoses, world: ArrayLike) -> NDArray[np.float64]:
    """A point's place in the body frame (3,), from its known world positions (n, 3) or (3,)
    on the frames of ``poses`` (a calibration posture): the mean over the frames with a pose.

    Raises:
        MarkerError: no frame has a pose.
    """
    w = np.broadcast_to(np.asarray(world, dtype=float).reshape(-1, 3), poses.translations.shape)
    local = poses.to_body(w)
    ok = poses.valid & np.isfinite(local).all(axis=1)
    if not ok.any():
        raise MarkerError("no calibration frame has the rigid body's pose (fewer than 3 of its markers seen)", markers=())
    return np.asarray(local[ok].mean(axis=0))


def track_point(poses: RigidPoses, local: ArrayLike) -> NDArray[np.float64]:
    """The world positions (n, 3) of a point fixed in the body frame (NaN where no pose)."""
    return poses.to_world(local)
