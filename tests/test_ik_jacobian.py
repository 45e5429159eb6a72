"""Jacobian IK: the seed's one-link comparison, FK round trips, strict priorities, limits, refusals."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from casmocap.errors import UnsupportedProblem
from casmocap.hierarchy import HardConstraints, Hierarchy, Inequality, Level, task_parameters
from casmocap.ik.base import Solver
from casmocap.ik.baselines.jacobian import JacobianMethod, JacobianSettings, JacobianSolver
from casmocap.kinematics import Kinematics
from casmocap.model import Body, Marker, Model, joints
from casmocap.model.human import human
from casmocap.spatial import Transform
from casmocap.tasks import CustomTask, FrameData, MarkerTask, PointTask, PostureTask
from tests._models import leg_model, random_q

L0 = 0.7  # [m]


def _one_link() -> Model:
    joint, coords = joints.hinge("pin", "ground", "link", "theta", axis="z", range=(-3.0, 3.0))
    return Model(
        "one_link", (Body("link", 1.0),), (joint,), coords, (Marker("tip", "link", (L0, 0, 0)),)
    )


def _y_task(y_target: float) -> CustomTask:
    """The seed's residual y(theta) - y_target with y = L0 sin(theta)."""
    return CustomTask(
        "y", lambda kin, q: kin.point_function("link", (L0, 0.0, 0.0))(q)[1] - y_target
    )


@pytest.mark.parametrize("method", list(JacobianMethod))
def test_seed_one_link_reaches_y_to_epsilon_with_clamped_steps(method):
    model = _one_link()
    for y_target in (-0.6, -0.2, 0.35, 0.69):
        settings = JacobianSettings(method=method, max_error=0.05, epsilon=1e-10)
        result = JacobianSolver(model, [_y_task(y_target)], settings).solve(
            FrameData(), np.zeros(1)
        )
        assert result.success
        assert abs(L0 * np.sin(result.q[0]) - y_target) < 1e-10
        np.testing.assert_allclose(result.q[0], np.arcsin(y_target / L0), atol=1e-9)
        # the error may shrink by at most max_error per iteration (to first order)
        assert result.iterations >= int(abs(y_target) / 0.05)


def test_damping_slows_convergence_but_reaches_the_same_answer():
    model = _one_link()
    task = [_y_task(0.5)]
    pinv = JacobianSolver(
        model, task, JacobianSettings(JacobianMethod.PSEUDO_INVERSE, max_error=1.0)
    )
    dls = JacobianSolver(model, task, JacobianSettings(damping=0.3, max_error=1.0))
    a, b = pinv.solve(FrameData(), np.zeros(1)), dls.solve(FrameData(), np.zeros(1))
    assert a.success and b.success
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    assert b.iterations > a.iterations


@pytest.mark.parametrize("method", list(JacobianMethod))
def test_fk_of_ik_matches_markers_on_the_leg(method):
    model = leg_model()
    kin = Kinematics(model)
    solver = JacobianSolver(
        model, [MarkerTask("m", model.marker_names)], JacobianSettings(method=method)
    )
    assert isinstance(solver, Solver)
    rng = np.random.default_rng(11)
    for _ in range(8):
        q_true = random_q(model, rng, margin=0.2)
        start = np.clip(q_true + rng.normal(scale=0.15, size=model.n_q), *model.q_bounds())
        frame = FrameData(dict(zip(model.marker_names, kin.markers(q_true))))
        result = solver.solve(frame, start)
        assert result.success
        assert np.max(np.abs(kin.markers(result.q) - kin.markers(q_true))) < 1e-8


def test_full_body_markers_round_trip():
    model = human()
    kin = Kinematics(model)
    solver = JacobianSolver(model, [MarkerTask("m", model.marker_names)], kinematics=kin)
    rng = np.random.default_rng(12)
    q_true = random_q(model, rng, margin=0.3)
    start = q_true + rng.normal(scale=0.05, size=model.n_q)
    result = solver.solve(FrameData(dict(zip(model.marker_names, kin.markers(q_true)))), start)
    assert result.success
    assert np.max(np.abs(kin.markers(result.q) - kin.markers(q_true))) < 1e-7


