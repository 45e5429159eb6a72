"""Camera calibration from board images (OpenCV's sample images and rendered ChArUco views), and
bundle adjustment of a perturbed rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from casmocap.cameras import TriangulationSettings, read_calibration, triangulate
from casmocap.cameras.boards import Board, BoardError, Detection, detect
from casmocap.cameras.bundle import adjust_points
from casmocap.cameras.calibrate import (
    CalibrationError,
    calibrate_from_detections,
    calibrate_intrinsics,
    calibrate_rig,
)
from casmocap.cameras.synthetic import perturbed_rig, ring_rig

BOARD = "chessboard:9x6:0.025"  # OpenCV's samples: 9 x 6 inner corners, 25 mm squares


def _images(data_dir, side):
    return sorted((data_dir / "opencv-samples-calib").glob(f"{side}[0-9][0-9].jpg"))


def test_left_intrinsics_equal_opencvs_reference(data_dir):
    """The 13 left images with OpenCV's sample flags (fixed aspect ratio) give OpenCV's own
    reference intrinsics within 0.5 % (fx, fy, cx, cy)."""
    ref = read_calibration(data_dir / "opencv-samples-calib" / "left_intrinsics.yml").cameras[0]
    cal = calibrate_intrinsics(_images(data_dir, "left"), Board.parse(BOARD), name="left", fix_aspect=True)
    assert all(v.used for v in cal.views) and len(cal.views) == 13
    for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
        assert cal.camera.matrix[i, j] == pytest.approx(ref.matrix[i, j], rel=5e-3)
    assert cal.rms_px < 0.5
    assert cal.camera.size == (640, 480)


def test_stereo_pair_equals_opencvs_stereo_calibration(data_dir):
    """The stereo pairs: the right camera's pose from casmocap (board poses + bundle adjustment)
    equals OpenCV's stereoCalibrate on the same corners with the same intrinsics (within 1 mm
    and 0.2 deg), and the board's squares triangulate to 25 mm (median within 0.5 %)."""
    board = Board.parse(BOARD)
    rc = calibrate_rig({"left": _images(data_dir, "left"), "right": _images(data_dir, "right")}, board)
    left, right = rc.rig.cameras
    np.testing.assert_array_equal(left.rvec, 0) and np.testing.assert_array_equal(left.tvec, 0)
    common = sorted(set(rc.cameras[0].detections) & set(rc.cameras[1].detections))
    obj = board.object_points().astype(np.float32)
    dl = [rc.cameras[0].detections[i] for i in common]
    dr = [rc.cameras[1].detections[i] for i in common]
    out = cv2.stereoCalibrate([obj.reshape(-1, 1, 3)] * len(common), [d.pixels.astype(np.float32).reshape(-1, 1, 2) for d in dl],
                              [d.pixels.astype(np.float32).reshape(-1, 1, 2) for d in dr], left.matrix, left.distortion,
                              right.matrix, right.distortion, left.size, flags=cv2.CALIB_FIX_INTRINSIC)
    r_cv, t_cv = out[5], out[6].reshape(3)
    assert np.linalg.norm(right.tvec - t_cv) < 1e-3
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(right.rotation @ r_cv.T)[0]))
    assert angle < 0.2
    assert rc.adjustment is not None and rc.adjustment.after_px <= rc.adjustment.before_px
    spacing = []
    for a, b in zip(dl, dr):
        x = triangulate(rc.rig, np.stack([a.pixels, b.pixels], axis=1)).points.reshape(6, 9, 3)
        spacing += list(np.linalg.norm(np.diff(x, axis=1), axis=2).ravel())
    assert np.median(spacing) == pytest.approx(0.025, rel=5e-3)


def test_a_bad_view_is_rejected_with_its_reason(data_dir):
    board = Board.parse(BOARD)
    images = _images(data_dir, "left")
    dets = [detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), board) for p in images]
    rng = np.random.default_rng(0)
    bad = dets[4]
    dets[4] = Detection(bad.ids, bad.pixels + rng.normal(0.0, 6.0, bad.pixels.shape), bad.size)  # a smeared view
    cal = calibrate_from_detections(dets, board, [p.name for p in images], name="left")
    view = cal.views[4]
    assert view.found and not view.used and "reprojection" in view.reason
    assert sum(v.used for v in cal.views) == 12
    with pytest.raises(CalibrationError, match="found in 2 of"):
        calibrate_from_detections(dets[:2] + [None] * 5, board)


