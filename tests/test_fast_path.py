"""The hierarchical Newton fast path on real residuals, with level-0 constraints, single-threaded.

Properties, not golden numbers: on a model that does not fit its markers (an Arnold2013 subject's
markers on the unscaled generic model, about 3 cm marker RMS) the fast path converges without
IPOPT and reaches IPOPT's optimum or better; the default hierarchy's lower level leaves the marker
objective at the single level's optimum; point constraints and inequalities hold; the curvature
matches finite differences; the figures do not depend on the BLAS thread count.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from _models import beyond_limits, leg_model, random_q

from casmocap.hierarchy import (
    HardConstraints,
    Hierarchy,
    Inequality,
    Level,
    default_marker_hierarchy,
    pelvis_feet_hierarchy,
    single_level,
)
from casmocap.ik._hierarchical_step import LinearisedLevel, hierarchical_step
from casmocap.ik.gauss_newton import HierarchicalGaussNewton
from casmocap.ik.lexicographic import LexicographicSolver
from casmocap.io import read_markers
from casmocap.io.opensim_setup import read_ik_setup
from casmocap.kinematics import Kinematics
from casmocap.model.osim import load_osim
from casmocap.reconstruct import TrialReconstructor
from casmocap.tasks import MarkerTask, frame_data_from_markers
from casmocap.threads import blas_threads, single_threaded

N_FRAMES = 25


@pytest.fixture(scope="module")
def generic(data_dir):
    folder = data_dir / "nimble-arnold2013-synthetic"
    model = load_osim(folder / "unscaled_generic.osim")
    markers = read_markers(folder / "subject01" / "trials" / "walk2" / "markers.trc")
    used = [m for m in model.marker_names if m in markers.names]
    return model, markers.slice_time(None, float(markers.times[N_FRAMES - 1])), used


def test_fast_path_on_real_residuals_needs_no_fallback_and_reaches_ipopts_optimum(generic):
    model, markers, used = generic
    h = single_level(model, used)
    fast = TrialReconstructor(model, h).run(markers)
    slow = TrialReconstructor(model, h, method="ipopt").run(markers)
    rms = np.array([r.marker_rms_mm for r in fast.records])
    assert np.all(rms > 10.0)  # the generic model leaves centimetre residuals on every frame
    assert all(r.success and "fallback" not in r.flags for r in fast.records)
    f_fast = np.array([r.objectives[0] for r in fast.records])
    f_slow = np.array([r.objectives[0] for r in slow.records])
    assert np.all(f_fast <= f_slow * (1 + 1e-9))
    np.testing.assert_allclose(fast.q, slow.q, atol=1e-4)


def test_default_hierarchy_does_not_spend_the_marker_levels_tolerance(generic):
    """Hold-posture acts only where the markers leave freedom: F_1 stays at the single level's."""
    model, markers, used = generic
    one = TrialReconstructor(model, single_level(model, used)).run(markers)
    two = TrialReconstructor(model, default_marker_hierarchy(model, used)).run(markers)
    assert all("fallback" not in r.flags for r in two.records)
    f_one = np.array([r.objectives[0] for r in one.records])
    f_two = np.array([r.objectives[0] for r in two.records])
    # the level's tolerance would allow 1e-4 relative; the fast path keeps the optimum
    np.testing.assert_allclose(f_two, f_one, rtol=1e-10)


def test_pelvis_feet_frames_against_joint_limits_end_at_ipopts_optimum(data_dir):
    """An Arnold2013 subject's markers on the generic model, pelvis and feet first: where the
    legs press against their limits (frames 35-42 of subject02's walk, limits active), IPOPT per
    level started from each fast-path solution finds no lower level-1 objective (with bounds
    held all at once and never released, the fast path stopped short on 6 of these frames)."""
    from casmocap.tasks import FrameData, MarkerPositions

    folder = data_dir / "nimble-arnold2013-synthetic"
    model = load_osim(folder / "unscaled_generic.osim")
    markers = read_markers(folder / "subject02" / "trials" / "walk2" / "markers.trc")
    markers = markers.slice_time(None, float(markers.times[42]))
    used = [m for m in model.marker_names if m in markers.names]
    driver = TrialReconstructor(model, pelvis_feet_hierarchy(model, used))
    result = driver.run(markers)
    positions = markers.select(model.marker_names).positions
    index = {m: k for k, m in enumerate(model.marker_names)}
    judge = driver.solver._ipopt_solver()
    limited = 0
    for i in range(35, 43):
        assert result.records[i].success and "fallback" not in result.records[i].flags
        limited += "limit_active" in result.records[i].flags
        frame = FrameData(MarkerPositions(index, positions[i]), {}, result.q[i - 1])
        judge.reset_warm_start()
        judged = judge.solve(frame, result.q[i])
        f_fast, f_judged = driver.solver.objectives(result.q[i], frame)[0], driver.solver.objectives(judged.q, frame)[0]
        assert f_fast <= f_judged * (1 + 1e-6), (i, f_fast, f_judged)
    assert limited == 8


