"""Extrinsics from a wand, and the world frame from markers at known places (an L-frame).

A wand carries two or three markers at known distances and is waved through the volume while
the cameras (intrinsics known) record it. Every pair of cameras that sees enough wand markers
together gets its relative pose from the essential matrix of their undistorted rays (OpenCV's
``findEssentialMat`` with RANSAC and ``recoverPose``; Nistér's five-point algorithm), up to scale;
the wand's length fixes the scale. The cameras are chained from the first one along the pairs
that share the most observations (a camera placed through another), and then every camera and
every wand marker on every frame are refined together by bundle adjustment with the wand's
lengths as constraints (:func:`casmocap.cameras.bundle.adjust_points`).

The rig is then in the first camera's frame. :func:`set_world` moves it into the world of an
L-frame (or any markers at known world positions: at least 3, not on a line) by the rigid
transform that best maps their triangulated positions onto the known ones (origin, axes and up
axis are the L-frame's; the scale is the wand's and is reported, not changed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.bundle import Adjustment, adjust_points
from casmocap.cameras.model import Camera, Rig
from casmocap.cameras.observations import Observations
from casmocap.cameras.triangulation import TriangulationSettings, triangulate
from casmocap.errors import MarkerError, SolverError

#: a pair of cameras needs this many common wand observations for its relative pose
MIN_PAIR_POINTS = 15
#: RANSAC threshold of the essential matrix [px]
ESSENTIAL_PX = 2.0


class WandError(SolverError):
    """A wand recording that does not place every camera."""


@dataclass(frozen=True)
class WandCalibration:
    """The rig from a wand and how it was found."""

    rig: Rig
    adjustment: Adjustment
    chain: tuple[tuple[str, str, int], ...]  # (camera placed, placed from, common observations)
    wand_length_rms_mm: float

    def report(self) -> dict:
        a = self.adjustment
        return {"chain": [{"camera": c, "from": f, "common": n} for c, f, n in self.chain],
                "observations": a.observations, "median_px": {"before": a.before_px, "after": a.after_px},
                "rms_px": {"before": a.rms_before_px, "after": a.rms_after_px},
                "wand_length_rms_mm": self.wand_length_rms_mm, "status": a.status}


def _relative_pose(xy_a: NDArray, xy_b: NDArray, focal: float) -> tuple[NDArray, NDArray, int]:
    """(R, t unit, inliers) of camera b relative to camera a from normalised points."""
    e, mask = cv2.findEssentialMat(xy_a, xy_b, np.eye(3), cv2.RANSAC, 0.999, ESSENTIAL_PX / focal)
    if e is None or e.shape != (3, 3):
        raise WandError("no essential matrix between two cameras (the wand's points are degenerate)")
    n, r, t, _ = cv2.recoverPose(e, xy_a, xy_b, np.eye(3), mask=mask)
    return np.asarray(r), np.asarray(t).reshape(3), int(n)


def calibrate_wand(
    rig: Rig, observations: Observations, lengths: Mapping[tuple[str, str], float], *, max_nfev: int = 300,
) -> WandCalibration:
    """Extrinsics of ``rig``'s cameras (their intrinsics are kept; their poses are ignored) from
    a wand recording.

    Args:
        observations: the wand markers' detections (labelled), all cameras.
        lengths: known distances between wand markers [m], e.g. ``{("W1", "W2"): 0.5}``.

    Raises:
        MarkerError: a wand marker of ``lengths`` is not in the observations.
        WandError: a camera that shares too few observations with the others.
    """
    names = observations.markers
    for a, b in lengths:
        for m in (a, b):
            if m not in names:
                raise MarkerError(f"wand marker '{m}' is not in the observations (markers: {', '.join(names)})", markers=(m,))
    n_c = len(rig)
    pix = observations.pixels  # (f, m, c, 2)
    seen = np.isfinite(pix).all(axis=-1) & (np.nan_to_num(observations.confidence, nan=0.0) > 0)
    wand = sorted({m for pair in lengths for m in pair}, key=names.index)
    cols = [names.index(m) for m in wand]
    xy = np.full(pix[:, cols].shape, np.nan)
    for c, cam in enumerate(rig.cameras):
        block = pix[:, cols, c].reshape(-1, 2)
        xy[:, :, c] = cam.undistort(block).reshape(pix.shape[0], len(cols), 2)
    flat_seen = seen[:, cols].reshape(-1, n_c)
    flat_xy = xy.reshape(-1, n_c, 2)
    common = flat_seen.T.astype(int) @ flat_seen.astype(int)  # (c, c) shared observations
    # chain the cameras from the first along the pairs with the most shared observations
    placed: dict[int, tuple[NDArray, NDArray]] = {0: (np.eye(3), np.zeros(3))}
    chain: list[tuple[str, str, int]] = []
    while len(placed) < n_c:
        count, ia, ib = max(((int(common[i, j]), i, j) for i in placed for j in range(n_c) if j not in placed),
                            default=(0, 0, 0))
        if count < MIN_PAIR_POINTS:
            missing = [rig.names[k] for k in range(n_c) if k not in placed]
            raise WandError(f"cameras {missing} share at most {count} wand observations with the placed cameras; "
                            f"need {MIN_PAIR_POINTS}: wave the wand where they and another camera both see it")
        rows = flat_seen[:, ia] & flat_seen[:, ib]
        focal = float(np.mean([rig.cameras[k].matrix[0, 0] for k in (ia, ib)]))
        r_ab, t_ab, _ = _relative_pose(flat_xy[rows, ia], flat_xy[rows, ib], focal)
        r_a, t_a = placed[ia]
        # camera b in the first camera's frame, translation still of unit length (scaled below)
        scale = _pair_scale(flat_xy[:, [ia, ib]], seen[:, cols][..., [ia, ib]], r_ab, t_ab, observations, cols, wand, lengths)
        placed[ib] = (r_ab @ r_a, r_ab @ t_a + t_ab * scale)
        chain.append((rig.names[ib], rig.names[ia], count))
    cams = tuple(replace(cam, rvec=np.asarray(cv2.Rodrigues(placed[k][0])[0], dtype=float).reshape(3), tvec=placed[k][1])
                 for k, cam in enumerate(rig.cameras))
    start = Rig(cams, rig.source, rig.notes)
    res = triangulate(start, pix[:, cols], observations.confidence[:, cols], TriangulationSettings(robust="exclusion",
                                                                                                 max_reprojection_px=20.0))
    points = res.points.reshape(-1, 3)
    ok: NDArray[np.bool_] = np.asarray(np.isfinite(points).all(axis=1))
    index = -np.ones(len(points), dtype=int)
    index[ok] = np.arange(int(ok.sum()))
    point, camera = np.nonzero(res.used.reshape(-1, n_c) & ok[:, None])
    pixels = pix[:, cols].reshape(-1, n_c, 2)[point, camera]
    li, lj, ll = [], [], []
    per_frame = len(cols)
    for f in range(pix.shape[0]):
        for (a, b), length in lengths.items():
            ia, ib = f * per_frame + wand.index(a), f * per_frame + wand.index(b)
            if ok[ia] and ok[ib]:
                li.append(index[ia])
                lj.append(index[ib])
                ll.append(length)
    if not li:
        raise WandError("no frame with both ends of a wand length triangulated")
    adj = adjust_points(start, camera, index[point], pixels, points[ok], max_nfev=max_nfev,
                        lengths=(np.array(li), np.array(lj), np.array(ll)))
    d = np.linalg.norm(adj.points[np.array(li)] - adj.points[np.array(lj)], axis=1) - np.array(ll)
    return WandCalibration(adj.rig, adj, tuple(chain), float(np.sqrt(np.mean(d**2))) * 1e3)


def _pair_scale(xy: NDArray, seen: NDArray, r: NDArray, t: NDArray, observations: Observations, cols: list[int],
                wand: list[str], lengths: Mapping[tuple[str, str], float]) -> float:
    """The factor that gives the unit-length translation ``t`` of a camera pair the wand's scale:
    the median ratio of the known lengths to the lengths triangulated by the pair."""
    pair = Rig((Camera("a", (1, 1), np.eye(3), np.zeros(0), np.zeros(3), np.zeros(3)),
                Camera("b", (1, 1), np.eye(3), np.zeros(0), np.asarray(cv2.Rodrigues(r)[0], dtype=float).reshape(3), t)))
    n_f = observations.pixels.shape[0]
    pts = np.where(seen.reshape(-1, 2)[..., None], xy.reshape(-1, 2, 2), np.nan)  # normalised = pixels for K = I
    x = triangulate(pair, pts, settings=TriangulationSettings(robust="none", min_ray_angle_deg=0.5)).points
    x = x.reshape(n_f, len(cols), 3)
    ratios = []
    for (a, b), length in lengths.items():
        d = np.linalg.norm(x[:, wand.index(a)] - x[:, wand.index(b)], axis=1)
        ratios += list(length / d[np.isfinite(d) & (d > 0)])
    if not ratios:
        raise WandError("a camera pair never sees both ends of a wand length together: no scale")
    return float(np.median(ratios))


def set_world(rig: Rig, measured: NDArray[np.float64], known: NDArray[np.float64]) -> tuple[Rig, float]:
    """The rig moved into the world where markers measured at ``measured`` (k, 3) [rig frame]
    sit at ``known`` (k, 3) [world], by the best rigid transform; returns it and the RMS misfit [m].

    Raises:
        MarkerError: fewer than 3 usable markers, or all on a line.
    """
    from casmocap.rigid import fit_poses

    ok = np.isfinite(measured).all(axis=1) & np.isfinite(known).all(axis=1)
    fit = fit_poses(measured[ok], known[ok][None])
    if not fit.valid[0]:
        raise MarkerError(f"the world-frame markers give no frame ({fit.flags[0]}): need 3 or more, not on a line",
                          markers=())
    r_wr, t_wr = fit.rotations[0], fit.translations[0]  # rig frame -> world
    cams = []
    for cam in rig.cameras:  # x_cam = R_c x_rig + t_c, x_rig = R_wr' (x_w - t_wr)
        r_new = cam.rotation @ r_wr.T
        t_new = cam.tvec - r_new @ t_wr
        cams.append(replace(cam, rvec=np.asarray(cv2.Rodrigues(r_new)[0], dtype=float).reshape(3), tvec=t_new))
    return Rig(tuple(cams), rig.source, rig.notes), float(fit.rms_mm[0]) * 1e-3


def world_from_markers(rig: Rig, observations: Observations, known: Mapping[str, Sequence[float]]) -> tuple[Rig, float]:
    """:func:`set_world` with the named markers' positions triangulated from ``observations``
    (their median over the frames: the L-frame lies still).

    Raises:
        MarkerError: a named marker that is not in the observations or never triangulated.
    """
    names = list(known)
    missing = [m for m in names if m not in observations.markers]
    if missing:
        raise MarkerError(f"world-frame markers {missing} are not in the observations", markers=tuple(missing))
    cols = [observations.markers.index(m) for m in names]
    res = triangulate(rig, observations.pixels[:, cols], observations.confidence[:, cols])
    with np.errstate(all="ignore"):
        measured = np.nanmedian(res.points, axis=0)
    never = [m for m, p in zip(names, measured) if not np.isfinite(p).all()]
    if never:
        raise MarkerError(f"world-frame markers {never} are never triangulated", markers=tuple(never))
    return set_world(rig, measured, np.array([known[m] for m in names], dtype=float))