def _hand_hierarchy(target, with_posture: bool) -> Hierarchy:
    levels = [Level((PointTask("hand", "hand_r", target=tuple(target)),), "hand")]
    if with_posture:
        levels.append(Level((PostureTask("rest", weight=1.0),), "rest"))
    return Hierarchy(tuple(levels))


@pytest.mark.parametrize("method", list(JacobianMethod))
def test_a_lower_level_never_increases_the_top_level_error(method):
    model = human()
    kin = Kinematics(model)
    rng = np.random.default_rng(13)
    settings = JacobianSettings(method=method, joint_limits=False, max_iter=300)
    for reachable in (True, False):
        q_start = random_q(model, rng, margin=0.35)
        hand = kin.body_poses(random_q(model, rng, margin=0.35))["hand_r"].translation
        target = hand if reachable else hand + np.array([1.5, 0.5, 0.0])
        only = JacobianSolver(model, _hand_hierarchy(target, False), settings, kin)
        both = JacobianSolver(model, _hand_hierarchy(target, True), settings, kin)
        # the first prioritised step moves the top task exactly as without the lower level
        r1, j1 = only.evaluate(q_start, task_parameters(model, only.hierarchy, FrameData()))
        r2, j2 = both.evaluate(q_start, task_parameters(model, both.hierarchy, FrameData()))
        step_only, step_both = only.step(q_start, r1, j1), both.step(q_start, r2, j2)
        np.testing.assert_allclose(j1[0] @ step_both, j1[0] @ step_only, atol=1e-10)
        assert np.linalg.norm(step_both - step_only) > 1e-6  # the lower level did act
        a, b = only.solve(FrameData(), q_start), both.solve(FrameData(), q_start)
        assert b.objectives[0] <= a.objectives[0] + 1e-12 + 1e-9 * a.objectives[0]
        if reachable:
            assert b.objectives[0] < 1e-16


def test_joint_limits_are_clamped_and_reprojected():
    base = leg_model()
    root = set(base.joint("root").coordinates)
    model = replace(
        base, coordinates=tuple(replace(c, locked=c.name in root) for c in base.coordinates)
    )
    kin = Kinematics(model)
    lo, hi = model.q_bounds()
    beyond = model.default_q()
    beyond[model.q_index("hip_flex")] = -1.2  # hip extension beyond its range (-0.5, 2.0)
    task = [PointTask("ankle", "foot", target=tuple(kin.body_poses(beyond)["foot"].translation))]
    start = model.q_from_dict({"knee_angle": -0.3, "hip_flex": 0.2})
    free = JacobianSolver(model, task, JacobianSettings(joint_limits=False)).solve(
        FrameData(), start
    )
    assert free.q[model.q_index("hip_flex")] < -0.5 - 1e-3  # unconstrained, the hip overextends
    result = JacobianSolver(model, task).solve(FrameData(), start)
    assert np.all(result.q >= lo - 1e-12) and np.all(result.q <= hi + 1e-12)
    assert "limit_active" in result.flags
    # clamped coordinates left the Jacobian: the others still reduced the error
    assert result.objectives[0] < JacobianSolver(model, task).objectives(start, FrameData())[0]


def test_refuses_constraints_it_cannot_express():
    model = leg_model()
    hierarchy = Hierarchy(
        (Level((MarkerTask("m", model.marker_names),)),),
        HardConstraints(inequalities=(Inequality("floor", lambda kin, q: q[4]),)),
    )
    with pytest.raises(UnsupportedProblem, match="floor"):
        JacobianSolver(model, hierarchy)


def _planar_two_link(shoulder_range: tuple[float, float]) -> tuple[Model, PointTask]:
    """Shoulder and elbow hinges about z (links 0.4 m and 0.3 m), elbow bent one way."""
    j1, c1 = joints.hinge("shoulder", "ground", "upper", "shoulder", range=shoulder_range)
    j2, c2 = joints.hinge("elbow", "upper", "fore", "elbow", range=(0.05, 2.8), default=0.5,
                          frame_in_parent=Transform.from_xyz((0.4, 0.0, 0.0)))  # fmt: skip
    model = Model("planar", (Body("upper", 1.0), Body("fore", 1.0)), (j1, j2), c1 + c2)
    return model, PointTask("tip", "fore", (0.3, 0.0, 0.0))


