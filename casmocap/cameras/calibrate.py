"""Camera calibration from board images: intrinsics per camera, then the rig's extrinsics.

Intrinsics: the board's corners are detected in every image (:mod:`casmocap.cameras.boards`) and
OpenCV's ``calibrateCamera`` (Zhang's method; ``cv2.fisheye.calibrate`` for the fisheye model)
fits the camera. Every view's RMS reprojection error is reported; views whose error exceeds
``reject_factor`` times the median (and ``REJECT_FLOOR_PX``) are rejected with that reason and the camera is
calibrated again without them.

Extrinsics: images with the same index across cameras are simultaneous views of the board. Each
camera's board poses (``solvePnP`` with its intrinsics) give its pose relative to the first camera
(on the view where both see the board with the smallest error); then the cameras and every view's
board pose are refined together by bundle adjustment (:func:`casmocap.cameras.bundle.adjust_boards`).
The world frame is the first camera's, or, with ``world_view``, the board's in that view (its
plane z = 0, its first corner the origin).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.boards import Board, Detection, detect
from casmocap.cameras.bundle import Adjustment, adjust_boards
from casmocap.cameras.model import Camera, Rig
from casmocap.errors import FileFormatError, SolverError

#: a camera needs at least this many views with the board
MIN_VIEWS = 3
#: a view is rejected only beyond this error too [px]: sub-2-pixel views are not gross errors
#: (on OpenCV's sample images the worst view has 1.2 px and moves cy by 0.8 % when dropped)
REJECT_FLOOR_PX = 2.0


class CalibrationError(SolverError):
    """Calibration impossible from these images (too few views with the board, no common view)."""


@dataclass(frozen=True)
class ViewReport:
    """One image's part in a calibration."""

    image: str
    found: bool
    corners: int = 0
    error_px: float | None = None
    used: bool = False
    reason: str = ""


@dataclass(frozen=True)
class CameraCalibration:
    """A camera's intrinsics and how each view fared."""

    camera: Camera
    rms_px: float
    views: tuple[ViewReport, ...]
    detections: dict[int, Detection] = field(repr=False, default_factory=dict)

    def report(self) -> dict:
        return {"camera": self.camera.name, "rms_px": self.rms_px, "size": list(self.camera.size),
                "matrix": self.camera.matrix.tolist(), "distortion": self.camera.distortion.tolist(),
                "views": [v.__dict__ for v in self.views]}


def _read(path: str | Path) -> NDArray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileFormatError(path, "cannot read this image (missing, or a format OpenCV does not read)")
    return image


def _view_errors(board: Board, dets: list[Detection], cam: Camera, rvecs: Sequence, tvecs: Sequence) -> list[float]:
    obj = board.object_points()
    out = []
    for d, r, t in zip(dets, rvecs, tvecs):
        c = Camera(cam.name, cam.size, cam.matrix, cam.distortion, np.asarray(r).reshape(3), np.asarray(t).reshape(3), cam.fisheye)
        out.append(float(np.sqrt(np.mean(np.sum((c.project(obj[d.ids]) - d.pixels) ** 2, axis=1)))))
    return out


def _calibrate(board: Board, dets: list[Detection], size: tuple[int, int], name: str, fisheye: bool,
               fix_aspect: bool) -> tuple[Camera, float, list, list]:
    obj = board.object_points().astype(np.float32)
    objects = [obj[d.ids].reshape(-1, 1, 3) for d in dets]
    images = [d.pixels.astype(np.float32).reshape(-1, 1, 2) for d in dets]
    if fisheye:
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        k0 = np.eye(3)
        rms, k, dist, rvecs, tvecs = cv2.fisheye.calibrate(objects, images, size, k0, np.zeros((4, 1)), flags=flags)
    else:
        flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
        k0 = np.eye(3)
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(objects, images, size, k0, None, flags=flags)
    cam = Camera(name, size, np.asarray(k, dtype=float), np.asarray(dist, dtype=float).reshape(-1), np.zeros(3),
                 np.zeros(3), fisheye)
    return cam, float(rms), list(rvecs), list(tvecs)


