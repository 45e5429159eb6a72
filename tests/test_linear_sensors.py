"""Linear (1D) sensors: triangulation from three or more planes, calibration from known points."""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.cameras.linear import (
    TOO_FEW_SENSORS,
    UNCHECKED,
    calibrate_linear_sensor,
    linear_rig,
    triangulate_linear,
)


def _points(rng, n):
    return rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (n, 3))


def test_round_trip_and_noise():
    rng = np.random.default_rng(0)
    sensors = linear_rig(4, rng=rng)
    x = _points(rng, 500)
    u = np.stack([s.read(x) for s in sensors], axis=1)
    got, rms, used, reason = triangulate_linear(sensors, u)
    assert np.max(np.linalg.norm(got - x, axis=1)) < 1e-9 and np.all(reason == "") and used.all()
    noisy = u + rng.normal(0, 0.5, u.shape)
    got, rms, _, _ = triangulate_linear(sensors, noisy)
    err = np.linalg.norm(got - x, axis=1)
    assert np.median(err) < 2e-3 and 0.2 < np.median(rms) < 1.0


def test_three_sensors_are_needed_and_outliers_excluded():
    rng = np.random.default_rng(1)
    sensors = linear_rig(4, rng=rng)
    x = _points(rng, 200)
    u = np.stack([s.read(x) for s in sensors], axis=1)
    u[0, 2:] = np.nan  # two readings: a line, not a point
    u[1, 3:] = np.nan  # three readings: a point, but no reading checks another
    u[2, 5] += 300.0  # one gross outlier among eight
    got, _, used, reason = triangulate_linear(sensors, u)
    assert np.isnan(got[0]).all() and reason[0] == TOO_FEW_SENSORS
    assert np.isnan(got[1]).all() and reason[1] == UNCHECKED
    assert not used[2, 5] and np.linalg.norm(got[2] - x[2]) < 1e-9
    unchecked, _, _, _ = triangulate_linear(sensors, u, max_leverage=1.0)  # accepted when asked
    assert np.linalg.norm(unchecked[1] - x[1]) < 1e-9
    with pytest.raises(ValueError, match="at least 3"):
        triangulate_linear(sensors, u, min_sensors=2)


def test_sensors_calibrated_from_known_points():
    """Every sensor of a simulated rig calibrated from 40 known points (0.2 px noise): the
    calibrated rig triangulates new markers within a millimetre or two."""
    rng = np.random.default_rng(2)
    sensors = linear_rig(3, rng=rng)
    known = _points(rng, 40)
    calibrated = []
    for s in sensors:
        c, rms = calibrate_linear_sensor(known, s.read(known) + rng.normal(0, 0.2, 40), s.name)
        assert rms < 0.5
        calibrated.append(c)
    x = _points(rng, 300)
    u = np.stack([s.read(x) for s in sensors], axis=1)
    got, _, _, _ = triangulate_linear(calibrated, u)
    assert np.median(np.linalg.norm(got - x, axis=1)) < 2e-3
    with pytest.raises(ValueError, match="at least 7"):
        calibrate_linear_sensor(known[:6], sensors[0].read(known[:6]))


def test_a_trial_checks_its_markers_against_their_trajectories():
    """Readings of a trial (frames, markers, sensors) on a 4-station rig: markers read by three
    sensors only (unchecked by any reading) are kept where their trajectory agrees with them, and
    a gross error that the readings cannot see (three readings, all of a point 20 cm away) is
    refused as off its trajectory; without the trajectory check both are NaN, flat readings too."""
    from casmocap.cameras.linear import OFF_TRAJECTORY

    rng = np.random.default_rng(3)
    sensors = linear_rig(4, rng=rng)
    t = np.arange(100)[:, None, None] / 100.0
    x = _points(rng, 10)[None] + 0.1 * np.sin(2 * np.pi * t + rng.uniform(0, 6, (1, 10, 3)))
    u = np.stack([s.read(x.reshape(-1, 3)) for s in sensors], axis=1).reshape(100, 10, len(sensors))
    u += rng.normal(0, 0.3, u.shape)
    u[10:20, 0, 3:] = np.nan  # marker 0 read by three sensors for ten frames
    wrong = x[50, 1] + np.array([0.2, 0.0, 0.0])
    u[50, 1, :3] = [s.read(wrong[None])[0] for s in sensors[:3]]  # marker 1 at frame 50: three readings of
    u[50, 1, 3:] = np.nan  # another point, nothing to contradict them
    got, _, _, reason = triangulate_linear(sensors, u)
    assert np.isfinite(got[10:20, 0]).all() and np.linalg.norm(got[10:20, 0] - x[10:20, 0], axis=-1).max() < 0.02
    assert np.isnan(got[50, 1]).all() and reason[50, 1] == OFF_TRAJECTORY
    assert np.isfinite(got).all(axis=-1).sum() == 999  # every other marker of the trial kept
    off, _, _, reason_off = triangulate_linear(sensors, u, trajectory_gate_m=None)
    assert np.isnan(off[10:20, 0]).all() and set(reason_off[10:20, 0]) == {UNCHECKED}
    assert np.isnan(off[50, 1]).all() and reason_off[50, 1] == UNCHECKED
    flat, _, _, _ = triangulate_linear(sensors, u.reshape(-1, len(sensors)))
    assert flat.shape == (1000, 3) and np.isnan(flat.reshape(100, 10, 3)[10:20, 0]).all()
