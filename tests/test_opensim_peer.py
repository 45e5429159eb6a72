"""Tests of the OpenSim peer (solvers.opensim_peer).

Without OpenSim: the marker-error fixture is checked against its own definition and against the data
it was computed from, the .mot/.sto reader and the coordinate comparison are tested on real files and
seeded synthetic motions, and bad input is refused before any subprocess starts. With the OpenSim
venv (``find_opensim_python()``; tests marked slow): OpenSim's IK tool reproduces its stored 4.6
output, the forward-kinematics evaluation reproduces the errors the tool reports, and OpenSim's
failures come back as typed errors.
"""

from __future__ import annotations

import json
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # solvers/ is at the repository root

from casmocap.errors import (
    CoordinateError,
    FileFormatError,
    MarkerError,
    SolverError,
)
from casmocap.motion import Motion
from solvers.opensim_peer import (
    OPENSIM_PYTHON_ENV,
    CoordinateTask,
    OpenSimPeerError,
    coordinate_rms_errors,
    evaluate_opensim_marker_errors,
    find_opensim_python,
    opensim_version,
    read_opensim_table,
    run_opensim_ik,
)

FIXTURE = Path(__file__).parent / "fixtures" / "opensim_marker_errors.json"
FIXTURE_KEYS = ("osim-gait2392-walk", "osim-gait2354-walk")
PER_FRAME = ("times", "marker_frames", "marker_rms_m", "marker_max_m", "weighted_sse_m2")


def _trc_names_and_times(path: Path) -> tuple[list[str], np.ndarray]:
    """Marker names (header line 4) and the Time column of a TRC file."""
    lines = path.read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n.strip()]
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    return names, np.array([float(r[1]) for r in rows])


def _osim_marker_names(path: Path) -> set[str]:
    return {m.get("name") for m in ET.parse(path).getroot().iter("Marker")}


def _applied_marker_tasks(setup: Path) -> dict[str, float]:
    tasks = ET.parse(setup).getroot().iter("IKMarkerTask")
    return {
        t.get("name"): float(t.findtext("weight"))
        for t in tasks
        if t.findtext("apply", "true").strip() == "true"
    }


@pytest.fixture(scope="module")
def fixture() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def opensim_python() -> Path:
    python = find_opensim_python()
    if python is None:
        pytest.skip("no OpenSim venv: run solvers.opensim_peer.ensure_opensim_env() once")
    return python


# --- the fixture, without OpenSim ---------------------------------------------------------------


@pytest.mark.parametrize("key", FIXTURE_KEYS)
def test_fixture_is_well_formed(fixture, key):
    assert "definition" in fixture and "unweighted" in fixture["definition"]
    entry = fixture[key]
    assert entry["opensim_version"].startswith("version 4.6")
    n = len(entry["times"])
    assert n > 0
    assert all(len(entry[k]) == n for k in PER_FRAME)
    assert set(entry["markers_used"]) == set(entry["weights"])
    assert all(w > 0 for w in entry["weights"].values())


@pytest.mark.parametrize("key", FIXTURE_KEYS)
def test_fixture_numbers_obey_their_definition(fixture, key):
    entry = fixture[key]
    rms, peak = np.array(entry["marker_rms_m"]), np.array(entry["marker_max_m"])
    sse = np.array(entry["total_squared_error_m2"])
    wsse = np.array(entry["weighted_sse_m2"])
    weights = np.array(list(entry["weights"].values()))
    n_used = len(entry["markers_used"])
    assert np.all(sse >= 0) and np.all(wsse >= 0)
    assert np.all(rms <= peak)
    np.testing.assert_allclose(rms**2 * n_used, sse, rtol=1e-12)
    assert np.all(peak**2 <= sse * (1 + 1e-12))
    assert np.all(wsse >= weights.min() * sse * (1 - 1e-12))
    assert np.all(wsse <= weights.max() * sse * (1 + 1e-12))
    assert all(m in entry["markers_used"] for m in entry["worst_marker"])
    # plausible for this trial: centimetre residuals, nothing near a metre
    assert 0.005 < rms.mean() < 0.05 and peak.max() < 0.2


