"""Analytic IK: closed forms checked by forward kinematics, swivel round trips, limits, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.errors import UnsupportedProblem
from casmocap.ik.base import Solver
from casmocap.ik.baselines._rotations import (
    angle_about_axis,
    cross,
    euler_angles,
    rotation_matrices,
    wrap_angle,
)
from casmocap.ik.baselines.analytic import (
    AnalyticLimbSolver,
    AnalyticSettings,
    limb_ik,
    reach,
    swivel_angle,
    two_link_planar,
)
from casmocap.kinematics import Kinematics
from casmocap.model import Marker
from casmocap.model.human import human
from casmocap.tasks import FrameData, FramePoseTask, MarkerTask, PointTask
from tests._models import leg_model

HAND_CLUSTER = {"HC0": (0.02, -0.05, 0.01), "HC1": (-0.02, -0.06, 0.0), "HC2": (0.0, -0.09, -0.02)}


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.linalg.det(q)


@pytest.fixture(scope="module")
def arm_leg():
    base = human()
    model = base.with_markers(
        base.markers + tuple(Marker(n, "hand_r", o) for n, o in HAND_CLUSTER.items())
    )
    kin = Kinematics(model)
    tasks = [
        FramePoseTask("hand_r_pose", "hand_r", tuple(HAND_CLUSTER)),
        FramePoseTask("foot_l_pose", "foot_l", ("LHEE", "LTOE", "LMT5")),
    ]
    return model, kin, tasks


def _limb_posture(model, solver, rng, margin=0.15):
    lo, hi = model.q_bounds()
    q = model.default_q()
    for limb in solver.limbs:
        i = limb.q_indices
        q[i] = lo[i] + (hi[i] - lo[i]) * (margin + (1 - 2 * margin) * rng.random(len(i)))
    return q


# -- closed forms -----------------------------------------------------------------------------
@pytest.mark.parametrize("elbow", [1, -1])
def test_two_link_reaches_every_reachable_target(elbow):
    rng = np.random.default_rng(1)
    l1, l2 = 0.31, 0.24
    radius = rng.uniform(abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6, 500)
    angle = rng.uniform(-np.pi, np.pi, 500)
    target = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    sol = two_link_planar(l1, l2, target, elbow=elbow)
    end = np.stack([l1 * np.cos(sol.theta1) + l2 * np.cos(sol.theta1 + sol.theta2),
                    l1 * np.sin(sol.theta1) + l2 * np.sin(sol.theta1 + sol.theta2)], axis=-1)  # fmt: skip
    assert np.max(np.linalg.norm(end - target, axis=-1)) < 1e-9
    assert np.all(sol.reached)
    assert np.all(elbow * sol.theta2 >= 0)


def test_two_link_out_of_reach_goes_to_the_nearest_point_and_flags():
    l1, l2 = 0.3, 0.2
    target = np.array([[1.0, 1.0], [0.01, 0.0]])  # beyond l1 + l2; inside |l1 - l2|
    sol = two_link_planar(l1, l2, target)
    assert not sol.reached.any()
    np.testing.assert_allclose(
        np.linalg.norm(sol.target_xy, axis=-1), [l1 + l2, l1 - l2], atol=1e-12
    )
    directions = sol.target_xy / np.linalg.norm(sol.target_xy, axis=-1, keepdims=True)
    np.testing.assert_allclose(directions, target / np.linalg.norm(target, axis=-1, keepdims=True))


def test_reach_projects_onto_the_workspace_shell():
    rng = np.random.default_rng(2)
    shoulder = rng.normal(size=3)
    targets = shoulder + rng.normal(size=(200, 3)) * 0.6
    result = reach(shoulder, 0.3, 0.25, targets)
    r = np.linalg.norm(targets - shoulder, axis=-1)
    inside = (r >= 0.05) & (r <= 0.55)
    np.testing.assert_array_equal(result.reachable, inside)
    np.testing.assert_allclose(result.point[inside], targets[inside])
    r_new = np.linalg.norm(result.point - shoulder, axis=-1)
    assert np.all((r_new >= 0.05 - 1e-12) & (r_new <= 0.55 + 1e-12))


@pytest.mark.parametrize("elbow", [1, -1])
def test_limb_ik_reaches_target_and_reproduces_swivel(elbow):
    rng = np.random.default_rng(3)
    reference = np.array([0.0, -1.0, 0.0])
    for _ in range(200):
        shoulder = rng.normal(size=3)
        l1, l2 = rng.uniform(0.2, 0.45, 2)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        target = shoulder + direction * rng.uniform(abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3)
        target_rot = _random_rotation(rng)
        swivel = rng.uniform(-np.pi, np.pi)
        sol = limb_ik(
            shoulder, l1, l2, target, target_rot, swivel, reference=reference, elbow=elbow
        )
        assert sol.reached
        # forward kinematics of the returned angles: segments along -y of their frames
        elbow_pos = shoulder + sol.rotation_upper @ [0.0, -l1, 0.0]
        rotation_lower = sol.rotation_upper @ rotation_matrices([0, 0, 1], sol.elbow_angle)
        wrist = elbow_pos + rotation_lower @ [0.0, -l2, 0.0]
        assert np.linalg.norm(wrist - target) < 1e-9
        assert np.linalg.norm(rotation_lower @ sol.rotation_wrist - target_rot) < 1e-9
        assert elbow * sol.elbow_angle >= 0
        measured = swivel_angle(shoulder, elbow_pos, wrist, reference)
        assert abs(wrap_angle(measured - swivel)) < 1e-9


def test_single_vector_paths_of_the_primitives_match_their_broadcast_forms():
    """Rotation matrices, cross products and axis angles of one vector equal the batched ones and
    the defining properties: orthonormal, det +1, the axis fixed, the angle between projections."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        axis, u, v = rng.normal(size=(3, 3))
        angle = rng.uniform(-4.0, 4.0)
        single = rotation_matrices(axis, angle)
        np.testing.assert_allclose(single, rotation_matrices(axis[None], [angle])[0], atol=1e-15)
        np.testing.assert_allclose(single @ single.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(single) == pytest.approx(1.0, abs=1e-14)
        unit = axis / np.linalg.norm(axis)
        np.testing.assert_allclose(single @ unit, unit, atol=1e-14)
        np.testing.assert_allclose(cross(u, v), np.cross(u[None], v[None])[0], atol=1e-15)
        turned = rotation_matrices(unit, angle) @ u
        assert float(angle_about_axis(unit, u, turned)) == pytest.approx(
            float(wrap_angle(angle)), abs=1e-12
        )
        np.testing.assert_allclose(
            angle_about_axis(unit, u, v), angle_about_axis(unit[None], u[None], v[None])[0],
            atol=1e-14,
        )  # fmt: skip


def test_euler_angles_invert_every_sequence_of_the_model():
    rng = np.random.default_rng(4)
    axes = np.eye(3)[[2, 0, 1]]  # ZXY
    angles = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], (300, 3))
    rotation = (
        rotation_matrices(axes[0], angles[:, 0])
        @ rotation_matrices(axes[1], angles[:, 1])
        @ rotation_matrices(axes[2], angles[:, 2])
    )
    back = euler_angles(axes, rotation, 1)
    np.testing.assert_allclose(back, angles, atol=1e-9)
    other = euler_angles(axes, rotation, -1)  # the second branch is the same rotation
    again = (
        rotation_matrices(axes[0], other[:, 0])
        @ rotation_matrices(axes[1], other[:, 1])
        @ rotation_matrices(axes[2], other[:, 2])
    )
    np.testing.assert_allclose(again, rotation, atol=1e-9)


