"""Functional joint centres and axes: where two segments turn about each other, from their markers.

A range-of-motion trial moves a joint through its range while markers on both segments are
tracked. Nothing in it depends on a model: the joint's centre (a ball joint such as the hip) or
axis (a hinge such as the knee) is the point, or line, that stays fixed in both segments' frames.

Segment poses come from marker clusters (:mod:`casmocap.rigid`): each segment's markers form a
rigid shape whose local coordinates are the average of the trial's frames after aligning them
(generalised Procrustes); a frame's pose is the least-squares rotation and translation of that
shape onto its visible markers (Kabsch; Söderkvist & Wedin, J. Biomech. 1993 for marker clusters).

Three methods:

- ``sphere``: the child's markers expressed in the parent's cluster frame move on spheres about
  one centre (each marker its own radius). Solved linearly (``|p|^2 = 2 p.c + k_m``, the
  algebraic fit of the spheres) and then refined geometrically (distance to each sphere) with
  :func:`scipy.optimize.least_squares` (the multi-marker sphere fit of e.g. Gamage & Lasenby,
  J. Biomech. 2002 is the linear step).
- ``score``: the symmetrical centre of rotation estimation (SCoRE; Ehrig, Taylor, Duda &
  Heller, J. Biomech. 2006): one point ``c_p`` fixed in the parent and ``c_c`` fixed in the child
  that coincide on every frame, ``R_p c_p + t_p = R_c c_c + t_c``, linear least squares.
- ``axis``: the symmetrical axis of rotation approach (SARA; Ehrig, Taylor, Duda & Heller,
  J. Biomech. 2007): the same linear system, whose solutions for a hinge form a line; its
  direction is the singular vector of the smallest singular value.

A centre that the motion does not determine (a hip moved about one axis only: the centre can
slide along it) is refused with the direction that is missing, not returned.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from casmocap.errors import MarkerError, ModelError, SolverError
from casmocap.model.elements import Joint, Marker
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.rigid import RigidBody, RigidPoses

#: smallest ratio of the system's smallest to largest singular value for a determined centre
#: (SCoRE, sphere) or axis (SARA, the second smallest). The largest singular value is about
#: sqrt(2 n) for n frames, so a pose noise sigma moves the centre by about
#: sigma / (condition * sqrt(2 n)) along its weakest direction: 5 sigma over 200 frames at 0.01.
#: (Hips in a walk: 0.05-0.13; the Arnold2013 walker knee, a hinge that rolls: 0.007; a hinge: 0.)
MIN_CONDITION = 1e-2
#: at least this many frames with both clusters seen
MIN_FRAMES = 10


class FunctionalJointError(SolverError):
    """The range of motion does not determine the joint's centre or axis (too little motion,
    too few markers on a segment).

    Attributes:
        joint: the joint's name as given.
    """

    def __init__(self, message: str, *, joint: str | None = None):
        super().__init__(message)
        self.joint = joint


@dataclass(frozen=True)
class SegmentPoses(RigidPoses):
    """Poses of a marker cluster's frame over a trial (:class:`casmocap.rigid.RigidPoses`, with
    the frame's origin at the cluster's centroid), and the cluster.

    Attributes:
        markers: the cluster's markers.
        shape: (n_markers, 3) their local coordinates [m] (origin at their centroid).
    """

    markers: tuple[str, ...] = ()
    shape: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))


def segment_poses(trajectories: MarkerTrajectories, markers: Sequence[str], *, iterations: int = 3) -> SegmentPoses:
    """Poses of the cluster of ``markers`` on every frame (see the module docstring; the shape
    and the poses are :class:`casmocap.rigid.RigidBody`'s).

    Raises:
        MarkerError: fewer than 3 of the markers are in the data, or no frame sees 3 of them
            off one line.
    """
    body = RigidBody.from_trajectories(trajectories, markers, iterations=iterations)
    poses = body.poses(trajectories)
    shape = body.shape - body.shape.mean(axis=0)  # the cluster frame's origin at the centroid
    translations = poses.translations + np.einsum("kij,j->ki", poses.rotations, body.shape.mean(axis=0))
    return SegmentPoses(poses.rotations, translations, poses.rms_mm, poses.n_markers, poses.flags,
                        markers=body.markers, shape=shape)


@dataclass(frozen=True)
class JointCentre:
    """A functional joint centre.

    Attributes:
        joint: name given to it.
        method: ``sphere`` or ``score``.
        in_parent: (3,) the centre in the parent cluster's frame [m].
        in_child: (3,) in the child cluster's frame [m] (for ``sphere``: fitted afterwards as the
            child point that best follows the centre).
        lab: (n_frames, 3) its lab positions [m] (NaN where either cluster is unseen).
        rms_mm: RMS of the fit's residual over the frames used [mm].
        condition: smallest/largest singular value of the fit's linear system.
        frames: number of frames used.
    """

    joint: str
    method: str
    in_parent: NDArray[np.float64]
    in_child: NDArray[np.float64]
    lab: NDArray[np.float64]
    rms_mm: float
    condition: float
    frames: int


@dataclass(frozen=True)
class JointAxis:
    """A functional joint axis (SARA).

    Attributes:
        direction_parent, direction_child: (3,) unit direction in each cluster's frame.
        point_parent, point_child: (3,) a point of the axis in each frame (the one nearest the
            clusters' mean position, see :func:`axis`).
        lab_point, lab_direction: (n_frames, 3) the axis in the lab (NaN where unseen).
        rms_mm: RMS of the residual of the points on the axis [mm].
        condition: smallest/largest singular value of the system across the axis.
    """

    joint: str
    direction_parent: NDArray[np.float64]
    direction_child: NDArray[np.float64]
    point_parent: NDArray[np.float64]
    point_child: NDArray[np.float64]
    lab_point: NDArray[np.float64]
    lab_direction: NDArray[np.float64]
    rms_mm: float
    condition: float
    frames: int


def _both(parent: SegmentPoses, child: SegmentPoses, joint: str) -> NDArray[np.intp]:
    frames = np.flatnonzero(parent.valid & child.valid)
    if frames.size < MIN_FRAMES:
        raise FunctionalJointError(
            f"joint '{joint}': only {frames.size} frames see both segments' clusters "
            f"({', '.join(parent.markers)} / {', '.join(child.markers)}); need {MIN_FRAMES}", joint=joint)
    return frames


def _system(parent: SegmentPoses, child: SegmentPoses, frames: NDArray) -> tuple[NDArray, NDArray]:
    """``[R_p, -R_c] [c_p; c_c] = t_c - t_p`` stacked over frames (the unknowns are in the
    clusters' frames, whose origins are their centroids: of the joint's size, not the lab's)."""
    a = np.concatenate([parent.rotations[frames], -child.rotations[frames]], axis=2).reshape(-1, 6)
    b = (child.translations[frames] - parent.translations[frames]).reshape(-1)
    return a, b


def _missing_direction(v: NDArray, frame: str) -> str:
    d = v / max(np.linalg.norm(v), 1e-300)
    return f"({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) in the {frame} cluster's frame"


def score(parent: SegmentPoses, child: SegmentPoses, *, joint: str = "joint") -> JointCentre:
    """The SCoRE centre of the joint between two clusters.

    Raises:
        FunctionalJointError: too few frames, or the motion leaves the centre undetermined (a
            rotation about one axis only: the message gives the direction).
    """
    frames = _both(parent, child, joint)
    a, b = _system(parent, child, frames)
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    condition = float(s[-1] / s[0])
    if condition < MIN_CONDITION:
        raise FunctionalJointError(
            f"joint '{joint}': the range of motion does not determine the centre (condition {condition:.1e}); "
            f"it can slide along {_missing_direction(vt[-1, :3], 'parent')}: move the joint about more than one axis "
            "(e.g. a star arc for the hip), or use method 'axis' for a hinge", joint=joint)
    x = vt.T @ ((u.T @ b) / s)
    c_p, c_c = x[:3], x[3:]
    lab_p, lab_c = parent.to_world(c_p), child.to_world(c_c)
    resid = (lab_p - lab_c)[frames]
    return JointCentre(joint, "score", c_p, c_c, 0.5 * (lab_p + lab_c), float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))) * 1e3,
                       condition, int(frames.size))


