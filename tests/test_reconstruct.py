"""Whole trials on the built-in human: the faults of RELIABILITY.md that concern IK.

Each test injects a fault into synthetic data with known ground truth and checks either a flag in
the per-frame record or a typed error.
"""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.errors import MarkerError
from casmocap.fk import q_from_motion
from casmocap.hierarchy import Hierarchy, Level
from casmocap.ik.gauss_newton import GaussNewtonSettings
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.io import read_markers, write_markers
from casmocap.kinematics import Kinematics
from casmocap.model.human import PELVIS_FEET_MARKERS, human
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import add_gap, add_noise, markers_from_motion, walking
from casmocap.tasks import CenterOfMassTask, MarkerTask, PointTask, PostureTask


@pytest.fixture(scope="module")
def model():
    return human()


@pytest.fixture(scope="module")
def trial(model):
    motion = walking(model, 16, 100.0, 1.2, np.random.default_rng(0))
    return motion, markers_from_motion(model, motion)


@pytest.fixture(scope="module")
def reconstructor(model):
    return TrialReconstructor(model, method="gauss-newton")


def _angle_error_deg(model, q, truth):
    rot = np.array([model.coordinate(n).is_rotational for n in model.q_names])
    return np.degrees(np.abs(q - q_from_motion(model, truth))[:, rot])


def test_noise_free_trial_is_recovered(model, trial, reconstructor):
    truth, markers = trial
    result = reconstructor.run(markers)
    assert result.success_rate == 1.0
    assert np.max(_angle_error_deg(model, result.q, truth)) < 1e-3
    assert all(r.marker_max_mm < 1e-3 for r in result.records)


def test_ipopt_and_gauss_newton_paths_agree_on_noisy_data(model, trial):
    _truth, markers = trial
    noisy, _ = add_noise(markers, 1e-3, np.random.default_rng(1))
    short = MarkerTrajectories(noisy.names, noisy.times[:4], noisy.positions[:4])
    a = TrialReconstructor(model, method="ipopt").run(short)
    b = TrialReconstructor(model, method="gauss-newton").run(short)
    assert a.success_rate == b.success_rate == 1.0
    # the IPOPT path uses the tolerance rule, Gauss-Newton its strict limit: close, not equal
    assert np.max(np.abs(a.q - b.q)) < np.radians(1.0)
    for ra, rb in zip(a.records, b.records):
        assert ra.objectives[0] == pytest.approx(rb.objectives[0], rel=1e-3, abs=1e-9)


def test_gap_at_the_start_is_flagged_and_held_by_the_posture_level(model, trial, reconstructor):
    truth, markers = trial
    gapped = markers
    for name in ("RHEE", "RTOE", "RMT5", "RHLX"):
        gapped, _ = add_gap(gapped, name, 0, 6)
    result = reconstructor.run(gapped)
    assert result.success_rate == 1.0
    assert np.all(np.isfinite(result.q))
    first = result.records[0]
    assert set(first.markers_missing) == {"RHEE", "RTOE", "RMT5", "RHLX"}
    assert first.markers_used == len(model.markers) - 4
    assert {"subtalar_angle_r", "mtp_angle_r"} <= set(first.unobserved)
    # the posture level holds what the markers leave free: no "underdetermined" flag
    assert "underdetermined" not in first.flags
    later = result.records[10]
    assert later.markers_missing == () and later.unobserved == ()
    # observed joints are unaffected by the gap
    err = _angle_error_deg(model, result.q, truth)
    assert np.max(err[:, model.q_names.index("knee_angle_l")]) < 1e-3


def test_names_missing_on_either_side_are_listed(model, trial, reconstructor):
    _truth, markers = trial
    keep = [n for n in markers.names if n != "LFIN"]
    extra = np.concatenate([markers.select(keep).positions, markers.select(["RASI"]).positions + 0.5], axis=1)
    data = MarkerTrajectories((*keep, "GHOST"), markers.times, extra)
    result = reconstructor.run(data)
    assert result.model_markers_absent == ("LFIN",)
    assert result.data_markers_unused == ("GHOST",)
    assert all("LFIN" in r.markers_missing for r in result.records)


