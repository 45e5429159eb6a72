"""The streaming tracker: a replayed trial gives the batch solve's postures and flags."""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.errors import MarkerError
from casmocap.model.human import human
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import add_gap, add_noise, markers_from_motion, walking
from casmocap.tracker import Tracker


@pytest.fixture(scope="module")
def model():
    return human()


@pytest.fixture(scope="module")
def trial(model):
    rng = np.random.default_rng(5)
    markers = markers_from_motion(model, walking(model, 20, 100.0, 1.2, rng))
    markers, _ = add_noise(markers, 2e-3, rng)
    markers, _ = add_gap(markers, "RWRA", 5, 9)  # a gap: the hold-posture level acts
    return markers


def test_tracker_replay_equals_the_batch_solve(model, trial):
    batch = TrialReconstructor(model).run(trial)
    tracker = Tracker(model)
    stream = trial.select(tracker.marker_names).positions
    results = [tracker.update(positions) for positions in stream]
    q = np.array([r.q for r in results])
    np.testing.assert_array_equal(q, batch.q)
    assert [r.flags for r in results] == [r.flags for r in batch.records]
    assert all(r.success for r in results)
    assert "root_fit" in results[0].flags and "root_fit" not in results[1].flags


def test_tracker_reset_starts_over_and_bad_shapes_are_refused(model, trial):
    tracker = Tracker(model)
    stream = trial.select(tracker.marker_names).positions
    first = tracker.update(stream[0])
    tracker.update(stream[1])
    tracker.reset()
    again = tracker.update(stream[0])
    np.testing.assert_array_equal(first.q, again.q)
    with pytest.raises(MarkerError, match="marker_names"):
        tracker.update(stream[0][:-1])


def test_time_budget_cuts_a_frame_short_and_the_stream_goes_on(model, trial):
    tracker = Tracker(model)
    stream = trial.select(tracker.marker_names).positions
    tracker.update(stream[0])
    cut = Tracker(model, budget_ms=0.0)
    cut.reset(tracker._state.q_good)
    result = cut.update(stream[1])
    assert not result.success and "time_budget" in result.flags
    assert "fallback" not in result.flags
    later = Tracker(model, budget_ms=1e4)
    later.reset(tracker._state.q_good)
    assert later.update(stream[1]).success


def test_tracker_with_an_environment_replays_the_batch_solve_and_keeps_the_body_out():
    """A stream of reaches into a wall: the tracker keeps the hand out as the batch solve does,
    frame for frame, and each result's record carries the contact columns."""
    from problems import contact

    spec = next(p for p in contact.PROBLEMS if p.name == "contact-wall-push")
    problem = spec.load(30)
    batch = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment).run(problem.trajectories)
    tracker = Tracker(problem.model, problem.hierarchy, environment=problem.environment)
    stream = problem.trajectories.select(tracker.marker_names).positions
    results = [tracker.update(positions) for positions in stream]
    np.testing.assert_array_equal(np.array([r.q for r in results]), batch.q)
    assert [r.flags for r in results] == [r.flags for r in batch.records]
    assert any("contact" in r.flags for r in results)
    assert min(r.record.contact.min_clearance_mm for r in results) >= -1e-5
