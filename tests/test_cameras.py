"""Cameras: calibration files, projection, triangulation (exact, noisy, with outliers), refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casmocap.cameras import (
    Camera,
    Rig,
    TriangulationSettings,
    read_calibration,
    triangulate,
    write_calibration,
)
from casmocap.cameras.synthetic import look_at, ring_rig
from casmocap.cameras.triangulation import BEHIND, MINORITY, PARALLEL, TOO_FEW
from casmocap.errors import FileFormatError, UnitsError

POSE2SIM_CALIB = ("pose2sim-demo", "S00_Demo_Session", "S00_Calibration", "Calib_qualisys.toml")


def _points(rng, n):
    return rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (n, 3))


def _views(rig, x):
    return np.stack([c.project(x) for c in rig.cameras], axis=1)


# -- calibration files ------------------------------------------------------------------------
def test_pose2sim_calibration_reads_and_round_trips(data_dir, tmp_path):
    rig = read_calibration(data_dir.joinpath(*POSE2SIM_CALIB))
    assert rig.names == ("cam_01", "cam_02", "cam_03", "cam_04")
    assert any("metres" in n for n in rig.notes)  # no units key: said, not silently assumed
    cam = rig.cameras[0]
    assert cam.size == (1088, 1920)
    assert cam.matrix[0, 0] == pytest.approx(1681.244873046875)
    np.testing.assert_allclose(cam.tvec, [0.3211048899999996, 0.9563320600000009, 2.8907130499999996])
    # written in mm, read back: the same rig in metres, and no note (the unit is in the file)
    write_calibration(tmp_path / "c.toml", rig, units="mm")
    assert 'units = "mm"' in (tmp_path / "c.toml").read_text()
    back = read_calibration(tmp_path / "c.toml")
    assert back.notes == ()
    for a, b in zip(rig.cameras, back.cameras):
        assert a.name == b.name and a.size == b.size
        np.testing.assert_allclose(b.tvec, a.tvec, rtol=1e-15, atol=1e-15)
        np.testing.assert_array_equal(b.rvec, a.rvec)
        np.testing.assert_array_equal(b.matrix, a.matrix)
    with pytest.raises(UnitsError, match="declares units"):
        read_calibration(tmp_path / "c.toml", units="m")
    assert read_calibration(data_dir.joinpath(*POSE2SIM_CALIB), units="mm").cameras[0].tvec[2] == pytest.approx(2.89e-3, rel=1e-3)


def _toml(tmp_path, body: str):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    return path


GOOD = """[cam_1]
name = "10"
size = [640, 480]
matrix = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 2.0]
"""


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('translation = [0.0, 0.0, 2.0]\n', ""), "camera '10'.*lacks 'translation'"),
    (lambda s: s.replace("[0.0, 0.0, 2.0]", "[0.0, nan, 2.0]"), "camera '10'.*non-finite"),
    (lambda s: s.replace("rotation = [0.0, 0.0, 0.0]", "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]"), "not a rotation"),
    (lambda s: s.replace("[0, 0, 1]]", "[0, 1, 1]]"), "not an intrinsic matrix"),
    (lambda s: s.replace("distortions = [0.0, 0.0, 0.0, 0.0]", "distortions = [0.0, 0.0, 0.0]"), "3 distortion"),
    (lambda s: "units = \"km\"\n" + s, "units"),
    (lambda s: s.replace("[cam_1]", "[metadata]"), "no camera table"),
    (lambda s: s.replace("[0.0, 0.0, 2.0]", "[0.0, 0.0, 2000.0]"), "unit right"),
])
def test_bad_calibration_files_are_refused_naming_the_camera(tmp_path, edit, message):
    read_calibration(_toml(tmp_path, GOOD))  # the good one reads
    with pytest.raises(FileFormatError, match=message):
        read_calibration(_toml(tmp_path, edit(GOOD)))


def test_camera_names_that_are_numbers_match_by_name_first(tmp_path):
    body = GOOD + GOOD.replace("[cam_1]", "[cam_2]").replace('name = "10"', 'name = "0"')
    rig = read_calibration(_toml(tmp_path, body))
    assert rig.index("10") == 0 and rig.index("0") == 1  # "0" is a name here, not an index
    assert rig.index(1) == 1  # an integer that names no camera is an index
    with pytest.raises(FileFormatError, match="no camera 'cam7'"):
        rig.index("cam7")


def test_opencv_yaml_calibrations(data_dir):
    folder = data_dir / "opencv-samples-calib"
    rig = read_calibration(folder / "left_intrinsics.yml")
    cam = rig.cameras[0]
    assert cam.size == (640, 480)
    assert cam.matrix[0, 0] == pytest.approx(535.91573396163199)
    assert cam.distortion.size == 5
    stereo = read_calibration(folder / "intrinsics.yml")
    assert stereo.names == ("1", "2") and any("origin" in n for n in stereo.notes)


# -- projection and undistortion --------------------------------------------------------------
@pytest.mark.parametrize("fisheye", [False, True])
def test_undistortion_inverts_projection(fisheye):
    rvec, tvec = look_at(np.array([3.0, 1.5, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    dist = [-0.25, 0.08, 1e-3, -5e-4] if fisheye else [-0.25, 0.08, 1e-3, -5e-4, -0.02]
    cam = Camera("c", (1920, 1080), [[1400, 0, 960], [0, 1400, 540], [0, 0, 1]], dist, rvec, tvec, fisheye)
    x = _points(np.random.default_rng(0), 500)
    xc = cam.to_camera(x)
    np.testing.assert_allclose(cam.undistort(cam.project(x)), xc[:, :2] / xc[:, 2:], atol=1e-12)


def test_row_reductions_equal_numpys():
    """The row counts and tests the triangulation uses instead of NumPy's short-axis reductions."""
    from casmocap.cameras.triangulation import _all, _any, _count, _finite

    rng = np.random.default_rng(5)
    for n, k in ((0, 4), (1, 2), (300, 8), (2000, 13)):
        b = rng.random((n, k)) < rng.uniform(0.0, 1.0)
        b[: n // 10] = True
        np.testing.assert_array_equal(_count(b), b.sum(axis=1))
        np.testing.assert_array_equal(_all(b), b.all(axis=1))
        np.testing.assert_array_equal(_any(b), b.any(axis=1))
        x = rng.normal(0.0, 2.0, (n, 3))
        x[rng.random((n, 3)) < 0.05] = np.nan
        x[rng.random((n, 3)) < 0.02] = np.inf
        x[rng.random((n, 3)) < 0.02] = -np.inf
        np.testing.assert_array_equal(_finite(x), np.isfinite(x).all(axis=1))
        np.testing.assert_array_equal(_finite(x[:, :2]), np.isfinite(x[:, :2]).all(axis=1))


@pytest.mark.parametrize("dist", [
    [-0.25, 0.08, 1e-3, -5e-4],
    [-0.25, 0.08, 1e-3, -5e-4, -0.02],
    [-0.25, 0.08, 1e-3, -5e-4, -0.02, 0.01, -0.004, 0.002],  # rational
    [-0.25, 0.08, 1e-3, -5e-4, -0.02, 0.01, -0.004, 0.002, 1e-3, -2e-4, 5e-4, 1e-4],  # thin prism
    [-0.25, 0.08, 1e-3, -5e-4, -0.02, 0.01, -0.004, 0.002, 1e-3, -2e-4, 5e-4, 1e-4, 0.0, 0.0],
    [-0.25, 0.08, 1e-3, -5e-4, -0.02, 0.01, -0.004, 0.002, 1e-3, -2e-4, 5e-4, 1e-4, 0.01, -0.02],  # tilted
])
def test_projection_equals_opencvs(dist):
    """The projection evaluated in NumPy is OpenCV's model: cv2.projectPoints to round-off, with
    every set of distortion coefficients OpenCV takes (the tilted sensor goes to OpenCV itself)."""
    import cv2

    rvec, tvec = look_at(np.array([3.0, 1.5, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    cam = Camera("c", (1920, 1080), [[1400, 0.5, 960], [0, 1380, 540], [0, 0, 1]], dist, rvec, tvec)
    x = _points(np.random.default_rng(1), 2000)
    x[7] = np.nan
    reference = cv2.projectPoints(np.nan_to_num(x).reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.distortion)[0]
    got = cam.project(x)
    assert np.isnan(got[7]).all()
    ok = np.isfinite(x).all(axis=1)
    np.testing.assert_allclose(got[ok], reference.reshape(-1, 2)[ok], rtol=0, atol=1e-9)


# -- triangulation ----------------------------------------------------------------------------
@settings(max_examples=15, deadline=None)
@given(n_cameras=st.integers(2, 10), seed=st.integers(0, 10_000))
def test_projection_then_triangulation_round_trips(n_cameras, seed):
    """Noise-free projections triangulate back to their points to 1e-9 m, whatever the rig."""
    rng = np.random.default_rng(seed)
    rig = ring_rig(n_cameras, rng=rng)
    x = _points(rng, 200)
    res = triangulate(rig, _views(rig, x))
    ok = res.reason == ""
    # two cameras facing each other see some points along nearly one line: those are refused
    assert set(res.reason[~ok]) <= {PARALLEL} and (n_cameras == 2 or ok.all())
    assert np.max(np.linalg.norm(res.points[ok] - x[ok], axis=1)) < 1e-9
    assert np.max(res.error_px[ok]) < 1e-6
    assert np.all(res.n_cameras[ok] == n_cameras)


def test_outliers_are_rejected_and_inliers_refined():
    """8 cameras, 1 px noise, 20 % of the detections replaced by gross outliers (up to 200 px):
    at least 95 % of the points are reconstructed, none grossly wrong, with a median error no
    worse than a DLT told which detections are inliers."""
    rng = np.random.default_rng(7)
    rig = ring_rig(8, rng=rng)
    x = _points(rng, 3000)
    px = _views(rig, x) + rng.normal(0.0, 1.0, (3000, 8, 2))
    outlier = rng.random((3000, 8)) < 0.2
    px[outlier] += rng.uniform(-200, 200, (int(outlier.sum()), 2))
    res = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=6.0))
    err = np.linalg.norm(res.points - x, axis=1)
    assert np.isfinite(err).mean() >= 0.95
    assert np.nanmax(err) < 0.03  # no gross error accepted
    oracle = triangulate(rig, px, (~outlier).astype(float),
                         TriangulationSettings(robust="none", refine=False, min_confidence=0.5))
    assert np.nanmedian(err) <= np.nanmedian(np.linalg.norm(oracle.points - x, axis=1))
    # the inlier sets found are the true ones on almost every point
    done = np.isfinite(err)
    assert np.mean(np.all(res.used[done] == ~outlier[done], axis=1)) > 0.9
    # without robustness the outliers spoil the points
    plain = triangulate(rig, px, settings=TriangulationSettings(robust="none"))
    assert np.nanmedian(np.linalg.norm(plain.points - x, axis=1)) > 10 * np.nanmedian(err)


def test_points_that_cannot_be_trusted_are_nan_with_a_reason():
    rng = np.random.default_rng(1)
    rig = ring_rig(4, rng=rng)
    x = _points(rng, 4)
    px = _views(rig, x)
    px[0, 1:] = np.nan  # one camera only
    px[1, 2:] = np.nan  # two cameras, one of them 80 px off: they do not agree
    px[1, 1] += 80.0
    res = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=3.0))
    assert np.isnan(res.points[0]).all() and res.reason[0] == TOO_FEW
    assert np.isnan(res.points[1]).all() and res.reason[1] != ""
    assert res.reason[2] == "" and res.reason[3] == ""
    # a majority of the cameras contradicting the agreeing two: not trusted
    px2 = _views(rig, x[2:3]).copy()
    px2[0, 2:] += np.array([[150.0, -90.0], [-120.0, 60.0]])
    res2 = triangulate(rig, px2, settings=TriangulationSettings(max_reprojection_px=3.0, min_agreement=0.75))
    assert res2.reason[0] == MINORITY


