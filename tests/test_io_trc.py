"""TRC reader and writer: round trips, the awkward dialects, the unit and zero rules, bad files."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import FileFormatError, UnitsError
from casmocap.io.atomic import atomic_output
from casmocap.io.axes import AxesError, AxisMap
from casmocap.io.trc import HEADER_KEYS, read_trc, read_trc_with_report, write_trc
from casmocap.motion import MarkerTrajectories

C3D_DIR = "osim-core-c3d"


def random_trajectories(seed: int, n_frames: int = 40, n_markers: int = 7) -> MarkerTrajectories:
    """Markers wandering about a 2 m capture volume, 100 Hz, ~10 % gaps."""
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-1.0, 1.0, size=(n_frames, n_markers, 3)) + np.array([0.5, 1.0, 0.0])
    positions[rng.random((n_frames, n_markers)) < 0.1] = np.nan
    times = 0.25 + np.arange(n_frames) / 100.0
    names = tuple(f"M{k}.{'LR'[k % 2]}" for k in range(n_markers))
    return MarkerTrajectories(names, times, positions, rate=100.0)


def same_nan_pattern(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(np.isnan(a), np.isnan(b)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_in_metres_is_bit_exact(tmp_path: Path, seed: int) -> None:
    original = random_trajectories(seed)
    path = tmp_path / "markers.trc"
    write_trc(path, original, units="m")
    back, report = read_trc_with_report(path)
    assert back.names == original.names
    assert np.array_equal(back.times, original.times)
    assert np.array_equal(back.positions, original.positions, equal_nan=True)
    assert back.rate == original.rate
    assert report.units == "m" and report.declared_units == "m"
    assert report.missing_in_file == int(np.isnan(original.positions[:, :, 0]).sum())
    assert report.zero_samples_converted == 0


@pytest.mark.parametrize("units", ["mm", "cm"])
def test_round_trip_in_millimetres_and_centimetres(tmp_path: Path, units: str) -> None:
    original = random_trajectories(3)
    path = tmp_path / "markers.trc"
    write_trc(path, original, units=units)
    back, report = read_trc_with_report(path)
    assert report.declared_units == units
    assert same_nan_pattern(back.positions, original.positions)
    finite = ~np.isnan(original.positions)
    assert np.max(np.abs(back.positions[finite] - original.positions[finite])) < 1e-12
    assert np.array_equal(back.times, original.times)


def test_written_file_has_the_opensim_layout(tmp_path: Path) -> None:
    original = random_trajectories(4, n_frames=3, n_markers=2)
    path = tmp_path / "layout.trc"
    write_trc(path, original, units="mm")
    lines = path.read_text().split("\n")
    assert lines[0].startswith("PathFileType\t4\t(X/Y/Z)")
    assert lines[1].split("\t") == list(HEADER_KEYS)
    header = dict(zip(HEADER_KEYS, lines[2].split("\t")))
    assert header["Units"] == "mm"
    assert int(header["NumFrames"]) == 3 and int(header["NumMarkers"]) == 2
    assert [t for t in lines[3].split("\t") if t] == ["Frame#", "Time", *original.names]
    assert [t for t in lines[4].split("\t") if t] == ["X1", "Y1", "Z1", "X2", "Y2", "Z2"]
    assert lines[5] == ""
    assert [int(line.split("\t")[0]) for line in lines[6:9]] == [1, 2, 3]
    fields = [line.split("\t") for line in lines[6:9]]
    assert all(len(f) == 2 + 3 * 2 for f in fields)
    missing = np.isnan(original.positions[:, :, 0])
    for frame in range(3):
        for marker in range(2):
            written = fields[frame][2 + 3 * marker : 5 + 3 * marker]
            assert (written == ["NaN"] * 3) == bool(missing[frame, marker])


def test_axes_round_trip_and_meaning(tmp_path: Path) -> None:
    original = random_trajectories(5)
    path = tmp_path / "axes.trc"
    write_trc(path, original, axes="ZXY")
    back = read_trc(path, axes="ZXY")
    assert np.array_equal(back.positions, original.positions, equal_nan=True)
    # "ZXY": world x is file Z, world y is file X, world z is file Y
    as_in_file = read_trc(path)
    assert np.array_equal(as_in_file.positions[..., 2], original.positions[..., 0], equal_nan=True)
    assert np.array_equal(as_in_file.positions[..., 0], original.positions[..., 1], equal_nan=True)
    assert np.array_equal(as_in_file.positions[..., 1], original.positions[..., 2], equal_nan=True)


def test_signed_axes_are_a_rotation() -> None:
    axis_map = AxisMap.parse("x-zy")
    rotation = axis_map.rotation_file_to_world
    assert axis_map.spec == "X-ZY"
    assert np.allclose(rotation @ rotation.T, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1)
    rng = np.random.default_rng(6)
    points = rng.normal(size=(5, 3))
    assert np.allclose(axis_map.points_file_to_world(points), points @ rotation.T)
    assert np.allclose(axis_map.points_world_to_file(axis_map.points_file_to_world(points)), points)


@pytest.mark.parametrize("bad", ["XY", "XXZ", "-XYZ", "XYZW", "ABC", "XYZ-"])
def test_bad_axes_strings_are_refused(bad: str) -> None:
    with pytest.raises(AxesError):
        AxisMap.parse(bad)


def test_units_argument_overrides_the_header(data_dir: Path) -> None:
    path = data_dir / "osim-gait2392-walk" / "subject01_walk1.trc"
    in_mm = read_trc(path)
    as_if_metres = read_trc(path, units="m", check_units=False)
    assert np.allclose(as_if_metres.positions, in_mm.positions * 1000.0, rtol=1e-15, equal_nan=True)


def _with_units(source: Path, target: Path, units: str) -> Path:
    lines = source.read_text().split("\n")
    header = lines[2].split("\t")
    header[HEADER_KEYS.index("Units")] = units
    lines[2] = "\t".join(header)
    target.write_text("\n".join(lines))
    return target


def test_metres_declared_as_millimetres_raise_units_error(data_dir: Path, tmp_path: Path) -> None:
    source = data_dir / "osim-core-ik-tests" / "subject01_synthetic_marker_data.trc"
    wrong = _with_units(source, tmp_path / "wrong_mm.trc", "mm")
    with pytest.raises(UnitsError) as caught:
        read_trc(wrong)
    message = str(caught.value)
    assert str(wrong) in message and "units='m'" in message
    fixed = read_trc(wrong, units="m")
    assert np.array_equal(fixed.positions, read_trc(source).positions, equal_nan=True)


def test_millimetres_declared_as_metres_raise_units_error(data_dir: Path, tmp_path: Path) -> None:
    source = data_dir / "osim-gait2392-walk" / "subject01_walk1.trc"
    wrong = _with_units(source, tmp_path / "wrong_m.trc", "m")
    with pytest.raises(UnitsError) as caught:
        read_trc(wrong)
    assert str(wrong) in str(caught.value) and "units='mm'" in str(caught.value)
    assert np.allclose(read_trc(wrong, units="mm").positions, read_trc(source).positions)


def test_unknown_units_raise(tmp_path: Path, data_dir: Path) -> None:
    source = data_dir / "osim-core-c3d" / "exampleFormat.trc"
    wrong = _with_units(source, tmp_path / "furlong.trc", "furlongs")
    with pytest.raises(UnitsError, match="furlongs"):
        read_trc(wrong)


def test_zero_rule_is_explicit_and_counted(data_dir: Path) -> None:
    path = data_dir / C3D_DIR / "test_walking.trc"
    kept, kept_report = read_trc_with_report(path, zeros_as_missing=False, check_units=False)
    dropped, dropped_report = read_trc_with_report(path)
    zero_samples = (kept.positions == 0.0).all(axis=2)
    assert zero_samples.any()
    assert kept_report.zero_samples_converted == 0 and not kept_report.zeros_as_missing
    assert dropped_report.zero_samples_converted == int(zero_samples.sum())
    assert np.array_equal(~dropped.visibility, zero_samples | ~kept.visibility)
    both = dropped.visibility
    assert np.array_equal(dropped.positions[both], kept.positions[both])


def test_blank_and_nan_spellings_read_as_missing(data_dir: Path) -> None:
    # exampleFormat.trc: marker1 is blank in frame 1, marker2 is "Nan nan NAN" in frame 3
    markers = read_trc(data_dir / C3D_DIR / "exampleFormat.trc")
    expected_missing = np.zeros((5, 3), dtype=bool)
    expected_missing[0, 0] = True
    expected_missing[2, 1] = True
    assert np.array_equal(~markers.visibility, expected_missing)
    assert np.allclose(markers.marker("marker2")[0], [-0.152, 0.245, -1.71], rtol=0, atol=1e-15)


def test_e_format_numbers(data_dir: Path) -> None:
    markers = read_trc(data_dir / C3D_DIR / "dataWithEformat.trc")
    # first row of the file: RFAsuperior = -2.73E-01 7.46E-02 -1.57E+00 (metres)
    assert np.allclose(markers.positions[0, 0], [-0.273, 0.0746, -1.57], rtol=0, atol=1e-15)
    assert markers.rate == pytest.approx(119.88012)


def test_nan_padded_with_spaces(data_dir: Path) -> None:
    markers, report = read_trc_with_report(data_dir / C3D_DIR / "dataWithNaNsWithSpaces.trc")
    assert not markers.visibility[0, markers.index("LASI")]
    assert report.missing_in_file == int((~markers.visibility).sum()) > 0


def test_line_endings_do_not_matter(data_dir: Path, tmp_path: Path) -> None:
    source = data_dir / "osim-gait10dof-walk" / "opensim-core_Tests_shared"
    source = source / "gait10dof18musc_walk_CRLF_line_ending.trc"
    text = source.read_bytes().replace(b"\r\n", b"\n")
    reference = read_trc(source)
    for ending in (b"\r\n", b"\r"):
        path = tmp_path / f"ending_{len(ending)}.trc"
        path.write_bytes(text.replace(b"\n", ending))
        again = read_trc(path)
        assert again.names == reference.names
        assert np.array_equal(again.positions, reference.positions, equal_nan=True)
        assert np.array_equal(again.times, reference.times)


def test_num_frames_disagreeing_with_rows_is_reported(data_dir: Path) -> None:
    markers, report = read_trc_with_report(data_dir / "osim-core-ik-tests" / "abdbonepin.trc")
    lines = (data_dir / "osim-core-ik-tests" / "abdbonepin.trc").read_text().splitlines()
    data_rows = [line for line in lines[5:] if line.strip()]
    assert markers.n_frames == len(data_rows)
    assert report.declared_frames is not None and report.declared_frames != len(data_rows)
    assert any("NumFrames" in w for w in report.warnings)


def _real_lines(data_dir: Path) -> list[str]:
    return (data_dir / "osim-gait2392-walk" / "subject01_walk1.trc").read_text().split("\n")


def test_truncated_line_raises_with_line_number(data_dir: Path, tmp_path: Path) -> None:
    lines = _real_lines(data_dir)
    kept = lines[:20]
    kept[-1] = kept[-1][: len(kept[-1]) // 2]
    path = tmp_path / "truncated.trc"
    path.write_text("\n".join(kept))
    with pytest.raises(FileFormatError) as caught:
        read_trc(path)
    assert caught.value.line == 20 and str(path) in str(caught.value)


def test_non_numeric_field_names_line_and_marker(data_dir: Path, tmp_path: Path) -> None:
    lines = _real_lines(data_dir)
    fields = lines[9].split("\t")
    fields[2 + 3 * 4 + 1] = "12,5"
    lines[9] = "\t".join(fields)
    path = tmp_path / "comma.trc"
    path.write_text("\n".join(lines))
    with pytest.raises(FileFormatError) as caught:
        read_trc(path)
    assert caught.value.line == 10
    assert "marker 5 coordinate Y" in str(caught.value) and "'12,5'" in str(caught.value)


def test_extra_columns_raise(data_dir: Path, tmp_path: Path) -> None:
    lines = _real_lines(data_dir)
    lines[8] = lines[8] + "\t1.0\t2.0\t3.0"
    path = tmp_path / "extra.trc"
    path.write_text("\n".join(lines))
    with pytest.raises(FileFormatError) as caught:
        read_trc(path)
    assert caught.value.line == 9


def test_marker_count_mismatch_raises(data_dir: Path, tmp_path: Path) -> None:
    lines = _real_lines(data_dir)
    header = lines[2].split("\t")
    header[HEADER_KEYS.index("NumMarkers")] = "40"
    lines[2] = "\t".join(header)
    path = tmp_path / "count.trc"
    path.write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match="NumMarkers"):
        read_trc(path)


@pytest.mark.parametrize(
    "content",
    ["", "not a trc file\n1\t2\t3\n", "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\n"],
    ids=["empty", "no-header", "header-only"],
)
def test_malformed_files_raise_file_format_error(tmp_path: Path, content: str) -> None:
    path = tmp_path / "bad.trc"
    path.write_text(content)
    with pytest.raises(FileFormatError) as caught:
        read_trc(path)
    assert str(path) in str(caught.value)


def test_header_without_rows_raises(data_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "no_rows.trc"
    path.write_text("\n".join(_real_lines(data_dir)[:6]))
    with pytest.raises(FileFormatError, match="no data rows"):
        read_trc(path)


def test_failed_write_leaves_previous_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "keep.trc"
    write_trc(path, random_trajectories(7))
    before = path.read_bytes()
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half a file")
        raise RuntimeError("interrupted")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.trc"]


def test_single_frame_needs_a_rate(tmp_path: Path) -> None:
    one = MarkerTrajectories(("A",), [0.0], np.ones((1, 1, 3)))
    with pytest.raises(FileFormatError, match="rate"):
        write_trc(tmp_path / "one.trc", one)
    write_trc(tmp_path / "one.trc", one, rate=50.0)
    assert read_trc(tmp_path / "one.trc", check_units=False).rate == 50.0


def _opensim_python() -> Path | None:
    configured = os.environ.get("CASMOCAP_OPENSIM_PYTHON")
    candidate = (
        Path(configured)
        if configured
        else Path.home() / ".cache" / "casmocap" / "opensim-venv" / "bin" / "python"
    )
    return candidate if candidate.is_file() else None


OPENSIM_READ_TRC = """
import json, math, sys
import opensim
table = opensim.TimeSeriesTableVec3(sys.argv[1])
rows = []
for r in range(table.getNumRows()):
    row = table.getRowAtIndex(r)
    rows.append([[None if math.isnan(row[c][k]) else row[c][k] for k in range(3)]
                 for c in range(table.getNumColumns())])
print(json.dumps({"labels": list(table.getColumnLabels()),
                  "times": list(table.getIndependentColumn()),
                  "units": table.getTableMetaDataAsString("Units"), "rows": rows}))
"""


def test_opensim_reads_what_we_write(tmp_path: Path) -> None:
    python = _opensim_python()
    if python is None:
        pytest.skip("no OpenSim python (set CASMOCAP_OPENSIM_PYTHON or create the opensim venv)")
    original = random_trajectories(8, n_frames=12, n_markers=4)
    path = tmp_path / "for_opensim.trc"
    write_trc(path, original, units="mm")
    done = subprocess.run(
        [str(python), "-c", OPENSIM_READ_TRC, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["labels"] == list(original.names)
    assert seen["units"] == "mm"
    assert np.allclose(seen["times"], original.times, rtol=0, atol=1e-15)
    in_mm = np.array(
        [[[np.nan if v is None else v for v in m] for m in row] for row in seen["rows"]]
    )
    assert same_nan_pattern(in_mm, original.positions)
    finite = ~np.isnan(original.positions)
    assert np.max(np.abs(in_mm[finite] / 1000.0 - original.positions[finite])) < 1e-12
