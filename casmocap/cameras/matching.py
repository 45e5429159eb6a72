"""Unlabelled 2D detections (passive markers): correspondences across views, then triangulation.

Per frame, every pair of cameras proposes the pairs of detections that lie on each other's
epipolar lines (within ``epipolar_px``); each proposal is triangulated and then counts the
cameras in which a detection lies within ``max_reprojection_px`` of its projection (the nearest
one per camera). Proposals are taken greedily, the best supported first (more cameras, then the
smaller error), each detection at most once; a taken point is re-solved from all its detections
and refined (:func:`casmocap.cameras.triangulation.triangulate`).

Limits (what this does not do): it does not label the points (which marker each is) nor track
them across frames; two markers closer than the thresholds in most views can be merged or
swapped; with ``min_cameras=2`` a point seen by two cameras only is ambiguous along the epipolar
line whenever another detection lies on it, which is why three cameras are required by default.
Labelling from a model (the IK's marker set) is the solver's business, not the triangulation's.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from casmocap.cameras.model import Rig
from casmocap.cameras.triangulation import TriangulationSettings, _dlt, triangulate
from casmocap.errors import FileFormatError


@dataclass(frozen=True)
class MatchedFrame:
    """The points of one frame.

    Attributes:
        points: (k, 3) [m].
        error_px: (k,) RMS reprojection error.
        detections: (k, n_cameras) index of the detection used in each camera, -1 where none.
    """

    points: NDArray[np.float64]
    error_px: NDArray[np.float64]
    detections: NDArray[np.int_]


def _cross(t: NDArray) -> NDArray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def match_frame(
    rig: Rig, detections: list[NDArray[np.float64]], *, epipolar_px: float = 3.0, max_reprojection_px: float = 3.0,
    min_cameras: int = 3,
) -> MatchedFrame:
    """Points from one frame's unlabelled detections: ``detections[c]`` is (k_c, 2) [px] of camera c.

    Raises:
        ValueError: not one array of detections per camera, or min_cameras below 2.
    """
    if len(detections) != len(rig):
        raise ValueError(f"{len(detections)} detection arrays for {len(rig)} cameras")
    if min_cameras < 2:
        raise ValueError(f"min_cameras must be at least 2, got {min_cameras}")
    n_c = len(rig)
    dets = [np.asarray(d, dtype=float).reshape(-1, 2) for d in detections]
    norm = [cam.undistort(d) if len(d) else np.zeros((0, 2)) for cam, d in zip(rig.cameras, dets)]
    focal = np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in rig.cameras])
    poses = np.array([c.pose for c in rig.cameras])
    proposals: list[tuple[int, float, NDArray, NDArray]] = []  # (support, error, point, detections)
    trees = [cKDTree(d) if len(d) else None for d in dets]
    for a, b in combinations(range(n_c), 2):
        if not len(norm[a]) or not len(norm[b]):
            continue
        ra, rb = rig.cameras[a].rotation, rig.cameras[b].rotation
        r_ab = rb @ ra.T
        t_ab = rig.cameras[b].tvec - r_ab @ rig.cameras[a].tvec
        e = _cross(t_ab) @ r_ab  # x_b' E x_a = 0 for normalised rays
        xa = np.hstack([norm[a], np.ones((len(norm[a]), 1))])
        xb = np.hstack([norm[b], np.ones((len(norm[b]), 1))])
        lines = xa @ e.T  # epipolar lines in b, one per detection of a
        dist = np.abs(xb @ lines.T) / np.linalg.norm(lines[:, :2], axis=1)[None, :] * focal[b]  # (k_b, k_a)
        ib, ia = np.nonzero(dist < epipolar_px)
        if not ia.size:
            continue
        xy = np.full((ia.size, n_c, 2), np.nan)
        xy[:, a], xy[:, b] = norm[a][ia], norm[b][ib]
        w = np.zeros((ia.size, n_c))
        w[:, a], w[:, b] = focal[a], focal[b]
        cand = _dlt(poses[[a, b]], xy[:, [a, b]], w[:, [a, b]])
        good = np.isfinite(cand).all(axis=1)
        cand, ia, ib = cand[good], ia[good], ib[good]
        if not len(cand):
            continue
        use = -np.ones((len(cand), n_c), dtype=int)
        err = np.zeros((len(cand), n_c))
        for c, cam in enumerate(rig.cameras):  # the nearest detection of every camera to each proposal
            tree = trees[c]
            if tree is None:
                continue
            front = cam.to_camera(cand)[:, 2] > 0
            d, j = tree.query(np.nan_to_num(cam.project(cand)))
            hit = front & (d < max_reprojection_px)
            use[hit, c] = j[hit]
            err[hit, c] = d[hit]
        support = (use >= 0).sum(axis=1)
        keep = (use[:, a] == ia) & (use[:, b] == ib) & (support >= min_cameras)
        for k in np.flatnonzero(keep):
            rms = float(np.sqrt(np.sum(err[k] ** 2) / support[k]))
            proposals.append((int(support[k]), rms, cand[k], use[k]))
    proposals.sort(key=lambda p: (-p[0], p[1]))
    taken: list[set[int]] = [set() for _ in range(n_c)]
    chosen = []
    for _, _, _, use in proposals:
        if any(use[c] >= 0 and use[c] in taken[c] for c in range(n_c)):
            continue
        for c in range(n_c):
            if use[c] >= 0:
                taken[c].add(int(use[c]))
        chosen.append(use)
    if not chosen:
        return MatchedFrame(np.zeros((0, 3)), np.zeros(0), np.zeros((0, n_c), dtype=int))
    use_arr = np.array(chosen)
    pix = np.full((len(chosen), n_c, 2), np.nan)
    for i, use in enumerate(chosen):
        for c in range(n_c):
            if use[c] >= 0:
                pix[i, c] = dets[c][use[c]]
    res = triangulate(rig, pix, settings=TriangulationSettings(min_cameras=min_cameras, max_reprojection_px=max_reprojection_px,
                                                               robust="exclusion"))
    ok = np.isfinite(res.points).all(axis=1)
    use_arr = np.where(res.used, use_arr, -1)
    return MatchedFrame(res.points[ok], res.error_px[ok], use_arr[ok])


def read_unlabelled_csv(path: str | Path, rig: Rig) -> tuple[NDArray[np.int_], list[list[NDArray[np.float64]]]]:
    """Unlabelled detections from a CSV ``frame,camera,x,y`` [px]: (frames, per frame per camera
    the (k, 2) detections).

    Raises:
        FileFormatError: missing columns, a value that is not a number, a camera not in the rig.
    """
    p = Path(path)
    try:
        rows = list(csv.DictReader(p.read_text(encoding="utf-8-sig").splitlines()))
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(p, f"cannot read the detections: {exc}") from exc
    per: dict[int, list[list[tuple[float, float]]]] = {}
    cams: dict[str, int] = {}
    for line, row in enumerate(rows, start=2):
        row = {k.strip().lower(): v for k, v in row.items() if k}
        if not {"frame", "camera", "x", "y"} <= set(row):
            raise FileFormatError(p, "columns frame,camera,x,y expected", line=1)
        try:
            frame, x, y = int(row["frame"]), float(row["x"]), float(row["y"])
        except (TypeError, ValueError) as exc:
            raise FileFormatError(p, f"not a number: {exc}", line=line) from exc
        key = (row["camera"] or "").strip()
        if key not in cams:
            try:
                cams[key] = rig.index(key)
            except FileFormatError as exc:
                raise FileFormatError(p, f"camera '{key}' is not in the calibration (cameras: {', '.join(rig.names)})",
                                      line=line) from exc
        if np.isfinite(x) and np.isfinite(y):
            per.setdefault(frame, [[] for _ in range(len(rig))])[cams[key]].append((x, y))
    frames = np.array(sorted(per), dtype=int)
    return frames, [[np.array(c, dtype=float).reshape(-1, 2) for c in per[int(f)]] for f in frames]
