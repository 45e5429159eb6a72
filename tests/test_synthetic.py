"""Synthetic ground truth: motions within limits, smooth, reproducible; markers by FK; faults."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from casmocap.errors import CoordinateError, MarkerError
from casmocap.kinematics import Kinematics
from casmocap.model import Model
from casmocap.model.human import FOOT_MARKERS, human
from casmocap.motion import MarkerTrajectories, Motion
from casmocap.synthetic import (
    GHOST_PREFIX,
    FaultKind,
    add_gap,
    add_ghosts,
    add_noise,
    drop_bursts,
    drop_random,
    markers_from_motion,
    permute_axes,
    random_posture,
    reaching,
    scale_units,
    smooth_motion,
    squatting,
    swap_markers,
    walking,
)

DEG = np.pi / 180


@cache
def model() -> Model:
    return human()


@cache
def kinematics() -> Kinematics:
    return Kinematics(model())


def within_limits(m: Model, values: np.ndarray) -> bool:
    lo, hi = m.q_bounds()
    return bool(np.all((values >= lo) & (values <= hi)))


def acceleration(motion: Motion) -> np.ndarray:
    """Central second differences (n_frames - 2, n_q) [rad/s^2, m/s^2]."""
    dt = motion.times[1] - motion.times[0]
    return np.diff(motion.values, 2, axis=0) / dt**2


# -- postures and motions -----------------------------------------------------------------------
def test_random_posture_is_inside_the_limits_and_seeded():
    m = model()
    q = random_posture(m, np.random.default_rng(1), n=200, margin=0.1)
    lo, hi = m.q_bounds()
    span = hi - lo
    rotational = [m.coordinate(n).is_rotational for n in m.q_names]
    assert q.shape == (200, m.n_q)
    assert np.all(q[:, rotational] >= (lo + 0.1 * span)[rotational] - 1e-12)
    assert np.all(q[:, rotational] <= (hi - 0.1 * span)[rotational] + 1e-12)
    np.testing.assert_array_equal(q, random_posture(m, np.random.default_rng(1), n=200, margin=0.1))
    assert not np.allclose(q, random_posture(m, np.random.default_rng(2), n=200, margin=0.1))
    assert random_posture(m, np.random.default_rng(1)).shape == (m.n_q,)


def test_locked_coordinates_stay_at_their_default():
    base = model()
    locked = tuple(replace(c, locked=True) if c.name == "knee_angle_r" else c
                   for c in base.coordinates)  # fmt: skip
    m = replace(base, coordinates=locked)
    i = m.q_index("knee_angle_r")
    assert np.all(random_posture(m, np.random.default_rng(3), n=20)[:, i] == 0.0)
    assert np.all(smooth_motion(m, 50, 100.0, np.random.default_rng(3)).values[:, i] == 0.0)


@pytest.mark.parametrize("frequency", [0.5, 2.0])
def test_smooth_motion_bounds(frequency):
    """Values, velocities and accelerations stay within the bounds the docstring states."""
    m = model()
    rate, amplitude = 200.0, 0.3
    motion = smooth_motion(m, 600, rate, np.random.default_rng(4), amplitude=amplitude,
                           max_frequency_hz=frequency)  # fmt: skip
    assert motion.names == m.q_names
    assert within_limits(m, motion.values)
    w = 2 * np.pi * frequency
    amp = np.array([amplitude if m.coordinate(n).is_rotational else 0.1 for n in m.q_names])
    velocity = np.abs(np.diff(motion.values, axis=0)) * rate
    assert np.all(velocity <= w * amp * (1 + 1e-6))
    assert np.all(np.abs(acceleration(motion)) <= w**2 * amp * (1 + 1e-3))
    # every unlocked coordinate moves
    assert np.all(np.ptp(motion.values, axis=0) > 0)


def test_smooth_motion_is_reproducible():
    m = model()
    a = smooth_motion(m, 100, 100.0, np.random.default_rng(5))
    b = smooth_motion(m, 100, 100.0, np.random.default_rng(5))
    c = smooth_motion(m, 100, 100.0, np.random.default_rng(6))
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.allclose(a.values, c.values)


ACTIVITIES = [walking, reaching, squatting]


@pytest.mark.parametrize("activity", ACTIVITIES)
def test_activities_are_within_limits_and_reproducible(activity):
    m = model()
    a = activity(m, n_frames=250, rate=100.0, rng=np.random.default_rng(7))
    b = activity(m, n_frames=250, rate=100.0, rng=np.random.default_rng(7))
    c = activity(m, n_frames=250, rate=100.0, rng=np.random.default_rng(8))
    assert a.names == m.q_names and a.values.shape == (250, m.n_q)
    assert within_limits(m, a.values)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.allclose(a.values, c.values)


@pytest.mark.parametrize("activity", ACTIVITIES)
def test_activities_are_smooth(activity):
    """Accelerations are moderate and do not grow when the rate doubles (no kinks or jumps)."""
    m = model()
    coarse = activity(m, n_frames=300, rate=100.0, rng=np.random.default_rng(9))
    fine = activity(m, n_frames=600, rate=200.0, rng=np.random.default_rng(9))
    peak_coarse = np.abs(acceleration(coarse)).max(axis=0)
    peak_fine = np.abs(acceleration(fine)).max(axis=0)
    rotational = np.array([m.coordinate(n).is_rotational for n in m.q_names])
    assert peak_fine[rotational].max() < 150.0  # [rad/s^2]
    assert peak_fine[~rotational].max() < 15.0  # [m/s^2]
    np.testing.assert_allclose(peak_fine, peak_coarse, rtol=0.1, atol=0.5)


def foot_heights(trajectories: MarkerTrajectories) -> np.ndarray:
    idx = [trajectories.index(n) for n in FOOT_MARKERS]
    return trajectories.positions[:, idx, 1]


def test_walking_advances_with_alternating_feet():
    m = model()
    rate, speed = 100.0, 1.2
    motion = walking(m, n_frames=400, rate=rate, speed=speed, rng=np.random.default_rng(10))
    markers = markers_from_motion(m, motion, kinematics())
    travelled = markers.marker("RASI")[-1, 0] - markers.marker("RASI")[0, 0]
    assert travelled == pytest.approx(speed * motion.times[-1], rel=0.05)
    # the heels rise in turn: their heights are anti-correlated
    left, right = markers.marker("LHEE")[:, 1], markers.marker("RHEE")[:, 1]
    assert np.corrcoef(left, right)[0, 1] < -0.3
    # a foot stays on the floor: the lowest foot marker is near its standing height
    standing = kinematics().markers(m.default_q())[[m.marker_names.index(n) for n in FOOT_MARKERS]]
    lowest = foot_heights(markers).min(axis=1)
    assert np.all(lowest > 0.0)
    assert np.all(np.abs(lowest - standing[:, 1].min()) < 0.025)


def test_squatting_keeps_the_feet_in_place():
    m = model()
    motion = squatting(m, n_frames=300, rate=100.0, rng=np.random.default_rng(11))
    markers = markers_from_motion(m, motion, kinematics())
    feet = foot_heights(markers)
    assert np.abs(feet - feet[0]).max() < 0.01
    heels = markers.marker("RHEE")
    assert np.linalg.norm(heels - heels[0], axis=1).max() < 0.02
    assert np.degrees(motion.column("knee_angle_r").max()) >= 70.0
    pelvis = markers.marker("RASI")[:, 1]
    assert pelvis[0] - pelvis.min() > 0.15


def test_reaching_moves_one_hand_forward():
    m = model()
    motion = reaching(m, n_frames=300, rate=100.0, rng=np.random.default_rng(12), side="left")
    markers = markers_from_motion(m, motion, kinematics())
    reach = markers.marker("LFIN")[:, 0] - markers.marker("LFIN")[0, 0]
    assert reach.max() > 0.2
    # the other arm rests
    for name in m.q_names:
        if name.endswith("_r") and not name.startswith(("hip", "knee", "ankle", "subtalar", "mtp")):
            assert np.ptp(motion.column(name)) == 0.0, name


def test_activities_refuse_a_model_without_human_coordinates():
    with pytest.raises(CoordinateError, match="hip_flexion_r"):
        walking(_without(model(), "hip_flexion_r"), n_frames=5, rng=np.random.default_rng(0))
    with pytest.raises(CoordinateError, match="knee_angle_l"):
        squatting(_without(model(), "knee_angle_l"), n_frames=5, rng=np.random.default_rng(0))


def _without(m: Model, coordinate: str) -> Model:
    """The human with one coordinate renamed away (a model lacking it)."""
    coords = tuple(replace(c, name=c.name + "_x") if c.name == coordinate else c
                   for c in m.coordinates)  # fmt: skip
    joints = tuple(
        replace(j, coordinates=tuple(c + "_x" if c == coordinate else c for c in j.coordinates),
                axes=tuple(replace(a, coordinates=tuple(c + "_x" if c == coordinate else c
                                                        for c in a.coordinates)) for a in j.axes))
        for j in m.joints
    )  # fmt: skip
    return replace(m, coordinates=coords, joints=joints)


# -- markers from motions -----------------------------------------------------------------------
def test_markers_from_motion_is_forward_kinematics():
    m, kin = model(), kinematics()
    motion = smooth_motion(m, 20, 50.0, np.random.default_rng(13))
    markers = markers_from_motion(m, motion, kin)
    assert markers.names == m.marker_names and markers.rate == pytest.approx(50.0)
    np.testing.assert_array_equal(markers.times, motion.times)
    for k in (0, 7, 19):
        np.testing.assert_allclose(markers.positions[k], kin.markers(motion.values[k]), atol=1e-14)


def test_markers_from_motion_names_a_missing_coordinate():
    m = model()
    motion = smooth_motion(m, 5, 50.0, np.random.default_rng(14))
    keep = [i for i, n in enumerate(motion.names) if n != "elbow_flex_l"]
    partial = Motion(tuple(motion.names[i] for i in keep), motion.times, motion.values[:, keep])
    with pytest.raises(CoordinateError, match="elbow_flex_l"):
        markers_from_motion(m, partial)


# -- faults -------------------------------------------------------------------------------------
@cache
def clean() -> MarkerTrajectories:
    m = model()
    return markers_from_motion(
        m, walking(m, 120, 100.0, rng=np.random.default_rng(15)), kinematics()
    )


def test_noise_has_the_requested_spread_and_is_recorded():
    traj = clean()
    with_gap, _ = add_gap(traj, "LKNE", 10, 30)
    noisy, fault = add_noise(with_gap, 0.002, np.random.default_rng(16))
    assert fault.kind is FaultKind.NOISE
    diff = noisy.positions - with_gap.positions
    visible = with_gap.visibility
    assert np.std(diff[visible]) == pytest.approx(0.002, rel=0.03)
    np.testing.assert_allclose(diff[visible], fault.displacement[visible], atol=1e-15)
    assert np.array_equal(noisy.visibility, visible)  # missing samples stay missing
    again, _ = add_noise(with_gap, 0.002, np.random.default_rng(16))
    np.testing.assert_array_equal(again.positions, noisy.positions)


def test_random_dropout_hides_exactly_the_fraction():
    traj = clean()
    out, fault = drop_random(traj, 0.2, np.random.default_rng(17), markers=("LASI", "RTOE"))
    assert fault.kind is FaultKind.RANDOM_DROPOUT
    assert fault.affected.sum() == round(0.2 * 2 * traj.n_frames)
    assert np.all(np.isnan(out.positions[fault.affected]))
    cols = [traj.index("LASI"), traj.index("RTOE")]
    others = np.ones(traj.n_markers, dtype=bool)
    others[cols] = False
    np.testing.assert_array_equal(out.positions[:, others], traj.positions[:, others])
    untouched = ~fault.affected
    np.testing.assert_array_equal(out.positions[untouched], traj.positions[untouched])


def test_burst_dropout_hides_runs():
    traj = clean()
    out, fault = drop_bursts(traj, 4, 15, np.random.default_rng(18))
    assert fault.kind is FaultKind.BURST_DROPOUT
    assert 15 <= fault.affected.sum() <= 4 * 15
    for k in np.flatnonzero(fault.affected.any(axis=0)):
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, fault.affected[:, k], 0])))[::2]
        assert np.all(runs >= 15)  # bursts of 15 frames, possibly overlapping
    np.testing.assert_array_equal(out.visibility, traj.visibility & ~fault.affected)


def test_gap_hides_one_marker_over_a_frame_range():
    traj = clean()
    out, fault = add_gap(traj, "RKNE", 20, 45)
    k = traj.index("RKNE")
    assert fault.kind is FaultKind.GAP and fault.frames == (20, 45) and fault.markers == ("RKNE",)
    assert np.all(np.isnan(out.positions[20:45, k]))
    assert out.visibility.sum() == traj.visibility.sum() - 25
    with pytest.raises(ValueError, match="RKNE"):
        add_gap(traj, "RKNE", 50, 40)
    with pytest.raises(MarkerError, match="NOPE"):
        add_gap(traj, "NOPE", 0, 5)


def test_swap_exchanges_two_markers_and_twice_restores():
    traj = clean()
    out, fault = swap_markers(traj, "LANK", "LMED", 30, 60)
    a, b = traj.index("LANK"), traj.index("LMED")
    assert fault.kind is FaultKind.SWAP and fault.frames == (30, 60)
    np.testing.assert_array_equal(out.positions[30:60, a], traj.positions[30:60, b])
    np.testing.assert_array_equal(out.positions[:30], traj.positions[:30])
    back, _ = swap_markers(out, "LANK", "LMED", 30, 60)
    np.testing.assert_array_equal(back.positions, traj.positions)
    with pytest.raises(MarkerError):
        swap_markers(traj, "LANK", "LANK", 0, 5)


def test_unlabelled_ghosts_are_new_points_near_real_markers():
    traj = clean()
    out, fault = add_ghosts(traj, 3, np.random.default_rng(19), distance_m=0.04, length=12)
    assert fault.kind is FaultKind.GHOST
    assert out.names[: traj.n_markers] == traj.names
    ghosts = out.names[traj.n_markers :]
    assert len(ghosts) == 3 and all(g.startswith(GHOST_PREFIX) for g in ghosts)
    np.testing.assert_array_equal(out.positions[:, : traj.n_markers], traj.positions)
    seen = out.visibility[:, traj.n_markers :]
    assert np.array_equal(seen, fault.affected[:, traj.n_markers :]) and seen.sum() == 36
    for f, g in zip(*np.nonzero(seen)):
        d = np.linalg.norm(traj.positions[f] - out.positions[f, traj.n_markers + g], axis=1)
        assert np.any(np.abs(d - 0.04) < 1e-9)


def test_labelled_ghosts_replace_samples_of_real_markers():
    traj = clean()
    out, fault = add_ghosts(traj, 2, np.random.default_rng(20), labelled=True, distance_m=0.06)
    assert fault.kind is FaultKind.LABELLED_GHOST and out.names == traj.names
    changed = np.any(out.positions != traj.positions, axis=2)
    np.testing.assert_array_equal(changed, fault.affected)
    d = np.linalg.norm(out.positions - traj.positions, axis=2)[changed]
    np.testing.assert_allclose(d, 0.06, atol=1e-9)


def test_unit_and_axis_mistakes():
    traj = clean()
    scaled, fault = scale_units(traj, 1000.0)
    assert fault.kind is FaultKind.UNITS and fault.factor == 1000.0
    np.testing.assert_allclose(scaled.positions, traj.positions * 1000.0)
    swapped, fault = permute_axes(traj)  # Z-up read as Y-up: (x, z, -y)
    assert fault.kind is FaultKind.AXES
    matrix = np.zeros((3, 3))
    matrix[range(3), fault.axes] = fault.signs
    assert np.linalg.det(matrix) == pytest.approx(1.0)  # a rotation, not a reflection
    np.testing.assert_allclose(swapped.positions, traj.positions @ matrix.T)
    # the height of the walk is now along -z
    height = np.nanmean(traj.positions[..., 1])
    assert np.nanmean(swapped.positions[..., 2]) == pytest.approx(-height)
    with pytest.raises(ValueError):
        permute_axes(traj, (0, 0, 1))


@pytest.mark.parametrize("subject", ["subject01", "subject02"])
def test_walking_ranges_match_a_real_walk(data_dir, subject):
    """Sagittal ranges of motion of the synthetic walk are those of a measured one.

    Reference: the ground-truth coordinates of nimble-arnold2013-synthetic (Rajagopal-type model,
    same coordinate names and signs as the built-in human), about one stride at 1.25 m/s.
    """
    from casmocap.io.mot import read_mot

    real = read_mot(data_dir / "nimble-arnold2013-synthetic" / subject / "coordinates.sto")
    tx = real.column("pelvis_tx")
    speed = (tx[-1] - tx[0]) / (real.times[-1] - real.times[0])
    m = model()
    ours = walking(m, n_frames=300, rate=100.0, speed=speed, rng=np.random.default_rng(23))
    for name in ("hip_flexion", "knee_angle", "ankle_angle"):
        for side in ("_r", "_l"):
            measured = np.ptp(real.column(name + side))
            assert np.ptp(ours.column(name + side)) == pytest.approx(measured, rel=0.35), (
                name + side
            )
