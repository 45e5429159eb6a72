"""The built-in human: structure, standing posture, anthropometry, symmetry, observability."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from casmocap.errors import ModelError
from casmocap.kinematics import Kinematics
from casmocap.model import GROUND, JointType, Model
from casmocap.model.human import (
    HEAD_CAP_MARKERS,
    PELVIS_FEET_MARKERS,
    PELVIS_MARKERS,
    REFERENCE_STATURE_M,
    human,
    human_dimensions,
)
from casmocap.synthetic import random_posture

DEG = np.pi / 180


@cache
def kinematics(height: float = 1.75) -> Kinematics:
    return Kinematics(human(height))


def positions(kin: Kinematics, q: np.ndarray) -> dict[str, np.ndarray]:
    return dict(zip(kin.model.marker_names, kin.markers(q)))


def mirror_name(name: str) -> str:
    """L <-> R for a marker (LASI) or a coordinate (hip_flexion_r)."""
    if name.endswith(("_r", "_l")):
        return name[:-1] + {"r": "l", "l": "r"}[name[-1]]
    if name[0] in "LR" and name[1:].isupper():
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return name


def test_size_and_names():
    model = human()
    assert model.n_q == 47
    assert 40 <= len(model.markers) <= 50
    assert model.up_axis == "y"
    for name in (
        "pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz",
        "lumbar_extension", "thoracic_rotation", "neck_bending", "head_extension",
        "clavicle_elevation_r", "arm_flex_l", "arm_add_r", "arm_rot_r", "elbow_flex_l",
        "pro_sup_r", "wrist_flex_r", "wrist_dev_l", "hip_flexion_r", "hip_adduction_l",
        "hip_rotation_r", "knee_angle_l", "ankle_angle_r", "subtalar_angle_l", "mtp_angle_r",
    ):  # fmt: skip
        model.coordinate(name)
    for name in ("LASI", "RPSI", "LKNE", "RKNM", "LANK", "RMED", "LHEE", "RTOE", "LMT5", "C7",
                 "CLAV", "STRN", "T10", "RSHO", "LELB", "RELBM", "LWRA", "RWRB",
                 "LFIN"):  # fmt: skip
        model.marker(name)
    assert set(PELVIS_FEET_MARKERS) <= set(model.marker_names)
    assert len(HEAD_CAP_MARKERS) == 3 and set(HEAD_CAP_MARKERS) <= set(model.marker_names)


def test_joint_types_and_flexion_first():
    model = human()
    types = {j.name: j.type for j in model.joints}
    assert types["ground_pelvis"] is JointType.FREE
    for side in ("_r", "_l"):
        for ball in ("hip", "shoulder"):
            joint = model.joint(ball + side)
            assert joint.type is JointType.BALL
            # flexion first, about the mediolateral axis (far from gimbal lock when standing)
            assert abs(joint.axes[0].axis[2]) == pytest.approx(1.0)
        assert types["knee" + side] is types["elbow" + side] is JointType.HINGE
        assert types["wrist" + side] is types["ankle" + side] is JointType.UNIVERSAL


def test_limits_are_physiological_and_contain_the_default():
    model = human()
    for c in model.coordinates:
        lo, hi = c.range
        assert lo < hi and lo <= c.default <= hi, c.name
        if c.is_rotational and not c.name.startswith("pelvis"):
            assert hi - lo <= 240 * DEG, c.name  # no joint of the human turns further
    assert model.coordinate("knee_angle_r").range == pytest.approx((0.0, 135 * DEG))
    assert model.coordinate("hip_flexion_l").range == pytest.approx((-30 * DEG, 120 * DEG))


def test_bad_height_or_mass_is_refused():
    with pytest.raises(ModelError, match="metres"):
        human(1750.0)
    with pytest.raises(ModelError, match="kilograms"):
        human(1.75, mass=0.0)


@pytest.mark.parametrize("height", [1.55, 1.75, 1.95])
def test_default_posture_stands_upright(height):
    kin = kinematics(height)
    model = kin.model
    q = model.default_q()
    p = positions(kin, q)
    pelvis_y = np.mean([p[m][1] for m in PELVIS_MARKERS])
    feet_y = [p[m][1] for m in PELVIS_FEET_MARKERS if m not in PELVIS_MARKERS]
    head_y = [p[m][1] for m in HEAD_CAP_MARKERS]
    assert max(feet_y) < 0.05 * height < pelvis_y < p["C7"][1] < min(head_y)
    # top of the head: the top of the head capsule, at the stature
    poses = kin.body_poses(q)
    capsule = model.body("head").proxies[0]
    top = max(poses["head"].apply(capsule.start)[1], poses["head"].apply(capsule.end)[1])
    assert top + capsule.radius == pytest.approx(height, rel=0.01)
    # nothing below the floor
    for body in model.bodies:
        for c in body.proxies:
            ends = poses[body.name].apply(np.array([c.start, c.end]))
            assert ends[:, 1].min() - c.radius >= -1e-9, body.name
    # whole-body centre of mass at 53-60 % of stature (adults stand with it near 55 %)
    assert 0.53 * height < kin.com(q)[1] < 0.60 * height


def test_arm_span_is_about_the_height():
    kin = kinematics(1.75)
    model = kin.model
    q = model.q_from_dict({"arm_add_r": -90 * DEG, "arm_add_l": -90 * DEG})
    poses = kin.body_poses(q)
    tips = []
    for hand in ("hand_r", "hand_l"):
        capsule = model.body(hand).proxies[0]
        axis = (capsule.end - capsule.start) / np.linalg.norm(capsule.end - capsule.start)
        tips.append(poses[hand].apply(capsule.end + capsule.radius * axis))
    span = np.linalg.norm(tips[0] - tips[1])
    # adult arm span / stature is close to 1 (about 1.00-1.06 in men)
    assert span / 1.75 == pytest.approx(1.0, abs=0.06)
    assert abs(tips[0][1] - tips[1][1]) < 1e-9  # arms horizontal, at the same height


def test_default_markers_are_mirror_symmetric():
    kin = kinematics()
    p = positions(kin, kin.model.default_q())
    for name, point in p.items():
        partner = mirror_name(name)
        if partner == name:
            assert point[2] == pytest.approx(0.0, abs=1e-12), name  # midline marker
        else:
            np.testing.assert_allclose(p[partner], point * [1, 1, -1], atol=1e-12, err_msg=name)


def mirrored_posture(model: Model, q: np.ndarray) -> np.ndarray:
    """The posture mirrored about the sagittal plane: sides exchanged, out-of-plane angles
    negated."""
    out = np.empty_like(q)
    for i, name in enumerate(model.q_names):
        value = q[model.q_index(mirror_name(name))]
        about_x_or_y = name.endswith(("_bending", "_list", "_rotation", "_tz"))
        out[i] = -value if about_x_or_y and not name.endswith(("_r", "_l")) else value
    return out


def test_mirrored_postures_give_mirrored_markers():
    """Left-side axes are mirrors of the right ones: the mirrored posture mirrors every marker."""
    kin = kinematics()
    model = kin.model
    rng = np.random.default_rng(21)
    for q in random_posture(model, rng, n=5):
        p = positions(kin, q)
        mirrored = positions(kin, mirrored_posture(model, q))
        for name, point in p.items():
            np.testing.assert_allclose(
                mirrored[mirror_name(name)], point * [1, 1, -1], atol=1e-12, err_msg=name
            )


def test_geometry_scales_with_height():
    small, tall = kinematics(1.5), kinematics(1.9)
    np.testing.assert_allclose(
        small.markers(small.model.default_q()) / 1.5,
        tall.markers(tall.model.default_q()) / 1.9,
        atol=1e-12,
    )


def test_segment_lengths_and_masses_follow_de_leva():
    height, mass = 1.8, 80.0
    model, dims = human(height, mass), human_dimensions(height, mass)
    scale = height / REFERENCE_STATURE_M
    # de Leva (1996) Table 4, males: 422.2, 434.0, 281.7, 268.9 mm at 1741 mm
    assert dims.thigh == pytest.approx(0.4222 * scale)
    assert dims.shank == pytest.approx(0.4340 * scale)
    assert dims.upper_arm == pytest.approx(0.2817 * scale)
    assert dims.forearm == pytest.approx(0.2689 * scale)
    kin = Kinematics(model)
    poses = kin.body_poses(model.default_q())

    def distance(a, b):
        return np.linalg.norm(poses[a].translation - poses[b].translation)

    assert distance("femur_r", "tibia_r") == pytest.approx(dims.thigh)
    assert distance("tibia_l", "foot_l") == pytest.approx(dims.shank)
    assert distance("humerus_r", "ulna_r") == pytest.approx(dims.upper_arm)
    assert distance("ulna_l", "hand_l") == pytest.approx(dims.forearm)
    assert sum(b.mass for b in model.bodies) == pytest.approx(mass)
    # de Leva: thigh 14.16 %, head 6.94 %
    assert model.body("femur_l").mass == pytest.approx(0.1416 * mass)
    assert model.body("head").mass == pytest.approx(0.0694 * mass)


def descendants(model: Model, body: str) -> set[str]:
    found = {body}
    for joint in model.joints_in_order:
        if joint.parent in found:
            found.add(joint.child)
    return found


def test_every_joint_is_determined_by_markers():
    """At a bent posture the marker Jacobian has full rank, and so has each joint's block (the
    markers on its child and below, against its coordinates)."""
    kin = kinematics()
    model = kin.model
    q = random_posture(model, np.random.default_rng(22), margin=0.2)
    jac = np.asarray(kin.marker_jacobian(q))  # (3 n_markers, n_q)
    assert np.linalg.matrix_rank(jac, tol=1e-6) == model.n_q
    for joint in model.joints:
        below = descendants(model, joint.child)
        rows = [3 * i + k for i, m in enumerate(model.markers) if m.body in below for k in range(3)]
        cols = [model.q_index(c) for c in joint.coordinates]
        block = jac[np.ix_(rows, cols)]
        singular = np.linalg.svd(block, compute_uv=False)
        assert singular[-1] > 1e-3, joint.name  # [m/rad]: each coordinate moves its markers


def test_pelvis_markers_determine_the_root():
    kin = kinematics()
    model = kin.model
    q = random_posture(model, np.random.default_rng(23))
    jac = np.asarray(kin.marker_jacobian(q))
    rows = [3 * model.marker_names.index(m) + k for m in PELVIS_MARKERS for k in range(3)]
    cols = [model.q_index(c) for c in model.joint("ground_pelvis").coordinates]
    assert np.linalg.matrix_rank(jac[np.ix_(rows, cols)], tol=1e-6) == 6


def test_markers_move_only_with_their_chain():
    """A marker does not move with a coordinate of a joint outside its body's path to the root."""
    kin = kinematics()
    model = kin.model
    jac = np.asarray(kin.marker_jacobian(random_posture(model, np.random.default_rng(24))))
    for i, marker in enumerate(model.markers):
        chain = {marker.body}
        body = marker.body
        while body != GROUND:
            body = model.joint_of_body(body).parent
            chain.add(body)
        for joint in model.joints:
            if joint.child not in chain:
                for c in joint.coordinates:
                    assert np.all(jac[3 * i : 3 * i + 3, model.q_index(c)] == 0.0), (marker, c)