def _render(board: Board, k: np.ndarray, rvec, tvec, size=(960, 720)) -> np.ndarray:
    """An image of a ChArUco board seen by a pinhole camera (K, no distortion) at (rvec, tvec)."""
    ppm = 2000.0  # board image pixels per unit
    cb = board.charuco()
    w, h = int(board.cols * board.square * ppm), int(board.rows * board.square * ppm)
    flat = cb.generateImage((w, h), marginSize=0)
    r = cv2.Rodrigues(np.asarray(rvec, dtype=float))[0]
    # board pixel (u, v) -> board point (u / ppm, v / ppm, 0) (OpenCV's board frame: y down the image)
    s = np.array([[1 / ppm, 0, 0], [0, 1 / ppm, 0], [0, 0, 1]])
    h_mat = k @ np.column_stack([r[:, 0], r[:, 1], np.asarray(tvec, dtype=float)]) @ s
    return cv2.warpPerspective(flat, h_mat, size, borderValue=255)


def test_charuco_intrinsics_from_rendered_views():
    """A ChArUco board rendered by a known camera from 8 poses: its intrinsics come back within
    1 % (focal length) and 2 px (principal point)."""
    board = Board.parse("charuco:7x5:0.04:0.03:DICT_4X4_50")
    k = np.array([[900.0, 0, 470.0], [0, 900.0, 365.0], [0, 0, 1]])
    rng = np.random.default_rng(4)
    centre = np.array([board.cols * board.square / 2, board.rows * board.square / 2, 0])
    dets = []
    for _ in range(8):
        rvec = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        r = cv2.Rodrigues(rvec)[0]
        tvec = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.45, 0.6)]) - r @ centre
        dets.append(detect(_render(board, k, rvec, tvec), board))
    assert sum(d is not None for d in dets) >= 6
    cal = calibrate_from_detections(dets, board, name="charuco")
    assert cal.camera.matrix[0, 0] == pytest.approx(900.0, rel=0.01)
    assert cal.camera.matrix[1, 1] == pytest.approx(900.0, rel=0.01)
    assert abs(cal.camera.matrix[0, 2] - 470.0) < 2.0 and abs(cal.camera.matrix[1, 2] - 365.0) < 2.0


@pytest.mark.parametrize("text", ["chessboard:9x6", "chessboard:9-6:0.02", "charuco:5x7:0.04:0.05:DICT_4X4_50",
                                  "charuco:5x7:0.04:0.03:DICT_NOPE", "circles:4x11:0.02", "chessboard:1x6:0.02"])
def test_bad_board_descriptions(text):
    with pytest.raises(BoardError):
        Board.parse(text)


def _errors(rig, truth):
    return (np.array([np.linalg.norm(a.centre - b.centre) for a, b in zip(rig.cameras, truth.cameras)]),
            np.array([np.degrees(np.linalg.norm(cv2.Rodrigues(a.rotation @ b.rotation.T)[0]))
                      for a, b in zip(rig.cameras, truth.cameras)]))


@pytest.mark.parametrize("noise_px", [0.0, 1.0])
def test_bundle_adjustment_recovers_a_perturbed_rig(noise_px):
    """An 8-camera rig perturbed by 1-3 deg and 2-5 cm per camera is adjusted on the
    correspondences of 400 points (started from their triangulation with the perturbed rig, every
    camera used). Noise-free: the rig comes back exactly (1e-6 m, 1e-6 deg). With 1 px noise: the
    median reprojection error drops from tens of pixels to the noise's, the cameras come 3x or
    more closer to the truth (the rest is what 1 px noise leaves)."""
    rng = np.random.default_rng(5)
    truth = ring_rig(8, rng=rng)
    x = rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (400, 3))
    views = np.stack([c.project(x) for c in truth.cameras], axis=1) + rng.normal(0, noise_px, (400, 8, 2))
    start = perturbed_rig(truth, rng)
    guess = triangulate(start, views, settings=TriangulationSettings(robust="none")).points
    point, camera = np.nonzero(np.ones((400, 8), dtype=bool))
    adj = adjust_points(start, camera, point, views[point, camera], guess)
    moved0, turned0 = _errors(start, truth)
    moved, turned = _errors(adj.rig, truth)
    assert adj.before_px > 5.0
    if noise_px == 0.0:
        assert adj.after_px < 1e-6 and moved.max() < 1e-6 and turned.max() < 1e-6
    else:
        assert adj.after_px < 1.5 * noise_px
        assert moved.max() < moved0.max() / 3 and turned.max() < turned0.max() / 3


