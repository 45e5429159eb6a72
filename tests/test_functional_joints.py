"""Functional joint centres and axes (SCoRE, sphere fit, SARA) on known joints."""

from __future__ import annotations

import numpy as np
import pytest
from _models import leg_model

from casmocap.calibration.functional import (
    FunctionalJointError,
    functional_axis,
    functional_centre,
    segment_poses,
)
from casmocap.errors import MarkerError
from casmocap.kinematics import Kinematics
from casmocap.motion import Motion
from casmocap.synthetic import add_noise, markers_from_motion

PELVIS = ["RASI", "LASI", "SACR"]
THIGH = ["THI1", "THI2", "KNE"]
SHANK = ["TIB1", "TIB2", "ANK"]


def _motion(model, hip=(0.6, 0.35, 0.3), knee=0.8, n=240, pelvis_turn=0.3):
    """The hip through a star arc (flexion, adduction, rotation at different rates), the knee
    flexing, the pelvis itself turning and walking (both segments move in the lab)."""
    q = np.tile(model.default_q(), (n, 1))
    i = model.q_names.index
    ph = np.linspace(0, 6 * np.pi, n)
    q[:, i("hip_flex")] = 0.3 + hip[0] * np.sin(ph)
    q[:, i("hip_add")] = -0.15 + hip[1] * np.sin(0.7 * ph + 1.0)
    q[:, i("hip_rot")] = hip[2] * np.sin(1.3 * ph)
    q[:, i("knee_angle")] = -0.9 - knee * np.sin(0.5 * ph)
    q[:, i("ry")] = pelvis_turn * np.sin(0.2 * ph)
    q[:, i("tx")] = np.linspace(0.0, 1.0, n)
    q[:, i("ty")] = 0.9
    return Motion(model.q_names, np.arange(n) / 100.0, q)


def _joint_centres(model, motion):
    """Lab positions of the hip centre and the knee's axis (point, direction) from the model."""
    kin = Kinematics(model)
    hips, knees, axes = [], [], []
    for q in motion.values:
        poses = kin.body_poses(q)
        pelvis, thigh = poses["pelvis"], poses["thigh"]
        hip_frame = next(j for j in model.joints if j.name == "hip").frame_in_parent
        knee_frame = next(j for j in model.joints if j.name == "knee").frame_in_parent
        hips.append(pelvis.rotation @ hip_frame.translation + pelvis.translation)
        knees.append(thigh.rotation @ knee_frame.translation + thigh.translation)
        axes.append(thigh.rotation @ knee_frame.rotation @ np.array([0.0, 0.0, 1.0]))
    return np.array(hips), np.array(knees), np.array(axes)


@pytest.mark.parametrize("method", ["score", "sphere"])
def test_hip_centre_recovered_from_exact_markers(method):
    model = leg_model()
    motion = _motion(model)
    traj = markers_from_motion(model, motion)
    hips, _, _ = _joint_centres(model, motion)
    centre = functional_centre(traj, PELVIS, THIGH, method=method, joint="hip")
    assert centre.frames == motion.n_frames
    assert np.max(np.linalg.norm(centre.lab - hips, axis=1)) < 1e-9
    assert centre.rms_mm < 1e-6
    # the same point in both clusters' frames
    p = segment_poses(traj, PELVIS)
    c = segment_poses(traj, THIGH)
    assert np.max(np.linalg.norm(p.to_world(centre.in_parent) - c.to_world(centre.in_child), axis=1)) < 1e-9


@pytest.mark.parametrize("method", ["score", "sphere"])
def test_hip_centre_with_noise_is_within_a_few_millimetres(method):
    model = leg_model()
    motion = _motion(model)
    rng = np.random.default_rng(3)
    traj, _ = add_noise(markers_from_motion(model, motion), 1e-3, rng)  # 1 mm per coordinate
    hips, _, _ = _joint_centres(model, motion)
    centre = functional_centre(traj, PELVIS, THIGH, method=method, joint="hip")
    err = np.linalg.norm(centre.lab - hips, axis=1)
    # a 1 mm noise on three-marker clusters 20-40 cm from the centre: a few millimetres
    assert np.mean(err) < 5e-3
    assert 0.3 < centre.rms_mm < 5.0  # the noise shows in the residual


