"""MOT/STO reader and writer: degrees and radians, header dialects, column kinds, bad files."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import CoordinateError, FileFormatError
from casmocap.io.angles import coordinate_part, default_is_rotational
from casmocap.io.mot import (
    DegreesSource,
    read_mot,
    read_mot_with_report,
    write_mot,
)
from casmocap.model import Body, Model, joints
from casmocap.motion import Motion


def random_motion(seed: int, n_frames: int = 30) -> Motion:
    rng = np.random.default_rng(seed)
    names = ("pelvis_tilt", "pelvis_tx", "pelvis_ty", "hip_flexion_r", "knee_angle_r", "R.ASIS_tx")
    values = rng.uniform(-1.5, 1.5, size=(n_frames, len(names)))
    times = 0.5 + np.arange(n_frames) / 60.0
    return Motion(names, times, values)


def test_default_rule() -> None:
    assert default_is_rotational("knee_angle_r")
    assert default_is_rotational("pelvis_tilt")
    for name in (
        "pelvis_tx",
        "R.ASIS_tz",
        "ground_force_vx",
        "hip_flexion_r_moment",
        "foo_translation",
    ):
        assert not default_is_rotational(name), name
    assert coordinate_part("/jointset/knee_r/knee_angle_r/value") == "knee_angle_r"
    assert coordinate_part("pelvis_tx_u") == "pelvis_tx"
    assert not default_is_rotational("pelvis_tx_u")
    assert default_is_rotational("/jointset/hip_r/hip_flexion_r/speed")


@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_in_degrees(tmp_path: Path, seed: int) -> None:
    original = random_motion(seed)
    path = tmp_path / "motion.mot"
    write_mot(path, original)
    back, report = read_mot_with_report(path)
    assert report.in_degrees and report.degrees_source is DegreesSource.HEADER
    assert back.names == original.names
    assert np.array_equal(back.times, original.times)
    assert np.max(np.abs(back.values - original.values)) <= 1e-12
    translational = [k for k, n in enumerate(original.names) if not default_is_rotational(n)]
    assert np.array_equal(back.values[:, translational], original.values[:, translational])


def test_round_trip_in_radians_is_bit_exact(tmp_path: Path) -> None:
    original = random_motion(2)
    path = tmp_path / "motion.sto"
    write_mot(path, original, in_degrees=False)
    back, report = read_mot_with_report(path)
    assert not report.in_degrees
    assert np.array_equal(back.values, original.values)
    assert np.array_equal(back.times, original.times)


def test_written_header_and_degree_values(tmp_path: Path) -> None:
    original = random_motion(3, n_frames=4)
    path = tmp_path / "motion.mot"
    write_mot(path, original)
    lines = path.read_text().split("\n")
    assert lines[1:6] == ["version=1", "nRows=4", "nColumns=7", "inDegrees=yes", "endheader"]
    assert lines[6].split("\t") == ["time", *original.names]
    in_file = np.array([[float(v) for v in line.split("\t")] for line in lines[7:11]])
    k = original.names.index("knee_angle_r")
    assert np.allclose(in_file[:, 1 + k], np.degrees(original.values[:, k]), rtol=1e-15)
    t = original.names.index("pelvis_tx")
    assert np.array_equal(in_file[:, 1 + t], original.values[:, t])


def tiny_model() -> Model:
    # names chosen so that the default rule would get both wrong
    j0, c0 = joints.slider("lift", "ground", "base", "lift", axis="y")
    j1, c1 = joints.hinge("arm", "base", "arm", "arm_tx", axis="z")
    return Model("tiny", (Body("base", 1.0), Body("arm", 1.0)), (j0, j1), c0 + c1)


def test_model_decides_which_columns_are_rotational(tmp_path: Path) -> None:
    model = tiny_model()
    original = Motion(
        ("lift", "arm_tx", "knee_angle_r"), [0.0, 0.1], [[0.3, 0.4, 0.5], [0.6, 0.7, 0.8]]
    )
    path = tmp_path / "tiny.mot"
    write_mot(path, original, rotational=model)
    in_file = np.array(
        [[float(v) for v in line.split("\t")] for line in path.read_text().split("\n")[7:9]]
    )
    assert np.array_equal(in_file[:, 1], original.values[:, 0])  # slider: metres as they are
    assert np.allclose(in_file[:, 2], np.degrees(original.values[:, 1]))  # hinge: degrees
    assert np.allclose(
        in_file[:, 3], np.degrees(original.values[:, 2])
    )  # not in model: default rule
    back, report = read_mot_with_report(path, rotational=model)
    assert report.rotational_columns == ("arm_tx", "knee_angle_r")
    assert np.allclose(back.values, original.values, rtol=0, atol=1e-12)
    assert np.array_equal(read_mot(path, model=model).values, back.values)
    by_set = read_mot(path, rotational={"arm_tx", "knee_angle_r"})
    by_callable = read_mot(path, rotational=lambda n: n != "lift")
    assert np.array_equal(by_set.values, back.values) and np.array_equal(
        by_callable.values, back.values
    )


def rms_deg(a: Motion, b: Motion, name: str) -> float:
    common, ia, ib = np.intersect1d(np.round(a.times, 6), np.round(b.times, 6), return_indices=True)
    assert len(common) > 10
    return float(np.degrees(np.sqrt(np.mean((a.column(name)[ia] - b.column(name)[ib]) ** 2))))


def test_simm_header_in_degrees_matches_a_version_1_file(data_dir: Path) -> None:
    # OpenSim's standard (SIMM header, no inDegrees) and the OpenSim 4.6 rerun (inDegrees=yes):
    # the data README gives their agreement as 0.021 deg mean RMS, OpenSim's test allows 0.2 deg
    simm, simm_report = read_mot_with_report(
        data_dir / "osim-core-ik-tests" / "std_subject01_walk1_ik.mot"
    )
    rerun_path = (
        data_dir / "opensim46-reference" / "osim-core-ik-tests" / "subject01_walk1_ik_test.mot"
    )
    rerun = read_mot(rerun_path)
    assert simm_report.degrees_source is DegreesSource.SIMM_HEADER
    rotational = [n for n in simm.names if default_is_rotational(n) and n in rerun.names]
    assert len(rotational) >= 15
    assert max(rms_deg(simm, rerun, n) for n in rotational) < 0.2
    assert np.max(np.abs(simm.values[:, [simm.names.index(n) for n in rotational]])) < np.pi


def test_version_3_without_in_degrees_is_radians(data_dir: Path) -> None:
    # ground truth (radians, version-3 STO) vs OpenSim 4.6 IK (degrees): 0.03-0.09 deg mean RMS,
    # worst (pro_sup) under 1 deg, per the data set's PROVENANCE.md
    truth, report = read_mot_with_report(
        data_dir / "nimble-arnold2013-synthetic" / "subject01" / "coordinates.sto"
    )
    ik = read_mot(
        data_dir
        / "opensim46-reference"
        / "nimble-arnold2013-synthetic"
        / "subject01_ik_opensim46.mot"
    )
    assert report.degrees_source is DegreesSource.VERSION_DEFAULT and not report.in_degrees
    rotational = [n for n in truth.names if default_is_rotational(n) and n in ik.names]
    errors = [rms_deg(truth, ik, n) for n in rotational]
    assert len(errors) >= 25 and np.mean(errors) < 0.1 and max(errors) < 1.0


def test_marker_columns_are_kept_unconverted(data_dir: Path) -> None:
    path = data_dir / "osim-gait2392-walk" / "OutputReference" / "subject01_walk1_ik.mot"
    motion, report = read_mot_with_report(path)
    lines = path.read_text().split("\n")
    labels = lines[11].split("\t")
    first = [float(v) for v in lines[12].split("\t")]
    assert motion.column("R.ASIS_tx")[0] == first[labels.index("R.ASIS_tx")]
    assert motion.column("knee_angle_r")[0] == pytest.approx(
        np.radians(first[labels.index("knee_angle_r")])
    )
    assert "ground_force_vx#2" in motion.names and any(
        "ground_force_vx#2" in w for w in report.warnings
    )
    chosen = read_mot(path, columns=["knee_angle_r", "hip_flexion_r"])
    assert chosen.names == ("knee_angle_r", "hip_flexion_r")
    with pytest.raises(CoordinateError, match="no_such"):
        read_mot(path, columns=["no_such"])


def test_line_endings_do_not_matter(data_dir: Path, tmp_path: Path) -> None:
    source = data_dir / "osim-gait10dof-walk" / "opensim-core_Tests_shared"
    source = source / "gait10dof18musc_ik_CRLF_line_ending.mot"
    reference = read_mot(source)
    text = source.read_bytes().replace(b"\r\n", b"\n")
    for ending in (b"\r\n", b"\r"):
        path = tmp_path / f"ending_{len(ending)}.mot"
        path.write_bytes(text.replace(b"\n", ending))
        again = read_mot(path)
        assert again.names == reference.names
        assert np.array_equal(again.values, reference.values)


def test_ambiguous_degrees_raise_until_told(data_dir: Path) -> None:
    path = data_dir / "osim-core-ik-tests" / "std_markers_coords_ik.sto"
    with pytest.raises(FileFormatError, match="in_degrees"):
        read_mot(path)
    in_degrees = read_mot(path, in_degrees=True)
    in_radians = read_mot(path, in_degrees=False)
    k = in_degrees.names.index("knee_angle_r")
    assert np.allclose(in_degrees.values[:, k], np.radians(in_radians.values[:, k]))
    m = in_degrees.names.index("R.ASIS_tx")
    assert np.array_equal(in_degrees.values[:, m], in_radians.values[:, m])


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = "x\nversion=1\nnRows=2\nnColumns=3\ninDegrees=no\nendheader\ntime\ta\tb_tx\n0\t1\t2\n0.1\t3\t4\n"


def test_small_handwritten_file(tmp_path: Path) -> None:
    motion = read_mot(_write(tmp_path, "good.mot", GOOD))
    assert motion.names == ("a", "b_tx")
    assert np.array_equal(motion.values, [[1, 2], [3, 4]])


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        (GOOD.replace("endheader\n", ""), None, "endheader"),
        (GOOD.replace("time\t", "t\t"), 7, "time"),
        (GOOD.replace("0.1\t3\t4", "0.1\t3"), 9, "fields"),
        (GOOD.replace("0.1\t3\t4", "0.1\t3\tfour"), 9, "four"),
        (GOOD.replace("0.1\t3\t4", "0\t3\t4"), 9, "increase"),
        (GOOD.replace("0.1\t3\t4\n", ""), None, "nRows"),
        (GOOD.replace("inDegrees=no\n", ""), None, "in_degrees"),
    ],
    ids=[
        "no-endheader",
        "no-time",
        "short-row",
        "non-numeric",
        "time-back",
        "truncated",
        "ambiguous",
    ],
)
def test_malformed_files(tmp_path: Path, text: str, line: int | None, match: str) -> None:
    path = _write(tmp_path, "bad.mot", text)
    with pytest.raises(FileFormatError, match=match) as caught:
        read_mot(path)
    assert caught.value.line == line and str(path) in str(caught.value)


def test_row_count_check_can_be_relaxed(tmp_path: Path) -> None:
    path = _write(tmp_path, "short.mot", GOOD.replace("0.1\t3\t4\n", ""))
    motion, report = read_mot_with_report(path, check_row_count=False)
    assert motion.n_frames == 1 and any("nRows" in w for w in report.warnings)


def _opensim_python() -> Path | None:
    configured = os.environ.get("CASMOCAP_OPENSIM_PYTHON")
    candidate = (
        Path(configured)
        if configured
        else Path.home() / ".cache" / "casmocap" / "opensim-venv" / "bin" / "python"
    )
    return candidate if candidate.is_file() else None


OPENSIM_READ_MOT = """
import json, sys
import opensim
table = opensim.TimeSeriesTable(sys.argv[1])
print(json.dumps({"labels": list(table.getColumnLabels()),
                  "times": list(table.getIndependentColumn()),
                  "inDegrees": table.getTableMetaDataAsString("inDegrees"),
                  "values": table.getMatrix().to_numpy().tolist()}))
