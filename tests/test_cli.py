"""The command line: info, fk, ik, demo, driven through ``casmocap.cli.main``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_io_shared_data import expected_marker_files, within_rounding

from casmocap.cli import main
from casmocap.io import read_markers, read_motion, write_motion
from casmocap.io.records import read_rows_csv
from casmocap.model.human import human
from casmocap.motion import Motion


def _json_out(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for command in ("info", "fk", "ik", "demo"):
        assert command in out


def test_info_json_of_every_shared_marker_file_matches_its_provenance(data_dir, capsys):
    expected = expected_marker_files(data_dir)
    assert expected
    for e in expected:
        info = _json_out(capsys, ["info", str(e.path), "--json"])
        assert info["markers"] == e.markers, e.path
        assert info["frames"] == e.frames, e.path
        assert within_rounding(info["rate"], e.rate), (e.path, info["rate"], e.rate)


def test_info_of_models(data_dir, capsys):
    info = _json_out(capsys, ["info", str(data_dir / "osim-gait2392-walk" / "subject01_simbody.osim"), "--json"])
    assert (info["coordinates"], info["bodies"], info["markers"]) == (23, 12, 39)
    info = _json_out(capsys, ["info", "human", "--json"])
    model = human()
    assert (info["coordinates"], info["bodies"], info["markers"]) == (
        len(model.coordinates), len(model.bodies), len(model.markers),
    )


def test_errors_are_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "broken.trc"
    bad.write_text("not a trc file\n")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "broken.trc" in err and err.count("\n") == 1
    assert main(["info", str(tmp_path / "model.xyz")]) == 2


def test_fk_output_reads_back_identically(tmp_path, capsys):
    model = human()
    rng = np.random.default_rng(3)
    lo, hi = model.q_bounds()
    lo = np.where(np.isfinite(lo), lo, -0.5)
    hi = np.where(np.isfinite(hi), hi, 0.5)
    q = lo + (hi - lo) * rng.uniform(0.2, 0.8, (5, model.n_q))
    motion = Motion(model.q_names, np.arange(5) / 100.0, q)
    write_motion(tmp_path / "m.mot", motion, rotational=model)
    for units in ("m", "mm"):
        out = tmp_path / f"fk_{units}.trc"
        assert main(["fk", "--model", "human", "--motion", str(tmp_path / "m.mot"), "-o", str(out), "--units", units, "--quiet"]) == 0
        traj = read_markers(out)
        from casmocap.kinematics import Kinematics

        expected = Kinematics(model).markers(q)
        assert traj.names == model.marker_names
        np.testing.assert_allclose(traj.positions, expected, atol=1e-9)
        np.testing.assert_allclose(traj.times, motion.times, atol=1e-12)


def test_fk_reproduces_nimble_markers(data_dir, tmp_path):
    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    out = tmp_path / "out.trc"
    argv = ["fk", "--model", str(folder / "subject01.osim"), "--motion", str(folder / "coordinates.sto"), "-o", str(out), "--quiet"]
    assert main(argv) == 0
    ours = read_markers(out)
    ref = read_markers(folder / "trials" / "walk2" / "markers.trc").select(ours.names)
    assert np.nanmax(np.abs(ours.positions - ref.positions)) <= 1e-6


def test_ik_with_an_opensim_setup_writes_mot_and_records(data_dir, tmp_path):
    folder = data_dir / "osim-gait2354-walk"
    setup = folder / "subject01_Setup_IK.xml"
    out = tmp_path / "walk.mot"
    # the setup names a model beside it that the pipeline keeps in OutputReference/
    assert main(["ik", "--setup", str(setup), "--end", "0.5", "-o", str(out), "--quiet"]) == 2
    model = folder / "OutputReference" / "subject01_simbody.osim"
    assert main(["ik", "--setup", str(setup), "--model", str(model), "--end", "0.5", "-o", str(out), "--quiet"]) == 0
    records = read_rows_csv(tmp_path / "walk.frames.csv")
    assert len(records) == 7  # 0.4 .. 0.5 s at 60 Hz
    for column in ("frame", "time", "status", "success", "iterations", "wall_ms", "objective_L1",
                   "marker_rms_mm", "marker_max_mm", "worst_marker", "markers_missing",
                   "active_limits", "flags"):
        assert column in records[0]
    assert all(r["success"] == "1" for r in records)
    motion = read_motion(out)
    reference = read_motion(data_dir / "osim-gait2354-walk" / "OutputReference" / "subject01_walk1_ik.mot")
    # agreement with OpenSim's own reference on the frames solved (degrees in the files)
    rows = [int(np.argmin(np.abs(reference.times - t))) for t in motion.times]
    for name in ("hip_flexion_r", "knee_angle_r", "ankle_angle_l", "pelvis_tilt"):
        assert np.max(np.abs(motion.column(name) - reference.column(name)[rows])) < np.radians(0.1)


def test_demo_runs_and_reports_error_against_truth(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path / "demo"), "--frames", "12", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "joint-angle error vs ground truth" in out
    for name in ("truth.mot", "markers.trc", "reconstructed.mot", "reconstructed.frames.csv", "view.html"):
        assert (Path(tmp_path / "demo") / name).is_file()
    assert 'id="array-measured"' in (tmp_path / "demo" / "view.html").read_text()  # the viewer, with the markers
    records = read_rows_csv(tmp_path / "demo" / "reconstructed.frames.csv")
    assert len(records) == 12 and all(r["success"] == "1" for r in records)


@pytest.mark.parametrize("window, message", [
    (["--start", "5", "--end", "1"], "after --end"),
    (["--start", "100"], "selects no frame"),
    (["--start", "nan"], "not a finite"),
    (["--end", "-5"], "selects no frame"),
    (["--start", "3.3801", "--end", "3.3802"], "selects no frame"),
])
def test_ik_refuses_a_time_window_without_frames_before_any_work(tmp_path, data_dir, capsys, window, message):
    from casmocap.cli import main

    base = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    out = tmp_path / "x.mot"
    assert main(["ik", str(base / "trials" / "walk2" / "markers.trc"), "--model", str(base / "subject01.osim"),
                 *window, "-o", str(out), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "x.frames.csv").exists()


def test_ik_writes_the_motion_and_its_record_as_a_pair(tmp_path, data_dir, monkeypatch):
    """If writing the per-frame record fails, the old .mot is left as it was (not a new .mot
    beside an old record); files get the umask's mode, not 0600."""
    import os

    import casmocap.session as session
    from casmocap.cli import main

    base = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    args = ["ik", str(base / "trials" / "walk2" / "markers.trc"), "--model", str(base / "subject01.osim"),
            "--end", "3.45", "-o", str(tmp_path / "x.mot"), "--quiet"]
    assert main(args) == 0
    before = (tmp_path / "x.mot").read_text()
    assert (os.stat(tmp_path / "x.frames.csv").st_mode & 0o777) == (0o666 & ~_umask())

    def broken(path, rows):
        raise OSError("disk full")

    monkeypatch.setattr(session, "write_rows_csv", broken)
    args[args.index("--end") + 1] = "3.40"
    with pytest.raises(OSError):
        main(args)
    assert (tmp_path / "x.mot").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.frames.csv", "x.mot"]  # no temporary left


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_ik_refuses_a_unit_mistake_and_flags_z_up_data(tmp_path, data_dir, capsys):
    """Millimetres in a file that says metres are refused with the likely unit; Z-up data on the
    Y-up model are flagged axes_suspected on every frame with the axes that fix them, and with
    those axes the trial solves unflagged."""
    from casmocap.io import write_markers
    from casmocap.motion import MarkerTrajectories

    base = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    walk = read_markers(base / "trials" / "walk2" / "markers.trc")
    model = str(base / "subject01.osim")
    mm = MarkerTrajectories(walk.names, walk.times, walk.positions * 1000.0, rate=walk.rate)
    write_markers(tmp_path / "mm_as_m.trc", mm, units="m")  # the reader's own spread check
    assert main(["ik", str(tmp_path / "mm_as_m.trc"), "--model", model, "-o", str(tmp_path / "a.mot"), "--quiet"]) == 2
    assert "'mm'" in capsys.readouterr().err
    assert main(["ik", str(tmp_path / "mm_as_m.trc"), "--model", model, "--units", "mm", "--end", "3.45",
                 "-o", str(tmp_path / "a.mot"), "--quiet"]) == 0
    # centimetres in a file that says millimetres: plausible spreads, but bodies a tenth of the model's
    cm = MarkerTrajectories(walk.names, walk.times, walk.positions * 100.0, rate=walk.rate)
    write_markers(tmp_path / "cm_as_mm.trc", cm, units="m")
    text = (tmp_path / "cm_as_mm.trc").read_text().replace("\tm\t", "\tmm\t", 1)
    (tmp_path / "cm_as_mm.trc").write_text(text)
    assert main(["ik", str(tmp_path / "cm_as_mm.trc"), "--model", model, "-o", str(tmp_path / "a.mot"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unit mistake" in err and "--units cm" in err
    p = walk.positions
    z_up = MarkerTrajectories(walk.names, walk.times, np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1), rate=walk.rate)
    write_markers(tmp_path / "z_up.trc", z_up)
    assert main(["ik", str(tmp_path / "z_up.trc"), "--model", model, "--end", "3.45", "-o", str(tmp_path / "z.mot")]) == 0
    out = capsys.readouterr().out
    assert "axes_suspected" in out and "--axes YZX" in out
    rows = read_rows_csv(tmp_path / "z.frames.csv")
    assert all("axes_suspected" in r["flags"] for r in rows)
    assert main(["ik", str(tmp_path / "z_up.trc"), "--model", model, "--axes", "YZX", "--end", "3.45",
                 "-o", str(tmp_path / "z.mot"), "--quiet"]) == 0
    rows = read_rows_csv(tmp_path / "z.frames.csv")
    assert not any("axes_suspected" in r["flags"] for r in rows) and all(r["success"] == "1" for r in rows)


def test_ik_says_when_model_and_data_share_no_marker(tmp_path, data_dir, capsys):
    from casmocap.io import write_markers
    from casmocap.motion import MarkerTrajectories

    base = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    walk = read_markers(base / "trials" / "walk2" / "markers.trc")
    write_markers(tmp_path / "renamed.trc", MarkerTrajectories(tuple("X" + n for n in walk.names), walk.times,
                                                                walk.positions, rate=walk.rate))
    assert main(["ik", str(tmp_path / "renamed.trc"), "--model", str(base / "subject01.osim"),
                 "-o", str(tmp_path / "r.mot"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no marker name is shared" in err and "XRACR" in err and "RACR" in err


def test_label_command_on_a_real_walk_with_a_swap(tmp_path, data_dir):
    """OpenSim's Gait2392 walk (real markers) with two markers swapped on 40 frames: `casmocap
    label` gives back the original file's labels on every frame and lists what it changed."""
    from casmocap.io import write_markers
    from casmocap.synthetic import swap_markers

    folder = data_dir / "osim-gait2392-walk"
    walk = read_markers(folder / "subject01_walk1.trc")
    swapped, _ = swap_markers(walk, "R.Thigh.Rear", "L.Thigh.Front", 40, 80)
    write_markers(tmp_path / "swapped.trc", swapped)
    out = tmp_path / "fixed.trc"
    assert main(["label", str(tmp_path / "swapped.trc"), "--model", str(folder / "subject01_simbody.osim"),
                 "-o", str(out), "--quiet"]) == 0
    fixed = read_markers(out)
    np.testing.assert_array_equal(fixed.positions, walk.select(fixed.names).positions)
    rows = read_rows_csv(str(out) + ".labels.csv")
    assert {int(r["frame"]) for r in rows if r["label"]} == set(range(40, 80))


def test_label_command_from_nothing_on_a_real_walk(tmp_path, data_dir, capsys):
    """OpenSim's Gait2392 walk (real markers, its subject model), 0.5-1.0 s, every label removed
    and the points shuffled on every frame (named *0, *1, ... as an unlabelled C3D's): `casmocap
    label --unlabelled` finds the skeleton in the first frame and labels the points of every frame;
    no point gets a wrong label, and nearly all get theirs. Without --unlabelled the file is
    refused with the hint."""
    from casmocap.io import write_markers
    from casmocap.model.osim import load_osim
    from casmocap.motion import MarkerTrajectories

    folder = data_dir / "osim-gait2392-walk"
    model = load_osim(folder / "subject01_simbody.osim")
    walk = read_markers(folder / "subject01_walk1.trc").slice_time(0.5, 1.0)
    names = tuple(m for m in model.marker_names if m in walk.names)
    positions = walk.select(names).positions
    rng = np.random.default_rng(3)
    shuffled = np.stack([p[rng.permutation(len(names))] for p in positions])
    anonymous = MarkerTrajectories(tuple(f"*{i}" for i in range(len(names))), walk.times, shuffled, None, walk.rate)
    write_markers(tmp_path / "unlabelled.trc", anonymous)
    out = tmp_path / "labelled.trc"
    assert main(["label", str(tmp_path / "unlabelled.trc"), "--model", str(folder / "subject01_simbody.osim"),
                 "-o", str(out), "--quiet"]) == 2
    assert "--unlabelled" in capsys.readouterr().err
    assert main(["label", str(tmp_path / "unlabelled.trc"), "--model", str(folder / "subject01_simbody.osim"),
                 "--unlabelled", "-o", str(out), "--quiet"]) == 0
    got = read_markers(out).select(names).positions
    labelled = np.isfinite(got).all(axis=2)
    right = labelled & (np.linalg.norm(got - positions, axis=2) < 1e-4)  # the TRC's precision
    assert right.sum() == labelled.sum()  # precision 1
    assert right.sum() >= 0.9 * np.isfinite(positions).all(axis=2).sum()  # recall