@pytest.mark.parametrize("key", FIXTURE_KEYS)
def test_fixture_matches_the_data_it_was_computed_from(fixture, data_dir, key):
    entry = fixture[key]
    folder = data_dir / key
    trc_names, trc_times = _trc_names_and_times(folder / entry["markers"])
    tracked = _applied_marker_tasks(folder / entry["setup"])
    model_markers = _osim_marker_names(folder / entry["model"])
    expected = {m for m in tracked if m in trc_names and m in model_markers}
    assert set(entry["markers_used"]) == expected
    assert entry["weights"] == {m: tracked[m] for m in entry["markers_used"]}

    start, end = entry["time_range"]
    coordinates = read_opensim_table(folder / entry["coordinates"])
    in_range = coordinates.times[
        (coordinates.times >= start - 1e-9) & (coordinates.times <= end + 1e-9)
    ]
    np.testing.assert_allclose(entry["times"], in_range, atol=1e-12)
    assert np.all(np.diff(entry["times"]) > 0)
    assert trc_times[0] - 1e-9 <= entry["times"][0] and entry["times"][-1] <= trc_times[-1] + 1e-9
    interval = np.median(np.diff(trc_times))
    paired = trc_times[np.array(entry["marker_frames"])]
    assert np.all(np.abs(paired - np.array(entry["times"])) <= 0.25 * interval)


# --- the table reader and the coordinate comparison ---------------------------------------------


def test_reader_on_opensim_files(data_dir):
    legacy = read_opensim_table(
        data_dir / "osim-gait2392-walk/OutputReference/subject01_walk1_ik.mot"
    )
    assert legacy.in_degrees is None  # a SIMM header, which does not say
    assert legacy.values.shape == (211, 164) and "knee_angle_r" in legacy.names
    modern = read_opensim_table(
        data_dir / "opensim46-reference/osim-gait2354-walk/subject01_walk1_ik_opensim46.mot"
    )
    assert modern.in_degrees is True
    truth = read_opensim_table(data_dir / "nimble-arnold2013-synthetic/subject01/coordinates.sto")
    assert truth.in_degrees is None and truth.values.shape[1] == 33
    for table in (legacy, modern, truth):
        assert np.all(np.diff(table.times) > 0) and np.all(np.isfinite(table.values))


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("nRows=1\ntime\ta\n0\t1\n", None),
        ("endheader\ntime\ta\n0\t1\n0.1\tx\n", 4),
        ("endheader\ntime\ta\n0\t1\t2\n", 3),
        ("endheader\nangle\ta\n0\t1\n", 2),
    ],
)
def test_reader_refuses_malformed_tables(tmp_path, text, line):
    path = tmp_path / "bad.mot"
    path.write_text(text)
    with pytest.raises(FileFormatError) as caught:
        read_opensim_table(path)
    assert caught.value.path == str(path) and caught.value.line == line
    with pytest.raises(FileFormatError, match="not found"):
        read_opensim_table(tmp_path / "absent.mot")


def _random_motion(rng: np.random.Generator, times: np.ndarray, names: tuple[str, ...]) -> Motion:
    return Motion(names, times, rng.normal(size=(len(times), len(names))))


def test_coordinate_errors_properties():
    rng = np.random.default_rng(20240611)
    names = ("a", "b", "c")
    times = 0.5 + np.arange(40) / 60.0
    truth = _random_motion(rng, times, names)
    assert coordinate_rms_errors(truth, truth) == {n: 0.0 for n in names}
    offsets = rng.normal(size=3)
    shifted = Motion(names, times, truth.values + offsets)
    for n, offset in zip(names, offsets):
        assert coordinate_rms_errors(shifted, truth)[n] == pytest.approx(abs(offset), rel=1e-12)
    # every other frame, the columns in another order, plus a column the truth lacks
    part = Motion(
        ("c", "a", "z"),
        times[::2],
        np.column_stack([truth.values[::2, 2], truth.values[::2, 0], times[::2]]),
    )
    assert coordinate_rms_errors(part, truth) == {"c": 0.0, "a": 0.0}
    noisy = Motion(names, times, truth.values + rng.normal(scale=1e-3, size=truth.values.shape))
    expected = np.sqrt(np.mean((noisy.values - truth.values) ** 2, axis=0))
    np.testing.assert_allclose(
        list(coordinate_rms_errors(noisy, truth).values()), expected, rtol=1e-12
    )
    with pytest.raises(OpenSimPeerError, match="share no time"):
        coordinate_rms_errors(Motion(names, times + 0.001, truth.values), truth)
    with pytest.raises(CoordinateError):
        coordinate_rms_errors(truth, truth, names=["a", "nope"])


