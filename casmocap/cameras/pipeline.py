"""From a calibration and 2D observations to a marker file (what ``casmocap triangulate`` does).

The markers are written in the calibration's world frame (or re-expressed with an axes string,
:mod:`casmocap.io.axes`), one TRC frame per observation frame, NaN where a marker is not
reconstructed; beside them, ``<output>.points.csv`` records every point: its reprojection error,
the cameras used and, where it is NaN, why.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.calibration_file import UNITS, read_calibration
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


def _scaled(rig: Rig, factor: float) -> Rig:
    """The rig with its translations times ``factor`` (a length unit to metres)."""
    return Rig(tuple(replace(c, tvec=c.tvec * factor) for c in rig.cameras), rig.source, rig.notes)


def calibrate_from_images(
    images: Mapping[str, Sequence[str | Path]], board: str, *, units: str = "m", fisheye: bool = False,
    fix_aspect: bool = False, world_view: int | None = None,
) -> tuple[Rig, dict]:
    """Cameras from board images (:func:`casmocap.cameras.calibrate.calibrate_rig`); the board's
    lengths are in ``units``; the rig is returned in metres, with its report.

    Raises:
        BoardError (a ValueError): the board description.
        CalibrationError, FileFormatError: see calibrate_rig.
    """
    from casmocap.cameras.boards import Board
    from casmocap.cameras.calibrate import calibrate_rig

    if units not in UNITS:
        raise FileFormatError("--units", f"unknown unit {units!r}: expected one of {sorted(UNITS)}")
    result = calibrate_rig(images, Board.parse(board), fisheye=fisheye, fix_aspect=fix_aspect, world_view=world_view)
    report = result.report()
    report["board"] = board
    report["units"] = units
    return _scaled(result.rig, UNITS[units]), report


def refine_calibration(
    calibration: str | Path, points2d: Sequence[str | Path], *, units: str | None = None, rate: float = 100.0,
    keypoints: str | None = None, settings: TriangulationSettings | None = None, intrinsics: bool = False,
) -> tuple[Rig, dict]:
    """Bundle adjustment of a calibration on 2D correspondences, in two rounds: first on every
    detection (points triangulated from all the cameras that see them; the robust loss limits
    what outliers do), then, with the points triangulated robustly by the adjusted rig (``settings``),
    on the inlier detections only (:func:`casmocap.cameras.bundle.adjust_points`). A calibration
    too far off for its own inliers to be found is thus brought close first."""
    from casmocap.cameras.bundle import adjust_points

    st = settings or TriangulationSettings()
    rig = read_calibration(calibration, units)
    obs = read_observations(points2d, rig, rate=rate, keypoints=keypoints)
    rounds: list[dict[str, Any]] = []
    current = rig
    for robust in ("none", st.robust):
        res = triangulate(current, obs.pixels, obs.confidence, replace(st, robust=robust))
        points = res.points.reshape(-1, 3)
        used = res.used.reshape(-1, len(rig))
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(points).all(axis=1))
        index = -np.ones(len(points), dtype=int)
        index[ok] = np.arange(int(ok.sum()))
        point, camera = np.nonzero(used & ok[:, None])
        if point.size == 0:
            raise FileFormatError(points2d[0], "no point triangulated from these observations: nothing to adjust on")
        pixels = obs.pixels.reshape(-1, len(rig), 2)[point, camera]
        adj = adjust_points(current, camera, index[point], pixels, points[ok], intrinsics=intrinsics)
        rounds.append({"detections": "all" if robust == "none" else "inliers", "observations": adj.observations,
                       "points": int(ok.sum()), "median_px": {"before": adj.before_px, "after": adj.after_px},
                       "rms_px": {"before": adj.rms_before_px, "after": adj.rms_after_px}, "status": adj.status,
                       "evaluations": adj.evaluations})
        current = adj.rig
    report = {"calibration": str(calibration), "rounds": rounds,
              "median_px": {"before": rounds[0]["median_px"]["before"], "after": rounds[-1]["median_px"]["after"]},
              "observations": rounds[-1]["observations"], "points": rounds[-1]["points"],
              "intrinsics_adjusted": intrinsics,
              "held": "the first camera's pose and its distance to the second (the scale)",
              "cameras": [{"name": a.name, "moved_m": float(np.linalg.norm(a.centre - b.centre)),
                           "turned_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(a.rotation @ b.rotation.T)[0])))}
                          for a, b in zip(current.cameras, rig.cameras)]}
    return current, report


def read_known_points(path: str | Path, units: str = "m") -> dict[str, list[float]]:
    """Markers at known world positions from a CSV ``marker,x,y,z`` [``units``] (an L-frame).

    Raises:
        FileFormatError: missing columns, a number that is not one, a marker given twice.
    """
    import csv

    p = Path(path)
    try:
        rows = list(csv.DictReader(p.read_text(encoding="utf-8-sig").splitlines()))
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(p, f"cannot read the known points: {exc}") from exc
    out: dict[str, list[float]] = {}
    for line, row in enumerate(rows, start=2):
        row = {k.strip().lower(): v for k, v in row.items() if k}
        if not {"marker", "x", "y", "z"} <= set(row):
            raise FileFormatError(p, "columns marker,x,y,z expected", line=1)
        name = (row["marker"] or "").strip()
        try:
            xyz = [float(row[k]) * UNITS[units] for k in ("x", "y", "z")]
        except (TypeError, ValueError) as exc:
            raise FileFormatError(p, f"not a number: {exc}", line=line) from exc
        if not all(np.isfinite(xyz)):
            raise FileFormatError(p, "not finite", line=line)
        if name in out:
            raise FileFormatError(p, f"marker '{name}' given twice", line=line)
        out[name] = xyz
    return out


def calibrate_from_wand(
    intrinsics: str | Path, points2d: Sequence[str | Path], lengths: Mapping[tuple[str, str], float], *,
    units: str | None = None, rate: float = 100.0, world: Mapping[str, Sequence[float]] | None = None,
) -> tuple[Rig, dict]:
    """Extrinsics from a wand (:mod:`casmocap.cameras.wand`) for the cameras of a calibration
    whose intrinsics are kept; with ``world``, moved into the frame of those known markers."""
    from casmocap.cameras.wand import calibrate_wand, world_from_markers

    rig = read_calibration(intrinsics, units)
    obs = read_observations(points2d, rig, rate=rate)
    result = calibrate_wand(rig, obs, lengths)
    report = result.report()
    out = result.rig
    if world:
        out, misfit = world_from_markers(out, obs, world)
        report["world_markers"] = {"markers": list(world), "rms_misfit_mm": misfit * 1e3}
    else:
        report["world_markers"] = None
    return out, report