def test_a_direction_the_higher_level_curves_along_stays_with_it():
    """Level 1 (one residual, two variables) sees only q0 + q1 to first order, but its residual
    curvature makes its objective curve along q0 - q1 too: that direction is level 1's (its
    Newton step there), not free for level 2, which would raise level 1 at second order."""
    r1 = np.array([0.3])
    j1 = np.array([[1.0, 1.0]])
    s1 = np.diag([0.2, 0.2])  # sum_i r_i hess(r_i): positive along q0 - q1
    top = LinearisedLevel(r1, j1, curvature=s1)
    low = LinearisedLevel(np.array([0.0, 0.0]) - np.array([1.0, -1.0]), np.eye(2))  # wants +1, -1
    free = np.ones(2, dtype=bool)
    # a rank deficiency in the observed variables (no zero column): the eigendecomposition path
    dq = hierarchical_step([top, low], free, np.zeros(2), 0.0, 1e-7)
    newton = -np.linalg.solve(j1.T @ j1 + s1, j1.T @ r1)  # level 1's own Newton step
    np.testing.assert_allclose(dq, newton, atol=1e-12)
    # without the curvature (Gauss-Newton, an exact fit) q0 - q1 is level 1's null space: level 2's
    gauss = hierarchical_step([LinearisedLevel(r1, j1), low], free, np.zeros(2), 0.0, 1e-7)
    assert gauss[0] - gauss[1] == pytest.approx(2.0)
    assert gauss[0] + gauss[1] == pytest.approx(-0.3)


def test_a_step_under_active_rows_is_the_constrained_least_squares_step():
    """Active level-0 rows (a contact) on some variables; level 1 sees every variable but one,
    which the rows do not involve either: level 1's step is the rows-constrained least-squares
    step (the KKT system), with or without its curvature, and the unseen variable is level 2's."""
    rng = np.random.default_rng(3)
    n = 6
    j1 = rng.normal(size=(9, n))
    j1[:, 5] = 0.0  # level 1 does not see q5
    r1 = rng.normal(size=9)
    rows = np.zeros((2, n))
    rows[:, :3] = rng.normal(size=(2, 3))  # the rows involve q0..q2 only
    rhs = rng.normal(size=2)
    low = LinearisedLevel(np.full(n, -0.7), np.eye(n))  # wants every variable at +0.7
    free = np.ones(n, dtype=bool)
    s1 = np.zeros((n, n))
    s1[:5, :5] = 0.05 * np.eye(5)  # positive curvature on what level 1 sees
    for curvature in (None, s1):
        top = LinearisedLevel(r1, j1, curvature=curvature)
        dq = hierarchical_step([top, low], free, np.zeros(n), 0.0, 1e-7, rows, rhs)
        h = j1.T @ j1 + (0.0 if curvature is None else curvature)
        seen = slice(0, 5)
        kkt = np.block([[h[seen, seen], rows[:, seen].T], [rows[:, seen], np.zeros((2, 2))]])
        expected = np.linalg.solve(kkt, np.concatenate([-j1[:, seen].T @ r1, rhs]))[:5]
        np.testing.assert_allclose(dq[:5], expected, atol=1e-10)
        assert dq[5] == pytest.approx(0.7)  # level 2's, in level 1's null space
        np.testing.assert_allclose(rows @ dq, rhs, atol=1e-12)


def test_pelvis_feet_first_converges_where_the_knees_are_straight(data_dir):
    """Gait2392 walk, stance frames with straight knees: the feet and pelvis markers barely fix
    the leg's flexion chain, the residuals' curvature does. The fast path converges in a few
    iterations without IPOPT and keeps the first level at its optimum (IPOPT's or better)."""
    folder = data_dir / "osim-gait2392-walk"
    model = load_osim(folder / "subject01_simbody.osim")
    markers = read_markers(folder / "subject01_walk1.trc").slice_time(0.5, 0.7)
    h = pelvis_feet_hierarchy(model, [m for m in model.marker_names if m in markers.names])
    fast = TrialReconstructor(model, h).run(markers)
    slow = TrialReconstructor(model, h, method="ipopt").run(markers)
    assert all(r.success and "fallback" not in r.flags for r in fast.records)
    assert max(r.iterations for r in fast.records[1:]) <= 12  # the first frame includes the root fit
    f_fast = np.array([r.objectives[0] for r in fast.records])
    f_slow = np.array([r.objectives[0] for r in slow.records])
    assert np.all(f_fast <= f_slow * (1 + 1e-6))