def test_behind_camera_and_parallel_rays_are_refused():
    k = [[800, 0, 320], [0, 800, 240], [0, 0, 1]]
    # two cameras 1 mm apart looking the same way: rays to a point 3 m away meet at ~0.02 deg
    near = Rig((Camera("a", (640, 480), k, [], [0, 0, 0], [0, 0, 0]), Camera("b", (640, 480), k, [], [0, 0, 0], [-1e-3, 0, 0])))
    x = np.array([[0.1, 0.05, 3.0]])
    res = triangulate(near, _views(near, x))
    assert res.reason[0] == PARALLEL and np.isnan(res.points[0]).all()
    # a point behind both cameras projects too (the pinhole flips it): refused
    facing = Rig((Camera("a", (640, 480), k, [], [0, 0, 0], [0, 0, 0]), Camera("b", (640, 480), k, [], [0, 0, 0], [-0.5, 0, 0])))
    behind = np.array([[0.1, 0.05, -3.0]])
    xc = np.stack([c.to_camera(behind)[0] for c in facing.cameras])
    px = np.array([[k[0][0] * xc[i, 0] / xc[i, 2] + 320, k[1][1] * xc[i, 1] / xc[i, 2] + 240] for i in range(2)])[None]
    res = triangulate(facing, px)
    assert res.reason[0] == BEHIND