# -- the model solver -------------------------------------------------------------------------
def test_locates_the_limbs_of_the_human(arm_leg):
    model, kin, tasks = arm_leg
    solver = AnalyticLimbSolver(model, tasks, kinematics=kin)
    assert isinstance(solver, Solver)
    arm, leg = solver.limbs
    assert arm.proximal.coordinates == ("arm_flex_r", "arm_add_r", "arm_rot_r")
    assert arm.hinge.coordinates == ("elbow_flex_r",)
    assert arm.distal.coordinates == ("pro_sup_r", "wrist_flex_r", "wrist_dev_r")
    assert leg.proximal.coordinates == ("hip_flexion_l", "hip_adduction_l", "hip_rotation_l")
    assert leg.distal.coordinates == ("ankle_angle_l", "subtalar_angle_l")


def test_model_limbs_reach_every_reachable_pose_within_limits(arm_leg):
    model, kin, tasks = arm_leg
    solver = AnalyticLimbSolver(model, tasks, kinematics=kin)
    rng = np.random.default_rng(5)
    lo, hi = model.q_bounds()
    for _ in range(25):
        q_true = _limb_posture(model, solver, rng)
        frame = FrameData(dict(zip(model.marker_names, kin.markers(q_true))))
        result = solver.solve(frame, model.default_q())
        assert result.success, result.flags
        truth, got = kin.body_poses(q_true), kin.body_poses(result.q)
        for body in ("hand_r", "foot_l"):
            assert np.linalg.norm(got[body].translation - truth[body].translation) < 1e-9
            assert np.linalg.norm(got[body].rotation - truth[body].rotation) < 1e-9
        assert np.all(result.q >= lo - 1e-9) and np.all(result.q <= hi + 1e-9)
        untouched = np.setdiff1d(
            np.arange(model.n_q), np.concatenate([lb.q_indices for lb in solver.limbs])
        )
        np.testing.assert_array_equal(result.q[untouched], model.default_q()[untouched])


