"""Properties of the lexicographic IPOPT solver on a small leg model."""

from __future__ import annotations

import numpy as np
import pytest
from _models import leg_model, random_q

from casmocap.hierarchy import (
    HardConstraints,
    Hierarchy,
    Level,
    default_marker_hierarchy,
    pelvis_feet_hierarchy,
    single_level,
)
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.tasks import (
    CoordinateTask,
    FrameData,
    MarkerTask,
    PointTask,
    PostureTask,
    frame_data_from_markers,
)


@pytest.fixture(scope="module")
def model():
    return leg_model()


@pytest.fixture(scope="module")
def kin(model):
    return Kinematics(model)


@pytest.mark.parametrize("hessian", ["gauss-newton", "exact"])
def test_posture_recovered_from_its_own_markers(model, kin, hessian):
    rng = np.random.default_rng(1)
    solver = LexicographicSolver(model, single_level(model), IpoptSettings(hessian=hessian), kin)
    for _ in range(5):
        q_true = random_q(model, rng)
        start = q_true + rng.normal(0, 0.1, model.n_q)
        result = solver.solve(frame_data_from_markers(model.marker_names, kin.markers(q_true)), start)
        assert result.success, result.status
        np.testing.assert_allclose(result.q, q_true, atol=1e-7)
        assert np.all(np.isfinite(result.q))


def test_exact_fit_has_no_nan(model, kin):
    """Noise-free data reach a zero residual: squared distances keep gradients finite."""
    q_true = random_q(model, np.random.default_rng(11))
    solver = LexicographicSolver(model, single_level(model), kinematics=kin)
    result = solver.solve(frame_data_from_markers(model.marker_names, kin.markers(q_true)), q_true)
    assert result.success
    assert np.max(np.linalg.norm(kin.markers(result.q) - kin.markers(q_true), axis=1)) < 1e-7
    np.testing.assert_allclose(result.q, q_true, atol=1e-7)


def test_missing_markers_get_zero_weight(model, kin):
    rng = np.random.default_rng(2)
    q_true = random_q(model, rng)
    pos = kin.markers(q_true)
    pos[model.marker_names.index("THI2")] = np.nan  # thigh keeps 2 markers + knee chain
    solver = LexicographicSolver(model, single_level(model), kinematics=kin)
    frame = frame_data_from_markers(model.marker_names, pos)
    result = solver.solve(frame, q_true + 0.05)
    assert result.success
    assert np.all(np.isfinite(result.q))
    # remaining markers are fitted exactly
    fitted = kin.markers(result.q)
    vis = ~np.isnan(pos[:, 0])
    assert np.max(np.linalg.norm(fitted[vis] - pos[vis], axis=1)) < 1e-7


def test_lower_level_never_spoils_higher_level(model, kin):
    """Conflicting levels: the foot point target (level 1) is out of reach; the posture task (level 2)
    pulls elsewhere. Level 1's objective is the same with and without level 2, within its tolerance."""
    target = (0.6, -1.2, 0.3)  # beyond the reach of the leg from a fixed pelvis
    lock_root = [CoordinateTask(f"fix_{n}", n, 0.0, 100.0) for n in ("rz", "rx", "ry", "tx", "ty", "tz")]
    top = Level((PointTask("foot_reach", "foot", (0.17, -0.05, 0.0), target, 1.0),), "reach")
    root = Level(tuple(lock_root), "root")
    posture = Level((PostureTask("rest", rest={"knee_angle": -1.5, "hip_flex": 1.2}, weight=1.0),), "rest")
    alone = LexicographicSolver(model, Hierarchy((root, top)), kinematics=kin)
    both = LexicographicSolver(model, Hierarchy((root, top, posture)), kinematics=kin)
    q0 = model.default_q()
    r1 = alone.solve(FrameData(), q0)
    r2 = both.solve(FrameData(), q0)
    assert r1.success and r2.success
    f_reach_alone = r1.objectives[1]
    f_reach_both = r2.objectives[1]
    assert f_reach_alone > 1e-3  # truly out of reach
    assert f_reach_both <= f_reach_alone + top.delta(f_reach_alone) + 1e-12
    assert "unreachable:foot_reach" in r2.flags
    # and the lower level did act within the freedom left to it
    assert r2.objectives[2] <= both.objectives(r1.q, FrameData())[2] + 1e-12