def test_calibrate_cameras_command(data_dir, tmp_path, capsys):
    """The stereo images through the command line, the board in millimetres: the calibration is
    written in mm (and reads back in metres), with a report per camera and view; a bad board and
    a camera without images are refused."""
    import json

    from casmocap.cli import main

    folder = data_dir / "opencv-samples-calib"
    out = tmp_path / "stereo.toml"
    assert main(["calibrate-cameras", "--board", "chessboard:9x6:25", "--units", "mm",
                 "--images", f"left={folder}/left*.jpg", "--images", f"right={folder}/right*.jpg",
                 "-o", str(out), "--quiet"]) == 0
    assert 'units = "mm"' in out.read_text()
    rig = read_calibration(out)
    assert rig.names == ("left", "right")
    baseline = np.linalg.norm(rig.cameras[1].centre)
    assert 0.05 < baseline < 0.12  # the sample's stereo head, in metres
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert [len(c["views"]) for c in report["cameras"]] == [13, 13]
    assert report["bundle_adjustment"]["median_px"]["after"] < 0.5
    assert main(["calibrate-cameras", "--board", "chessboard:9x6", "--images", f"left={folder}/left*.jpg",
                 "-o", str(tmp_path / "x.toml"), "--quiet"]) == 2
    assert "board" in capsys.readouterr().err
    assert main(["calibrate-cameras", "--board", "chessboard:9x6:0.025", "--images", f"left={folder}/nothing*.jpg",
                 "-o", str(tmp_path / "x.toml"), "--quiet"]) == 2
    assert "no image matches" in capsys.readouterr().err
    assert main(["calibrate-cameras", "--board", "chessboard:7x4:0.025", "--images", f"left={folder}/left*.jpg",
                 "-o", str(tmp_path / "x.toml"), "--quiet"]) == 2
    assert "found in 0 of 13" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()


def test_refine_command_on_correspondences(tmp_path):
    """--refine on a CSV of correspondences of a perturbed rig: the written calibration's median
    reprojection error on them is the noise's, the report says before and after."""
    import json

    from casmocap.cameras import write_calibration
    from casmocap.cli import main

    rng = np.random.default_rng(8)
    truth = ring_rig(6, rng=rng)
    start = perturbed_rig(truth, rng)
    write_calibration(tmp_path / "start.toml", start)
    x = rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (300, 3))
    views = np.stack([c.project(x) for c in truth.cameras], axis=1) + rng.normal(0, 0.5, (300, 6, 2))
    lines = ["frame,camera,marker,x,y"]
    for k in range(300):
        for c, cam in enumerate(truth.cameras):
            lines.append(f"{k // 10},{cam.name},m{k % 10},{float(views[k, c, 0])!r},{float(views[k, c, 1])!r}")
    (tmp_path / "obs.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "refined.toml"
    assert main(["calibrate-cameras", "--refine", str(tmp_path / "start.toml"), "--points2d", str(tmp_path / "obs.csv"),
                 "-o", str(out), "--quiet"]) == 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["median_px"]["after"] < 1.0 < report["median_px"]["before"]
    refined = read_calibration(out)
    moved, _ = _errors(refined, truth)
    moved0, _ = _errors(start, truth)
    assert moved.max() < moved0.max() / 3


@pytest.mark.parametrize("intrinsics, wand", [(False, False), (True, False), (False, True)])
def test_bundle_adjustment_jacobian_equals_finite_differences(intrinsics, wand):
    """The analytic Jacobian of the point adjustment (OpenCV's projection derivatives, the chain
    rule for the points, the scale rows) against central differences."""
    from casmocap.cameras.bundle import adjust_points

    rng = np.random.default_rng(9)
    rig = ring_rig(4, rng=rng)
    x = rng.uniform([-0.5, 0.5, -0.5], [0.5, 1.5, 0.5], (12, 3))
    point, camera = np.nonzero(np.ones((12, 4), dtype=bool))
    pixels = np.stack([c.project(x) for c in rig.cameras], axis=1)[point, camera] + rng.normal(0, 2.0, (48, 2))
    lengths = (np.array([0, 2]), np.array([1, 3]), np.array([0.3, 0.4])) if wand else None
    fun, jac, x0 = adjust_points(rig, camera, point, pixels, x, intrinsics=intrinsics, lengths=lengths,
                                 _return_problem=True)
    x0 = x0 + rng.normal(0, 1e-3, x0.shape)
    analytic = jac(x0).toarray()
    numeric = np.zeros_like(analytic)
    for k in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[k]))
        e = np.zeros_like(x0)
        e[k] = h
        numeric[:, k] = (fun(x0 + e) - fun(x0 - e)) / (2 * h)
    scale = np.abs(numeric).max(axis=0) + 1e-9
    assert np.max(np.abs(analytic - numeric) / scale) < 1e-4
