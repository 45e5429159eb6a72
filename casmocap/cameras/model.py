"""Calibrated cameras: OpenCV's pinhole model with distortion (or its fisheye model), in one world frame.

A camera maps a world point ``X`` [m] to the camera frame by ``x_c = R X + t`` (``R`` from the
Rodrigues vector ``rvec``: world to camera, as OpenCV's ``projectPoints``, anipose and Pose2Sim
store it), then to pixels by the intrinsic matrix ``K`` and the distortion coefficients
(``k1, k2, p1, p2[, k3[, k4, k5, k6]]`` for the pinhole model, ``k1..k4`` for the fisheye model):
https://docs.opencv.org/4.x/d9/d0c/group__calib3d.html . Projection and undistortion are
OpenCV's model. For the pinhole model without a tilted sensor (up to 12 coefficients: radial
``k1..k6`` as a rational function, tangential ``p1, p2``, thin prism ``s1..s4``) projection is
evaluated here in NumPy from the model's formulas (the page above), equal to ``cv2.projectPoints``
to round-off (tested) and about 5 times faster on thousands of points, where OpenCV's call was the
largest single cost of triangulating (the final reprojection errors). The tilted-sensor model (14
coefficients) and the fisheye model are projected by OpenCV; undistortion is OpenCV's everywhere
(``cv2.undistortPoints`` with an iteration criterion, and the ``cv2.fisheye`` forms): a Newton
iteration written in NumPy measured slower than its loop.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import FileFormatError

#: undistortion iterations stop where the point, distorted again, lies within this of its pixel
#: [px] (OpenCV's ``TERM_CRITERIA_EPS`` in ``undistortPoints``: the reprojection error of the
#: current estimate, computed at every iteration) or after this many. (Iterating a fixed count
#: without that error first, then checking each point here, was measured: faster only where
#: points converge in under half that count, slower on full frames and on near-pinhole lenses.)
#: 1e-8 px is 3e-11 m at 4 m with a 1400 px focal length, far under any detection's noise; at
#: 1e-12 px, OpenCV's iterations took 3.8 ms per camera for 20 000 points against 2.8 ms (measured
#: on the synthetic ring's cameras, k1 = -0.1).
UNDISTORT_EPS = 1e-8
UNDISTORT_ITER = 50


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    Attributes:
        name: as in the calibration file (often a number such as "10").
        size: (width, height) of its images [px].
        matrix: (3, 3) intrinsic matrix ``K`` [px].
        distortion: OpenCV distortion coefficients (pinhole: 4, 5, 8, 12 or 14; fisheye: 4).
        rvec: (3,) Rodrigues vector of the world-to-camera rotation.
        tvec: (3,) world-to-camera translation [m].
        fisheye: OpenCV's fisheye model instead of the pinhole one.
    """

    name: str
    size: tuple[int, int]
    matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]
    rvec: NDArray[np.float64]
    tvec: NDArray[np.float64]
    fisheye: bool = False
    rotation: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "matrix", np.array(self.matrix, dtype=float).reshape(3, 3))
        object.__setattr__(self, "distortion", np.array(self.distortion, dtype=float).reshape(-1))
        object.__setattr__(self, "rvec", np.array(self.rvec, dtype=float).reshape(3))
        object.__setattr__(self, "tvec", np.array(self.tvec, dtype=float).reshape(3))
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        object.__setattr__(self, "rotation", cv2.Rodrigues(self.rvec)[0])

    @property
    def centre(self) -> NDArray[np.float64]:
        """The optical centre in the world [m]."""
        return np.asarray(-self.rotation.T @ self.tvec)

    @property
    def pose(self) -> NDArray[np.float64]:
        """(3, 4) ``[R | t]``: world to camera (the projection matrix in normalised coordinates)."""
        return np.hstack([self.rotation, self.tvec[:, None]])

    def to_camera(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) world points -> (n, 3) in the camera frame."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        return np.asarray(p @ self.rotation.T + self.tvec)

    @property
    def _numpy_model(self) -> bool:
        """Whether projection is evaluated here (pinhole, no tilted sensor; see the module docstring)."""
        d = self.distortion
        return not self.fisheye and (d.size in (4, 5, 8, 12) or (d.size == 14 and not d[12:].any()))

    def _coefficients(self) -> tuple[float, ...]:
        """(k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4), zeros where the file has fewer."""
        d = np.zeros(12)
        d[: min(self.distortion.size, 12)] = self.distortion[:12]
        return tuple(float(v) for v in d)

    def distort(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, 2) normalised image coordinates -> (n, 2) distorted ones (pinhole model without
        tilt; see the module docstring)."""
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = self._coefficients()
        a, b = xy[:, 0], xy[:, 1]
        r2 = a * a + b * b
        # the terms of zero coefficients are left out (they add exact zeros; most cameras have
        # radial and tangential terms only)
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if k4 or k5 or k6:
            radial = radial / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd, yd = a * radial, b * radial
        if p1 or p2:
            ab2 = 2.0 * a * b
            xd = xd + p1 * ab2 + p2 * (r2 + 2.0 * a * a)
            yd = yd + p1 * (r2 + 2.0 * b * b) + p2 * ab2
        if s1 or s2 or s3 or s4:
            xd = xd + r2 * (s1 + r2 * s2)
            yd = yd + r2 * (s3 + r2 * s4)
        return np.stack([xd, yd], axis=1)

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) world points [m] -> (n, 2) pixels (NaN in, NaN out)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.full((len(p), 2), np.nan)
        ok = np.isfinite(p).all(axis=1)
        if ok.any() and self._numpy_model:
            xc = (p if ok.all() else p[ok]) @ self.rotation.T + self.tvec
            with np.errstate(divide="ignore", invalid="ignore"):
                d = self.distort(xc[:, :2] / xc[:, 2:3])
            k = self.matrix
            # fx, fy, cx, cy only: OpenCV's projection ignores the skew entry of K, and so does this
            uv = np.stack([k[0, 0] * d[:, 0] + k[0, 2], k[1, 1] * d[:, 1] + k[1, 2]], axis=1)
            if ok.all():
                return uv
            out[ok] = uv
        elif ok.any():
            obj = p[ok].reshape(-1, 1, 3)
            if self.fisheye:
                img, _ = cv2.fisheye.projectPoints(obj, self.rvec, self.tvec, self.matrix, self.distortion[:4])
            else:
                img, _ = cv2.projectPoints(obj, self.rvec, self.tvec, self.matrix, self.distortion)
            out[ok] = img.reshape(-1, 2)
        return out

    def undistort(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """(n, 2) pixels -> (n, 2) normalised image coordinates ``(x/z, y/z)`` of their rays."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        out = np.full_like(px, np.nan)
        ok = np.isfinite(px[:, 0]) & np.isfinite(px[:, 1])
        if ok.any():
            src = (px if ok.all() else px[ok]).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_ITER, UNDISTORT_EPS)
            if self.fisheye:
                und = cv2.fisheye.undistortPoints(src, self.matrix, self.distortion[:4], criteria=criteria)
            else:
                und = cv2.undistortPoints(src, self.matrix, self.distortion, criteria=criteria)
            flat: NDArray[np.float64] = np.asarray(und, dtype=np.float64).reshape(-1, 2)
            if ok.all():
                return flat
            out[ok] = flat
        return out


