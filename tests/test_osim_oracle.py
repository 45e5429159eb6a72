"""OpenSim models of the shared data against references that OpenSim or the data's authors produced.

- nimble-arnold2013-synthetic: the markers were generated from each subject's model moved along its
  ground-truth coordinates, so our forward kinematics must reproduce them (to 1e-6 m, noise-free).
- Gait2392 / Gait2354 walks: OpenSim 4.6's own marker errors at its reference IK postures
  (``tests/fixtures/opensim_marker_errors.json``, made by ``make_opensim_marker_errors.py``).
- Scapulothoracic bone-pin model: OpenSim's reference IK enforces the AC PointConstraint exactly
  (constraint weight Infinity), so at those postures the constraint residual is within the setup's
  accuracy; it depends on the ellipsoid joint placing the scapula.
- Every shared .osim loads, with the coordinate, marker and body counts OpenSim 4.6 reports in the
  folder's PROVENANCE.md, or is refused with a message naming the file and line.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import CasmocapError
from casmocap.io import read_mot, read_trc
from casmocap.io.opensim_setup import read_ik_setup
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.model.osim import load_osim

FIXTURE = Path(__file__).parent / "fixtures" / "opensim_marker_errors.json"
#: noise-free synthetic markers: agreement asked of the forward kinematics [m]
SYNTHETIC_TOLERANCE_M = 1e-6
#: the fixture's numbers and ours come from the same .mot angles (1e-8 deg): FK agrees to ~1e-10 m
FIXTURE_TOLERANCE_M = 1e-9
#: models refused on load, and why (none: the +-99999.9 rad "no range" sentinels of unclamped
#: coupler-dependent coordinates are not taken for degrees)
KNOWN_REFUSALS: dict[str, str] = {}


def _q_along(model: Model, motion, rows=None) -> np.ndarray:
    """q (n_frames, n_q) from a motion's columns; columns the model lacks are ignored."""
    rows = np.arange(motion.n_frames) if rows is None else np.asarray(rows)
    missing = [n for n in model.q_names if n not in motion.names]
    assert not missing, f"{motion.source} lacks coordinates {missing}"
    q = np.empty((len(rows), model.n_q))
    for i, name in enumerate(model.q_names):
        q[:, i] = motion.column(name)[rows]
    return q


@pytest.mark.parametrize("subject", ["subject01", "subject02"])
def test_nimble_markers_are_the_forward_kinematics_of_the_ground_truth(data_dir, subject):
    folder = data_dir / "nimble-arnold2013-synthetic" / subject
    model = load_osim(folder / f"{subject}.osim")
    motion = read_mot(folder / "coordinates.sto", rotational=model)
    markers = read_trc(folder / "trials" / "walk2" / "markers.trc")
    np.testing.assert_allclose(markers.times, motion.times, atol=1e-9)
    assert len(model.couplers) == 2 and {c.dependent for c in model.couplers}.isdisjoint(
        model.q_names
    )
    predicted = Kinematics(model).markers(_q_along(model, motion))
    measured = markers.select(model.marker_names).positions
    assert not np.isnan(measured).any()
    error = np.linalg.norm(predicted - measured, axis=2)
    worst = np.unravel_index(np.argmax(error), error.shape)
    assert error.max() <= SYNTHETIC_TOLERANCE_M, (
        f"{subject}: {error.max():.3g} m at frame {worst[0]}, marker {model.marker_names[worst[1]]}"
    )


def _provenance_models(folder: Path) -> dict[str, tuple[str, int, int, int, int]]:
    """PROVENANCE.md's "Models - loaded with OpenSim 4.6" table: path -> (name, coords, free, markers, bodies)."""
    text = (folder / "PROVENANCE.md").read_text(encoding="utf-8")
    if "## Models" not in text:
        return {}
    rows = {}
    row = re.compile(
        r"^\|\s*([^|]+\.osim)\s*\|\s*([^|]+?)\s*\|\s*(\d+)\s*\((\d+)\)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|"
    )
    for line in text.split("## Models", 1)[1].splitlines():
        match = row.match(line)
        if match:
            path, name, *counts = match.groups()
            rows[path.strip()] = (name, *(int(c) for c in counts))
    return rows