def test_curvature_equals_finite_differences_of_the_jacobian(generic):
    model, markers, used = generic
    solver = HierarchicalGaussNewton(model, single_level(model, used))
    frame = frame_data_from_markers(markers.names, markers.positions[3])
    from casmocap.hierarchy import task_parameters

    p = task_parameters(model, solver.hierarchy, frame)
    q = model.default_q() + np.random.default_rng(2).normal(0, 0.05, model.n_q)
    point = solver._evaluate(q, p)
    u = point.levels[0].residual
    curvature = solver._curv_fn(q, p, u)[0]
    h = 1e-6
    for j in np.random.default_rng(3).choice(model.n_q, 6, replace=False):
        e = np.zeros(model.n_q)
        e[j] = h
        jp = solver._evaluate(q + e, p).levels[0].jacobian
        jm = solver._evaluate(q - e, p).levels[0].jacobian
        column = (jp - jm).T @ u / (2 * h)
        np.testing.assert_allclose(curvature[:, j], column, atol=1e-6 * max(1.0, np.abs(column).max()))


def test_point_constraints_are_held_on_the_fast_path(data_dir):
    folder = data_dir / "osim-core-ik-tests"
    setup = read_ik_setup(folder / "setup_ik_abdbonepin.xml")
    model = load_osim(setup.model_file)
    markers = read_markers(setup.marker_file)
    used = [m for m in model.marker_names if m in markers.names]
    markers = markers.slice_time(None, float(markers.times[4]))
    h = single_level(model, used)
    fast = TrialReconstructor(model, h).run(markers)
    slow = TrialReconstructor(model, h, method="ipopt").run(markers)
    assert all(r.success and "fallback" not in r.flags for r in fast.records)
    residual = np.asarray(Kinematics(model).point_constraint_residuals.map(len(fast.q))(fast.q.T))
    assert np.abs(residual).max() <= 1e-9
    f_fast = np.array([r.objectives[0] for r in fast.records])
    f_slow = np.array([r.objectives[0] for r in slow.records])
    assert np.all(f_fast <= f_slow * (1 + 1e-7))


def _toe_height(kin: Kinematics, q: ca.SX) -> ca.SX:
    return kin.marker_positions(q)[kin.model.marker_names.index("TOE"), 1]


def test_inequalities_are_held_on_the_fast_path_and_match_ipopt():
    """A floor under the toe: markers that put the toe below it leave the constraint active."""
    model = leg_model()
    kin = Kinematics(model)
    rng = np.random.default_rng(4)
    floor = Inequality("toe_above", _toe_height, lower=0.0)
    h = Hierarchy(
        (Level((MarkerTask("markers", model.marker_names),)),),
        HardConstraints(inequalities=(floor,)),
    )
    fast = HierarchicalGaussNewton(model, h, kinematics=kin)
    slow = LexicographicSolver(model, h, kinematics=kin)
    toe = model.marker_names.index("TOE")
    active = 0
    for _ in range(5):
        q_true = random_q(model, rng)
        pos = kin.markers(q_true) + rng.normal(0, 2e-3, (len(model.markers), 3))
        pos[:, 1] -= pos[toe, 1] + 0.03  # the measured toe 3 cm below the floor
        frame = frame_data_from_markers(model.marker_names, pos)
        a, b = fast.solve(frame, q_true), slow.solve(frame, q_true)
        assert a.success and "fallback" not in a.flags
        height = kin.markers(a.q)[toe, 1]
        assert height >= -1e-9
        active += height < 1e-6
        assert a.objectives[0] <= b.objectives[0] * (1 + 1e-6) + 1e-12
        np.testing.assert_allclose(a.q, b.q, atol=1e-4)
    assert active == 5


def test_single_threaded_limits_blas():
    with single_threaded():
        assert blas_threads() == 1


def test_nested_single_threaded_keeps_the_limit_until_the_outer_one_ends():
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        with single_threaded():
            with single_threaded():
                assert blas_threads() == 1
            assert blas_threads() == 1  # the inner exit does not lift the outer limit
        assert blas_threads() == before


