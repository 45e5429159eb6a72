"""Every marker file of the shared data loads as its PROVENANCE.md table says; the io front door.

The expected counts are parsed from the tables ``| file | size (B) | markers | frames | rate (Hz) |
units | missing (NaN / all-zero) | markers with gaps |`` and the "Marker names" lists of each data
set's PROVENANCE.md, so that the test follows the data rather than a copy of its numbers.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import FileFormatError
from casmocap.io import (
    marker_summary,
    read_markers,
    read_markers_with_report,
    read_motion,
    write_markers,
    write_motion,
)
from casmocap.motion import MarkerTrajectories, Motion

TABLE_HEADER = re.compile(r"^\|\s*file\s*\|\s*size \(B\)\s*\|\s*markers\s*\|", re.IGNORECASE)


@dataclass(frozen=True)
class Expected:
    path: Path
    size: int
    markers: int
    frames: int
    rate: str
    units: str
    nan_fraction: str
    zero_fraction: str
    markers_with_gaps: int
    names: tuple[str, ...] | None


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _names_lists(text: str) -> dict[str, tuple[str, ...]]:
    names: dict[str, tuple[str, ...]] = {}
    pattern = re.compile(r"^- `([^`]+)`: (.*)$")
    for line in text.splitlines():
        match = pattern.match(line.strip())
        if not match:
            continue
        file, listed = match.groups()
        same = re.fullmatch(r"same as `([^`]+)`", listed.strip())
        if same:
            if same.group(1) in names:
                names[file] = names[same.group(1)]
        else:
            names[file] = tuple(n.strip() for n in listed.split(","))
    return names


def expected_marker_files(data_dir: Path) -> list[Expected]:
    found = []
    for provenance in sorted(data_dir.glob("*/PROVENANCE.md")):
        text = provenance.read_text(encoding="utf-8")
        names = _names_lists(text)
        lines = text.splitlines()
        for k, line in enumerate(lines):
            if not TABLE_HEADER.match(line):
                continue
            for row in lines[k + 2 :]:
                if not row.strip().startswith("|"):
                    break
                cells = _cells(row)
                nan_fraction, zero_fraction = (c.strip() for c in cells[6].split("/"))
                found.append(
                    Expected(
                        path=provenance.parent / cells[0],
                        size=int(cells[1]),
                        markers=int(cells[2]),
                        frames=int(cells[3]),
                        rate=cells[4],
                        units=cells[5],
                        nan_fraction=nan_fraction,
                        zero_fraction=zero_fraction,
                        markers_with_gaps=int(cells[7]),
                        names=names.get(cells[0]),
                    )
                )
    return found


def within_rounding(value: float, written: str) -> bool:
    """``value`` rounds to the decimal ``written`` (e.g. 119.88012 to '119.88')."""
    decimals = len(written.split(".")[1]) if "." in written else 0
    return abs(value - float(written)) <= 0.5 * 10.0**-decimals + 1e-12


def test_the_tables_cover_every_marker_file(data_dir: Path) -> None:
    listed = {e.path.resolve() for e in expected_marker_files(data_dir)}
    on_disk = {p.resolve() for suffix in ("*.trc", "*.c3d") for p in data_dir.rglob(suffix)}
    assert len(listed) >= 30
    assert on_disk == listed


def test_every_marker_file_loads_as_documented(data_dir: Path) -> None:
    problems: list[str] = []
    for expected in expected_marker_files(data_dir):
        name = str(expected.path.relative_to(data_dir))
        if expected.path.stat().st_size != expected.size:
            problems.append(f"{name}: size differs from the table: not the documented file")
            continue
        raw, raw_report = read_markers_with_report(
            expected.path, zeros_as_missing=False, check_units=False
        )
        markers, report = read_markers_with_report(expected.path)
        checks = {
            "markers": markers.n_markers == expected.markers,
            "frames": markers.n_frames == expected.frames,
            "rate": within_rounding(float(markers.rate or 0.0), expected.rate),
            "units": report.declared_units == expected.units,
            "NaN fraction": within_rounding(
                raw_report.missing_in_file / raw.positions[..., 0].size, expected.nan_fraction
            ),
            "all-zero fraction": within_rounding(
                report.zero_samples_converted / raw.positions[..., 0].size, expected.zero_fraction
            ),
            "markers with gaps": int((~markers.visibility).any(axis=0).sum())
            == expected.markers_with_gaps,
            "names": expected.names is None or markers.names == expected.names,
        }
        problems += [f"{name}: {what}" for what, ok in checks.items() if not ok]
    assert not problems, problems


def test_unknown_suffix_lists_the_supported_ones(tmp_path: Path) -> None:
    path = tmp_path / "markers.csv"
    path.write_text("a,b\n")
    with pytest.raises(FileFormatError) as caught:
        read_markers(path)
    assert (
        ".trc" in str(caught.value)
        and ".c3d" in str(caught.value)
        and str(path) in str(caught.value)
    )
    with pytest.raises(FileFormatError, match=r"\.mot"):
        read_motion(path)
    with pytest.raises(FileFormatError, match=r"\.trc"):
        write_markers(path, MarkerTrajectories(("A",), [0.0, 0.1], np.ones((2, 1, 3))))


@pytest.mark.parametrize("suffix", [".trc", ".TRC", ".c3d"])
def test_write_and_read_markers_dispatch_on_suffix(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(11)
    original = MarkerTrajectories(("A", "B"), np.arange(5) / 50.0, rng.uniform(0.2, 1.8, (5, 2, 3)))
    path = tmp_path / f"markers{suffix}"
    write_markers(path, original)
    back = read_markers(path)
    assert back.names == original.names
    assert np.allclose(back.positions, original.positions, rtol=1e-6)


def test_write_and_read_motion_dispatch(tmp_path: Path) -> None:
    original = Motion(("knee_angle_r", "pelvis_tx"), [0.0, 0.01], [[0.1, 0.2], [0.3, 0.4]])
    for suffix in (".mot", ".sto"):
        write_motion(tmp_path / f"m{suffix}", original)
        back = read_motion(tmp_path / f"m{suffix}")
        assert np.allclose(back.values, original.values, rtol=0, atol=1e-12)


def test_marker_summary_is_json_and_consistent(data_dir: Path) -> None:
    path = data_dir / "osim-core-c3d" / "dataWithNaNsWithSpaces.trc"
    markers, report = read_markers_with_report(path)
    summary = json.loads(json.dumps(marker_summary(markers, report)))
    for key in (
        "markers",
        "frames",
        "rate",
        "units",
        "start",
        "end",
        "marker_names",
        "missing_fraction",
    ):
        assert key in summary
    assert summary["markers"] == len(summary["marker_names"]) == markers.n_markers
    assert summary["frames"] == markers.n_frames and summary["units"] == "mm"
    assert summary["start"] == markers.times[0] and summary["end"] == markers.times[-1]
    fractions = summary["missing_fraction"]
    assert set(fractions) == set(markers.names)
    gaps = [n for n, f in fractions.items() if f > 0]
    assert len(gaps) == int((~markers.visibility).any(axis=0).sum())
    bare = json.loads(json.dumps(marker_summary(markers)))
    assert bare["units"] == "m" and bare["missing_fraction"] == fractions