def test_no_marker_in_common_is_a_typed_error(model, trial, reconstructor):
    _, markers = trial
    renamed = MarkerTrajectories(tuple(f"X{n}" for n in markers.names), markers.times, markers.positions)
    with pytest.raises(MarkerError, match="marker names"):
        reconstructor.run(renamed)


def test_zero_encoded_missing_samples_from_a_file(model, trial, reconstructor, tmp_path):
    """Vendor (0,0,0) samples read as missing and never pull a marker to the origin."""
    truth, markers = trial
    pos = np.array(markers.positions)
    k = markers.names.index("RKNE")
    pos[3:6, k] = 0.0
    path = tmp_path / "zeros.trc"
    write_markers(path, MarkerTrajectories(markers.names, markers.times, pos), units="mm")
    result = reconstructor.run(read_markers(path))
    assert "RKNE" in result.records[4].markers_missing
    assert np.max(_angle_error_deg(model, result.q, truth)[:, model.q_names.index("knee_angle_r")]) < 0.05


@pytest.mark.parametrize("method", ["ipopt", "gauss-newton"])
def test_failed_frames_are_flagged_and_the_trial_goes_on(model, trial, method):
    """With an iteration cap too small for a cold start, early frames fail; they are flagged with
    IPOPT's status, the trial is completed, and frames after them still solve from the last good
    posture."""
    _, markers = trial
    settings = IpoptSettings(max_iter=3, gauss_newton_max_iter=3, acceptable_tol=1e-12, relaxed_tol=1e-12)
    gn = GaussNewtonSettings(max_iter=1)  # the fast path gives up at once: IPOPT takes over
    result = TrialReconstructor(model, settings=settings, method=method, gauss_newton=gn).run(markers)
    statuses = {r.status for r in result.records}
    assert len(result.records) == markers.n_frames
    assert any(not r.success for r in result.records)
    assert "Maximum_Iterations_Exceeded" in statuses
    for r in result.records:
        if not r.success:
            assert "failed" in r.flags and "fallback" in r.flags
    assert np.all(np.isfinite(result.q))


def test_straight_knee_at_its_limit_no_nan_and_continuous(model):
    """Markers of a knee straightening onto its limit (full extension, a singular posture for the
    pelvis/feet level) and staying there: no NaN, the limit holds, and the angles stay continuous
    (no 2*pi jumps) across frames."""
    kin = Kinematics(model)
    k = model.q_index("knee_angle_r")
    lo, _ = model.q_bounds()
    q = np.tile(model.default_q(), (10, 1))
    q[:, k] = np.maximum(np.linspace(0.3, lo[k] - 0.15, 10), lo[k])  # straightens, then stays
    traj = MarkerTrajectories(model.marker_names, np.arange(10) / 100.0, kin.markers(q))
    result = TrialReconstructor(model, method="gauss-newton").run(traj)
    assert np.all(np.isfinite(result.q))
    assert np.all(result.q[:, k] >= lo[k] - 1e-9)
    # at the singular straight knee the strict pelvis/feet level leaves the knee weakly
    # determined; the error stays a fraction of a degree
    assert np.max(np.abs(result.q[:, k] - q[:, k])) < np.radians(0.5)
    assert np.max(np.abs(np.diff(result.q, axis=0))) < 0.5