@pytest.mark.parametrize("method", list(JacobianMethod))
def test_success_always_means_the_fk_error_meets_epsilon(method):
    """Random reachable targets from the rest posture: the shoulder (range (-pi, pi)) often has to
    cross +-pi; whatever the outcome, a success is never claimed above epsilon."""
    model, task = _planar_two_link((-np.pi, np.pi))
    kin = Kinematics(model)
    settings = JacobianSettings(method=method)
    solver = JacobianSolver(model, [task], settings, kin)
    assert (
        solver.periodic[model.q_index("shoulder")] and not solver.periodic[model.q_index("elbow")]
    )
    rng = np.random.default_rng(21)
    crossed = 0
    for _ in range(40):
        q_true = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 2.75)])
        target = kin.point_function("fore", (0.3, 0.0, 0.0))(q_true).full().ravel()
        frame = FrameData(targets={"tip": tuple(target)})
        result = solver.solve(frame, model.default_q())
        error = np.linalg.norm(kin.point_function("fore", (0.3, 0.0, 0.0))(result.q).full().ravel()
                               - target)  # fmt: skip
        if result.success:
            assert error <= settings.epsilon
        else:
            assert error > settings.epsilon and result.status != "Converged"
        assert np.all(result.q >= -np.pi) and np.all(result.q <= np.pi)
        crossed += abs(q_true[0]) > np.pi - 0.5
        # the elbow range makes the solution unique and the full-turn shoulder has no wall
        assert result.success
        np.testing.assert_allclose(result.q, q_true, atol=1e-6)
    assert crossed > 0  # some targets needed the shoulder across +-pi


@pytest.mark.parametrize("method", list(JacobianMethod))
def test_a_stop_against_a_joint_limit_is_not_a_success(method):
    """With the shoulder limited to (-1, 1) rad, a target that needs 2.5 rad is out of reach: the
    iteration ends on a vanishing step at the limit, far from the target."""
    model, task = _planar_two_link((-1.0, 1.0))
    kin = Kinematics(model)
    point = kin.point_function("fore", (0.3, 0.0, 0.0))
    target = point(np.array([2.5, 1.0])).full().ravel()
    result = JacobianSolver(model, [task], JacobianSettings(method=method), kin).solve(
        FrameData(targets={"tip": tuple(target)}), model.default_q()
    )
    assert not result.success
    assert result.status in ("Unreachable", "Maximum_Iterations_Exceeded")
    assert "unreachable:" + "tasks" in result.flags or "not_converged" in result.flags
    assert "limit_active" in result.flags
    assert np.linalg.norm(point(result.q).full().ravel() - target) > 0.01
    assert not result.levels[0].success


def test_unreachable_target_with_a_posture_level_fails_only_on_the_target_level():
    base = human()
    root = set(base.joints_in_order[0].coordinates)  # the free joint of the pelvis, held
    model = replace(
        base, coordinates=tuple(replace(c, locked=c.name in root) for c in base.coordinates)
    )
    kin = Kinematics(model)
    rng = np.random.default_rng(22)
    q_start = model.default_q()
    q_hand = random_q(model, rng, margin=0.35)
    q_hand[[model.q_index(c) for c in root]] = q_start[[model.q_index(c) for c in root]]
    hand = kin.body_poses(q_hand)["hand_r"].translation
    for target, reachable in ((hand, True), (hand + np.array([1.5, 0.5, 0.0]), False)):
        solver = JacobianSolver(model, _hand_hierarchy(target, True), JacobianSettings(), kin)
        result = solver.solve(FrameData(), q_start)
        reached = np.linalg.norm(kin.body_poses(result.q)["hand_r"].translation - target)
        assert result.success == reachable
        assert result.success == (reached <= solver.settings.epsilon)
        if not reachable:  # a vanishing step, or the damped iteration still creeping at the cap
            assert "unreachable:hand" in result.flags or "not_converged" in result.flags
            assert "unreachable:rest" not in result.flags
            assert not result.levels[0].success
