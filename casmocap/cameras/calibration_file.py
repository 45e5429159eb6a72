"""Camera calibration files: the TOML of anipose and Pose2Sim, and OpenCV's YAML/XML.

The TOML (as anipose's ``CameraGroup.dump`` and Pose2Sim's calibration write it) has one table per
camera, e.g.::

    units = "m"                 # casmocap's addition: the unit of the translations
    [cam_01]
    name = "cam_01"
    size = [1088.0, 1920.0]     # width, height [px]
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2]
    rotation = [rx, ry, rz]     # Rodrigues vector, world -> camera
    translation = [tx, ty, tz]  # world -> camera, in `units`
    fisheye = false

and tables that are not cameras (``[metadata]``) are skipped. The length unit is never guessed: a
``units`` key in the file, else the reader's ``units`` argument (what ``--units`` gives), else
metres, the convention of both tools, said in the rig's notes. A file whose ``units`` disagrees
with the argument is refused.

OpenCV's FileStorage files as its samples write them: ``camera_matrix``,
``distortion_coefficients``, ``image_width``, ``image_height`` (``calibration.cpp``: one camera at
the world origin), or ``M1``, ``D1``, ``M2``, ``D2`` (``stereo_calib.cpp``'s intrinsics) with ``R``
and ``T`` (its extrinsics: camera 2 relative to camera 1, in the board's unit) in the same file or
in a second one.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from casmocap.cameras.model import Camera, Rig
from casmocap.errors import FileFormatError, UnitsError
from casmocap.io.atomic import write_text_atomic

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: length units of a calibration and their size in metres
UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
#: numbers of OpenCV distortion coefficients of the pinhole model
PINHOLE_DISTORTIONS = (0, 4, 5, 8, 12, 14)
#: a rotation matrix must be orthonormal with determinant 1 within this
ROTATION_TOL = 1e-6
#: camera centres farther than this from the origin [m] suggest a wrong unit
FAR_CAMERA_M = 200.0


def _units(path: Path, declared: Any, units: str | None) -> tuple[float, str | None]:
    if declared is not None and declared not in UNITS:
        raise UnitsError(path, f"units = {declared!r}: expected one of {sorted(UNITS)}")
    if units is not None and units not in UNITS:
        raise UnitsError(path, f"unknown unit {units!r}: expected one of {sorted(UNITS)}")
    if declared is not None and units is not None and declared != units:
        raise UnitsError(path, f"the file declares units = {declared!r} but {units!r} was asked for: drop the option "
                               "or correct the file")
    if declared is None and units is None:
        return 1.0, "the file declares no units: translations read as metres (give --units mm if they are not)"
    unit = str(declared if declared is not None else units)
    return UNITS[unit], None


def _numbers(path: Path, camera: str, key: str, value: Any, shape: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
        if shape is not None:
            arr = arr.reshape(shape)
    except (TypeError, ValueError) as exc:
        want = "x".join(str(s) for s in shape) if shape else "numbers"
        raise FileFormatError(path, f"camera '{camera}': '{key}' must be {want} numbers, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise FileFormatError(path, f"camera '{camera}': '{key}' has non-finite values: {value!r}")
    return arr


def _rotation_vector(path: Path, camera: str, value: Any) -> NDArray[np.float64]:
    arr = _numbers(path, camera, "rotation", value)
    if arr.size == 3:
        return arr.reshape(3)
    if arr.size == 9:
        r = arr.reshape(3, 3)
        if np.abs(r @ r.T - np.eye(3)).max() > ROTATION_TOL or abs(np.linalg.det(r) - 1) > ROTATION_TOL:
            raise FileFormatError(path, f"camera '{camera}': 'rotation' is a 3x3 matrix that is not a rotation "
                                        f"(R R' - I up to {np.abs(r @ r.T - np.eye(3)).max():.1e}, det {np.linalg.det(r):.6f})")
        return np.asarray(cv2.Rodrigues(r)[0], dtype=float).reshape(3)
    raise FileFormatError(path, f"camera '{camera}': 'rotation' must be a Rodrigues vector (3) or a matrix (3x3), got {value!r}")


def _checked_camera(path: Path, name: str, size: Any, matrix: Any, dist: Any, rvec: NDArray, tvec: NDArray,
                    fisheye: bool) -> Camera:
    size_a = _numbers(path, name, "size", size, (2,))
    if np.any(size_a <= 0):
        raise FileFormatError(path, f"camera '{name}': image size {size!r} must be positive")
    k = _numbers(path, name, "matrix", matrix, (3, 3))
    if not (k[0, 0] > 0 and k[1, 1] > 0) or np.abs(k[2] - [0, 0, 1]).max() > 1e-9 or abs(k[1, 0]) > 1e-9:
        raise FileFormatError(path, f"camera '{name}': 'matrix' is not an intrinsic matrix "
                                    "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    d = _numbers(path, name, "distortions", dist).reshape(-1)
    allowed = (4,) if fisheye else PINHOLE_DISTORTIONS
    if d.size not in allowed:
        raise FileFormatError(path, f"camera '{name}': {d.size} distortion coefficients; the "
                                    f"{'fisheye' if fisheye else 'pinhole'} model takes {', '.join(map(str, allowed))}")
    return Camera(name, (round(float(size_a[0])), round(float(size_a[1]))), k, d, rvec, tvec, fisheye)


def _check_scale(path: Path, rig: Rig, unit_note: str | None) -> None:
    far = max((float(np.linalg.norm(c.centre)) for c in rig.cameras), default=0.0)
    if far > FAR_CAMERA_M:
        raise UnitsError(path, f"a camera centre is {far:.0f} m from the origin: "
                               + (f"{unit_note}; " if unit_note else "") + "is the unit right (--units mm)?")


def read_toml_calibration(path: str | Path, units: str | None = None) -> Rig:
    """Read an anipose / Pose2Sim calibration TOML (see the module docstring).

    Raises:
        FileFormatError: unreadable, no camera, a camera missing a key or with bad values.
        UnitsError: a unit that is unknown or disagrees with ``units``.
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FileFormatError(p, f"cannot read the calibration TOML: {exc}") from exc
    scale, note = _units(p, doc.get("units"), units)
    cameras = []
    for key, table in doc.items():
        if not isinstance(table, dict) or key == "metadata":
            continue
        name = str(table.get("name", key))
        missing = [k for k in ("size", "matrix", "distortions", "rotation", "translation") if k not in table]
        if missing:
            raise FileFormatError(p, f"camera '{name}' (table [{key}]) lacks {', '.join(repr(k) for k in missing)}")
        fisheye = table.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise FileFormatError(p, f"camera '{name}': 'fisheye' must be true or false, got {fisheye!r}")
        rvec = _rotation_vector(p, name, table["rotation"])
        tvec = _numbers(p, name, "translation", table["translation"], (3,)) * scale
        cameras.append(_checked_camera(p, name, table["size"], table["matrix"], table["distortions"], rvec, tvec, fisheye))
    if not cameras:
        raise FileFormatError(p, "no camera table in the calibration (tables [cam_1], [cam_2], ... with name, size, "
                                 "matrix, distortions, rotation, translation)")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise FileFormatError(p, f"camera names repeat: {names}")
    rig = Rig(tuple(cameras), str(p), (note,) if note else ())
    _check_scale(p, rig, note)
    return rig