# --- environment and input checks, before any subprocess ----------------------------------------


def test_find_opensim_python_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(OPENSIM_PYTHON_ENV, str(tmp_path / "missing-python"))
    with pytest.raises(OpenSimPeerError, match=OPENSIM_PYTHON_ENV):
        find_opensim_python()
    python = tmp_path / "python"
    python.write_text("")
    monkeypatch.setenv(OPENSIM_PYTHON_ENV, str(python))
    assert find_opensim_python() == python
    monkeypatch.delenv(OPENSIM_PYTHON_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "empty-cache"))
    assert find_opensim_python() is None


def test_bad_input_is_refused_before_opensim_starts(data_dir, tmp_path, monkeypatch):
    folder = data_dir / "osim-gait2354-walk"
    model, markers = (
        folder / "OutputReference/subject01_simbody.osim",
        folder / "subject01_walk1.trc",
    )
    absent = Path("/nonexistent/python")  # reaching the subprocess would be a different error
    with pytest.raises(FileFormatError, match="model file not found"):
        run_opensim_ik(tmp_path / "no.osim", markers, output_dir=tmp_path, python=absent)
    with pytest.raises(MarkerError, match=r"R\.Heel") as caught:
        run_opensim_ik(
            model, markers, output_dir=tmp_path, marker_weights={"R.Heel": -1.0}, python=absent
        )
    assert caught.value.markers == ("R.Heel",)
    with pytest.raises(OpenSimPeerError, match="accuracy"):
        run_opensim_ik(model, markers, output_dir=tmp_path, accuracy=0.0, python=absent)
    with pytest.raises(OpenSimPeerError, match="time_range"):
        run_opensim_ik(model, markers, output_dir=tmp_path, time_range=(1.0, 0.5), python=absent)
    with pytest.raises(CoordinateError, match="knee_angle_r"):
        run_opensim_ik(
            model,
            markers,
            output_dir=tmp_path,
            python=absent,
            coordinate_tasks={"knee_angle_r": CoordinateTask(weight=math.nan)},
        )
    monkeypatch.delenv(OPENSIM_PYTHON_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "empty-cache"))
    with pytest.raises(OpenSimPeerError, match="ensure_opensim_env"):
        run_opensim_ik(model, markers, output_dir=tmp_path)


# --- with OpenSim ---------------------------------------------------------------------------------


def _listing(folder: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime for p in sorted(folder.rglob("*"))}