def segment_distance(p1, q1, p2, q2) -> float:
    """Closest distance between segments p1-q1 and p2-q2 (clamped parameters, exact)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    denom = a * e - b * b
    s = np.clip((b * f - c * e) / denom, 0, 1) if denom > 1e-14 else 0.0
    t = (b * s + f) / e
    if t < 0 or t > 1:
        t = np.clip(t, 0, 1)
        s = np.clip((b * t - c) / a, 0, 1)
    return float(np.linalg.norm(p1 + s * d1 - (p2 + t * d2)))


def test_capsules_do_not_overlap_in_the_default_posture():
    """Capsules of bodies that are not neighbours (parent/child, siblings, or linked through a
    body without a capsule) are apart when standing."""
    kin = kinematics()
    model = kin.model
    poses = kin.body_poses(model.default_q())
    parent = {j.child: j.parent for j in model.joints}
    bare = {b.name for b in model.bodies if not b.proxies}

    def near(a: str, b: str) -> bool:
        up_a = {parent[a]} | ({parent[parent[a]]} if parent[a] in bare else set())
        up_b = {parent[b]} | ({parent[parent[b]]} if parent[b] in bare else set())
        return b in up_a or a in up_b or parent[a] == parent[b]

    capsules = [(b.name, poses[b.name].apply(np.array([c.start, c.end])), c.radius)
                for b in model.bodies for c in b.proxies]  # fmt: skip
    assert {name for name, _, _ in capsules} >= {"pelvis", "thorax", "head", "femur_r", "hand_l"}
    checked = 0
    for i, (a, ends_a, ra) in enumerate(capsules):
        for b, ends_b, rb in capsules[i + 1 :]:
            if near(a, b):
                continue
            checked += 1
            gap = segment_distance(ends_a[0], ends_a[1], ends_b[0], ends_b[1]) - ra - rb
            assert gap > 0.0, (a, b, gap)
    assert checked > 150