def _node(fs: cv2.FileStorage, key: str) -> NDArray[np.float64] | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    if node.isReal() or node.isInt():
        return np.array([node.real()])
    mat = node.mat()
    return None if mat is None else np.asarray(mat, dtype=float)


def read_opencv_calibration(path: str | Path, units: str | None = None, extrinsics: str | Path | None = None) -> Rig:
    """Read an OpenCV YAML/XML calibration as its samples write it (see the module docstring).

    Raises:
        FileFormatError: not a FileStorage file, or none of the keys of the samples.
    """
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(p, "no such calibration file")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise FileFormatError(p, f"cannot read as an OpenCV FileStorage file: {exc}") from exc
    if not fs.isOpened():
        raise FileFormatError(p, "cannot read as an OpenCV FileStorage file")
    scale, note = _units(p, None, units)
    k = _node(fs, "camera_matrix")
    cameras: list[Camera] = []
    if k is not None:
        d = _node(fs, "distortion_coefficients")
        w, h = _node(fs, "image_width"), _node(fs, "image_height")
        size = (float(w[0]) if w is not None else 2 * k[0, 2], float(h[0]) if h is not None else 2 * k[1, 2])
        fisheye_node = _node(fs, "fisheye_model")
        fisheye = bool(fisheye_node is not None and fisheye_node[0])
        cameras.append(_checked_camera(p, "0", size, k, np.zeros(0) if d is None else d, np.zeros(3), np.zeros(3), fisheye))
    elif _node(fs, "M1") is not None:
        r, t = _node(fs, "R"), _node(fs, "T")
        if extrinsics is not None:
            fe = cv2.FileStorage(str(extrinsics), cv2.FILE_STORAGE_READ)
            if not fe.isOpened():
                raise FileFormatError(extrinsics, "cannot read as an OpenCV FileStorage file")
            r, t = _node(fe, "R"), _node(fe, "T")
            if r is None or t is None:
                raise FileFormatError(extrinsics, "no 'R' and 'T' (stereo extrinsics) in it")
        for i in (1, 2):
            k_i, d_i = _node(fs, f"M{i}"), _node(fs, f"D{i}")
            if k_i is None or d_i is None:
                raise FileFormatError(p, f"stereo intrinsics: 'M{i}' or 'D{i}' missing")
            rvec = np.zeros(3) if i == 1 or r is None else _rotation_vector(p, str(i), r)
            tvec = np.zeros(3) if i == 1 or t is None else _numbers(p, str(i), "T", t, (3,)) * scale
            d_flat = d_i.reshape(-1)
            cameras.append(_checked_camera(p, str(i), (2 * k_i[0, 2], 2 * k_i[1, 2]), k_i, d_flat, rvec, tvec, False))
        if r is None or t is None:
            note = "stereo intrinsics without R and T: both cameras placed at the origin (give the extrinsics file)"
    else:
        raise FileFormatError(p, "none of OpenCV's calibration keys (camera_matrix, or M1/D1/M2/D2) in the file")
    fs.release()
    return Rig(tuple(cameras), str(p), (note,) if note else ())