@pytest.mark.slow
def test_ik_tool_reproduces_its_stored_output(opensim_python, data_dir, tmp_path, fixture):
    folder = data_dir / "osim-gait2354-walk"
    before = _listing(folder)
    result = run_opensim_ik(
        folder / "OutputReference/subject01_simbody.osim",
        folder / "subject01_walk1.trc",
        setup=folder / "subject01_Setup_IK.xml",
        output_dir=tmp_path / "out",
        time_range=(0.4, 0.6),
        python=opensim_python,
    )
    assert _listing(folder) == before  # nothing written into the data folder
    assert result.opensim_version == opensim_version(opensim_python)
    assert result.n_frames == 13
    for path in (result.motion_path, result.marker_errors_path, result.setup_path):
        assert path is not None and path.parent == tmp_path / "out" and path.is_file()
    assert result.markers_used == tuple(fixture["osim-gait2354-walk"]["markers_used"])
    assert result.accuracy == 1e-5 and result.constraint_weight == 20.0

    # the stored 4.6 run covered 0.4-1.6 s from the same start: its first frames are these. The
    # same build of OpenSim 4.6 repeats itself here bit for bit, but not the stored run, made on
    # another machine of this kind: its IK stops at accuracy 1e-5 (the setup's), and the two runs
    # differ by up to 0.08 deg (lumbar rotation, a flat direction of the markers) and 0.02 mm,
    # at marker objectives within 1.3e-5 relative (measured). The check is then that our wrapper
    # hands OpenSim the same problem: the same optimum within 10x the setup's accuracy, and the
    # same posture within a fraction of a degree
    stored_path = data_dir / "opensim46-reference/osim-gait2354-walk/subject01_walk1_ik_opensim46.mot"
    stored = read_opensim_table(stored_path)
    written = read_opensim_table(result.motion_path)
    for name in written.names:
        tolerance = 0.25 if result.coordinate_kinds.get(name) == "rotational" else 1e-4  # deg, m
        np.testing.assert_allclose(written.column(name), stored.column(name)[:13], atol=tolerance)
    model = folder / "OutputReference/subject01_simbody.osim"
    trc, setup = folder / "subject01_walk1.trc", folder / "subject01_Setup_IK.xml"
    ours = evaluate_opensim_marker_errors(model, trc, result.motion_path, setup=setup, time_range=(0.4, 0.6),
                                          python=opensim_python).weighted_squared_error
    theirs = evaluate_opensim_marker_errors(model, trc, stored_path, setup=setup, time_range=(0.4, 0.6),
                                            python=opensim_python).weighted_squared_error
    np.testing.assert_allclose(ours, theirs[: len(ours)], rtol=1e-4)
    for name, kind in result.coordinate_kinds.items():
        in_file = written.column(name)
        expected = np.radians(in_file) if kind == "rotational" else in_file
        np.testing.assert_allclose(result.motion.column(name), expected, rtol=1e-12, atol=1e-15)

    errors = result.marker_errors
    assert errors is not None and len(errors.rms) == 13
    assert np.all(errors.rms <= errors.max)
    np.testing.assert_allclose(errors.times, result.motion.times, atol=1e-9)
    timings = result.timings
    assert 0 < timings.run_s < timings.wall_s and timings.model_load_s > 0
    assert timings.per_frame_s == pytest.approx(timings.run_s / 13)


@pytest.mark.slow
def test_evaluation_reproduces_the_errors_the_ik_tool_reports(opensim_python, data_dir, tmp_path):
    folder = data_dir / "osim-gait2354-walk"
    common = {
        "model": folder / "OutputReference/subject01_simbody.osim",
        "markers": folder / "subject01_walk1.trc",
    }
    setup = folder / "subject01_Setup_IK.xml"
    ik = run_opensim_ik(**common, setup=setup, output_dir=tmp_path, time_range=(1.0, 1.2))
    evaluated = evaluate_opensim_marker_errors(**common, coordinates=ik.motion_path, setup=setup)
    assert ik.marker_errors is not None
    assert evaluated.markers_used == ik.markers_used
    # the .mot keeps angles to 1e-8 deg and the .sto errors to 1e-8 m
    for field in ("rms", "max", "total_squared_error"):
        np.testing.assert_allclose(
            getattr(evaluated.errors, field), getattr(ik.marker_errors, field), atol=1e-7
        )


@pytest.mark.slow
def test_evaluation_reproduces_the_fixture(opensim_python, data_dir, fixture):
    key = "osim-gait2354-walk"
    entry = fixture[key]
    folder = data_dir / key
    evaluated = evaluate_opensim_marker_errors(
        folder / entry["model"],
        folder / entry["markers"],
        folder / entry["coordinates"],
        setup=folder / entry["setup"],
        time_range=tuple(entry["time_range"]),
    )
    np.testing.assert_allclose(evaluated.errors.rms, entry["marker_rms_m"], rtol=1e-12)
    np.testing.assert_allclose(
        evaluated.weighted_squared_error, entry["weighted_sse_m2"], rtol=1e-12
    )