def test_confidence_weights_and_threshold():
    rng = np.random.default_rng(3)
    rig = ring_rig(6, rng=rng)
    x = _points(rng, 100)
    px = _views(rig, x) + rng.normal(0, 0.5, (100, 6, 2))
    conf = np.full((100, 6), 0.9)
    conf[:, 0] = 0.1  # below the threshold: camera 1 is ignored
    res = triangulate(rig, px, conf, TriangulationSettings(min_confidence=0.3))
    assert not res.used[:, 0].any() and res.seen[:, 1:].all()
    with pytest.raises(FileFormatError, match="expected"):
        triangulate(rig, px[:, :5])


# -- files and the command line ---------------------------------------------------------------
def _write_csv(path, rig, x, names, frames, drop=None):
    px = _views(rig, x.reshape(-1, 3)).reshape(len(frames), len(names), len(rig), 2)
    lines = ["frame,camera,marker,x,y,confidence"]
    for i, f in enumerate(frames):
        for j, m in enumerate(names):
            for c, cam in enumerate(rig.cameras):
                if drop is not None and drop[i, j, c]:
                    continue
                lines.append(f"{f},{cam.name},{m},{float(px[i, j, c, 0])!r},{float(px[i, j, c, 1])!r},0.9")
    path.write_text("\n".join(lines) + "\n")