@dataclass(frozen=True)
class Rig:
    """Cameras registered in one world frame.

    Attributes:
        cameras: the cameras, in the file's order.
        source: the calibration file, if any.
        notes: what reading it assumed (e.g. the length unit when the file has none).
    """

    cameras: tuple[Camera, ...]
    source: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def index(self, key: str | int) -> int:
        """The camera named ``key`` (by name first: names are often numbers); else an integer
        that names no camera is an index.

        Raises:
            FileFormatError: no such camera (the message lists the rig's cameras).
        """
        names = self.names
        text = str(key).strip()
        if text in names:
            return names.index(text)
        norm = [_normalised(n) for n in names]
        if norm.count(_normalised(text)) == 1:
            return norm.index(_normalised(text))
        try:
            i = int(text)
        except ValueError:
            i = -1
        if 0 <= i < len(names):
            return i
        raise FileFormatError(self.source or "calibration",
                              f"no camera '{key}' in the calibration (cameras: {', '.join(names)})")


def _normalised(name: str) -> str:
    """Name compared loosely: lower case, letters and digits only, leading zeros of numbers
    dropped ("cam_01" ~ "cam01" ~ "Cam1")."""
    text = "".join(ch for ch in name.lower() if ch.isalnum())
    return re.sub(r"0+(\d)", r"\1", text)
