"""Rigid-body frames from marker clusters: the three-marker head frame, least-squares poses,
head tracking's calibrated viewpoint."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from casmocap.errors import MarkerError
from casmocap.motion import MarkerTrajectories
from casmocap.rigid import (
    COLLINEAR,
    FEW_MARKERS,
    RigidBody,
    calibrate_point,
    fit_poses,
    three_marker_frame,
    track_point,
)

CAP = np.array([[0.0, 0.12, 0.0], [0.08, 0.10, 0.03], [-0.07, 0.10, 0.05], [0.0, 0.09, -0.08]])  # head cap [m]
EYES = np.array([0.0, 0.0, 0.09])  # the viewpoint in the head's own frame


def _motion(n, rng):
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0))
    trans = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0) + np.array([0.0, 1.6, 0.0])
    return rot, trans


def test_three_marker_frame_is_the_seeds_construction():
    rng = np.random.default_rng(0)
    x0, x1, x2 = rng.normal(size=(3, 50, 3))
    r, o = three_marker_frame(x0, x1, x2)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", r, r), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    v1 = x1 - x0
    np.testing.assert_allclose(r[:, :, 0], v1 / np.linalg.norm(v1, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.einsum("ki,ki->k", r[:, :, 2], x2 - x0), 0.0, atol=1e-12)  # w3 normal to the plane
    np.testing.assert_array_equal(o, x0)
    # moved rigidly, the frame moves with the markers
    q = Rotation.random(random_state=1).as_matrix()
    r2, o2 = three_marker_frame(x0 @ q.T + 1.0, x1 @ q.T + 1.0, x2 @ q.T + 1.0)
    np.testing.assert_allclose(r2, np.einsum("ij,kjl->kil", q, r), atol=1e-12)
    np.testing.assert_allclose(o2, x0 @ q.T + 1.0)
    step = np.array([1.0, 0.0, 0.0])
    bad, _ = three_marker_frame(x0[:1], x0[:1] + step, x0[:1] + 2 * step)  # collinear
    assert np.isnan(bad).all()


def test_least_squares_poses_exact_and_with_missing_markers():
    rng = np.random.default_rng(2)
    rot, trans = _motion(40, rng)
    world = np.einsum("kij,mj->kmi", rot.as_matrix(), CAP) + trans[:, None]
    poses = fit_poses(CAP, world)
    np.testing.assert_allclose(poses.rotations, rot.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(poses.translations, trans, atol=1e-12)
    assert np.max(poses.rms_mm) < 1e-9 and np.all(poses.flags == "")
    world[5, 1] = np.nan  # 3 of 4 seen: still exact
    world[6, :2] = np.nan  # 2 of 4: no pose
    poses = fit_poses(CAP, world)
    np.testing.assert_allclose(poses.rotations[5], rot.as_matrix()[5], atol=1e-12)
    assert poses.flags[6] == FEW_MARKERS and np.isnan(poses.rotations[6]).all() and poses.n_markers[6] == 2
    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    assert fit_poses(line, line[None]).flags[0] == COLLINEAR
    # a planar cluster is never fitted by a reflection
    flat = CAP * [1, 0, 1]
    mirrored = flat * [1, 1, -1]
    assert np.linalg.det(fit_poses(flat, mirrored[None]).rotations[0]) == pytest.approx(1.0)


def test_head_tracking_calibrated_viewpoint():
    """The seed's head tracking: a cap of markers, the viewpoint's place in the head frame from a
    known global viewpoint during 10 calibration frames, then the global viewpoint of every frame
    by composition: exact without noise; with 1 mm marker noise within a few millimetres."""
    rng = np.random.default_rng(3)
    rot, trans = _motion(300, rng)
    world = np.einsum("kij,mj->kmi", rot.as_matrix(), CAP) + trans[:, None]
    eyes = rot.as_matrix() @ EYES + trans
    names = ("H1", "H2", "H3", "H4")
    for noise, tol in ((0.0, 1e-9), (1e-3, 5e-3)):
        pos = world + rng.normal(0, noise, world.shape)
        traj = MarkerTrajectories(names, np.arange(300) / 100.0, pos)
        body = RigidBody.from_trajectories(traj, names)
        poses = body.poses(traj)
        local = calibrate_point(poses.subset(slice(0, 10)), eyes[:10])
        tracked = track_point(poses, local)
        assert np.max(np.linalg.norm(tracked - eyes, axis=1)) < tol
    with pytest.raises(MarkerError, match="at least 3"):
        RigidBody.from_trajectories(traj, names[:2])
