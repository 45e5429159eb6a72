"""CCD: FK round trips on points and markers, monotone objective, limits, refusals."""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise

import numpy as np
import pytest

from casmocap.errors import UnsupportedProblem
from casmocap.ik.base import Solver
from casmocap.ik.baselines.ccd import CCDSettings, CCDSolver
from casmocap.kinematics import Kinematics
from casmocap.model import Body, Model, joints
from casmocap.model.human import human
from casmocap.model.osim import load_osim
from casmocap.spatial import Transform
from casmocap.tasks import FrameData, MarkerTask, PointTask, PostureTask
from tests._models import leg_model, random_q


def _fixed_root(model):
    root = {c for j in model.joints if j.parent == "ground" for c in j.coordinates}
    return replace(
        model, coordinates=tuple(replace(c, locked=c.name in root) for c in model.coordinates)
    )


@pytest.fixture(scope="module")
def arm():
    model = _fixed_root(human())
    return model, Kinematics(model)


def test_fk_of_ik_reaches_hand_targets(arm):
    model, kin = arm
    rng = np.random.default_rng(21)
    for _ in range(10):
        target = kin.body_poses(random_q(model, rng, margin=0.2))["hand_r"].translation
        solver = CCDSolver(
            model, [PointTask("hand", "hand_r", target=tuple(target))], kinematics=kin
        )
        assert isinstance(solver, Solver)
        result = solver.solve(FrameData(), model.default_q())
        assert result.success, result.status
        reached = kin.body_poses(result.q)["hand_r"].translation
        assert np.linalg.norm(reached - target) < solver.settings.tolerance
        lo, hi = model.q_bounds()
        assert np.all(result.q >= lo - 1e-12) and np.all(result.q <= hi + 1e-12)


def test_fk_of_ik_matches_markers_of_a_leg_with_free_root():
    model = leg_model()
    kin = Kinematics(model)
    settings = CCDSettings(tolerance=1e-5, max_sweeps=3000)
    solver = CCDSolver(model, [MarkerTask("m", model.marker_names)], settings, kin)
    rng = np.random.default_rng(22)
    q_true = random_q(model, rng, margin=0.25)
    start = q_true + rng.normal(scale=0.03, size=model.n_q)
    result = solver.solve(FrameData(dict(zip(model.marker_names, kin.markers(q_true)))), start)
    assert result.success, (result.status, result.iterations)
    rms = np.sqrt(np.mean(np.sum((kin.markers(result.q) - kin.markers(q_true)) ** 2, axis=1)))
    assert rms < 1e-5


def test_each_sweep_never_increases_the_objective(arm):
    model, kin = arm
    rng = np.random.default_rng(23)
    target = kin.body_poses(random_q(model, rng))["hand_l"].translation + np.array([0.4, 0.3, 0.0])
    tasks = [PointTask("hand", "hand_l", target=tuple(target))]
    objectives = []
    for sweeps in range(1, 8):
        solver = CCDSolver(model, tasks, CCDSettings(max_sweeps=sweeps, min_improvement=0.0), kin)
        objectives.append(solver.solve(FrameData(), model.default_q()).levels[0].objective)
    assert all(b <= a + 1e-15 for a, b in pairwise(objectives))


def test_missing_markers_are_ignored():
    model = leg_model()
    kin = Kinematics(model)
    rng = np.random.default_rng(24)
    q_true = random_q(model, rng, margin=0.25)
    markers = dict(zip(model.marker_names, kin.markers(q_true)))
    markers["TOE"] = np.full(3, np.nan)
    solver = CCDSolver(
        model,
        [MarkerTask("m", model.marker_names)],
        CCDSettings(tolerance=1e-4, max_sweeps=3000),
        kin,
    )
    result = solver.solve(FrameData(markers), q_true + 0.02)
    assert np.isfinite(result.q).all()
    assert result.levels[0].objective < 1e-7 * len(markers)


def test_refuses_what_it_cannot_express(data_dir):
    model = leg_model()
    with pytest.raises(UnsupportedProblem, match="'rest'"):
        CCDSolver(model, [PostureTask("rest")])
    gait = load_osim(data_dir / "osim-gait2392-walk" / "subject01_simbody.osim")
    with pytest.raises(UnsupportedProblem, match="knee_r"):
        CCDSolver(gait, [PointTask("heel", "calcn_r")])


