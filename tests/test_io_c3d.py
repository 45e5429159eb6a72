"""C3D reader and writer: round trips, labels, residuals, times, malformed files, isolation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import FileFormatError, UnitsError
from casmocap.io.c3d import read_c3d, read_c3d_with_report, write_c3d
from casmocap.io.c3d_points import extract_points
from casmocap.io.trc import read_trc
from casmocap.motion import MarkerTrajectories

C3D_DIR = "osim-core-c3d"


def random_trajectories(seed: int, n_frames: int = 30, n_markers: int = 6) -> MarkerTrajectories:
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-1.0, 1.0, size=(n_frames, n_markers, 3)) + np.array([0.5, 1.0, 0.0])
    positions[rng.random((n_frames, n_markers)) < 0.15] = np.nan
    times = (25 + np.arange(n_frames)) / 100.0
    names = tuple(f"M{k}" for k in range(n_markers))
    return MarkerTrajectories(names, times, positions, rate=100.0)


def float32_in(positions: np.ndarray, per_metre: float) -> np.ndarray:
    """What a float C3D in a unit with ``per_metre`` units per metre stores, read back in metres."""
    return (positions * per_metre).astype(np.float32).astype(float) / per_metre


@pytest.mark.parametrize(("units", "per_metre"), [("mm", 1000.0), ("m", 1.0)])
def test_round_trip(tmp_path: Path, units: str, per_metre: float) -> None:
    original = random_trajectories(0)
    path = tmp_path / "markers.c3d"
    write_c3d(path, original, units=units)
    back, report = read_c3d_with_report(path)
    assert report.declared_units == units
    assert back.names == original.names and back.rate == original.rate
    assert np.array_equal(back.visibility, original.visibility)
    assert np.allclose(back.times, original.times, rtol=0, atol=1e-12)
    expected = float32_in(original.positions, per_metre)
    assert np.array_equal(back.positions, expected, equal_nan=True)
    assert report.missing_in_file == int((~original.visibility).sum())


def test_round_trip_many_markers_uses_labels2(tmp_path: Path) -> None:
    original = random_trajectories(1, n_frames=5, n_markers=300)
    path = tmp_path / "many.c3d"
    write_c3d(path, original)
    back = read_c3d(path)
    assert back.names == original.names
    assert np.array_equal(back.visibility, original.visibility)


def test_axes_round_trip(tmp_path: Path) -> None:
    original = random_trajectories(2)
    path = tmp_path / "axes.c3d"
    write_c3d(path, original, axes="XZ-Y", units="m")
    back = read_c3d(path, axes="XZ-Y")
    assert np.array_equal(back.positions, float32_in(original.positions, 1.0), equal_nan=True)
    raw = read_c3d(path)
    # "XZ-Y": world z = -file Y, so file Y = -world z
    assert np.array_equal(raw.positions[..., 1], -back.positions[..., 2], equal_nan=True)


def test_times_off_the_frame_grid_are_refused(tmp_path: Path) -> None:
    shifted = random_trajectories(3)
    off_grid = MarkerTrajectories(
        shifted.names, shifted.times + 0.003, shifted.positions, rate=100.0
    )
    with pytest.raises(FileFormatError, match="whole frame"):
        write_c3d(tmp_path / "off.c3d", off_grid)
    uneven_times = shifted.times.copy()
    uneven_times[5:] += 0.5
    uneven = MarkerTrajectories(shifted.names, uneven_times, shifted.positions, rate=100.0)
    with pytest.raises(FileFormatError, match="evenly"):
        write_c3d(tmp_path / "uneven.c3d", uneven)
    assert not list(tmp_path.iterdir())


def test_c3d_and_its_trc_twin_agree(data_dir: Path) -> None:
    c3d, c3d_report = read_c3d_with_report(data_dir / C3D_DIR / "test_walking.c3d")
    trc = read_trc(data_dir / C3D_DIR / "test_walking.trc")
    assert c3d.names == trc.names and c3d.rate == trc.rate
    assert np.allclose(c3d.times, trc.times, rtol=0, atol=1e-12)
    # the TRC marks gaps with (0, 0, 0), the C3D with negative residuals: the same samples
    assert np.array_equal(c3d.visibility, trc.visibility)
    both = c3d.visibility & trc.visibility
    assert both.mean() > 0.5
    # both hold the same 32-bit numbers: agreement far below a micrometre
    assert np.max(np.abs(c3d.positions[both] - trc.positions[both])) < 1e-9
    assert c3d_report.zero_samples_converted == 0


def test_residuals_mark_missing_samples(data_dir: Path) -> None:
    raw = extract_points(data_dir / C3D_DIR / "walking2.c3d")
    markers = read_c3d(data_dir / C3D_DIR / "walking2.c3d")
    assert np.array_equal(~markers.visibility, raw.residuals < 0)
    assert raw.first_frame >= 1
    assert np.isclose(markers.times[0], (raw.first_frame - 1) / raw.rate)


def test_units_override_and_contradiction(data_dir: Path) -> None:
    path = data_dir / C3D_DIR / "walking5.c3d"
    with pytest.raises(UnitsError) as caught:
        read_c3d(path, units="m")
    assert str(path) in str(caught.value) and "units='mm'" in str(caught.value)
    in_metres = read_c3d(path, units="m", check_units=False)
    assert np.allclose(in_metres.positions, read_c3d(path).positions * 1000.0, equal_nan=True)


def test_computed_points_are_skipped(tmp_path: Path) -> None:
    import ezc3d

    original = random_trajectories(4, n_frames=4, n_markers=3)
    path = tmp_path / "with_angles.c3d"
    names = [*original.names, "LKneeAngles"]
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = names
    c3d.add_parameter("POINT", "UNITS", ["m"])
    c3d.add_parameter("POINT", "ANGLES", ["LKneeAngles"])
    points = np.ones((4, 4, 4))
    points[:3] = np.random.default_rng(5).uniform(0.5, 1.5, size=(3, 4, 4))
    c3d["data"]["points"] = points
    c3d.write(str(path))
    markers, report = read_c3d_with_report(path)
    assert markers.names == original.names
    assert report.skipped_labels == ("LKneeAngles",)
    assert read_c3d(path, include_computed=True).names == tuple(names)


def _corrupt_copies(data_dir: Path, tmp_path: Path) -> dict[str, Path]:
    source = (data_dir / C3D_DIR / "test_walking.c3d").read_bytes()
    rng = np.random.default_rng(6)
    files = {
        "truncated-half": source[: len(source) // 2],
        "truncated-header": source[:600],
        "random-bytes": rng.bytes(5000),
        "empty": b"",
    }
    paths = {}
    for name, content in files.items():
        paths[name] = tmp_path / f"{name}.c3d"
        paths[name].write_bytes(content)
    return paths


@pytest.mark.parametrize("isolate", [False, True], ids=["in-process", "isolated"])
def test_malformed_files_raise_file_format_error(
    data_dir: Path, tmp_path: Path, isolate: bool
) -> None:
    for name, path in _corrupt_copies(data_dir, tmp_path).items():
        with pytest.raises(FileFormatError) as caught:
            read_c3d(path, isolate=isolate)
        assert str(path) in str(caught.value), name
        if name == "truncated-half":
            assert "truncated" in str(caught.value)


def test_isolated_read_equals_in_process_read(data_dir: Path) -> None:
    path = data_dir / C3D_DIR / "walking5.c3d"
    isolated, isolated_report = read_c3d_with_report(path, isolate=True)
    direct, direct_report = read_c3d_with_report(path)
    assert isolated.names == direct.names
    assert np.array_equal(isolated.positions, direct.positions, equal_nan=True)
    assert np.array_equal(isolated.times, direct.times)
    assert isolated_report == direct_report


def _rename_parameter(content: bytes, group: bytes, name: bytes, new_name: bytes) -> bytes:
    """Rename parameter ``group:name`` in a C3D parameter section (same length names only).

    A C3D group record is (name length, -group id, name...), a parameter record is
    (name length, +group id, name...): see https://www.c3d.org (parameter section).
    """
    assert len(name) == len(new_name)
    for offset in range(512, len(content) - len(group) - 2):
        if content[offset + 2 : offset + 2 + len(group)] == group and content[offset] == len(group):
            group_id = 256 - content[offset + 1]  # stored negative (two's complement)
            break
    else:
        raise AssertionError(f"no group {group!r}")
    record = bytes([len(name), group_id]) + name
    at = content.index(record, 512)
    return content[:at] + bytes([len(name), group_id]) + new_name + content[at + len(record) :]


def test_a_parser_crash_becomes_file_format_error(data_dir: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    source = (data_dir / C3D_DIR / "test_walking.c3d").read_bytes()
    path = tmp_path / "no_analog_scale.c3d"
    path.write_bytes(_rename_parameter(source, b"ANALOG", b"SCALE", b"SFALE"))
    with pytest.raises(FileFormatError) as caught:
        read_c3d(path, isolate=True)
    assert str(path) in str(caught.value)
    # whether ezc3d itself dies on this file (it does with ezc3d 1.7: SIGSEGV)
    bare = subprocess.run(
        [sys.executable, "-c", "import ezc3d, sys; ezc3d.c3d(sys.argv[1])", str(path)],
        capture_output=True,
        check=False,
        timeout=120,
    )
    if bare.returncode < 0:
        assert "crashed" in str(caught.value)


def test_c3d_errors_are_plain_messages_and_isolation_limits_time(data_dir, tmp_path, monkeypatch):
    """A header that claims more frames than the file holds is refused with a plain message
    naming the file (no exception repr inside); the isolated parser is stopped at its time
    limit with a typed error."""
    import struct

    import casmocap.io.c3d as c3d_module
    from casmocap.errors import FileFormatError
    from casmocap.io import read_markers

    raw = bytearray((data_dir / "osim-core-c3d" / "test_walking.c3d").read_bytes())
    raw[8:10] = struct.pack("<H", 65000)  # the header's last frame
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(bytes(raw))
    for isolate in (False, True):
        with pytest.raises(FileFormatError) as info:
            read_markers(bad, isolate=isolate)
        text = str(info.value)
        assert "bad.c3d" in text and "FileFormatError(" not in text and "Error('" not in text
    monkeypatch.setattr(c3d_module, "TIME_BASE_S", 0.01)
    monkeypatch.setattr(c3d_module, "TIME_PER_MB_S", 0.0)
    with pytest.raises(FileFormatError, match="did not finish"):
        read_markers(data_dir / "osim-core-c3d" / "test_walking.c3d", isolate=True)


def test_c3d_infinite_coordinates_are_missing_samples(tmp_path):
    import ezc3d

    from casmocap.io import read_markers

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("A", "B")
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.zeros((4, 2, 5))
    pts[3] = 1.0
    pts[:3, 0, :] = np.array([100.0, 200.0, 300.0])[:, None]
    pts[:3, 1, :] = np.array([150.0, 250.0, 1000.0])[:, None]
    pts[0, 0, 2] = np.inf
    pts[1, 1, 3] = -np.inf
    c3d["data"]["points"] = pts
    c3d.write(str(tmp_path / "inf.c3d"))
    m = read_markers(tmp_path / "inf.c3d", check_units=False)
    assert np.isnan(m.positions[2, 0]).all() and np.isnan(m.positions[3, 1]).all()
    assert np.isfinite(m.positions[np.isfinite(m.positions)]).all()
    assert np.isfinite(m.positions[0, 0]).all()
