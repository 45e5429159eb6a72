"""2D observations of labelled markers: a long CSV, or OpenPose JSON folders (one per camera).

The CSV has one row per detection::

    frame,camera,marker,x,y[,confidence][,time]

``x, y`` in pixels; ``camera`` matches a calibration camera by name first (names are often
numbers such as "10"), then loosely ("cam01" ~ "cam_01"), and only an integer that names no camera
is an index; ``frame`` is an integer; times are ``frame / rate`` unless a ``time`` column is given.

OpenPose writes one JSON file per image and camera (``<anything><frame number>.json``), each with
``people[k].pose_keypoints_2d`` = ``[x0, y0, c0, x1, y1, c1, ...]``; a keypoint at (0, 0) with
confidence 0 is undetected. Which body model numbered the keypoints is not in the files (BODY_25
and BODY_25B both have 25): it is given (``keypoints=``), never guessed.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.model import Rig
from casmocap.errors import FileFormatError

#: keypoint names of OpenPose's body models, in their output order
KEYPOINT_SETS: dict[str, tuple[str, ...]] = {
    # OpenPose BODY_25 (its default model): doc/02_output.md of the OpenPose repository
    "body_25": ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
                "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
                "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
    # OpenPose's experimental BODY_25B (used by Pose2Sim): COCO's 17, then neck, head, feet
    "body_25b": ("Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist",
                 "RWrist", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle", "Neck", "Head", "LBigToe",
                 "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
    # COCO's 17 keypoints
    "coco_17": ("Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist",
                "RWrist", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle"),
}
#: a detection this far outside its image [px] is refused as not of that camera
OUTSIDE_MARGIN_PX = 2.0


@dataclass(frozen=True)
class Observations:
    """Labelled 2D detections of a trial.

    Attributes:
        frames: (n_frames,) frame numbers.
        times: (n_frames,) [s].
        markers: marker names.
        pixels: (n_frames, n_markers, n_cameras, 2) [px], NaN where not detected.
        confidence: (n_frames, n_markers, n_cameras), NaN where not detected.
        cameras: the rig's camera names (the last axis of ``pixels``).
        source: where they were read from.
        notes: what reading dropped or assumed.
    """

    frames: NDArray[np.int_]
    times: NDArray[np.float64]
    markers: tuple[str, ...]
    pixels: NDArray[np.float64]
    confidence: NDArray[np.float64]
    cameras: tuple[str, ...]
    source: str = ""
    notes: tuple[str, ...] = ()


def _outside(rig: Rig, pixels: NDArray, source: str) -> tuple[NDArray, list[str]]:
    """Detections outside their camera's image set to NaN, and a note per camera that had some."""
    notes = []
    for c, cam in enumerate(rig.cameras):
        xy = pixels[..., c, :]
        w, h = cam.size
        bad = np.isfinite(xy).all(axis=-1) & ((xy[..., 0] < -OUTSIDE_MARGIN_PX) | (xy[..., 1] < -OUTSIDE_MARGIN_PX)
                                              | (xy[..., 0] > w + OUTSIDE_MARGIN_PX) | (xy[..., 1] > h + OUTSIDE_MARGIN_PX))
        if bad.any():
            notes.append(f"{source}: {int(bad.sum())} detections of camera '{cam.name}' lie outside its "
                         f"{w}x{h} image and were dropped (is it the right camera, or the image size?)")
            pixels[..., c, :][bad] = np.nan
    return pixels, notes


def read_points_csv(path: str | Path, rig: Rig, rate: float = 100.0) -> Observations:
    """Read 2D observations from a long CSV (see the module docstring).

    Raises:
        FileFormatError: missing columns, a value that is not a number, a camera the rig does
            not have, a detection given twice (naming the line).
    """
    p = Path(path)
    if not rate > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(p, f"cannot read the observations: {exc}") from exc
    reader = csv.DictReader(text.splitlines())
    fields = [f.strip().lower() for f in (reader.fieldnames or [])]
    need = ("frame", "camera", "marker", "x", "y")
    missing = [f for f in need if f not in fields]
    if missing:
        raise FileFormatError(p, f"columns {missing} missing (need frame,camera,marker,x,y[,confidence][,time]; "
                                 f"got {reader.fieldnames})", line=1)
    reader.fieldnames = fields
    cam_of: dict[str, int] = {}
    rows: list[tuple[int, int, str, float, float, float, float | None, int]] = []
    for line, row in enumerate(reader, start=2):
        try:
            frame_text = row["frame"].strip()
            frame = int(frame_text)
            x, y = float(row["x"]), float(row["y"])
            conf = float(row["confidence"]) if row.get("confidence") not in (None, "") else 1.0
            t = float(row["time"]) if row.get("time") not in (None, "") else None
        except (TypeError, ValueError, AttributeError) as exc:
            raise FileFormatError(p, f"not a number in {dict(row)}: {exc}", line=line) from exc
        if t is not None and not math.isfinite(t):
            raise FileFormatError(p, f"time {t} is not finite", line=line)
        cam_key = (row["camera"] or "").strip()
        if cam_key not in cam_of:
            try:
                cam_of[cam_key] = rig.index(cam_key)
            except FileFormatError as exc:
                raise FileFormatError(p, f"camera '{cam_key}' is not in the calibration {rig.source or ''} "
                                         f"(cameras: {', '.join(rig.names)})", line=line) from exc
        marker = (row["marker"] or "").strip()
        if not marker:
            raise FileFormatError(p, "empty marker name", line=line)
        rows.append((line, frame, marker, x, y, conf, t, cam_of[cam_key]))
    if not rows:
        raise FileFormatError(p, "no observation rows")
    frames = np.array(sorted({r[1] for r in rows}))
    markers = tuple(dict.fromkeys(r[2] for r in rows))
    f_index = {int(f): i for i, f in enumerate(frames)}
    m_index = {m: i for i, m in enumerate(markers)}
    n_c = len(rig)
    pixels = np.full((len(frames), len(markers), n_c, 2), np.nan)
    conf_a = np.full((len(frames), len(markers), n_c), np.nan)
    times: dict[int, float] = {}
    for line, frame, marker, x, y, conf, t, c in rows:
        i, j = f_index[frame], m_index[marker]
        if np.isfinite(pixels[i, j, c, 0]):
            raise FileFormatError(p, f"frame {frame}, camera '{rig.names[c]}', marker '{marker}' is given twice",
                                  line=line)
        if math.isfinite(x) and math.isfinite(y):
            pixels[i, j, c] = (x, y)
            conf_a[i, j, c] = conf
        if t is not None:
            if frame in times and abs(times[frame] - t) > 1e-9:
                raise FileFormatError(p, f"frame {frame} has two times ({times[frame]}, {t})", line=line)
            times[frame] = t
    if times and len(times) != len(frames):
        raise FileFormatError(p, "the time column is given on some frames only")
    t_arr = np.array([times[int(f)] for f in frames]) if times else frames / rate
    pixels, notes = _outside(rig, pixels, str(p))
    return Observations(frames, t_arr, markers, pixels, conf_a, rig.names, str(p), tuple(notes))