def _reference_sweep(solver: CCDSolver, q, targets, weights):
    """One CCD sweep by definition: every axis update from the forward kinematics of the current q."""
    q = q.copy()
    axes = solver.axes
    for j in range(axes.size - 1, -1, -1):
        moved = solver._moves_point[j] & (weights > 0)
        if not solver._active[j] or not moved.any():
            continue
        directions, pivots = (np.asarray(a).T for a in axes.function(q))
        points = np.array([solver.kin.point_function(e.body, e.point)(q).full().ravel()
                           for e in solver.effectors])  # fmt: skip
        n, c, i = directions[j], pivots[j], axes.q_indices[j]
        if axes.is_rotation[j]:
            u, v = points[moved] - c, targets[moved] - c
            delta = np.arctan2(weights[moved] @ (np.cross(u, v) @ n),
                               weights[moved] @ (np.sum(u * v, 1) - (u @ n) * (v @ n)))  # fmt: skip
        else:
            delta = weights[moved] @ ((targets[moved] - points[moved]) @ n) / weights[moved].sum()
        q[i] = np.clip(q[i] + delta, solver.lower[i], solver.upper[i])
    return q


def test_compiled_sweep_equals_the_sweep_by_definition():
    model = leg_model()  # free root: translation and rotation axes
    kin = Kinematics(model)
    solver = CCDSolver(model, [MarkerTask("m", model.marker_names)], kinematics=kin)
    rng = np.random.default_rng(25)
    for _ in range(3):
        q_true = random_q(model, rng, margin=0.25)
        targets = kin.markers(q_true)
        weights = rng.uniform(0.5, 2.0, len(targets))
        weights[rng.integers(len(targets))] = 0.0  # a missing marker
        start = np.clip(q_true + rng.normal(scale=0.2, size=model.n_q), *model.q_bounds())
        solver._sweep.set_task(targets, weights)
        q_next, objective = solver._sweep(start)
        np.testing.assert_allclose(q_next, _reference_sweep(solver, start, targets, weights),
                                   atol=1e-10)  # fmt: skip
        expected = weights @ np.sum((kin.markers(q_next) - targets) ** 2, axis=1)
        np.testing.assert_allclose(objective, expected, rtol=1e-10, atol=1e-15)


def test_full_turn_hinge_wraps_instead_of_stopping_at_pi():
    """A shoulder hinge with the default range (-pi, pi) reaches a target behind it by turning
    through +-pi; a limited shoulder stops at its limit and does not claim success."""
    for shoulder_range, target_angle in (((-np.pi, np.pi), 3.0), ((-1.0, 1.0), 2.5)):
        j1, c1 = joints.hinge("shoulder", "ground", "upper", "shoulder", range=shoulder_range)
        j2, c2 = joints.hinge("elbow", "upper", "fore", "elbow", range=(0.05, 2.8), default=0.5,
                              frame_in_parent=Transform.from_xyz((0.4, 0.0, 0.0)))  # fmt: skip
        model = Model("planar", (Body("upper", 1.0), Body("fore", 1.0)), (j1, j2), c1 + c2)
        kin = Kinematics(model)
        effector = kin.point_function("fore", (0.3, 0.0, 0.0))
        target = effector(np.array([target_angle, 1.0])).full().ravel()
        task = PointTask("tip", "fore", (0.3, 0.0, 0.0), target=tuple(target))
        result = CCDSolver(model, [task], kinematics=kin).solve(
            FrameData(),
            np.array([-2.5, 0.5]),  # turning through 0 would be the long way round
        )
        distance = np.linalg.norm(effector(result.q).full().ravel() - target)
        assert result.success == (distance <= 1e-6)
        lo, hi = model.q_bounds()
        assert np.all(result.q >= lo - 1e-12) and np.all(result.q <= hi + 1e-12)
        if shoulder_range[1] > 3.0:
            assert result.success
        else:
            assert not result.success and "limit_active" in result.flags