def sphere(parent: SegmentPoses, child: SegmentPoses, *, joint: str = "joint") -> JointCentre:
    """The centre of the spheres the child's markers move on in the parent's frame.

    Raises:
        FunctionalJointError: too few frames, or the markers' paths do not determine a centre.
    """
    frames = _both(parent, child, joint)
    # the child's cluster markers on each frame, from its fitted pose (seen or not: a marker
    # hidden on a frame is where its cluster puts it)
    lab = np.einsum("kij,mj->kmi", child.rotations[frames], child.shape) + child.translations[frames][:, None, :]
    local = np.einsum("kji,kmj->kmi", parent.rotations[frames], lab - parent.translations[frames][:, None, :])
    n_k, n_m, _ = local.shape
    # linear: |p - o|^2 = 2 (p - o).(c - o) + k_m, k_m = r_m^2 - |c - o|^2, with the data's mean
    # o as origin (for conditioning); unknowns (c - o, k_1..k_M)
    flat = local.reshape(-1, 3)
    shift = flat.mean(axis=0)
    a_c = np.zeros((n_k * n_m, 3 + n_m))
    a_c[:, :3] = 2.0 * (flat - shift)
    a_c[np.arange(n_k * n_m), 3 + np.tile(np.arange(n_m), n_k)] = 1.0
    b_c = np.sum((flat - shift) ** 2, axis=1)
    scale = np.linalg.norm(a_c, axis=0)
    scale[scale == 0] = 1.0
    s = np.linalg.svd(a_c / scale, compute_uv=False)
    condition = float(s[-1] / s[0])
    if condition < MIN_CONDITION:
        _, _, vt = np.linalg.svd(a_c / scale, full_matrices=False)
        raise FunctionalJointError(
            f"joint '{joint}': the markers' paths do not determine a sphere centre (condition {condition:.1e}); "
            f"it can slide along {_missing_direction(vt[-1, :3], 'parent')}: move the joint about more than one axis",
            joint=joint)
    sol, *_ = np.linalg.lstsq(a_c, b_c, rcond=None)
    c0 = sol[:3] + shift

    def residual(c: NDArray) -> NDArray:
        d = np.linalg.norm(local - c, axis=2)  # (n_k, n_m)
        return (d - d.mean(axis=0)).reshape(-1)  # radius of each marker: its mean distance

    fit = least_squares(residual, c0, method="lm", xtol=1e-12, ftol=1e-12)
    c_p = fit.x
    lab_centre = parent.to_world(c_p)
    # the child point that follows the centre best (least squares over the frames)
    c_c = np.nanmean(child.to_body(lab_centre)[frames], axis=0)
    rms = float(np.sqrt(np.mean(fit.fun**2))) * 1e3
    return JointCentre(joint, "sphere", c_p, c_c, lab_centre, rms, condition, int(frames.size))