_FRAME_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def read_openpose(
    folders: Mapping[str, str | Path] | Sequence[str | Path], rig: Rig, keypoints: str | Sequence[str],
    rate: float = 100.0, person: int = 0,
) -> Observations:
    """Read OpenPose JSON folders, one per camera.

    Args:
        folders: camera name -> folder, or folders whose names match cameras (a ``_json``
            suffix dropped: ``cam01_json`` is camera ``cam01`` or ``cam_01``).
        keypoints: ``body_25``, ``body_25b``, ``coco_17``, or the names in order.
        person: which entry of ``people`` (after person association, the tracked one is 0).

    Raises:
        FileFormatError: a folder without JSON files, a file that is not OpenPose's, a folder
            that matches no camera, keypoint counts that disagree with ``keypoints``.
    """
    if isinstance(keypoints, str):
        if keypoints not in KEYPOINT_SETS:
            raise ValueError(f"unknown keypoint set '{keypoints}' (known: {', '.join(KEYPOINT_SETS)}; or give the names)")
        names = KEYPOINT_SETS[keypoints]
    else:
        names = tuple(keypoints)
    if not rate > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    if isinstance(folders, Mapping):
        pairs = [(rig.index(cam), Path(folder)) for cam, folder in folders.items()]
    else:
        pairs = []
        for folder in folders:
            f = Path(folder)
            key = f.name[: -len("_json")] if f.name.endswith("_json") else f.name
            try:
                pairs.append((rig.index(key), f))
            except FileFormatError as exc:
                raise FileFormatError(f, f"folder '{f.name}' matches no camera of the calibration "
                                         f"(cameras: {', '.join(rig.names)}); give CAMERA=FOLDER") from exc
    cams = [c for c, _ in pairs]
    if len(set(cams)) != len(cams):
        raise FileFormatError(str(pairs[0][1].parent), "two folders match the same camera")
    per_cam: dict[int, dict[int, NDArray]] = {}
    for c, folder in pairs:
        files = sorted(folder.glob("*.json")) if folder.is_dir() else []
        if not files:
            raise FileFormatError(folder, "no OpenPose .json files in this folder")
        frames: dict[int, NDArray] = {}
        for f in files:
            m = _FRAME_NUMBER.search(f.stem)
            if m is None:
                raise FileFormatError(f, "no frame number in the file name")
            try:
                doc = json.loads(f.read_text(encoding="utf-8"))
                people = doc["people"]
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
                raise FileFormatError(f, f"not an OpenPose JSON file ({type(exc).__name__}: {exc})") from exc
            kp = np.full((len(names), 3), np.nan)
            if len(people) > person:
                values = np.asarray(people[person].get("pose_keypoints_2d", []), dtype=float)
                if values.size == 0:  # the person was not detected in this view
                    values = np.zeros(3 * len(names))
                if values.size != 3 * len(names):
                    raise FileFormatError(f, f"{values.size // 3} keypoints, but the keypoint set has {len(names)}")
                kp = values.reshape(-1, 3)
                undetected = (kp[:, 2] <= 0) | ((kp[:, 0] == 0) & (kp[:, 1] == 0))
                kp[undetected] = np.nan
            number = int(m.group(1))
            if number in frames:
                raise FileFormatError(f, f"frame {number} appears twice in {folder}")
            frames[number] = kp
        per_cam[c] = frames
    all_frames = np.array(sorted(set().union(*[set(v) for v in per_cam.values()])))
    n_c = len(rig)
    pixels = np.full((len(all_frames), len(names), n_c, 2), np.nan)
    conf = np.full((len(all_frames), len(names), n_c), np.nan)
    index = {int(f): i for i, f in enumerate(all_frames)}
    for c, frames in per_cam.items():
        for number, kp in frames.items():
            pixels[index[number], :, c] = kp[:, :2]
            conf[index[number], :, c] = kp[:, 2]
    notes = [f"cameras without a folder: {', '.join(n for i, n in enumerate(rig.names) if i not in per_cam)}"] \
        if len(per_cam) < n_c else []
    pixels, outside = _outside(rig, pixels, "openpose")
    source = ", ".join(str(f) for _, f in pairs)
    return Observations(all_frames, all_frames / rate, names, pixels, conf, rig.names, source, tuple(notes + outside))
