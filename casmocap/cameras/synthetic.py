"""Synthetic camera rigs for tests and benchmarks: cameras on a ring looking at the volume."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.model import Camera, Rig


def look_at(centre: NDArray, target: NDArray, up: NDArray) -> tuple[NDArray, NDArray]:
    """(rvec, tvec) of a camera at ``centre`` whose optical axis (+z) points at ``target``, its
    image's down direction (+y) toward ``-up``."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.vstack([x, y, z])  # world -> camera
    return np.asarray(cv2.Rodrigues(r)[0]).reshape(3), -r @ centre


def ring_rig(
    n_cameras: int = 8, radius: float = 4.0, height: float = 2.0, target: tuple[float, float, float] = (0.0, 1.0, 0.0),
    size: tuple[int, int] = (1920, 1080), focal: float = 1400.0, distortion: tuple[float, ...] = (-0.1, 0.02, 0.0, 0.0),
    up: tuple[float, float, float] = (0.0, 1.0, 0.0), rng: np.random.Generator | None = None,
) -> Rig:
    """``n_cameras`` cameras evenly on a horizontal ring (Y up by default) looking at ``target``,
    heights alternating around ``height``; optionally jittered by ``rng``."""
    rng = rng or np.random.default_rng(0)
    up_v = np.asarray(up, dtype=float)
    cams = []
    for i in range(n_cameras):
        a = 2 * np.pi * i / n_cameras + rng.normal(0, 0.05)
        h = height + (0.4 if i % 2 else -0.4) + rng.normal(0, 0.05)
        centre = np.array([radius * np.cos(a), h, radius * np.sin(a)]) if up_v[1] else np.array(
            [radius * np.cos(a), radius * np.sin(a), h])
        rvec, tvec = look_at(centre, np.asarray(target, dtype=float), up_v)
        k = np.array([[focal, 0, size[0] / 2 + rng.normal(0, 5)], [0, focal, size[1] / 2 + rng.normal(0, 5)], [0, 0, 1]])
        cams.append(Camera(str(i + 1), size, k, np.array(distortion), rvec, tvec))
    return Rig(tuple(cams))


def perturbed_rig(truth: Rig, rng: np.random.Generator, degrees: tuple[float, float] = (1.0, 3.0),
                  metres: tuple[float, float] = (0.02, 0.05)) -> Rig:
    """``truth`` with every camera but the first turned by ``degrees`` about a random axis and all
    but the first two moved by ``metres`` in a random direction (the second keeps its distance to
    the first, which a bundle adjustment on correspondences holds as the scale)."""
    cams = [truth.cameras[0]]
    for i, c in enumerate(truth.cameras[1:], start=1):
        axis = rng.normal(size=3)
        turn = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(rng.uniform(*degrees)))[0]
        step = rng.normal(size=3)
        centre = c.centre + (0.0 if i == 1 else 1.0) * step / np.linalg.norm(step) * rng.uniform(*metres)
        r = turn @ c.rotation
        cams.append(Camera(c.name, c.size, c.matrix, c.distortion, np.asarray(cv2.Rodrigues(r)[0]).reshape(3), -r @ centre))
    return Rig(tuple(cams), truth.source, truth.notes)