@pytest.mark.slow
def test_ground_truth_posture_reproduces_synthetic_markers(opensim_python, data_dir, tmp_path):
    """Noise-free markers made from the model at coordinates.sto: OpenSim's FK lands on them."""
    subject = data_dir / "nimble-arnold2013-synthetic/subject01"
    model, markers = subject / "subject01.osim", subject / "trials/walk2/markers.trc"
    before = _listing(subject)
    evaluated = evaluate_opensim_marker_errors(
        model, markers, subject / "coordinates.sto", include_positions=True
    )
    assert evaluated.filled_dependent_coordinates == ("knee_angle_r_beta", "knee_angle_l_beta")
    assert evaluated.coordinates_in_degrees is False
    assert evaluated.errors.max.max() < 1e-9
    trc_names, _ = _trc_names_and_times(markers)
    assert set(evaluated.markers_used) == set(trc_names) & _osim_marker_names(model)
    assert set(evaluated.marker_weights) == {1.0}
    assert evaluated.model_marker_positions.shape == (223, len(evaluated.markers_used), 3)

    ik = run_opensim_ik(
        model,
        markers,
        output_dir=tmp_path,
        time_range=(3.38, 3.43),
        accuracy=1e-6,
    )
    assert _listing(subject) == before  # OpenSim wrote nothing (opensim.log) there
    assert ik.markers_used == evaluated.markers_used and ik.n_frames == 11
    table = read_opensim_table(subject / "coordinates.sto")
    truth = Motion(table.names, table.times, table.values)  # the file is in radians and metres
    errors = coordinate_rms_errors(ik.motion, truth)
    rotational = [n for n, kind in ik.coordinate_kinds.items() if kind == "rotational"]
    assert np.degrees(np.mean([errors[n] for n in rotational])) < 0.2
    assert max(errors[n] for n in ("pelvis_tx", "pelvis_ty", "pelvis_tz")) < 1e-3


@pytest.mark.slow
def test_opensim_failures_come_back_typed(opensim_python, data_dir, tmp_path):
    folder = data_dir / "osim-gait2354-walk"
    model, markers = (
        folder / "OutputReference/subject01_simbody.osim",
        folder / "subject01_walk1.trc",
    )
    coordinates = folder / "OutputReference/subject01_walk1_ik.mot"
    with pytest.raises(MarkerError, match="NoSuchMarker") as caught:
        run_opensim_ik(model, markers, output_dir=tmp_path, marker_weights={"NoSuchMarker": 1.0})
    assert caught.value.markers == ("NoSuchMarker",)
    with pytest.raises(CoordinateError, match="no_such_coordinate"):
        run_opensim_ik(
            model,
            markers,
            output_dir=tmp_path,
            coordinate_tasks={"no_such_coordinate": CoordinateTask(weight=1.0)},
        )
    broken = tmp_path / "broken.osim"
    broken.write_text("<OpenSimDocument Version='40000'><Model name='x'><BodySet>")
    with pytest.raises(SolverError, match="OpenSim failed") as failed:
        run_opensim_ik(broken, markers, output_dir=tmp_path)
    assert failed.value.status == "opensim"

    table = coordinates.read_text().splitlines()
    header_end = table.index("endheader")
    labels = table[header_end + 1].split("\t")
    drop = labels.index("knee_angle_r")
    trimmed = table[: header_end + 1] + [
        "\t".join(v for k, v in enumerate(line.split("\t")) if k != drop)
        for line in table[header_end + 1 :]
    ]
    without_knee = tmp_path / "without_knee.mot"
    without_knee.write_text("\n".join(trimmed).replace("nColumns=24", "nColumns=23") + "\n")
    with pytest.raises(CoordinateError, match="knee_angle_r"):
        evaluate_opensim_marker_errors(model, markers, without_knee)

    body = table[header_end + 2 :]
    shifted_rows = [
        "\t".join([f"{float(line.split(chr(9))[0]) + 0.008:.6f}", *line.split("\t")[1:]])
        for line in body
        if line.strip()
    ]
    off_grid = tmp_path / "off_grid.mot"
    off_grid.write_text("\n".join(table[: header_end + 2] + shifted_rows) + "\n")
    with pytest.raises(FileFormatError, match="no frame at t"):
        evaluate_opensim_marker_errors(model, markers, off_grid)

    left_out = evaluate_opensim_marker_errors(
        model,
        markers,
        coordinates,
        setup=folder / "subject01_Setup_IK.xml",
        marker_weights={"Top.Head": 0.0, "Sternum": 3.0},
        time_range=(0.4, 0.5),
    )
    assert "Top.Head" not in left_out.markers_used
    assert dict(zip(left_out.markers_used, left_out.marker_weights))["Sternum"] == 3.0