def test_targets_on_the_workspace_boundary_are_reached(arm_leg):
    """Postures with the elbow and the knee at their extension limit put the targets exactly on
    the boundary of the workspace: they are reached, and reported as reached."""
    model, kin, tasks = arm_leg
    solver = AnalyticLimbSolver(model, tasks, kinematics=kin)
    rng = np.random.default_rng(8)
    lo, _ = model.q_bounds()
    for _ in range(10):
        q_true = _limb_posture(model, solver, rng)
        for hinge in ("elbow_flex_r", "knee_angle_l"):
            q_true[model.q_index(hinge)] = lo[model.q_index(hinge)]
        frame = FrameData(dict(zip(model.marker_names, kin.markers(q_true))))
        result = solver.solve(frame, model.default_q())
        assert result.success, result.flags
        got, truth = kin.body_poses(result.q), kin.body_poses(q_true)
        for body in ("hand_r", "foot_l"):
            assert np.linalg.norm(got[body].translation - truth[body].translation) < 1e-9


def test_model_arm_reproduces_the_swivel_it_was_given(arm_leg):
    model, kin, tasks = arm_leg
    rng = np.random.default_rng(6)
    probe = AnalyticLimbSolver(model, tasks[:1], kinematics=kin)
    arm = probe.limbs[0]
    hits = 0
    for _ in range(20):
        q_true = _limb_posture(model, probe, rng)
        poses = kin.body_poses(q_true)
        reference = poses[arm.parent_body].rotation @ arm.reference_in_parent
        shoulder = poses[arm.parent_body].apply(arm.proximal_joint.frame_in_parent.translation)
        elbow = poses[arm.upper_body].apply(arm.hinge_joint.frame_in_parent.translation)
        wrist = poses["hand_r"].apply(arm.wrist_in_end)
        swivel = float(swivel_angle(shoulder, elbow, wrist, reference))
        wanted = wrap_angle(swivel + rng.uniform(-0.3, 0.3))
        solver = AnalyticLimbSolver(model, tasks[:1], AnalyticSettings(swivel=float(wanted)), kin)
        result = solver.solve(FrameData(dict(zip(model.marker_names, kin.markers(q_true)))), q_true)
        if "swivel_limited:hand_r_pose" in result.flags:
            continue  # the requested swivel violates a limit; covered below
        hits += 1
        got = kin.body_poses(result.q)
        measured = swivel_angle(shoulder, got[arm.upper_body].apply(arm.hinge_joint.frame_in_parent.translation),
                                got["hand_r"].apply(arm.wrist_in_end), reference)  # fmt: skip
        assert abs(wrap_angle(measured - wanted)) < 1e-9
        assert np.linalg.norm(got["hand_r"].translation - poses["hand_r"].translation) < 1e-9
        assert np.linalg.norm(got["hand_r"].rotation - poses["hand_r"].rotation) < 1e-9
    assert hits >= 10


