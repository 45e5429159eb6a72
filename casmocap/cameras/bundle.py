"""Bundle adjustment: cameras and what they see refined together on the reprojection error.

Two problems, both solved with :func:`scipy.optimize.least_squares` (trust-region reflective,
its sparse Jacobian structure given, a robust loss so that a few wrong correspondences do not
pull the cameras):

- :func:`adjust_points`: cameras and free 3D points from 2D correspondences (a point seen in
  several cameras on one frame under one marker name). Correspondences alone fix the rig only up
  to a similarity (7 degrees of freedom): the first camera's pose is held, and the distance
  between the first two cameras' centres is held at its starting value (a residual of weight
  ``scale_weight``), so the unit stays the calibration's; or known distances between points (a
  wand's markers) give the scale.
- :func:`adjust_boards`: cameras and the poses of a board of known geometry seen in simultaneous
  views (the board fixes the scale; the first camera's pose is held as the world frame).

Intrinsics (focal length, principal point, distortion) stay as given unless ``intrinsics=True``.
Projection is OpenCV's (``cv2.projectPoints``); Triggs, McLauchlan, Hartley & Fitzgibbon, "Bundle
adjustment - a modern synthesis" (1999) for the method.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix, lil_matrix

from casmocap.cameras.model import Camera, Rig

#: robust loss and its scale [px]: residuals beyond about f_scale count less than quadratically
LOSS = "soft_l1"
F_SCALE_PX = 2.0
#: least_squares' stopping tolerances (its defaults, 1e-8, stop camera poses millimetres short)
FTOL = 1e-12
XTOL = 1e-12


@dataclass(frozen=True)
class Adjustment:
    """A bundle adjustment's outcome.

    Attributes:
        rig: the adjusted cameras.
        before_px, after_px: median reprojection error over all observations [px].
        rms_before_px, rms_after_px: RMS of the same (outliers weigh in here).
        observations: number of 2D observations used.
        points: (n, 3) adjusted points (adjust_points) or board poses (adjust_boards, (n, 6)).
        status: scipy's message; iterations: function evaluations.
    """

    rig: Rig
    before_px: float
    after_px: float
    rms_before_px: float
    rms_after_px: float
    observations: int
    points: NDArray[np.float64]
    status: str
    evaluations: int


def _camera_params(cam: Camera, intrinsics: bool) -> NDArray:
    p = [cam.rvec, cam.tvec]
    if intrinsics:
        p += [np.array([cam.matrix[0, 0], cam.matrix[1, 1], cam.matrix[0, 2], cam.matrix[1, 2]]), cam.distortion]
    return np.concatenate(p)


def _camera_from(cam: Camera, p: NDArray, intrinsics: bool) -> Camera:
    if not intrinsics:
        return replace(cam, rvec=p[:3], tvec=p[3:6])
    k = cam.matrix.copy()
    k[0, 0], k[1, 1], k[0, 2], k[1, 2] = p[6:10]
    return replace(cam, rvec=p[:3], tvec=p[3:6], matrix=k, distortion=p[10: 10 + cam.distortion.size])


def _project(cam: Camera, points: NDArray) -> NDArray:
    if cam.fisheye:
        img, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.distortion[:4])
    else:
        img, _ = cv2.projectPoints(points.reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.distortion)
    return np.asarray(img).reshape(-1, 2)


def _stats(res: NDArray) -> tuple[float, float]:
    e = np.linalg.norm(res.reshape(-1, 2), axis=1)
    return (float(np.median(e)), float(np.sqrt(np.mean(e**2)))) if e.size else (float("nan"), float("nan"))


def adjust_points(
    rig: Rig, camera: NDArray[np.int_], point: NDArray[np.int_], pixels: NDArray[np.float64], points0: NDArray[np.float64],
    *, intrinsics: bool = False, scale_weight: float = 1e4, max_nfev: int = 200,
    lengths: tuple[NDArray[np.int_], NDArray[np.int_], NDArray[np.float64]] | None = None,
    _return_problem: bool = False,
) -> Adjustment:
    """Adjust the cameras and points to 2D observations.

    Args:
        camera, point: (m,) per observation its camera index and point index.
        pixels: (m, 2) the observations [px].
        points0: (n, 3) starting points (e.g. triangulated) [m].
        lengths: known distances between points (a wand's markers): (i, j, length [m]); then
            they fix the scale (``scale_weight`` per metre of their error) instead of the first
            two cameras' distance.
    """
    n_c, n_p = len(rig), len(points0)
    sizes = [(6 + (4 + c.distortion.size if intrinsics else 0)) for c in rig.cameras]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    free_cams = list(range(1, n_c))  # the first camera is the world frame
    cam_start = {c: int(offsets[c] - offsets[1]) for c in free_cams}
    n_cam_params = int(offsets[-1] - offsets[1])
    x0 = np.concatenate([*[_camera_params(rig.cameras[c], intrinsics) for c in free_cams], points0.reshape(-1)])
    baseline0 = float(np.linalg.norm(rig.cameras[1].centre - rig.cameras[0].centre)) if n_c > 1 else 0.0
    order = [np.flatnonzero(camera == c) for c in range(n_c)]

    def cams_of(x: NDArray) -> list[Camera]:
        out = [rig.cameras[0]]
        for c in free_cams:
            out.append(_camera_from(rig.cameras[c], x[cam_start[c]: cam_start[c] + sizes[c]], intrinsics))
        return out

    def fun(x: NDArray) -> NDArray:
        cams = cams_of(x)
        pts = x[n_cam_params:].reshape(n_p, 3)
        res = np.empty((len(pixels), 2))
        for c, rows in enumerate(order):
            if rows.size:
                res[rows] = _project(cams[c], pts[point[rows]]) - pixels[rows]
        if lengths is not None:
            li, lj, ll = lengths
            extra = scale_weight * (np.linalg.norm(pts[li] - pts[lj], axis=1) - ll)
        else:
            extra = np.array([scale_weight * (np.linalg.norm(cams[1].centre - cams[0].centre) - baseline0)] if n_c > 1 else [])
        return np.concatenate([res.reshape(-1), extra])

    m = len(pixels)
    n_extra = len(lengths[0]) if lengths is not None else (1 if n_c > 1 else 0)
    sparsity = lil_matrix((2 * m + n_extra, len(x0)), dtype=int)
    obs = np.arange(m)
    for c in free_cams:
        rows = order[c]
        for k in range(sizes[c]):
            sparsity[2 * rows, cam_start[c] + k] = 1
            sparsity[2 * rows + 1, cam_start[c] + k] = 1
    for k in range(3):
        sparsity[2 * obs, n_cam_params + 3 * point + k] = 1
        sparsity[2 * obs + 1, n_cam_params + 3 * point + k] = 1
    if lengths is not None:
        rows = 2 * m + np.arange(len(lengths[0]))
        for k in range(3):
            sparsity[rows, n_cam_params + 3 * lengths[0] + k] = 1
            sparsity[rows, n_cam_params + 3 * lengths[1] + k] = 1
    elif n_c > 1:
        sparsity[2 * m, cam_start[1]: cam_start[1] + 6] = 1
    def jac(x: NDArray) -> csr_matrix:
        """The Jacobian from OpenCV's projection derivatives (d pixel / d rvec, tvec, intrinsics;
        d pixel / d point = d pixel / d tvec times the camera's rotation); the scale residual's
        row by finite differences."""
        cams = cams_of(x)
        pts = x[n_cam_params:].reshape(n_p, 3)
        rows_l: list[NDArray] = []
        cols_l: list[NDArray] = []
        vals_l: list[NDArray] = []
        for c, obs_rows in enumerate(order):
            if not obs_rows.size:
                continue
            cam = cams[c]
            _, d = cv2.projectPoints(pts[point[obs_rows]].reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.distortion)
            d = np.asarray(d).reshape(len(obs_rows), 2, -1)  # per observation (2, 10 + k)
            r_idx = np.stack([2 * obs_rows, 2 * obs_rows + 1], axis=1)  # (o, 2)
            d_point = d[:, :, 3:6] @ cam.rotation  # (o, 2, 3)
            p_cols = n_cam_params + 3 * point[obs_rows][:, None] + np.arange(3)[None]  # (o, 3)
            rows_l.append(np.repeat(r_idx[:, :, None], 3, axis=2).ravel())
            cols_l.append(np.repeat(p_cols[:, None, :], 2, axis=1).ravel())
            vals_l.append(d_point.ravel())
            if c in cam_start:
                k = sizes[c]
                block = d[:, :, :k] if intrinsics else d[:, :, :6]
                cc = cam_start[c] + np.arange(k)
                rows_l.append(np.repeat(r_idx[:, :, None], k, axis=2).ravel())
                cols_l.append(np.broadcast_to(cc, (len(obs_rows), 2, k)).ravel())
                vals_l.append(block.ravel())
        if lengths is not None:
            li, lj, _ = lengths
            diff = pts[li] - pts[lj]
            unit = diff / np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-300) * scale_weight
            rr = 2 * m + np.arange(len(li))
            for k in range(3):
                rows_l += [rr, rr]
                cols_l += [n_cam_params + 3 * li + k, n_cam_params + 3 * lj + k]
                vals_l += [unit[:, k], -unit[:, k]]
        elif n_c > 1:
            base = fun(x)[-1]
            for k in range(6):
                step = np.zeros_like(x)
                step[cam_start[1] + k] = 1e-7
                rows_l.append(np.array([2 * m]))
                cols_l.append(np.array([cam_start[1] + k]))
                vals_l.append(np.array([(fun(x + step)[-1] - base) / 1e-7], dtype=float))
        return coo_matrix((np.concatenate(vals_l), (np.concatenate(rows_l), np.concatenate(cols_l))),
                          shape=(2 * m + n_extra, len(x))).tocsr()

    if _return_problem:
        return fun, jac, x0  # type: ignore[return-value]
    analytic = not any(c.fisheye for c in rig.cameras)
    r0 = fun(x0)[: 2 * m]
    sol = least_squares(fun, x0, jac=jac if analytic else "2-point", jac_sparsity=None if analytic else sparsity,
                        loss=LOSS, f_scale=F_SCALE_PX, x_scale="jac", method="trf", max_nfev=max_nfev, ftol=FTOL, xtol=XTOL)
    r1 = sol.fun[: 2 * m]
    (b_med, b_rms), (a_med, a_rms) = _stats(r0), _stats(r1)
    return Adjustment(Rig(tuple(cams_of(sol.x)), rig.source, rig.notes), b_med, a_med, b_rms, a_rms, m,
                      sol.x[n_cam_params:].reshape(n_p, 3), str(sol.message), int(sol.nfev))


def adjust_boards(
    rig: Rig, object_points: NDArray[np.float64], camera: NDArray[np.int_], view: NDArray[np.int_],
    corner: NDArray[np.int_], pixels: NDArray[np.float64], board_poses0: NDArray[np.float64],
    *, intrinsics: bool = False, max_nfev: int = 200,
) -> Adjustment:
    """Adjust the cameras and the board's pose in every simultaneous view.

    Args:
        object_points: (k, 3) the board's corners in its frame.
        camera, view, corner: (m,) per observation its camera, view and corner index.
        pixels: (m, 2) the observations [px].
        board_poses0: (n_views, 6) starting board poses (Rodrigues vector, translation) in the
            world (the first camera's frame).
    """
    n_c, n_v = len(rig), len(board_poses0)
    sizes = [(6 + (4 + c.distortion.size if intrinsics else 0)) for c in rig.cameras]
    free_cams = list(range(1, n_c))
    starts = np.concatenate([[0], np.cumsum([sizes[c] for c in free_cams])]).astype(int)
    cam_start = {c: int(starts[i]) for i, c in enumerate(free_cams)}
    n_cam_params = int(starts[-1])
    x0 = np.concatenate([*[_camera_params(rig.cameras[c], intrinsics) for c in free_cams], board_poses0.reshape(-1)])
    pairs = [(c, v) for c in range(n_c) for v in range(n_v)]
    groups = {(c, v): np.flatnonzero((camera == c) & (view == v)) for c, v in pairs}
    groups = {k: g for k, g in groups.items() if g.size}

    def cams_of(x: NDArray) -> list[Camera]:
        return [rig.cameras[0]] + [_camera_from(rig.cameras[c], x[cam_start[c]: cam_start[c] + sizes[c]], intrinsics)
                                   for c in free_cams]

    def fun(x: NDArray) -> NDArray:
        cams = cams_of(x)
        poses = x[n_cam_params:].reshape(n_v, 6)
        res = np.empty((len(pixels), 2))
        for (c, v), rows in groups.items():
            r_b = cv2.Rodrigues(poses[v, :3])[0]
            world = object_points[corner[rows]] @ r_b.T + poses[v, 3:]
            res[rows] = _project(cams[c], world) - pixels[rows]
        return res.reshape(-1)

    m = len(pixels)
    sparsity = lil_matrix((2 * m, len(x0)), dtype=int)
    for (c, v), rows in groups.items():
        cols = list(range(n_cam_params + 6 * v, n_cam_params + 6 * v + 6))
        if c in cam_start:
            cols += list(range(cam_start[c], cam_start[c] + sizes[c]))
        for k in cols:
            sparsity[2 * rows, k] = 1
            sparsity[2 * rows + 1, k] = 1
    r0 = fun(x0)
    sol = least_squares(fun, x0, jac_sparsity=sparsity, loss=LOSS, f_scale=F_SCALE_PX, x_scale="jac",
                        method="trf", max_nfev=max_nfev, ftol=FTOL, xtol=XTOL)
    (b_med, b_rms), (a_med, a_rms) = _stats(r0), _stats(sol.fun)
    return Adjustment(Rig(tuple(cams_of(sol.x)), rig.source, rig.notes), b_med, a_med, b_rms, a_rms, m,
                      sol.x[n_cam_params:].reshape(n_v, 6), str(sol.message), int(sol.nfev))