_THREADS_SCRIPT = """
import json, sys
import numpy as np
from casmocap.model.human import human
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import add_noise, markers_from_motion, walking
model = human()
motion = walking(model, 12, 100.0, 1.2, np.random.default_rng(0))
markers = add_noise(markers_from_motion(model, motion), 0.004, np.random.default_rng(1))[0]
result = TrialReconstructor(model).run(markers)
print(json.dumps({"q": result.q.tolist(), "iterations": [r.iterations for r in result.records]}))
"""


def test_results_do_not_depend_on_the_blas_thread_count(repo_root):
    runs = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        done = subprocess.run(
            [sys.executable, "-c", _THREADS_SCRIPT], capture_output=True, text=True, env=env,
            cwd=repo_root, check=True,
        )
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert runs[0]["iterations"] == runs[1]["iterations"]
    assert np.array_equal(np.array(runs[0]["q"]), np.array(runs[1]["q"]))


def test_the_stopping_rule_trusts_one_ratio_only_when_it_is_newtons_and_nothing_shortened_the_step():
    """The distance to the limit estimated from the steps' contraction: two ratios below 0.1 and
    0.5, or one (the frame's second step) below 0.01 where nothing can have shortened the step;
    a slower single contraction, or one from a step a bound or a contact may have cut, is no
    evidence."""
    from casmocap.ik.gauss_newton import _within_tolerance

    inf = np.inf
    assert _within_tolerance(2e-6, [inf, 2e-3], 1e-8, single=True)  # 1e-3: Newton near an exact fit
    assert not _within_tolerance(2e-6, [inf, 2e-3], 1e-8, single=False)  # a contact may have cut it
    assert not _within_tolerance(2e-5, [inf, 1e-3], 1e-8, single=True)  # 2e-2: too slow for one ratio
    assert not _within_tolerance(1e-5, [inf, 2e-3], 1e-8, single=True)  # fast, but the tail is above tol
    assert _within_tolerance(1e-8, [1e-3, 2e-6], 1e-8)  # two ratios, 2e-3 then 5e-3
    assert not _within_tolerance(1e-8, [3e-6, 2e-6], 1e-8)  # the step before did not contract
    assert not _within_tolerance(2e-6, [inf, inf], 1e-8, single=True)  # no step before


def test_an_exact_fit_ends_in_two_steps_without_losing_the_truth(data_dir):
    """Arnold2013 subject01's markers on its own model, frame after frame from the last postures:
    once the start extrapolates the motion, every frame ends after its second step (the steps go
    2e-3, 2e-6 rad: the third would be below step_tol), the truth recovered to 1e-8 deg."""
    from casmocap.fk import q_from_motion
    from casmocap.io import read_motion

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc")
    recon = TrialReconstructor(model).run(walk, end=float(walk.times[40]))
    iterations = [r.iterations for r in recon.records]
    assert iterations[5:] == [2] * (len(iterations) - 5) and max(iterations[1:5]) <= 3
    motion = read_motion(folder / "coordinates.sto", rotational=model)
    truth = q_from_motion(model, motion)
    idx = [int(np.argmin(np.abs(motion.times - t))) for t in walk.times[: len(recon.q)]]
    rot = [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational]
    assert np.degrees(np.abs(recon.q[:, rot] - truth[idx][:, rot])).max() < 1e-8


def test_bounds_the_levels_pull_back_inside_are_released():
    """Markers of postures beyond two to five joint limits at once (about 3-10 cm residuals):
    the step with every variable free leaves more bounds than the optimum holds, and a variable
    held on its bound together with another may be pulled back inside once the other is held
    (the multiplier of its bound has the wrong sign). On every frame the fast path must end where
    IPOPT started from its own solution finds no lower marker objective, and hold only bounds
    whose multipliers push outwards (before bounds were released and joined one at a time, it
    stopped short on about a quarter of such frames, by up to 16 %), without IPOPT (with residuals
    of several centimetres Gauss-Newton converges linearly: 3 of these frames went to IPOPT before
    a positive definite Newton model was allowed where a frame converges linearly)."""
    model = leg_model()
    kin = Kinematics(model)
    rng = np.random.default_rng(5)
    h = Hierarchy((Level((MarkerTask("markers", model.marker_names),)),))
    fast = HierarchicalGaussNewton(model, h, kinematics=kin)
    judge = LexicographicSolver(model, h, kinematics=kin)
    lo, hi = model.q_bounds()
    held = 0
    for _ in range(40):
        q_true, start = beyond_limits(model, rng)
        pos = kin.markers(q_true) + rng.normal(0, 2e-3, (len(model.markers), 3))
        frame = frame_data_from_markers(model.marker_names, pos)
        a = fast.solve(frame, start)
        assert a.success and "fallback" not in a.flags
        judge.reset_warm_start()
        b = judge.solve(frame, a.q)
        assert a.objectives[0] <= b.objectives[0] * (1 + 1e-6) + 1e-12, (a.objectives[0], b.objectives[0])

        eye = np.eye(model.n_q) * 1e-7
        gradient = np.array([(np.sum((kin.markers(a.q + e) - pos) ** 2) - np.sum((kin.markers(a.q - e) - pos) ** 2)) / 2e-7
                             for e in eye])
        at_lo, at_hi = a.q <= lo, a.q >= hi
        scale = float(np.max(np.abs(gradient)))
        assert np.all(gradient[at_lo] >= -1e-6 * scale) and np.all(gradient[at_hi] <= 1e-6 * scale)
        held += int(at_lo.sum() + at_hi.sum())
    assert held >= 40