def test_unreachable_hand_target_leaves_feet_and_balance_unchanged(model):
    """Priorities on the built-in human: feet (level 1) and balance (level 2) above a hand reach
    (level 3) out of reach. The higher levels' objectives are the same, within their tolerances,
    with and without the reach task; the reach is flagged unreachable."""
    kin = Kinematics(model)
    q0 = model.default_q()
    feet = [n for n in PELVIS_FEET_MARKERS if n.endswith(("HEE", "TOE", "MT5"))]
    positions = dict(zip(model.marker_names, kin.markers(q0)))
    support = np.mean([positions[n] for n in feet], axis=0)
    levels_top = (
        Level((MarkerTask("feet", tuple(feet)),), "feet"),
        Level((CenterOfMassTask("balance", tuple(support)),), "balance"),
    )
    reach = Level((PointTask("reach", "hand_r", (0.0, -0.08, 0.0), (2.0, 1.2, 0.6)),), "reach")
    rest = Level((PostureTask("rest", weight=1e-3),), "rest")
    from casmocap.ik.lexicographic import LexicographicSolver
    from casmocap.tasks import FrameData

    frame = FrameData({n: positions[n] for n in feet})
    without = LexicographicSolver(model, Hierarchy((*levels_top, rest)), kinematics=kin).solve(frame, q0)
    with_reach = LexicographicSolver(model, Hierarchy((*levels_top, reach, rest)), kinematics=kin).solve(frame, q0)
    assert without.success and with_reach.success
    for k, level in enumerate(levels_top):
        assert with_reach.objectives[k] <= without.objectives[k] + level.delta(without.objectives[k]) + 1e-12
    assert "unreachable:reach" in with_reach.flags
    hand = kin.point_function("hand_r", (0.0, -0.08, 0.0))
    d_without = np.linalg.norm(np.asarray(hand(without.q)).ravel() - (2.0, 1.2, 0.6))
    d_with = np.linalg.norm(np.asarray(hand(with_reach.q)).ravel() - (2.0, 1.2, 0.6))
    assert d_with < d_without - 0.1  # the reach task did act, as far as the higher levels allow


def test_a_segment_without_markers_is_flagged_underdetermined(model, trial):
    """With one level of markers only (no task holds what they leave free), a frame where a foot
    has lost its markers is flagged ``underdetermined`` and lists the coordinates it cannot see."""
    from casmocap.hierarchy import single_level

    _, markers = trial
    gapped = markers
    for name in ("LHEE", "LTOE", "LMT5", "LHLX"):
        gapped, _ = add_gap(gapped, name, 2, 4)
    result = TrialReconstructor(model, single_level(model)).run(gapped)
    flagged = [r for r in result.records if "underdetermined" in r.flags]
    assert [r.frame for r in flagged] == [2, 3]  # add_gap hides frames [start, end)
    assert {"subtalar_angle_l", "mtp_angle_l"} <= set(flagged[0].unobserved)
    assert np.all(np.isfinite(result.q))
    assert "underdetermined" not in result.records[4].flags


def test_a_coordinate_in_a_gap_is_held_not_extrapolated(model):
    """Frames start from the last posture plus its velocity, except for the coordinates the
    markers leave unobserved: with a single level (no hold task) those stay where they were."""
    import dataclasses

    from casmocap.hierarchy import single_level

    motion = walking(model, 30, 100.0, 1.3, np.random.default_rng(3))
    values = motion.values.copy()
    values[:, motion.names.index("wrist_flex_r")] = np.linspace(0.0, 0.6, 30)  # moving into the gap
    markers = markers_from_motion(model, dataclasses.replace(motion, values=values))
    # the right hand's only marker: wrist flexion and deviation unobserved from frame 10 on
    markers, _ = add_gap(markers, "RFIN", 10, 30)
    result = TrialReconstructor(model, single_level(model)).run(markers)
    assert all(r.success for r in result.records)
    gap = [r for r in result.records if r.frame >= 11]
    held = set(gap[0].unobserved)
    assert held and all("underdetermined" in r.flags for r in gap)
    for name in held:
        column = result.q[11:, model.q_index(name)]
        np.testing.assert_allclose(column, column[0], atol=1e-12)