def test_triangulate_command_from_a_csv(tmp_path):
    """Cameras named by numbers, frames from 5, one marker hidden from all but one camera on
    one frame: the TRC has the points (1e-9 m), NaN there, and the record says why."""
    from casmocap.cli import main
    from casmocap.io import read_markers
    from casmocap.io.records import read_rows_csv

    rng = np.random.default_rng(2)
    rig = ring_rig(5, rng=rng)
    rig = Rig(tuple(Camera(str(10 + i), c.size, c.matrix, c.distortion, c.rvec, c.tvec) for i, c in enumerate(rig.cameras)))
    write_calibration(tmp_path / "calib.toml", rig)
    frames = np.arange(5, 25)
    names = ["A", "B", "C"]
    x = _points(rng, len(frames) * 3).reshape(len(frames), 3, 3)
    drop = np.zeros((len(frames), 3, 5), dtype=bool)
    drop[4, 1, 1:] = True
    _write_csv(tmp_path / "obs.csv", rig, x, names, frames, drop)
    out = tmp_path / "m.trc"
    assert main(["triangulate", "--calibration", str(tmp_path / "calib.toml"), "--points2d", str(tmp_path / "obs.csv"),
                 "--rate", "50", "-o", str(out), "--quiet"]) == 0
    markers = read_markers(out)
    assert markers.names == tuple(names)
    np.testing.assert_allclose(markers.times, frames / 50.0)
    got = markers.positions.copy()
    assert np.isnan(got[4, 1]).all()
    got[4, 1] = x[4, 1]
    assert np.max(np.abs(got - x)) < 1e-9
    rows = read_rows_csv(str(out) + ".points.csv")
    hidden = next(r for r in rows if r["frame"] == "9" and r["marker"] == "B")
    assert hidden["reason"] == TOO_FEW and hidden["seen_by"] == "10"
    assert next(r for r in rows if r["frame"] == "9" and r["marker"] == "A")["cameras"] == "10+11+12+13+14"
    # with an axes change the TRC and the records are in the new axes
    assert main(["triangulate", "--calibration", str(tmp_path / "calib.toml"), "--points2d", str(tmp_path / "obs.csv"),
                 "--axes", "ZXY", "-o", str(tmp_path / "y.trc"), "--quiet"]) == 0
    np.testing.assert_allclose(read_markers(tmp_path / "y.trc", axes="ZXY").positions, markers.positions, atol=1e-12)


