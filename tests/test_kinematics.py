"""Property tests of the compiled forward kinematics (casmocap.kinematics).

Jacobians are checked against central finite differences of the same Functions, body frames for
being proper rotations, and the geometry of markers and bodies for invariance under postures and
rigid motions of the root, on the built-in human and on a small hand-built model with a coupler.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from casmocap.kinematics import Kinematics
from casmocap.model import Body, CoordinateCoupler, Marker, Model, joints
from casmocap.model.functions import Linear
from casmocap.model.human import human
from casmocap.spatial import Transform
from casmocap.synthetic import random_posture

STEP = 1e-6  # central differences: truncation ~ STEP^2, round-off ~ 1e-16 / STEP


def small_arm() -> Model:
    """Free root, 3-DOF shoulder, elbow, and a forearm twist coupled to the elbow angle."""
    root, c0 = joints.free(
        "root", "ground", "torso", ["rz", "rx", "ry", "tx", "ty", "tz"], defaults=(0, 0, 0, 0, 1, 0)
    )
    shoulder, c1 = joints.ball(
        "shoulder", "torso", "upper", ["flex", "add", "rot"], sequence="zxy",
        ranges=((-1.0, 3.0), (-2.0, 0.5), (-1.5, 1.2)),
        frame_in_parent=Transform.from_xyz((0.0, 0.4, 0.2)),
    )  # fmt: skip
    elbow, c2 = joints.hinge(
        "elbow", "upper", "fore", "elbow_flex", axis=(0.1, 0.0, 1.0), range=(0.0, 2.5),
        frame_in_parent=Transform.from_xyz((0.0, -0.3, 0.0), (0.0, 0.2, 0.0)),
    )  # fmt: skip
    twist, c3 = joints.hinge(
        "twist", "fore", "hand", "twist_angle", axis="y", range=(-2.0, 2.0),
        frame_in_parent=Transform.from_xyz((0.0, -0.25, 0.01)),
    )  # fmt: skip
    bodies = (
        Body("torso", 30.0, (0.0, 0.2, 0.0)),
        Body("upper", 2.0, (0.0, -0.15, 0.0)),
        Body("fore", 1.2, (0.0, -0.12, 0.01)),
        Body("hand", 0.5, (0.0, -0.05, 0.0)),
    )
    markers = (
        Marker("T1", "torso", (0.1, 0.5, 0.0)),
        Marker("T2", "torso", (-0.1, 0.4, 0.1)),
        Marker("T3", "torso", (0.0, 0.0, -0.15)),
        Marker("U1", "upper", (0.03, -0.1, 0.04)),
        Marker("U2", "upper", (0.0, -0.28, 0.03)),
        Marker("U3", "upper", (-0.02, -0.2, -0.04)),
        Marker("F1", "fore", (0.02, -0.2, 0.03)),
        Marker("H1", "hand", (0.03, -0.08, 0.0)),
        Marker("H2", "hand", (-0.02, -0.06, 0.02)),
    )
    coupler = CoordinateCoupler(
        "twist_from_elbow", "twist_angle", ("elbow_flex",), Linear(0.4, 0.1)
    )
    return Model(
        "small_arm", bodies, (root, shoulder, elbow, twist), c0 + c1 + c2 + c3, markers, (coupler,)
    )


@cache
def kinematics(name: str) -> Kinematics:
    return Kinematics(human() if name == "human" else small_arm())


MODELS = ["human", "small_arm"]


def central_difference(f, q: np.ndarray) -> np.ndarray:
    """d f / d q (n_out, n_q) by central differences of a function returning an array."""
    columns = []
    for i in range(len(q)):
        e = np.zeros_like(q)
        e[i] = STEP
        columns.append((np.ravel(f(q + e)) - np.ravel(f(q - e))) / (2 * STEP))
    return np.column_stack(columns)


@pytest.mark.parametrize("name", MODELS)
def test_marker_jacobian_matches_central_differences(name):
    kin = kinematics(name)
    rng = np.random.default_rng(11)
    for q in random_posture(kin.model, rng, n=4):
        jac = np.asarray(kin.marker_jacobian(q))
        numeric = central_difference(lambda x: kin.markers(x), q)  # row-major x0 y0 z0 x1 ...
        assert jac.shape == (3 * len(kin.model.markers), kin.n_q)
        np.testing.assert_allclose(jac, numeric, atol=1e-7)


@pytest.mark.parametrize("name", MODELS)
def test_com_jacobian_matches_central_differences(name):
    kin = kinematics(name)
    rng = np.random.default_rng(12)
    for q in random_posture(kin.model, rng, n=4):
        jac = np.asarray(kin.com_jacobian(q))
        numeric = central_difference(lambda x: kin.com(x), q)
        np.testing.assert_allclose(jac, numeric, atol=1e-8)


def test_coupled_coordinate_is_substituted():
    kin = kinematics("small_arm")
    q = kin.model.q_from_dict({"elbow_flex": 1.2})
    assert "twist_angle" not in kin.model.q_names
    values = dict(zip(kin.model.coordinate_names, kin.all_coordinates(q)))
    assert values["twist_angle"] == pytest.approx(0.4 * 1.2 + 0.1)


@pytest.mark.parametrize("name", MODELS)
def test_body_frames_are_proper_rotations(name):
    kin = kinematics(name)
    rng = np.random.default_rng(13)
    for q in random_posture(kin.model, rng, n=5):
        for pose in kin.body_poses(q).values():
            r = pose.rotation
            np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_markers_stay_fixed_in_their_bodies(name):
    """Markers expressed in their body's frame are the model's offsets, whatever the posture."""
    kin = kinematics(name)
    model = kin.model
    rng = np.random.default_rng(14)
    for q in random_posture(model, rng, n=5):
        poses = kin.body_poses(q)
        points = kin.markers(q)
        for marker, point in zip(model.markers, points):
            in_body = poses[marker.body].inverse().apply(point)
            np.testing.assert_allclose(in_body, marker.offset, atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_distances_between_markers_of_one_body_are_constant(name):
    kin = kinematics(name)
    model = kin.model
    by_body: dict[str, list[int]] = {}
    for i, m in enumerate(model.markers):
        by_body.setdefault(m.body, []).append(i)
    rng = np.random.default_rng(15)
    frames = kin.markers(random_posture(model, rng, n=6))  # (6, n_markers, 3)
    for idx in by_body.values():
        pts = frames[:, idx]
        d = np.linalg.norm(pts[:, :, None] - pts[:, None, :], axis=-1)
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)


def root_names(model: Model) -> tuple[str, ...]:
    return model.joints_in_order[0].coordinates


@pytest.mark.parametrize("name", MODELS)
def test_moving_the_root_moves_everything_rigidly(name):
    """Changing only the root coordinates moves all markers and bodies by one rigid transform."""
    kin = kinematics(name)
    model = kin.model
    root_body = model.joints_in_order[0].child
    idx = [model.q_index(c) for c in root_names(model)]
    rng = np.random.default_rng(16)
    for q in random_posture(model, rng, n=4):
        moved = q.copy()
        moved[idx] = random_posture(model, rng)[idx]
        before, after = kin.body_poses(q), kin.body_poses(moved)
        transform = after[root_body] @ before[root_body].inverse()  # world -> world
        np.testing.assert_allclose(kin.markers(moved), transform.apply(kin.markers(q)), atol=1e-12)
        for body, pose in before.items():
            expected = transform @ pose
            np.testing.assert_allclose(after[body].rotation, expected.rotation, atol=1e-12)
            np.testing.assert_allclose(after[body].translation, expected.translation, atol=1e-12)
        np.testing.assert_allclose(kin.com(moved), transform.apply(kin.com(q)), atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_many_frames_at_once_equal_frame_by_frame(name):
    kin = kinematics(name)
    q = random_posture(kin.model, np.random.default_rng(17), n=3)
    batch = kin.markers(q)
    for k in range(3):
        np.testing.assert_allclose(batch[k], kin.markers(q[k]), atol=1e-14)


def test_joint_centres_are_at_fixed_distances():
    """Joint centres of the human are body origins: parent-child distances do not change."""
    kin = kinematics("human")
    model = kin.model
    rng = np.random.default_rng(18)
    frames = [kin.body_poses(q) for q in random_posture(model, rng, n=4)]
    for joint in model.joints_in_order[1:]:
        d = [
            np.linalg.norm(f[joint.child].translation - f[joint.parent].translation) for f in frames
        ]
        np.testing.assert_allclose(d, d[0], atol=1e-12)