def read_calibration(path: str | Path, units: str | None = None, extrinsics: str | Path | None = None) -> Rig:
    """Read a calibration: ``.toml`` (anipose, Pose2Sim, casmocap), ``.yml``/``.yaml``/``.xml``
    (OpenCV). Translations are returned in metres.

    Raises:
        FileFormatError: see the format readers; an unknown suffix.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".toml":
        return read_toml_calibration(path, units)
    if suffix in (".yml", ".yaml", ".xml"):
        return read_opencv_calibration(path, units, extrinsics)
    raise FileFormatError(path, f"unknown calibration format '{suffix}' (.toml, .yml, .yaml, .xml)")


def _fmt(values: Any) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return "[ " + ", ".join(_fmt(row) for row in arr) + "]"
    return "[ " + ", ".join(repr(float(v)) for v in arr) + "]"


def calibration_toml(rig: Rig, units: str = "m", metadata: dict[str, Any] | None = None) -> str:
    """The TOML text of a rig (anipose / Pose2Sim layout, with a ``units`` key)."""
    if units not in UNITS:
        raise ValueError(f"unknown unit {units!r}: expected one of {sorted(UNITS)}")
    scale = 1.0 / UNITS[units]
    lines = [f'units = "{units}"', ""]
    for i, c in enumerate(rig.cameras, start=1):
        name = c.name.replace("\\", "\\\\").replace('"', '\\"')
        lines += [f"[cam_{i}]", f'name = "{name}"', f"size = {_fmt(c.size)}", f"matrix = {_fmt(c.matrix)}",
                  f"distortions = {_fmt(c.distortion)}", f"rotation = {_fmt(c.rvec)}",
                  f"translation = {_fmt(c.tvec * scale)}", f"fisheye = {'true' if c.fisheye else 'false'}", ""]
    lines += ["[metadata]"]
    for key, value in (metadata or {}).items():
        lines.append(f"{key} = {value!r}" if not isinstance(value, bool) else f"{key} = {'true' if value else 'false'}")
    return "\n".join(lines) + "\n"


def write_calibration(path: str | Path, rig: Rig, units: str = "m", metadata: dict[str, Any] | None = None) -> None:
    """Write a rig as calibration TOML (atomically)."""
    write_text_atomic(path, calibration_toml(rig, units, metadata))