def test_triangulate_command_refuses_bad_input(tmp_path, capsys):
    from casmocap.cli import main

    rig = ring_rig(3)
    write_calibration(tmp_path / "calib.toml", rig)
    base = ["triangulate", "--calibration", str(tmp_path / "calib.toml"), "--quiet"]
    (tmp_path / "obs.csv").write_text("frame,camera,marker,x,y\n0,1,A,10,10\n0,7,A,10,10\n")
    assert main([*base, "--points2d", str(tmp_path / "obs.csv"), "-o", str(tmp_path / "m.trc")]) == 2
    err = capsys.readouterr().err
    assert "camera '7'" in err and ":3" in err
    (tmp_path / "obs.csv").write_text("frame,camera,marker,x,y\n0,1,A,10,10\n0,1,A,11,10\n")
    assert main([*base, "--points2d", str(tmp_path / "obs.csv"), "-o", str(tmp_path / "m.trc")]) == 2
    assert "given twice" in capsys.readouterr().err
    (tmp_path / "obs.csv").write_text("frame,camera,x,y\n0,1,10,10\n")
    assert main([*base, "--points2d", str(tmp_path / "obs.csv"), "-o", str(tmp_path / "m.trc")]) == 2
    assert "marker" in capsys.readouterr().err
    assert main([*base, "--points2d", str(tmp_path / "obs.csv"), "--trajectory-gate", "-5", "-o", str(tmp_path / "m.trc")]) == 2
    assert "--trajectory-gate must be >= 0" in capsys.readouterr().err
    (tmp_path / "j").mkdir()
    assert main([*base, "--points2d", str(tmp_path / "j"), "-o", str(tmp_path / "m.trc")]) == 2
    assert "--keypoints" in capsys.readouterr().err
    assert main([*base, "--points2d", str(tmp_path / "obs.csv"), "-o", str(tmp_path / "missing" / "m.trc")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "m.trc").exists()


def test_pose2sim_balancing_trial_beside_pose2sim(data_dir, tmp_path):
    """The Pose2Sim demo's balancing trial (4 cameras, OpenPose BODY_25B after person
    association) with Pose2Sim's rule (likelihood >= 0.3, a point's RMS error within 15 px):
    within 5 mm (median) of Pose2Sim's own triangulation, and with a lower reprojection error
    than Pose2Sim's points have on the same cameras."""
    from casmocap.cameras.pipeline import triangulate_trial
    from casmocap.io import read_markers

    base = data_dir / "pose2sim-demo" / "S00_Demo_Session"
    trial = base / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
    folders = sorted((trial / "pose-associated").glob("cam*_json"))
    result = triangulate_trial(base / "S00_Calibration" / "Calib_qualisys.toml", folders, keypoints="body_25b", rate=60,
                               settings=TriangulationSettings(min_confidence=0.3, criterion="rms"))
    ref = read_markers(trial / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc", axes="ZXY")  # its Y-up reordering
    cols = [result.markers.names.index(n) for n in ref.names]
    mine = result.markers.positions[:, cols]
    dist = np.linalg.norm(mine - ref.positions, axis=2)
    assert np.nanmedian(dist) < 5e-3
    # the points refused for lying off their keypoint's trajectory (two cameras agree on them, at
    # 60 Hz) are the ones far from Pose2Sim's points: without that check, 99 % are reconstructed
    from casmocap.cameras.triangulation import OFF_TRAJECTORY

    unchecked = triangulate_trial(base / "S00_Calibration" / "Calib_qualisys.toml", folders, keypoints="body_25b", rate=60,
                                  settings=TriangulationSettings(min_confidence=0.3, criterion="rms", trajectory_gate_m=None))
    before = np.linalg.norm(unchecked.markers.positions[:, cols] - ref.positions, axis=2)
    assert np.isfinite(before).mean() > 0.99
    refused = np.isfinite(before) & ~np.isfinite(dist)
    assert set(result.result.reason[:, cols][refused]) == {OFF_TRAJECTORY}
    assert np.isfinite(dist).mean() > 0.95
    assert np.median(before[refused]) > 10 * np.nanmedian(dist)
    # reprojection on the cameras each point was solved from: ours (refined) below Pose2Sim's
    used = result.result.used[:, cols]
    pix = result.observations.pixels[:, cols]
    theirs = np.stack([np.linalg.norm(c.project(ref.positions.reshape(-1, 3)).reshape((*pix.shape[:2], 2)) - pix[:, :, i],
                                      axis=2) for i, c in enumerate(result.rig.cameras)], axis=2)
    theirs_rms = np.sqrt(np.sum(np.where(used, theirs**2, 0.0), axis=2) / np.maximum(used.sum(axis=2), 1))
    theirs_rms[used.sum(axis=2) == 0] = np.nan
    ok = np.isfinite(result.result.error_px[:, cols]) & np.isfinite(theirs_rms)
    assert np.median(result.result.error_px[:, cols][ok]) < np.median(theirs_rms[ok])


def test_camera_leverages_equal_the_hat_matrix_of_the_reprojection():
    """Per point, the largest camera leverage equals the largest eigenvalue of that camera's 2x2
    block of the hat matrix W J (J' W^2 J)^-1 J' W, J by central differences of the projection
    (distortion off: the undistorted rays), weights per detection; 1 on two-camera points."""
    from casmocap.cameras.triangulation import _max_leverage

    rng = np.random.default_rng(5)
    rig = ring_rig(5, distortion=(0.0, 0.0, 0.0, 0.0), rng=rng)
    x = _points(rng, 40)
    used = rng.random((40, 5)) < 0.7
    used[:10] = False
    used[:10, :2] = True  # two cameras
    used[used.sum(axis=1) < 2, :3] = True
    w = rng.uniform(0.5, 2.0, (40, 5)) * 1400.0
    poses = np.array([c.pose for c in rig.cameras])
    got = _max_leverage(poses, w, x, used)
    h = 1e-6
    for i in range(40):
        rows = []
        for c in np.flatnonzero(used[i]):
            def proj(p, c=c):
                q = poses[c, :, :3] @ p + poses[c, :, 3]
                return q[:2] / q[2]
            jac = np.stack([(proj(x[i] + h * e) - proj(x[i] - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
            rows.append(w[i, c] * jac)
        j = np.vstack(rows)
        hat = j @ np.linalg.solve(j.T @ j, j.T)
        blocks = [np.linalg.eigvalsh(hat[2 * k: 2 * k + 2, 2 * k: 2 * k + 2]).max() for k in range(len(rows))]
        assert got[i] == pytest.approx(max(blocks), abs=1e-6)
        assert np.trace(hat) == pytest.approx(3.0, abs=1e-6)
    assert got[:10] == pytest.approx(1.0, abs=1e-9)
    assert (got[10:] < 1.0 + 1e-9).all()


def test_a_point_whose_third_camera_alone_places_it_is_checked_by_its_trajectory():
    """Two cameras facing each other and a third: along the axis of the two, only the third
    places the point (its leverage is near 1), so an outlier of the third along that axis passes
    every reprojection test. Such points are checked against their marker's trajectory as
    two-camera points are (refused off it, with the reason; the true points all kept); with
    ``max_leverage=1`` (two-camera points only) the wrong points are accepted 15 cm off."""
    from casmocap.cameras.model import Camera, Rig
    from casmocap.cameras.synthetic import look_at
    from casmocap.cameras.triangulation import OFF_TRAJECTORY

    rng = np.random.default_rng(3)
    k = np.array([[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]])
    centres = [(-4.0, 1.2, 0.0), (0.0, 1.5, 4.0), (4.0, 0.8, 0.3), (0.0, 1.0, -4.0)]
    up = np.array([0.0, 1.0, 0.0])
    rig = Rig(tuple(Camera(str(i + 1), (1920, 1080), k, np.zeros(4), *look_at(np.array(c), np.array([0.0, 1.0, 0.0]), up))
                    for i, c in enumerate(centres)))
    n_f, n_m = 100, 12
    t = np.arange(n_f)[:, None, None] / 100.0
    start = np.column_stack([rng.uniform(-0.4, 0.4, n_m), rng.uniform(0.9, 1.1, n_m), rng.uniform(-0.05, 0.05, n_m)])
    x = start[None] + 0.1 * np.sin(2 * np.pi * rng.uniform(0.5, 1.5, (1, n_m, 1)) * t + rng.uniform(0, 6, (1, n_m, 3)))
    px = np.stack([c.project(x.reshape(-1, 3)) for c in rig.cameras], axis=1).reshape(n_f, n_m, 4, 2)
    px += rng.normal(0, 0.5, px.shape)
    px[..., 3, :] = np.nan  # seen by cameras 1-3: 1 and 3 face each other
    bad = np.zeros((n_f, n_m), dtype=bool)
    bad[rng.choice(n_f, 20, replace=False), rng.choice(n_m, 20)] = True
    px[bad, 1] = rig.cameras[1].project(x[bad] + np.array([0.15, 0.0, 0.0]))  # along the axis of 1 and 3
    old = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=4.0, max_leverage=1.0))
    err_old = np.linalg.norm(old.points - x, axis=-1)
    assert np.sum(err_old[bad] > 0.1) >= 10 and (old.used[bad][err_old[bad] > 0.1].sum(axis=-1) == 3).all()
    new = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=4.0))
    err = np.linalg.norm(new.points - x, axis=-1)
    assert np.nanmax(err) < 0.02
    wrong = bad & (err_old > 0.1)
    assert not np.isfinite(new.points[wrong]).any() and set(new.reason[wrong]) == {OFF_TRAJECTORY}
    assert np.isfinite(new.points[~bad]).all()
    with pytest.raises(ValueError, match="max_leverage"):
        TriangulationSettings(max_leverage=0.0)


def test_two_cameras_contested_by_the_others_can_be_refused():
    """8 cameras, 20 % gross outliers, 1 px noise: with max_pair_dissent=0 no point rests on two
    outliers that happen to agree (no gross error), at most a few percent more are refused, and a
    refused point says why; the default keeps them (and so some gross errors)."""
    from casmocap.cameras.triangulation import CONTESTED

    rng = np.random.default_rng(5)
    rig = ring_rig(8, rng=rng)
    x = _points(rng, 4000)
    px = _views(rig, x) + rng.normal(0, 1.0, (len(x), 8, 2))
    missing = rng.random((len(x), 8)) < 0.2
    outlier = (rng.random((len(x), 8)) < 0.2) & ~missing
    px[outlier] += rng.uniform(-200, 200, (int(outlier.sum()), 2))
    px[missing] = np.nan
    default = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=6.0))
    strict = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=6.0, max_pair_dissent=0))
    gross = {k: int(np.sum(np.linalg.norm(r.points - x, axis=1) > 0.05)) for k, r in (("default", default), ("strict", strict))}
    assert gross["strict"] == 0 < gross["default"]
    kept = np.isfinite(strict.points).all(axis=1).mean()
    assert kept >= 0.95 and kept >= np.isfinite(default.points).all(axis=1).mean() - 0.03
    refused = np.isfinite(default.points).all(axis=1) & ~np.isfinite(strict.points).all(axis=1)
    assert refused.any() and set(strict.reason[refused]) == {CONTESTED}
    with pytest.raises(ValueError, match="max_pair_dissent"):
        TriangulationSettings(max_pair_dissent=-1)