def test_frames_without_enough_markers_are_not_solved_and_an_empty_trial_is_refused():
    """Frames on which the markers seen do not place the skeleton (two markers) are reported
    unsolved, flagged insufficient_markers, and the frames after them are solved again; a trial
    in which every sample is missing is an error, not a 'solved' trial."""
    from casmocap.errors import MarkerError
    from casmocap.model.human import human
    from casmocap.motion import MarkerTrajectories
    from casmocap.reconstruct import TrialReconstructor
    from casmocap.synthetic import markers_from_motion, walking

    rng = np.random.default_rng(0)
    model = human()
    truth = walking(model, 40, 100.0, 1.3, rng)
    traj = markers_from_motion(model, truth)
    pos = traj.positions.copy()
    pos[10:15] = np.nan
    pos[10:15, :2] = traj.positions[10:15, :2]
    few = MarkerTrajectories(traj.names, traj.times, pos, rate=traj.rate)
    rec = TrialReconstructor(model).run(few)
    for r in rec.records[10:15]:
        assert not r.success and "insufficient_markers" in r.flags
    assert all(r.success for r in rec.records[:10] + rec.records[15:])
    err = np.degrees(np.abs(np.asarray(rec.q)[20:] - truth.values[20:, [truth.names.index(n) for n in model.q_names]]))
    assert np.max(err[:, [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational]]) < 1e-3
    empty = MarkerTrajectories(traj.names, traj.times, np.full_like(pos, np.nan), rate=traj.rate)
    with pytest.raises(MarkerError, match="every sample missing"):
        TrialReconstructor(model).run(empty)


def test_outlying_and_swapped_markers_are_flagged(data_dir):
    """On the exact Arnold2013 model: a 50 cm outlier is flagged outlier:<marker> on its frame,
    two thigh markers swapped for 30 frames are flagged on those frames, and the clean frames are
    not."""
    from casmocap.model.osim import load_osim
    from casmocap.motion import MarkerTrajectories
    from casmocap.reconstruct import TrialReconstructor
    from casmocap.synthetic import swap_markers

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc").slice_time(None, 3.38 + 0.6)
    pos = walk.positions.copy()
    pos[20, walk.names.index("RTOE")] += np.array([0.5, 0.0, 0.0])
    rec = TrialReconstructor(model)
    out = rec.run(MarkerTrajectories(walk.names, walk.times, pos, rate=walk.rate))
    assert "outlier:RTOE" in out.records[20].flags
    assert not any(f.startswith("outlier") for r in out.records[1:20] + out.records[25:] for f in r.flags)
    swapped, _ = swap_markers(walk, "RTH1", "RTH3", 30, 45)
    out = TrialReconstructor(model, undo_swaps=False).run(swapped)
    for r in out.records[30:45]:
        assert any(f in r.flags for f in ("outlier:RTH1", "outlier:RTH3")), r.flags
    assert not any(f.startswith("outlier") for r in out.records[:30] + out.records[45:] for f in r.flags)


def test_swapped_labels_are_exchanged_back_in_the_default_solve(data_dir):
    """Two thigh markers swapped for 30 frames on the exact Arnold2013 model: the default solve
    exchanges them back on every swapped frame (flag swap_undone), recovers the truth there as on
    the clean frames, and touches no clean frame; a single 50 cm outlier has no partner and stays
    flagged as an outlier."""
    from casmocap.fk import q_from_motion
    from casmocap.io import read_motion
    from casmocap.model.osim import load_osim
    from casmocap.motion import MarkerTrajectories
    from casmocap.reconstruct import TrialReconstructor
    from casmocap.synthetic import swap_markers

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc").slice_time(None, 3.38 + 0.6)
    truth = q_from_motion(model, read_motion(folder / "coordinates.sto"))[: len(walk.times)]
    swapped, _ = swap_markers(walk, "RTH1", "RTH3", 30, 60)
    pos = swapped.positions.copy()
    pos[15, walk.names.index("RTOE")] += np.array([0.5, 0.0, 0.0])
    out = TrialReconstructor(model).run(MarkerTrajectories(walk.names, walk.times, pos, rate=walk.rate))
    undone = [k for k, r in enumerate(out.records) if any(f.startswith("swap_undone:") for f in r.flags)]
    assert undone == list(range(30, 60))
    assert all(set(f for f in r.flags if f.startswith("swap_undone")) in ({"swap_undone:RTH1,RTH3"}, {"swap_undone:RTH3,RTH1"})
               for r in out.records[30:60])
    assert not any(f.startswith("outlier") for r in out.records[30:60] for f in r.flags)
    assert "outlier:RTOE" in out.records[15].flags
    rot = [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational]
    good = [k for k in range(len(walk.times)) if k != 15]
    err = np.degrees(np.abs(np.asarray(out.q) - truth))[good][:, rot]
    assert np.max(err) < 1e-6