def calibrate_intrinsics(
    images: Sequence[str | Path], board: Board, *, name: str = "0", fisheye: bool = False, fix_aspect: bool = False,
    reject_factor: float = 3.0,
) -> CameraCalibration:
    """Intrinsics of one camera from images of a board (see the module docstring).

    Raises:
        FileFormatError: an image that cannot be read; images of different sizes.
        CalibrationError: fewer than 3 images show the board.
    """
    detections: list[Detection | None] = []
    size: tuple[int, int] | None = None
    for path in images:
        image = _read(path)
        this = (int(image.shape[1]), int(image.shape[0]))
        if size is None:
            size = this
        elif this != size:
            raise FileFormatError(path, f"image of {this[0]}x{this[1]} px; the camera's other images are {size[0]}x{size[1]}")
        detections.append(detect(image, board))
    return calibrate_from_detections(detections, board, [str(p) for p in images], name=name, fisheye=fisheye,
                                     fix_aspect=fix_aspect, reject_factor=reject_factor)


def calibrate_from_detections(
    detections: Sequence[Detection | None], board: Board, labels: Sequence[str] | None = None, *, name: str = "0",
    fisheye: bool = False, fix_aspect: bool = False, reject_factor: float = 3.0,
) -> CameraCalibration:
    """Intrinsics of one camera from board corners already found (None: a view without the
    board), e.g. by another detector.

    Raises:
        CalibrationError: fewer than 3 views with the board; views of different image sizes.
    """
    labels = list(labels) if labels is not None else [f"view {i}" for i in range(len(detections))]
    reports: dict[int, ViewReport] = {}
    found = {i: d for i, d in enumerate(detections) if d is not None}
    for i, d in enumerate(detections):
        if d is None:
            reports[i] = ViewReport(labels[i], False, reason=f"no {board.spec()} found")
    if len(found) < MIN_VIEWS:
        raise CalibrationError(f"camera '{name}': the board {board.spec()} is found in {len(found)} of {len(detections)} "
                               f"images; need {MIN_VIEWS} (is the board description right? inner corners for a chessboard)")
    sizes = {d.size for d in found.values()}
    if len(sizes) > 1:
        raise CalibrationError(f"camera '{name}': views of different image sizes {sorted(sizes)}")
    size = sizes.pop()
    keep = sorted(found)
    for _ in range(3):
        cam, rms, rvecs, tvecs = _calibrate(board, [found[i] for i in keep], size, name, fisheye, fix_aspect)
        errors = dict(zip(keep, _view_errors(board, [found[i] for i in keep], cam, rvecs, tvecs)))
        limit = max(reject_factor * float(np.median(list(errors.values()))), REJECT_FLOOR_PX)
        bad = [i for i in keep if errors[i] > limit]
        if not bad or len(keep) - len(bad) < MIN_VIEWS:
            break
        for i in bad:
            reports[i] = ViewReport(labels[i], True, len(found[i].ids), errors[i], False,
                                    f"reprojection {errors[i]:.2f} px > {limit:.2f} px ({reject_factor:g} x the median)")
        keep = [i for i in keep if i not in bad]
    for i in keep:
        reports[i] = ViewReport(labels[i], True, len(found[i].ids), errors[i], True)
    return CameraCalibration(cam, rms, tuple(reports[i] for i in range(len(detections))), {i: found[i] for i in keep})


@dataclass(frozen=True)
class RigCalibration:
    """Cameras calibrated together from simultaneous board views."""

    rig: Rig
    cameras: tuple[CameraCalibration, ...]
    adjustment: Adjustment | None
    common_views: int

    def report(self) -> dict:
        adj = self.adjustment
        return {"cameras": [c.report() for c in self.cameras], "common_views": self.common_views,
                "bundle_adjustment": None if adj is None else {
                    "observations": adj.observations, "median_px": {"before": adj.before_px, "after": adj.after_px},
                    "rms_px": {"before": adj.rms_before_px, "after": adj.rms_after_px}, "status": adj.status}}