def axis(parent: SegmentPoses, child: SegmentPoses, *, joint: str = "joint") -> JointAxis:
    """The SARA axis of a hinge between two clusters.

    The point given on the axis is the one nearest the midpoint of the two clusters' origins
    (averaged over the frames, in the parent's frame): the axis itself is what the motion
    determines.

    Raises:
        FunctionalJointError: too few frames, or a motion that is not a rotation about one axis
            mostly (no clear smallest singular value, or the axis' position undetermined).
    """
    frames = _both(parent, child, joint)
    a, b = _system(parent, child, frames)
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    v = vt[-1]
    d_p, d_c = v[:3] / np.linalg.norm(v[:3]), v[3:] / np.linalg.norm(v[3:])
    if d_p @ (parent.rotations[frames[0]].T @ child.rotations[frames[0]] @ d_c) < 0:
        d_c = -d_c
    condition = float(s[-2] / s[0])
    if condition < MIN_CONDITION:
        raise FunctionalJointError(
            f"joint '{joint}': the motion does not determine one axis (condition {condition:.1e}): "
            "flex the hinge through a wider range", joint=joint)
    x = vt[:-1].T @ ((u[:, :-1].T @ b) / s[:-1])  # least squares across the axis
    c_p, c_c = x[:3], x[3:]
    # slide along the axis to the point nearest the clusters' midpoint (in the parent's frame)
    mid = 0.5 * (parent.translations + child.translations)
    mid_p = np.mean(parent.to_body(mid)[frames], axis=0)
    shift = float(d_p @ (mid_p - c_p))
    # both halves move together: R_p d_p = R_c d_c, so (c_p + t d_p, c_c + t d_c) solve equally
    c_p, c_c = c_p + shift * d_p, c_c + shift * d_c
    lab_p, lab_c = parent.to_world(c_p), child.to_world(c_c)
    lab_d = np.einsum("kij,j->ki", parent.rotations, d_p)
    resid = (lab_p - lab_c)[frames]
    return JointAxis(joint, d_p, d_c, c_p, c_c, 0.5 * (lab_p + lab_c), lab_d,
                     float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))) * 1e3, condition, int(frames.size))


