"""Unlabelled detections: epipolar correspondences and triangulation, on a simulated rig."""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.cameras.matching import match_frame, read_unlabelled_csv
from casmocap.cameras.synthetic import ring_rig
from casmocap.model.human import human
from casmocap.synthetic import markers_from_motion, walking


def _frames(rng, n_frames=5):
    model = human()
    traj = markers_from_motion(model, walking(model, n_frames, 100.0, 1.3, rng))
    x = traj.positions
    return x - np.array([x[..., 0].mean(), 0.0, x[..., 2].mean()])


def _shuffled_views(rig, x, rng, noise=0.3, drop=0.1, ghosts=0):
    views = []
    for cam in rig.cameras:
        p = cam.project(x) + rng.normal(0, noise, (len(x), 2))
        keep = rng.random(len(x)) >= drop
        p = p[keep]
        if ghosts:
            p = np.vstack([p, rng.uniform([0, 0], cam.size, (ghosts, 2))])
        views.append(p[rng.permutation(len(p))])
    return views


def test_unlabelled_markers_are_matched_and_triangulated():
    """The built-in human's 47 markers, unlabelled and shuffled in 8 views (0.3 px noise, 10 % of
    detections missing, 5 ghost detections per view): every point found is within 3 mm of a true
    marker, no marker is found twice, and 90 % or more of the markers are found."""
    rng = np.random.default_rng(0)
    rig = ring_rig(8, rng=rng)
    for x in _frames(rng):
        got = match_frame(rig, _shuffled_views(rig, x, rng, ghosts=5))
        d = np.linalg.norm(got.points[:, None, :] - x[None], axis=2)  # (found, true)
        nearest = d.argmin(axis=1)
        assert np.all(d.min(axis=1) < 3e-3)
        assert len(set(nearest)) == len(nearest)
        assert len(got.points) >= 0.9 * len(x)
        assert np.all((got.detections >= 0).sum(axis=1) >= 3)


def test_reading_unlabelled_detections(tmp_path):
    rig = ring_rig(3)
    (tmp_path / "d.csv").write_text("frame,camera,x,y\n0,1,10,20\n0,1,30,40\n0,3,5,5\n2,2,1,1\n")
    frames, dets = read_unlabelled_csv(tmp_path / "d.csv", rig)
    assert list(frames) == [0, 2]
    assert dets[0][0].shape == (2, 2) and dets[0][1].shape == (0, 2) and dets[0][2].shape == (1, 2)
    (tmp_path / "d.csv").write_text("frame,camera,x,y\n0,9,10,20\n")
    with pytest.raises(Exception, match="camera '9'"):
        read_unlabelled_csv(tmp_path / "d.csv", rig)
    with pytest.raises(ValueError, match="detection arrays"):
        match_frame(rig, dets[0][:2])


def test_unlabelled_command(tmp_path):
    from casmocap.cameras import write_calibration
    from casmocap.cli import main
    from casmocap.io.records import read_rows_csv

    rng = np.random.default_rng(1)
    rig = ring_rig(6, rng=rng)
    write_calibration(tmp_path / "rig.toml", rig)
    x = _frames(rng, 2)
    lines = ["frame,camera,x,y"]
    for f, xf in enumerate(x):
        for cam, view in zip(rig.cameras, _shuffled_views(rig, xf, rng)):
            lines += [f"{f},{cam.name},{float(u)!r},{float(v)!r}" for u, v in view]
    (tmp_path / "d.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "points.csv"
    assert main(["triangulate", "--unlabelled", "--calibration", str(tmp_path / "rig.toml"), "--points2d",
                 str(tmp_path / "d.csv"), "--max-reprojection", "3", "-o", str(out), "--quiet"]) == 0
    rows = read_rows_csv(out)
    for f in (0, 1):
        pts = np.array([[float(r[k]) for k in "xyz"] for r in rows if r["frame"] == str(f)])
        assert len(pts) >= 0.9 * x.shape[1]
        assert np.all(np.linalg.norm(pts[:, None] - x[f][None], axis=2).min(axis=1) < 3e-3)
    assert main(["triangulate", "--unlabelled", "--calibration", str(tmp_path / "rig.toml"), "--points2d",
                 str(tmp_path / "d.csv"), "-o", str(tmp_path / "p.trc"), "--quiet"]) == 2