def _pose(cam: Camera, board: Board, d: Detection) -> tuple[NDArray, NDArray]:
    obj = board.object_points()[d.ids]
    und = cam.undistort(d.pixels)  # normalised: solvePnP with an identity matrix and no distortion
    ok, rvec, tvec = cv2.solvePnP(obj, und.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError(f"camera '{cam.name}': no board pose from a view")
    return np.asarray(cv2.Rodrigues(rvec)[0]), np.asarray(tvec).reshape(3)


def calibrate_rig(
    images: Mapping[str, Sequence[str | Path]], board: Board, *, fisheye: bool = False, fix_aspect: bool = False,
    world_view: int | None = None, intrinsics_in_adjustment: bool = False,
) -> RigCalibration:
    """Intrinsics of every camera and, for two or more, their poses in one world frame.

    Args:
        images: camera name -> its images, the i-th of every camera taken at the same time.
        world_view: index of a simultaneous view whose board defines the world frame (default:
            the first camera's frame).

    Raises:
        CalibrationError: a camera with no view in common with the first one.
    """
    names = list(images)
    cals = [calibrate_intrinsics(images[n], board, name=n, fisheye=fisheye, fix_aspect=fix_aspect) for n in names]
    if len(cals) == 1:
        return RigCalibration(Rig((cals[0].camera,)), tuple(cals), None, 0)
    cams = [c.camera for c in cals]
    poses = [{i: _pose(cams[k], board, d) for i, d in cals[k].detections.items()} for k in range(len(cams))]
    common = sorted(set(poses[0]).intersection(*[set(p) for p in poses[1:]]))
    placed = [cams[0]]
    for k in range(1, len(cams)):
        shared = sorted(set(poses[0]) & set(poses[k]))
        if not shared:
            raise CalibrationError(f"camera '{names[k]}' sees the board in no view where '{names[0]}' does: "
                                   "no simultaneous view to place it")
        best = min(shared, key=lambda i: (cals[0].views[i].error_px or 0.0) + (cals[k].views[i].error_px or 0.0))
        r0, t0 = poses[0][best]
        rk, tk = poses[k][best]
        r = rk @ r0.T  # camera 0 -> camera k
        t = tk - r @ t0
        placed.append(Camera(cams[k].name, cams[k].size, cams[k].matrix, cams[k].distortion,
                             np.asarray(cv2.Rodrigues(r)[0]).reshape(3), t, cams[k].fisheye))
    rig = Rig(tuple(placed))
    views = sorted(set().union(*[set(p) for p in poses]))
    view_index = {v: i for i, v in enumerate(views)}
    board_poses = np.zeros((len(views), 6))
    for v in views:  # the board's pose in the world (camera 0) from the first camera that sees it
        k = next(k for k in range(len(cams)) if v in poses[k])
        r_kb, t_kb = poses[k][v]
        r_k, t_k = rig.cameras[k].rotation, rig.cameras[k].tvec
        r_wb = r_k.T @ r_kb
        board_poses[view_index[v]] = np.concatenate([np.asarray(cv2.Rodrigues(r_wb)[0]).reshape(3), r_k.T @ (t_kb - t_k)])
    cam_i, view_i, corner_i, pix = [], [], [], []
    for k, cal in enumerate(cals):
        for v, d in cal.detections.items():
            cam_i.append(np.full(len(d.ids), k))
            view_i.append(np.full(len(d.ids), view_index[v]))
            corner_i.append(d.ids)
            pix.append(d.pixels)
    adj = adjust_boards(rig, board.object_points(), np.concatenate(cam_i), np.concatenate(view_i),
                        np.concatenate(corner_i), np.concatenate(pix), board_poses, intrinsics=intrinsics_in_adjustment)
    rig = adj.rig
    if world_view is not None:
        if world_view not in view_index:
            raise CalibrationError(f"view {world_view} has no board seen by any camera: it cannot set the world frame")
        pose = adj.points[view_index[world_view]]
        r_wb, t_wb = np.asarray(cv2.Rodrigues(pose[:3])[0]), pose[3:]
        moved = []
        for cam in rig.cameras:  # new world = board frame: x_cam = R (R_wb x_b + t_wb) + t
            r_new = cam.rotation @ r_wb
            t_new = cam.rotation @ t_wb + cam.tvec
            moved.append(Camera(cam.name, cam.size, cam.matrix, cam.distortion, np.asarray(cv2.Rodrigues(r_new)[0]).reshape(3),
                                t_new, cam.fisheye))
        rig = Rig(tuple(moved))
    return RigCalibration(rig, tuple(cals), adj, len(common))
