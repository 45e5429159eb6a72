"""From a calibration and 2D observations to a marker file (what ``casmocap triangulate`` does).

The markers are written in the calibration's world frame (or re-expressed with an axes string,
:mod:`casmocap.io.axes`), one TRC frame per observation frame, NaN where a marker is not
reconstructed; beside them, ``<output>.points.csv`` records every point: its reprojection error,
the cameras used and, where it is NaN, why.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from casmocap.cameras.calibration_file import read_calibration
from casmocap.cameras.model import Rig
from casmocap.cameras.observations import Observations, read_openpose, read_points_csv
from casmocap.cameras.triangulation import Triangulation, TriangulationSettings, triangulate
from casmocap.errors import FileFormatError
from casmocap.io.axes import AxisMap
from casmocap.motion import MarkerTrajectories


@dataclass(frozen=True)
class TriangulatedTrial:
    """A triangulated trial: the markers, the per-point result and what was read."""

    markers: MarkerTrajectories
    result: Triangulation
    observations: Observations
    rig: Rig

    def summary(self) -> dict:
        ok = np.isfinite(self.result.points).all(axis=-1)
        seen = self.result.seen.sum(axis=-1) > 0
        errors = self.result.error_px[ok]
        reasons: dict[str, int] = {}
        for r in self.result.reason[~ok & seen]:
            reasons[str(r)] = reasons.get(str(r), 0) + 1
        return {
            "frames": int(self.markers.n_frames), "markers": len(self.markers.names), "cameras": list(self.rig.names),
            "points_seen": int(seen.sum()), "points_reconstructed": int(ok.sum()),
            "reconstructed_fraction_of_seen": float(ok.sum() / max(int(seen.sum()), 1)),
            "reprojection_px_median": float(np.median(errors)) if errors.size else None,
            "reprojection_px_p95": float(np.percentile(errors, 95)) if errors.size else None,
            "not_reconstructed": reasons, "notes": list(self.rig.notes) + list(self.observations.notes),
        }

    def rows(self, axes: AxisMap | None = None) -> list[dict]:
        """One record per frame and marker (the ``.points.csv``), points in the axes of the
        marker file written with ``axes``."""
        out = []
        r = self.result
        names = self.rig.names
        points = r.points if axes is None else axes.points_world_to_file(r.points)
        for i, frame in enumerate(self.observations.frames):
            for j, marker in enumerate(self.markers.names):
                p = points[i, j]
                ok = bool(np.isfinite(p).all())
                out.append({
                    "frame": int(frame), "time": float(self.markers.times[i]), "marker": marker,
                    "x": float(p[0]) if ok else "", "y": float(p[1]) if ok else "", "z": float(p[2]) if ok else "",
                    "error_px": float(r.error_px[i, j]) if ok else "",
                    "n_cameras": int(r.used[i, j].sum()),
                    "cameras": "+".join(n for n, u in zip(names, r.used[i, j]) if u),
                    "seen_by": "+".join(n for n, u in zip(names, r.seen[i, j]) if u),
                    "reason": str(r.reason[i, j]) if r.seen[i, j].any() else "not detected",
                })
        return out


def read_observations(
    points2d: Sequence[str | Path], rig: Rig, *, rate: float = 100.0, keypoints: str | None = None, person: int = 0,
) -> Observations:
    """A long CSV (one file), or OpenPose JSON folders (``DIR`` or ``CAMERA=DIR``, one per camera).

    Raises:
        FileFormatError: see the readers; JSON folders without ``keypoints``.
    """
    items = [str(p) for p in points2d]
    if not items:
        raise FileFormatError("points2d", "give a CSV of observations or OpenPose JSON folders")
    if len(items) == 1 and Path(items[0]).suffix.lower() == ".csv":
        return read_points_csv(items[0], rig, rate)
    if keypoints is None:
        raise FileFormatError(items[0], "OpenPose folders: say which body model numbered the keypoints "
                                        "(--keypoints body_25, body_25b or coco_17); the files do not")
    named = {}
    folders = []
    for item in items:
        if "=" in item and not Path(item).exists():
            cam, folder = item.split("=", 1)
            named[cam] = folder
        else:
            folders.append(item)
    if named and folders:
        raise FileFormatError(items[0], "give every folder as CAMERA=DIR, or none")
    return read_openpose(named or folders, rig, keypoints, rate=rate, person=person)


def triangulate_trial(
    calibration: str | Path, points2d: Sequence[str | Path], *, units: str | None = None, rate: float = 100.0,
    keypoints: str | None = None, person: int = 0, settings: TriangulationSettings | None = None,
) -> TriangulatedTrial:
    """Read a calibration and observations, triangulate every frame's markers."""
    rig = read_calibration(calibration, units)
    if len(rig) < 2:
        raise FileFormatError(calibration, f"{len(rig)} camera in the calibration: triangulation needs at least 2")
    obs = read_observations(points2d, rig, rate=rate, keypoints=keypoints, person=person)
    res = triangulate(rig, obs.pixels, obs.confidence, settings)
    markers = MarkerTrajectories(obs.markers, obs.times, res.points, None, rate)
    return TriangulatedTrial(markers, res, obs, rig)