"""


def test_opensim_reads_what_we_write(tmp_path: Path) -> None:
    python = _opensim_python()
    if python is None:
        pytest.skip("no OpenSim python (set CASMOCAP_OPENSIM_PYTHON or create the opensim venv)")
    original = random_motion(4, n_frames=6)
    path = tmp_path / "for_opensim.mot"
    write_mot(path, original)
    done = subprocess.run(
        [str(python), "-c", OPENSIM_READ_MOT, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["labels"] == list(original.names) and seen["inDegrees"] == "yes"
    values = np.array(seen["values"])
    expected = original.values.copy()
    rotational = [k for k, n in enumerate(original.names) if default_is_rotational(n)]
    expected[:, rotational] = np.degrees(expected[:, rotational])
    assert np.allclose(values, expected, rtol=1e-15, atol=0)
    assert np.array_equal(seen["times"], original.times)


def test_write_mot_info_lines_read_back_and_bad_ones_are_refused(tmp_path):
    from casmocap.errors import FileFormatError
    from casmocap.io.mot import read_mot_with_report, write_mot
    from casmocap.motion import Motion

    motion = Motion(("a",), [0.0, 0.01], [[0.1], [0.2]])
    path = tmp_path / "m.mot"
    write_mot(path, motion, rotational=[], info=[("casmocap", '{"method": "gauss-newton", "x": "a=b"}')])
    read = read_mot_with_report(path, rotational=[])
    assert dict(read.report.header)["casmocap"] == '{"method": "gauss-newton", "x": "a=b"}'
    assert read.motion.values.tolist() == [[0.1], [0.2]]
    for key, value in (("", "v"), ("a=b", "v"), ("k", "two\nlines"), ("endheader", "")):
        with pytest.raises(FileFormatError, match="cannot be written"):
            write_mot(tmp_path / "bad.mot", motion, rotational=[], info=[(key, value)])
    assert not (tmp_path / "bad.mot").exists()
