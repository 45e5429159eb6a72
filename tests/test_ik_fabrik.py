"""FABRIK: the point iteration on chains and trees, its constraints, and the model adapter's honesty."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from casmocap.errors import UnsupportedProblem
from casmocap.ik.baselines._fabrik_core import fabrik
from casmocap.ik.baselines._rotations import angle_about_axis, rotation_matrices
from casmocap.ik.baselines.fabrik import FabrikSettings, FabrikSolver
from casmocap.kinematics import Kinematics
from casmocap.model import Body, Model, joints
from casmocap.model.human import human
from casmocap.spatial import Transform
from casmocap.tasks import FrameData, MarkerTask, PointTask, PostureTask
from tests._models import leg_model, random_q


def _chain(rng, n=5):
    """A fixed base and n bones of random lengths [m], (n + 1, 3), and its parents."""
    steps = rng.normal(size=(n, 3))
    steps *= rng.uniform(0.1, 0.3, (n, 1)) / np.linalg.norm(steps, axis=1, keepdims=True)
    return np.vstack([np.zeros(3), np.cumsum(steps, axis=0)]), np.arange(-1, n)


def _lengths(points, parents):
    i = np.flatnonzero(parents >= 0)
    return np.linalg.norm(points[i] - points[parents[i]], axis=1)


def test_chain_reaches_reachable_targets_keeping_bone_lengths():
    rng = np.random.default_rng(31)
    for _ in range(50):
        points, parents = _chain(rng)
        total = _lengths(points, parents).sum()
        target = rng.normal(size=3)
        target *= rng.uniform(0.1, 0.9) * total / np.linalg.norm(target)
        result = fabrik(points, parents, [len(points) - 1], [target], tolerance=1e-9, max_iter=1000)
        assert result.reached
        assert np.linalg.norm(result.positions[-1] - target) < 1e-9
        np.testing.assert_allclose(
            _lengths(result.positions, parents), _lengths(points, parents), atol=1e-12
        )
        np.testing.assert_array_equal(result.positions[0], points[0])


def test_out_of_reach_chain_stretches_toward_the_target():
    rng = np.random.default_rng(32)
    points, parents = _chain(rng)
    total = _lengths(points, parents).sum()
    target = np.array([3.0 * total, 0.0, 0.0])
    result = fabrik(points, parents, [len(points) - 1], [target], max_iter=200)
    assert not result.reached
    directions = np.diff(result.positions, axis=0)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    np.testing.assert_allclose(
        directions, np.tile([1.0, 0.0, 0.0], (len(directions), 1)), atol=1e-6
    )
    assert abs(result.residual - 2.0 * total) < 1e-6


def test_tree_with_a_sub_base_closes_in_on_both_effectors():
    """The centroid sub-base converges slowly (linearly); the error must still fall by orders."""
    # base 0 - 1 - 2 (sub-base) - {3 - 4, 5 - 6}
    parents = np.array([-1, 0, 1, 2, 3, 2, 5])
    points = np.array([[0, 0, 0], [0, 0.3, 0], [0, 0.6, 0], [0.2, 0.6, 0], [0.45, 0.6, 0],
                       [-0.2, 0.6, 0], [-0.45, 0.6, 0]], dtype=float)  # fmt: skip
    moved = points.copy()
    moved[1:] = (points[1:] - points[1]) @ rotation_matrices([0, 0, 1], 0.3).T + points[1]
    targets = moved[[4, 6]]  # a rigid turn of the whole upper tree: reachable exactly
    start = float(np.max(np.linalg.norm(points[[4, 6]] - targets, axis=1)))
    result = fabrik(points, parents, [4, 6], targets, tolerance=1e-8, max_iter=2000)
    assert result.residual < 1e-3 * start
    np.testing.assert_allclose(
        _lengths(result.positions, parents), _lengths(points, parents), atol=1e-12
    )


def test_hinge_and_cone_constraints_hold_on_the_returned_points():
    rng = np.random.default_rng(34)
    axis = np.array([0.0, 0.0, 1.0])
    half = 0.4
    for _ in range(30):
        points, parents = _chain(rng, 4)
        target = rng.normal(size=3) * 0.4

        def constrain(i, positions, direction):
            if i == 2:  # hinge at node 1: bone 1->2 in the plane normal to z, angle in [-0.5, 0.5]
                rest = np.array([1.0, 0.0, 0.0])
                angle = float(np.clip(angle_about_axis(axis, rest, direction), -0.5, 0.5))
                return rotation_matrices(axis, angle) @ rest
            if i == 3:  # cone of half-angle 0.4 about the previous bone
                previous = positions[2] - positions[1]
                previous /= np.linalg.norm(previous)
                c = float(np.clip(direction @ previous, -1, 1))
                if np.arccos(c) > half:
                    side = direction - c * previous
                    side /= np.linalg.norm(side)
                    return np.cos(half) * previous + np.sin(half) * side
            return direction

        result = fabrik(points, parents, [4], [target], constrain=constrain, max_iter=100)
        p = result.positions
        bone = (p[2] - p[1]) / np.linalg.norm(p[2] - p[1])
        assert abs(bone @ axis) < 1e-12
        assert abs(angle_about_axis(axis, [1.0, 0.0, 0.0], bone)) <= 0.5 + 1e-12
        nxt = (p[3] - p[2]) / np.linalg.norm(p[3] - p[2])
        assert np.arccos(np.clip(nxt @ bone, -1, 1)) <= half + 1e-9


def test_model_adapter_reports_from_forward_kinematics():
    model = human()
    kin = Kinematics(model)
    rng = np.random.default_rng(35)
    q_true = random_q(model, rng, margin=0.3)
    target = kin.body_poses(q_true)["hand_r"].translation
    solver = FabrikSolver(
        model, [PointTask("hand", "hand_r", target=tuple(target))], kinematics=kin
    )
    result = solver.solve(FrameData(), model.default_q())
    reached = kin.body_poses(result.q)["hand_r"].translation
    assert result.levels[0].objective == pytest.approx(
        float(np.sum((reached - target) ** 2)), rel=1e-9
    )
    assert result.success == (
        np.linalg.norm(reached - target) < np.sqrt(3) * solver.settings.tolerance
    )
    lo, hi = model.q_bounds()
    assert np.all(result.q >= lo - 1e-12) and np.all(result.q <= hi + 1e-12)


def test_refuses_what_it_cannot_express():
    model = human()
    with pytest.raises(UnsupportedProblem, match="'rest'"):
        FabrikSolver(model, [PostureTask("rest")])
    with pytest.raises(UnsupportedProblem, match="one effector point per end body"):
        FabrikSolver(model, [MarkerTask("m", ("RASI", "LASI", "RHEE", "RTOE"))])
    with pytest.raises(UnsupportedProblem, match="lies above"):
        FabrikSolver(model, [PointTask("a", "humerus_r"), PointTask("b", "hand_r")])


def _fixed_root(model):
    root = {c for j in model.joints if j.parent == "ground" for c in j.coordinates}
    return replace(
        model, coordinates=tuple(replace(c, locked=c.name in root) for c in model.coordinates)
    )


@pytest.fixture(scope="module")
def fixed_human():
    model = _fixed_root(human())
    return model, Kinematics(model)


@pytest.fixture(scope="module")
def fixed_leg():
    model = _fixed_root(leg_model())
    return model, Kinematics(model)


@pytest.mark.parametrize(
    ("which", "body", "point"),
    [
        ("leg", "foot", (0.0, 0.0, 0.0)),  # the ankle centre: hip 3 + knee hinge
        ("leg", "foot", (0.17, -0.05, 0.0)),  # the toe: the ankle joins in
        ("human", "hand_r", (0.0, 0.0, 0.0)),  # trunk and arm from the pelvis
        ("human", "foot_r", (0.1, -0.03, 0.0)),  # leg from the pelvis
    ],
)
def test_fk_of_ik_reaches_targets_of_random_in_limit_postures(request, which, body, point):
    model, kin = request.getfixturevalue(f"fixed_{which}")
    solver = FabrikSolver(model, [PointTask("e", body, point)], kinematics=kin)
    effector = kin.point_function(body, point)
    lo, hi = model.q_bounds()
    rng = np.random.default_rng(36)
    reached = 0
    for _ in range(20):
        q_true = random_q(model, rng, margin=0.1)
        q_true[lo >= hi] = model.default_q()[lo >= hi]
        target = effector(q_true).full().ravel()
        result = solver.solve(FrameData(targets={"e": tuple(target)}), model.default_q())
        distance = np.linalg.norm(effector(result.q).full().ravel() - target)
        assert np.all(result.q >= lo - 1e-12) and np.all(result.q <= hi + 1e-12)
        assert result.success == (distance <= np.sqrt(3) * solver.settings.tolerance)
        reached += result.success
    assert reached == 20


def test_without_the_joint_space_finish_success_still_comes_from_forward_kinematics(fixed_leg):
    model, kin = fixed_leg
    settings = FabrikSettings(refine_iterations=0)
    solver = FabrikSolver(model, [PointTask("e", "foot", (0.17, -0.05, 0.0))], settings, kin)
    effector = kin.point_function("foot", (0.17, -0.05, 0.0))
    rng = np.random.default_rng(37)
    for _ in range(5):
        target = effector(random_q(model, rng, margin=0.1)).full().ravel()
        result = solver.solve(FrameData(targets={"e": tuple(target)}), model.default_q())
        distance = np.linalg.norm(effector(result.q).full().ravel() - target)
        assert "refined" not in result.flags
        assert result.success == (distance <= np.sqrt(3) * settings.tolerance)
        assert result.iterations <= settings.max_iter


def test_planar_two_link_from_ground_reaches_targets_across_the_full_turn():
    """Default base: ground (the root joint is a hinge, not a floating base), so the shoulder
    takes part; its range (-pi, pi) is a full turn that the finish wraps across."""
    j1, c1 = joints.hinge("shoulder", "ground", "upper", "shoulder")
    j2, c2 = joints.hinge("elbow", "upper", "fore", "elbow", range=(0.05, 2.8), default=0.5,
                          frame_in_parent=Transform.from_xyz((0.4, 0.0, 0.0)))  # fmt: skip
    model = Model("planar", (Body("upper", 1.0), Body("fore", 1.0)), (j1, j2), c1 + c2)
    kin = Kinematics(model)
    solver = FabrikSolver(model, [PointTask("tip", "fore", (0.3, 0.0, 0.0))], kinematics=kin)
    assert solver.base == "ground"
    effector = kin.point_function("fore", (0.3, 0.0, 0.0))
    rng = np.random.default_rng(38)
    for shoulder in np.concatenate([rng.uniform(-np.pi, np.pi, 15), [3.1, -3.1]]):
        q_true = np.array([shoulder, rng.uniform(0.1, 2.75)])
        target = effector(q_true).full().ravel()
        result = solver.solve(FrameData(targets={"tip": tuple(target)}), model.default_q())
        assert result.success
        np.testing.assert_allclose(result.q, q_true, atol=1e-5)  # the elbow range: one solution