def functional_centre(
    trajectories: MarkerTrajectories, parent_markers: Sequence[str], child_markers: Sequence[str], *,
    method: str = "score", joint: str = "joint",
) -> JointCentre:
    """The functional centre of the joint between two marker clusters over a trial.

    Args:
        method: ``score`` (both clusters' poses; robust to which segment moves) or ``sphere``.

    Raises:
        MarkerError: a cluster has fewer than 3 markers in the data.
        FunctionalJointError: the motion does not determine the centre.
        ValueError: an unknown method.
    """
    if method not in ("score", "sphere"):
        raise ValueError(f"unknown functional centre method '{method}' (score, sphere)")
    p = segment_poses(trajectories, parent_markers)
    c = segment_poses(trajectories, child_markers)
    return score(p, c, joint=joint) if method == "score" else sphere(p, c, joint=joint)


def functional_axis(
    trajectories: MarkerTrajectories, parent_markers: Sequence[str], child_markers: Sequence[str], *, joint: str = "joint",
) -> JointAxis:
    """The functional (SARA) axis of the hinge between two marker clusters over a trial."""
    return axis(segment_poses(trajectories, parent_markers), segment_poses(trajectories, child_markers), joint=joint)


#: the name of the virtual marker that carries a functional joint centre in a calibration
CENTRE_SUFFIX = "_functional_centre"


def _cluster(model: Model, trajectories: MarkerTrajectories, body: str, joint: str) -> list[str]:
    seen = {n for i, n in enumerate(trajectories.names) if np.isfinite(trajectories.positions[:, i, 0]).any()}
    names = [m.name for m in model.markers if m.body == body and m.name in seen and not m.name.endswith(CENTRE_SUFFIX)]
    if len(names) < 3:
        raise MarkerError(
            f"joint '{joint}': body '{body}' has {len(names)} markers in the data ({', '.join(names) or 'none'}); "
            "a functional centre needs at least 3 on each of the joint's two bodies", markers=tuple(names))
    return names


def model_joint_centre(
    model: Model, trajectories: MarkerTrajectories, joint: str, *, method: str = "score",
) -> JointCentre:
    """The functional centre of one of ``model``'s joints, from the markers the model puts on its
    parent and child bodies (their places in the model are not used: only which body they are on).

    Raises:
        ModelError: no joint of that name.
        MarkerError: a body with fewer than 3 markers in the data.
        FunctionalJointError: the trial does not determine the centre.
    """
    j = _joint(model, joint)
    return functional_centre(trajectories, _cluster(model, trajectories, j.parent, joint),
                             _cluster(model, trajectories, j.child, joint), method=method, joint=joint)


def _joint(model: Model, joint: str) -> Joint:
    for j in model.joints:
        if j.name == joint:
            return j
    raise ModelError(f"no joint '{joint}' in model '{model.name}' (joints: {', '.join(j.name for j in model.joints)})",
                     element=joint)


def centre_marker(model: Model, joint: str) -> Marker:
    """A virtual marker at ``joint``'s centre (the origin of its frame in the child body), named
    ``<joint>_functional_centre``: what a functional centre is fitted to."""
    j = _joint(model, joint)
    return Marker(joint + CENTRE_SUFFIX, j.child, np.array(j.frame_in_child.translation, dtype=float), fixed=True)


def with_centre(trajectories: MarkerTrajectories, centre: JointCentre) -> MarkerTrajectories:
    """``trajectories`` with the centre's lab positions as the marker ``<joint>_functional_centre``."""
    name = centre.joint + CENTRE_SUFFIX
    names = [n for n in trajectories.names if n != name]
    pos = trajectories.positions[:, [trajectories.names.index(n) for n in names]]
    return MarkerTrajectories((*names, name), trajectories.times, np.concatenate([pos, centre.lab[:, None, :]], axis=1),
                              trajectories.source, trajectories.rate)