def test_a_swivel_outside_the_limits_is_moved_to_the_feasible_range(arm_leg):
    model, kin, tasks = arm_leg
    rng = np.random.default_rng(7)
    lo, hi = model.q_bounds()
    limited = 0
    for k in range(12):
        settings = AnalyticSettings(swivel=-np.pi + k * np.pi / 6)
        solver = AnalyticLimbSolver(model, tasks[:1], settings, kin)
        q_true = _limb_posture(model, solver, rng)
        result = solver.solve(FrameData(dict(zip(model.marker_names, kin.markers(q_true)))), q_true)
        assert np.all(result.q >= lo - 1e-9) and np.all(result.q <= hi + 1e-9)
        if "swivel_limited:hand_r_pose" in result.flags:
            limited += 1
            assert result.success  # the pose itself is still reached, at another swivel
            got, truth = kin.body_poses(result.q), kin.body_poses(q_true)
            assert np.linalg.norm(got["hand_r"].translation - truth["hand_r"].translation) < 1e-9
    assert limited > 0


def test_out_of_reach_target_is_flagged_and_nearest(arm_leg):
    model, kin, _ = arm_leg
    solver = AnalyticLimbSolver(
        model, [PointTask("wrist", "hand_r", target=(0.0, 0.0, 0.0))], kinematics=kin
    )
    solver = AnalyticLimbSolver(
        model,
        [PointTask("wrist", "hand_r", tuple(solver.limbs[0].wrist_in_end), (2.0, 1.4, 0.9))],
        kinematics=kin,
    )
    result = solver.solve(FrameData(), model.default_q())
    assert not result.success
    assert "unreachable:wrist" in result.flags
    arm = solver.limbs[0]
    poses = kin.body_poses(result.q)
    shoulder = poses[arm.parent_body].apply(arm.proximal_joint.frame_in_parent.translation)
    wrist = poses["hand_r"].apply(arm.wrist_in_end)
    _, d_max = arm.geometry.distance_range(arm.hinge.lower[0], arm.hinge.upper[0])
    assert abs(np.linalg.norm(wrist - shoulder) - d_max) < 1e-9
    direction = np.array([2.0, 1.4, 0.9]) - shoulder
    assert np.linalg.norm(np.cross(wrist - shoulder, direction)) < 1e-9 * np.linalg.norm(direction)


def test_leg_model_of_the_tests_is_a_limb():
    model = leg_model()
    kin = Kinematics(model)
    solver = AnalyticLimbSolver(
        model, [FramePoseTask("foot", "foot", ("HEE", "TOE", "MT5"))], kinematics=kin
    )
    rng = np.random.default_rng(8)
    for _ in range(10):
        q_true = _limb_posture(model, solver, rng)
        result = solver.solve(
            FrameData(dict(zip(model.marker_names, kin.markers(q_true)))), model.default_q()
        )
        assert result.success
        np.testing.assert_allclose(kin.markers(result.q), kin.markers(q_true), atol=1e-9)


def test_refuses_what_it_cannot_express(arm_leg, data_dir):
    model, kin, _ = arm_leg
    with pytest.raises(UnsupportedProblem, match=r"'all'.*MarkerTask"):
        AnalyticLimbSolver(model, [MarkerTask("all", model.marker_names)], kinematics=kin)
    with pytest.raises(UnsupportedProblem, match=r"'tip'.*distal joint centre"):
        AnalyticLimbSolver(model, [PointTask("tip", "hand_r", (0.0, -0.1, 0.0))], kinematics=kin)
    with pytest.raises(UnsupportedProblem, match="head"):
        AnalyticLimbSolver(model, [PointTask("head", "head")], kinematics=kin)
    from casmocap.model.osim import load_osim

    gait = load_osim(data_dir / "osim-gait2392-walk" / "subject01_simbody.osim")
    with pytest.raises(UnsupportedProblem, match=r"knee_r.*translates"):
        AnalyticLimbSolver(gait, [PointTask("ankle", "talus_r")])