def test_every_shared_model_loads_as_opensim_counts_it_or_is_refused_clearly(data_dir):
    paths = sorted(data_dir.rglob("*.osim"))
    assert paths, f"no .osim under {data_dir}"
    refused: dict[str, str] = {}
    compared = 0
    for path in paths:
        try:
            model = load_osim(path)
        except CasmocapError as exc:
            message = str(exc)
            assert str(path) in message and "(line " in message, message
            refused[path.name] = message
            continue
        if model.markers:
            assert np.all(np.isfinite(Kinematics(model).markers(model.default_q())))
        folder = next(p for p in path.parents if (p / "PROVENANCE.md").is_file())
        expected = _provenance_models(folder).get(path.relative_to(folder).as_posix())
        if expected is not None:
            free = [c for c in model.q_names if not model.coordinate(c).locked]
            found = (
                model.name.replace(" ", ""),  # OpenSim drops spaces from component names
                len(model.coordinates),
                len(free),
                len(model.markers),
                len(model.bodies),
            )
            assert found == expected, f"{path}: {found} != OpenSim's {expected}"
            compared += 1
    assert compared >= 10
    assert set(refused) == set(KNOWN_REFUSALS), refused
    for name, reason in KNOWN_REFUSALS.items():
        assert reason in refused[name]


@pytest.mark.parametrize("key", ["osim-gait2392-walk", "osim-gait2354-walk"])
def test_marker_errors_at_opensim_reference_postures_equal_opensims(data_dir, key):
    if not FIXTURE.is_file():
        pytest.skip(f"{FIXTURE} not produced yet (tests/fixtures/make_opensim_marker_errors.py)")
    reference = json.loads(FIXTURE.read_text(encoding="utf-8"))[key]
    folder = data_dir / key
    model = load_osim(folder / reference["model"])
    setup = read_ik_setup(folder / reference["setup"]) if "setup" in reference else None
    weights = reference["weights"]
    used = reference["markers_used"]
    if setup is not None:  # the setup's applied marker tasks give the weights OpenSim used
        assert {n: setup.marker_weights.get(n) for n in used} == weights
    assert set(used) <= set(model.marker_names)
    motion = read_mot(folder / reference["coordinates"], rotational=model)
    times = np.asarray(reference["times"])
    rows = [int(np.argmin(np.abs(motion.times - t))) for t in times]
    np.testing.assert_allclose(motion.times[rows], times, atol=1e-6)
    markers = read_trc(folder / reference["markers"])
    frames = [int(np.argmin(np.abs(markers.times - t))) for t in times]
    if "marker_frames" in reference:
        assert frames == reference["marker_frames"]

    predicted = Kinematics(model).markers(_q_along(model, motion, rows))
    predicted = predicted[:, [model.marker_names.index(n) for n in used]]
    distance = np.linalg.norm(predicted - markers.select(used).positions[frames], axis=2)
    distance = np.where(np.isnan(distance), 0.0, distance)  # OpenSim counts a missing marker as 0
    weighted_sse = (distance**2 * np.array([weights[n] for n in used])).sum(axis=1)
    rms = np.sqrt((distance**2).sum(axis=1) / len(used))

    np.testing.assert_allclose(rms, reference["marker_rms_m"], rtol=0, atol=FIXTURE_TOLERANCE_M)
    np.testing.assert_allclose(
        distance.max(axis=1), reference["marker_max_m"], rtol=0, atol=FIXTURE_TOLERANCE_M
    )
    sse_tolerance = 2 * FIXTURE_TOLERANCE_M * np.sqrt(weighted_sse * sum(weights.values()))
    assert np.all(np.abs(weighted_sse - reference["weighted_sse_m2"]) <= sse_tolerance)


def test_scapulothoracic_model_satisfies_its_point_constraint_at_opensims_ik(data_dir):
    folder = data_dir / "osim-core-ik-tests"
    setup = read_ik_setup(folder / "setup_ik_abdbonepin.xml")
    assert setup.constraints_enforced and setup.model_file is not None
    model = load_osim(setup.model_file)
    assert [j.type.value for j in model.joints].count("ellipsoid") == 1
    assert [pc.name for pc in model.point_constraints] == ["AC"]
    motion = read_mot(folder / "std_subject1_abdbonepin_IK.mot", rotational=model)
    q = _q_along(model, motion)[::5]
    residual = Kinematics(model).point_constraint_residuals.map(len(q))(q.T)
    assert np.abs(np.asarray(residual)).max() <= setup.accuracy