def test_relabelling_undoes_swaps_and_gives_lost_labels_back(data_dir, tmp_path):
    """From the skeleton's prediction: two thigh markers swapped for 30 frames are put back exactly;
    labels shuffled on every frame after the first (1 mm noise, 10 % of the points missing) are
    all given back (precision and recall 1); `casmocap ik --relabel` solves the swapped trial with
    no outlier flag and says which frames it relabelled."""
    from casmocap.cli import main
    from casmocap.io import write_markers
    from casmocap.io.records import read_rows_csv
    from casmocap.labelling import relabel
    from casmocap.model.osim import load_osim
    from casmocap.motion import MarkerTrajectories
    from casmocap.synthetic import add_noise, swap_markers

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc").slice_time(None, 3.38 + 0.8)
    swapped, _ = swap_markers(walk, "RTH1", "RTH3", 30, 60)
    lab = relabel(model, swapped)
    assert lab.frames_changed == list(range(30, 60))
    np.testing.assert_array_equal(lab.trajectories.positions, walk.select(lab.trajectories.names).positions)
    rng = np.random.default_rng(0)
    noisy, _ = add_noise(walk, 1e-3, rng)
    shuffled = noisy.positions.copy()
    for k in range(1, len(shuffled)):
        shuffled[k] = shuffled[k, rng.permutation(shuffled.shape[1])]
        shuffled[k, rng.random(shuffled.shape[1]) < 0.1] = np.nan
    lab = relabel(model, MarkerTrajectories(walk.names, walk.times, shuffled, rate=walk.rate))
    got = lab.trajectories.positions
    truth = noisy.select(lab.trajectories.names).positions
    found = np.isfinite(got).all(axis=2)
    right = found & (np.linalg.norm(got - truth, axis=2) < 1e-12)
    assert right.sum() == found.sum() == np.isfinite(shuffled).all(axis=2).sum()
    write_markers(tmp_path / "swapped.trc", swapped)
    assert main(["ik", str(tmp_path / "swapped.trc"), "--model", str(folder / "subject01.osim"), "--relabel",
                 "-o", str(tmp_path / "s.mot"), "--quiet"]) == 0
    rows = read_rows_csv(tmp_path / "s.frames.csv")
    assert not any("outlier" in r["flags"] for r in rows)


def test_outliers_rejected_on_request(data_dir):
    """With reject_outliers, the frame of a 50 cm outlier is solved again without it: its
    posture is the truth's (the exact model), flagged outliers_rejected:RTOE."""
    from casmocap.model.osim import load_osim
    from casmocap.motion import MarkerTrajectories
    from casmocap.reconstruct import TrialReconstructor

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc").slice_time(None, 3.38 + 0.4)
    pos = walk.positions.copy()
    pos[20, walk.names.index("RTOE")] += np.array([0.5, 0.0, 0.0])
    bad = MarkerTrajectories(walk.names, walk.times, pos, rate=walk.rate)
    clean = np.asarray(TrialReconstructor(model).run(walk).q)
    plain = TrialReconstructor(model).run(bad)
    robust = TrialReconstructor(model, reject_outliers=True).run(bad)
    assert "outliers_rejected:RTOE" in robust.records[20].flags
    assert np.max(np.abs(np.asarray(robust.q)[20] - clean[20])) < 1e-6
    assert np.max(np.abs(np.asarray(plain.q)[20] - clean[20])) > 1e-4  # the outlier does pull the plain solve