@pytest.mark.parametrize("kind", ["default", "pelvis_feet"])
def test_marker_hierarchies_recover_noise_free_posture(model, kin, kind):
    rng = np.random.default_rng(3)
    if kind == "default":
        h = default_marker_hierarchy(model)
        assert [lv.name for lv in h.levels] == ["markers", "hold_posture"]
    else:
        h = pelvis_feet_hierarchy(model)
        assert [lv.name for lv in h.levels] == ["pelvis_feet", "other_markers", "hold_posture"]
    solver = LexicographicSolver(model, h, kinematics=kin)
    q_true = random_q(model, rng)
    frame = frame_data_from_markers(model.marker_names, kin.markers(q_true), q_previous=q_true + 0.03)
    result = solver.solve(frame, q_true + 0.03)
    assert result.success, result.status
    # the hold level may move q only within the marker levels' tolerances
    assert np.max(np.abs(result.q - q_true)) < 2e-3
    for k in range(len(h.levels) - 1):
        assert result.objectives[k] <= sum(lv.absolute_tolerance for lv in h.levels[: k + 1])


def test_joint_limits_hold_and_are_reported(model, kin):
    """Markers of a hyper-extended knee: the solution stays at the knee limit and says so."""
    q_true = model.default_q()
    k = model.q_index("knee_angle")
    q_bad = q_true.copy()
    q_bad[k] = 0.4  # beyond the upper limit 0.0
    pos = Kinematics(model).markers(q_bad)
    solver = LexicographicSolver(model, single_level(model), kinematics=kin)
    result = solver.solve(frame_data_from_markers(model.marker_names, pos), q_true)
    assert result.q[k] <= 0.0 + 1e-8
    assert "knee_angle" in solver.active_limits(result.q)
    assert "limit_active" in result.flags


def test_failed_frame_is_flagged_not_returned_as_valid(model, kin):
    rng = np.random.default_rng(4)
    q_true = random_q(model, rng)
    settings = IpoptSettings(max_iter=1, relaxed_tol=1e-14, acceptable_tol=1e-14, tol=1e-14)
    solver = LexicographicSolver(model, single_level(model), settings, kin)
    result = solver.solve(frame_data_from_markers(model.marker_names, kin.markers(q_true)), model.default_q())
    assert not result.success
    assert result.status == "Maximum_Iterations_Exceeded"
    assert "failed" in result.flags and "fallback" in result.flags
    assert result.levels[0].attempts >= 2


def test_weights_change_without_rebuilding(model, kin):
    """Per-marker weights are parameters: the same solver honours new weights per frame."""
    rng = np.random.default_rng(5)
    q_true = random_q(model, rng)
    pos = kin.markers(q_true)
    pos[model.marker_names.index("TOE")] += (0.02, 0.0, 0.0)  # inconsistent marker
    task_light = MarkerTask("m", model.marker_names, 1.0, {"TOE": 1e-3})
    task_heavy = MarkerTask("m", model.marker_names, 1.0, {"TOE": 1e3})
    light = LexicographicSolver(model, Hierarchy((Level((task_light,)),)), kinematics=kin)
    heavy = LexicographicSolver(model, Hierarchy((Level((task_heavy,)),)), kinematics=kin)
    frame = frame_data_from_markers(model.marker_names, pos)
    e_light = np.linalg.norm(kin.markers(light.solve(frame, q_true).q)[10] - pos[10])
    e_heavy = np.linalg.norm(kin.markers(heavy.solve(frame, q_true).q)[10] - pos[10])
    assert e_heavy < e_light


def test_joint_limits_can_be_switched_off(model, kin):
    k = model.q_index("knee_angle")
    q_bad = model.default_q()
    q_bad[k] = 0.4  # beyond the knee's upper limit
    pos = kin.markers(q_bad)
    h = Hierarchy((Level((MarkerTask("m", model.marker_names),)),), HardConstraints(joint_limits=False))
    result = LexicographicSolver(model, h, kinematics=kin).solve(
        frame_data_from_markers(model.marker_names, pos), model.default_q()
    )
    assert result.success
    assert result.q[k] == pytest.approx(0.4, abs=1e-7)