def test_knee_axis_recovered():
    model = leg_model()
    motion = _motion(model)
    traj = markers_from_motion(model, motion)
    _, knees, axes = _joint_centres(model, motion)
    ax = functional_axis(traj, THIGH, SHANK, joint="knee")
    cos = np.abs(np.sum(ax.lab_direction * axes, axis=1))
    assert np.min(cos) > 1 - 1e-12
    d = knees - ax.lab_point
    off_axis = d - np.sum(d * ax.lab_direction, axis=1)[:, None] * ax.lab_direction
    assert np.max(np.linalg.norm(off_axis, axis=1)) < 1e-9
    assert abs(np.linalg.norm(ax.direction_parent) - 1) < 1e-12


def test_rotation_about_one_axis_leaves_the_centre_undetermined():
    model = leg_model()
    motion = _motion(model, hip=(0.6, 0.0, 0.0), pelvis_turn=0.0)
    traj = markers_from_motion(model, motion)
    for method in ("score", "sphere"):
        with pytest.raises(FunctionalJointError, match=r"hip.*slide along") as info:
            functional_centre(traj, PELVIS, THIGH, method=method, joint="hip")
        assert info.value.joint == "hip"


def test_knee_without_motion_has_no_axis():
    model = leg_model()
    motion = _motion(model, knee=0.0)
    q = motion.values.copy()
    q[:, model.q_names.index("knee_angle")] = -0.9
    traj = markers_from_motion(model, Motion(motion.names, motion.times, q))
    with pytest.raises(FunctionalJointError, match="knee"):
        functional_axis(traj, THIGH, SHANK, joint="knee")


def test_clusters_need_three_markers_off_a_line():
    model = leg_model()
    traj = markers_from_motion(model, _motion(model, n=30))
    with pytest.raises(MarkerError, match="at least 3"):
        segment_poses(traj, ["RASI", "LASI"])
    with pytest.raises(MarkerError, match="not in the data"):
        segment_poses(traj, ["RASI", "LASI", "NOPE"])


def test_a_hidden_cluster_marker_keeps_the_pose():
    model = leg_model()
    motion = _motion(model, n=120)
    traj = markers_from_motion(model, motion)
    pos = traj.positions.copy()
    pos[40:60, traj.names.index("THI2")] = np.nan  # two of three left: no pose on those frames
    pos[70:90, traj.names.index("RASI")] = np.nan
    gappy = type(traj)(traj.names, traj.times, pos, rate=traj.rate)
    hips, _, _ = _joint_centres(model, motion)
    centre = functional_centre(gappy, PELVIS, THIGH, joint="hip")
    assert centre.frames == 120 - 40
    seen = np.isfinite(centre.lab).all(axis=1)
    assert not seen[45] and not seen[75] and seen[10]
    assert np.max(np.linalg.norm(centre.lab[seen] - hips[seen], axis=1)) < 1e-9


def test_arnold_walk_hip_centres_equal_the_data_joint_centres(data_dir):
    """The nimble Arnold2013 synthetic walk carries the true hip centres as markers (RHJC,
    LHJC): SCoRE and the sphere fit from the pelvis and thigh clusters find them."""
    from casmocap.io import read_markers

    walk = read_markers(data_dir / "nimble-arnold2013-synthetic" / "subject01" / "trials" / "walk2" / "markers.trc")
    for side in "RL":
        thigh = [f"{side}TH1", f"{side}TH2", f"{side}TH3", f"{side}LFC", f"{side}MFC"]
        truth = walk.positions[:, walk.names.index(f"{side}HJC")]
        for method in ("score", "sphere"):
            centre = functional_centre(walk, ["RASI", "LASI", "RPSI", "LPSI"], thigh, method=method)
            assert np.nanmax(np.linalg.norm(centre.lab - truth, axis=1)) < 1e-6


def test_knee_axis_with_frames_where_a_cluster_is_hidden():
    """The axis from the frames that see both clusters, when some frames do not."""
    model = leg_model()
    motion = _motion(model, n=120)
    traj = markers_from_motion(model, motion)
    pos = traj.positions.copy()
    pos[30:50, traj.names.index("TIB1")] = np.nan  # the shank cluster unseen on 20 frames
    gappy = type(traj)(traj.names, traj.times, pos, rate=traj.rate)
    _, knees, axes = _joint_centres(model, motion)
    ax = functional_axis(gappy, THIGH, SHANK, joint="knee")
    assert ax.frames == 100
    seen = np.isfinite(ax.lab_point).all(axis=1)
    assert np.min(np.abs(np.sum(ax.lab_direction[seen] * axes[seen], axis=1))) > 1 - 1e-12
    d = knees[seen] - ax.lab_point[seen]
    off_axis = d - np.sum(d * ax.lab_direction[seen], axis=1)[:, None] * ax.lab_direction[seen]
    assert np.max(np.linalg.norm(off_axis, axis=1)) < 1e-9
