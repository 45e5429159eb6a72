"""Frames of one trial in parallel: the plan of chunks, and parallel equal to sequential."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from casmocap.chunks import Chunk, fork_available, plan_chunks
from casmocap.model.human import human
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import add_gap, add_noise, markers_from_motion, walking

pytestmark = pytest.mark.skipif(not fork_available(), reason="needs the fork start method")


def test_plan_cuts_evenly_with_overlaps_at_complete_frames():
    visible = np.ones((400, 6), dtype=bool)
    visible[190:205, 2] = False  # a gap just before the boundary at 200
    chunks = plan_chunks(visible, 2, overlap=5)
    assert [(c.start, c.end) for c in chunks] == [(0, 200), (200, 400)]
    assert chunks[0].warm == 0
    assert chunks[1].warm == 189  # the last frame before the gap that sees every marker
    assert visible[chunks[1].warm].all()


def test_plan_does_not_cut_without_a_safe_overlap_or_enough_frames():
    visible = np.ones((400, 6), dtype=bool)
    visible[:260, 3] = False  # marker 3 appears only at frame 260: no complete frame before 200
    assert plan_chunks(visible, 2) == [Chunk(0, 0, 400)]
    assert plan_chunks(np.ones((60, 3), dtype=bool), 4) == [Chunk(0, 0, 60)]
    # a marker never seen does not make frames incomplete
    visible = np.ones((400, 6), dtype=bool)
    visible[:, 5] = False
    assert len(plan_chunks(visible, 2)) == 2


@pytest.fixture(scope="module")
def setup():
    model = human()
    rng = np.random.default_rng(11)
    markers = markers_from_motion(model, walking(model, 130, 100.0, 1.3, rng))
    markers, _ = add_noise(markers, 1e-3, rng)
    markers, _ = add_gap(markers, "LTOE", 20, 30)
    return model, markers, TrialReconstructor(model)


def test_parallel_equals_sequential(setup):
    _, markers, rec = setup
    seq = rec.run(markers)
    par = rec.run(markers, jobs=2)
    assert any("2 chunks" in note for note in par.notes)
    np.testing.assert_allclose(np.degrees(par.q), np.degrees(seq.q), rtol=0, atol=1e-6)
    assert [r.flags for r in par.records] == [r.flags for r in seq.records]
    assert [r.frame for r in par.records] == list(range(markers.n_frames))


def test_an_overlap_that_disagrees_is_resolved_in_sequence(setup, monkeypatch):
    _, markers, rec = setup
    seq = rec.run(markers)
    # the package exports the function `reconstruct`, which hides the module of the same name
    monkeypatch.setattr(importlib.import_module("casmocap.reconstruct"), "OVERLAP_CHECK_TOL", -1.0)
    par = rec.run(markers, jobs=2)
    assert any("re-solved in sequence" in note for note in par.notes)
    np.testing.assert_allclose(np.degrees(par.q), np.degrees(seq.q), rtol=0, atol=1e-6)
    assert [r.flags for r in par.records] == [r.flags for r in seq.records]


def test_a_failing_worker_is_a_typed_error_naming_its_frames():
    from casmocap.chunks import run_chunks
    from casmocap.errors import SolverError

    def solve(first, end):
        if first > 0:
            raise ValueError("boom")
        return np.zeros((end - first, 1)), []

    with pytest.raises(SolverError, match=r"frames 100-199 .*boom"):
        run_chunks([Chunk(0, 0, 100), Chunk(95, 100, 200)], solve)