def test_variables_held_on_their_bounds_start_the_next_step_held(data_dir, step_counter, cold_bounds):
    """Arnold2013 subject02 on the generic model keeps joints on their limits on every frame:
    the variables the last step held on their bounds, still there, start the next step held,
    instead of a first pass with them free finding that its step takes them out (a second pass
    on nearly every step). The same postures and objectives with fewer step computations."""
    folder = data_dir / "nimble-arnold2013-synthetic"
    model = load_osim(folder / "unscaled_generic.osim")
    markers = read_markers(folder / "subject02" / "trials" / "walk2" / "markers.trc")
    markers = markers.slice_time(None, float(markers.times[N_FRAMES - 1]))
    h = single_level(model, [m for m in model.marker_names if m in markers.names])
    calls = step_counter
    results, counts = [], []
    for warm in (True, False):
        if not warm:
            cold_bounds("_bounded_step")
        calls[0] = 0
        results.append(TrialReconstructor(model, h).run(markers))
        counts.append(calls[0])
    assert all("limit_active" in r.flags for r in results[0].records)
    assert all(r.success and "fallback" not in r.flags for result in results for r in result.records)
    np.testing.assert_allclose(np.degrees(results[0].q), np.degrees(results[1].q), atol=1e-6)
    np.testing.assert_allclose([r.objectives for r in results[0].records], [r.objectives for r in results[1].records],
                               rtol=1e-9)
    assert counts[0] < 0.8 * counts[1], counts


def test_a_steps_resolves_on_the_same_rows_reuse_its_projections_and_give_the_same_step():
    """The step with held rows is solved again on the same rows (with the constraints'
    curvature): each level's projection on the rows' null space and its Cholesky test are kept
    from the first solve (``RowSpace.memo``). The re-solve must equal, bit for bit, the same
    solve on a row space computed afresh, for a level that takes its Newton step and one that
    falls back, with and without a second level."""
    from dataclasses import replace

    from casmocap.ik._hierarchical_step import row_space

    rng = np.random.default_rng(7)
    n = 12
    for trial in range(20):
        levels = []
        for m in (12, 6):
            jac = rng.normal(size=(m, n))
            if not levels:
                jac[:, 9:] = 0.0  # level 1 leaves three variables to level 2
            s = rng.normal(size=(n, n)) * (0.05 if trial % 2 else 2.0)  # mild or strong curvature
            if not levels:
                s[9:, :] = s[:, 9:] = 0.0
            levels.append(LinearisedLevel(rng.normal(size=m), jac, curvature=s + s.T))
        free = np.ones(n, dtype=bool)
        free[rng.integers(9)] = False
        dq0 = np.zeros(n)
        rows = rng.normal(size=(2, n))
        rows[:, 6:] = 0.0  # the rows involve the first six: the others stay coordinate axes
        rhs = rng.normal(size=2) * 0.01
        space = row_space(free, dq0, 1e-9, rows, rhs)
        first = hierarchical_step(levels, free, dq0, 1e-3, 1e-9, rows=space)
        assert space.memo  # the first solve left its projections
        c = rng.normal(size=(n, n)) * 0.1
        coupled = [replace(levels[0], coupling=c + c.T), *levels[1:]]
        c[9:, :] = c[:, 9:] = 0.0
        coupled = [replace(levels[0], coupling=c + c.T), *levels[1:]]
        for k in (1, 2):
            again = hierarchical_step(coupled[:k], free, dq0, 1e-3, 1e-9, rows=space)
            fresh = hierarchical_step(coupled[:k], free, dq0, 1e-3, 1e-9, rows=row_space(free, dq0, 1e-9, rows, rhs))
            np.testing.assert_array_equal(again, fresh)
        np.testing.assert_array_equal(first, hierarchical_step(levels, free, dq0, 1e-3, 1e-9,
                                                               rows=row_space(free, dq0, 1e-9, rows, rhs)))