def _walking_trial(rng, n_frames=120, n_markers=30):
    """Markers on smooth paths through the volume at 100 Hz (up to about 3 m/s)."""
    t = np.arange(n_frames)[:, None] / 100.0
    start = _points(rng, n_markers)
    amp, freq, phase = rng.uniform(0.05, 0.25, (n_markers, 3)), rng.uniform(0.5, 2.0, n_markers), rng.uniform(0, 6, n_markers)
    return start[None] + amp[None] * np.sin(2 * np.pi * freq[None, :, None] * t[:, :, None] + phase[None, :, None])


def test_two_camera_points_off_their_trajectory_are_refused():
    """A trial on 4 cameras: points that rest on two cameras whose detections agree by chance
    (placed on the epipolar geometry of a point 30 cm off the marker) are refused with the reason,
    where the check is on (the default) and the detections have a frame axis; true two-camera
    points on fast smooth paths are kept; off, or on flat detections, the wrong points stay."""
    from casmocap.cameras.triangulation import OFF_TRAJECTORY

    rng = np.random.default_rng(7)
    rig = ring_rig(4, rng=rng)
    x = _walking_trial(rng)
    n_f, n_m = x.shape[:2]
    px = _views(rig, x.reshape(-1, 3)).reshape(n_f, n_m, 4, 2) + rng.normal(0, 0.5, (n_f, n_m, 4, 2))
    # a third of the points seen by two cameras only
    two = rng.random((n_f, n_m)) < 0.3
    pair = np.array([rng.choice(4, 2, replace=False) for _ in range(n_f * n_m)]).reshape(n_f, n_m, 2)
    hidden = np.ones((n_f, n_m, 4), dtype=bool)
    np.put_along_axis(hidden, pair, False, axis=2)
    px[two[..., None] & hidden] = np.nan
    # 20 of the two-camera points: both detections of a point 30 cm away (two outliers that agree)
    fi, mi = np.nonzero(two)
    pick = rng.choice(fi.size, 20, replace=False)
    wrong = x.copy()
    for k in pick:
        f, m = fi[k], mi[k]
        d = rng.normal(size=3)
        wrong[f, m] = x[f, m] + 0.3 * d / np.linalg.norm(d)
        for c in pair[f, m]:
            px[f, m, c] = rig.cameras[c].project(wrong[f, m][None])[0]
    bad = np.zeros((n_f, n_m), dtype=bool)
    bad[fi[pick], mi[pick]] = True
    st = TriangulationSettings(max_reprojection_px=4.0)
    on = triangulate(rig, px, settings=st)
    off = triangulate(rig, px, settings=TriangulationSettings(max_reprojection_px=4.0, trajectory_gate_m=None))
    flat = triangulate(rig, px.reshape(-1, 4, 2), settings=st)
    err_on = np.linalg.norm(on.points - x, axis=-1)
    err_off = np.linalg.norm(off.points - x, axis=-1)
    kept_off = np.isfinite(off.points[bad]).all(axis=-1)
    assert kept_off.sum() >= 15 and (err_off[bad][kept_off] > 0.25).all()
    assert np.isfinite(flat.points.reshape(n_f, n_m, 3)[bad]).all(axis=-1).sum() >= 15
    assert not np.isfinite(on.points[bad]).any() and set(on.reason[bad]) == {OFF_TRAJECTORY}
    assert np.nanmax(err_on) < 0.05  # no gross error left (two-camera points at narrow angles: a few cm)
    # the true two-camera points kept but for a few beside a wrong one
    good_two = two & ~bad
    assert np.isfinite(on.points[good_two]).all(axis=-1).mean() >= 0.98
    assert np.isfinite(on.points[~two]).all()
    with pytest.raises(ValueError, match="trajectory_gate_m"):
        TriangulationSettings(trajectory_gate_m=0.0)
    with pytest.raises(ValueError, match="trajectory_window"):
        TriangulationSettings(trajectory_window=0)
