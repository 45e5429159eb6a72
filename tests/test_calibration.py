"""Subject calibration: OpenSim Scale setups read, and measurement-based scale factors.

The Gait2354 example ships OpenSim's own output of its Scale setup (``subject01_scaleSet_applied.xml``,
written by the ScaleTool): casmocap's factors from the same setup, model and static trial must
match it to the six digits it is printed with.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from casmocap.calibration import frame_range, merge_markers, scale_factors, scale_model
from casmocap.errors import FileFormatError, ModelError
from casmocap.io import read_markers
from casmocap.io.opensim_scale import read_marker_set, read_scale_set, read_scale_setup
from casmocap.kinematics import Kinematics
from casmocap.model.elements import Marker
from casmocap.model.osim import load_osim
from casmocap.motion import MarkerTrajectories


@pytest.fixture(scope="module")
def gait2354(data_dir):
    setup = read_scale_setup(data_dir / "osim-gait2354-walk" / "subject01_Setup_Scale.xml")
    generic = load_osim(setup.model_file)
    model = merge_markers(generic, read_marker_set(setup.marker_set_file, generic))
    return setup, generic, model


def test_scale_setup_is_read_with_paths_from_its_folder(gait2354, data_dir):
    setup, generic, model = gait2354
    folder = data_dir / "osim-gait2354-walk"
    assert setup.name == "subject01" and setup.mass == pytest.approx(72.6) and setup.height == pytest.approx(1803.4)
    assert setup.model_file == (folder / "gait2354_simbody.osim").resolve()
    assert setup.scaler.scaling_order == ("measurements", "manualScale")
    assert setup.scaler.marker_file == (folder / "subject01_static.trc").resolve()
    assert setup.scaler.time_range == (1.0, 2.0)
    names = [m.name for m in setup.scaler.measurements]
    assert names[:2] == ["torso", "pelvis"]
    thigh = setup.scaler.measurements[names.index("thigh")]
    assert [(p.first, p.second) for p in thigh.pairs] == [("R.ASIS", "R.Knee.Lat"), ("L.ASIS", "L.Knee.Lat")]
    assert dict(thigh.bodies)["femur_r"] == (0, 1, 2)
    assert {s.body for s in setup.scaler.manual} == {"femur_r", "femur_l", "tibia_r", "tibia_l"}
    assert setup.placer.apply and setup.placer.marker_file == (folder / "subject01_static.trc").resolve()
    weights = {t.name: t.weight for t in setup.placer.marker_tasks}
    assert weights["R.ASIS"] == 1000.0 and weights["Sternum"] == 1.0
    # the generic model has no markers: the setup's marker set brings them
    assert not generic.markers and len(model.markers) == 39
    assert dict(zip(model.marker_names, (m.body for m in model.markers)))["Sternum"] == "torso"


def test_measurement_scale_factors_equal_opensims_own_output(gait2354, data_dir):
    setup, _, model = gait2354
    factors = scale_factors(model, setup.scaler, read_markers(setup.scaler.marker_file))
    reference = read_scale_set(data_dir / "osim-gait2354-walk" / "OutputReference" / "subject01_scaleSet_applied.xml")
    compared = [b for b in reference if b in factors.bodies]
    assert len(compared) == len(model.bodies)
    for body in compared:
        # OpenSim prints 6 significant digits
        np.testing.assert_allclose(factors.bodies[body], reference[body], rtol=6e-6, err_msg=body)
    # measurements first, then the manual scales of the thighs and shanks override them
    thigh = next(m for m in factors.measurements if m.name == "thigh")
    assert not np.allclose(thigh.factor, factors.bodies["femur_r"][0])
    assert factors.bodies["femur_r"] == pytest.approx([1.14724] * 3)
    # the measurement names a patella the model does not have: ignored, as OpenSim does, and said
    assert any("patella_r" in note for note in factors.notes)
    # each pair's factor is its mean experimental over its model distance, over frames 1-2 s at 60 Hz
    assert factors.frames == (60, 120)
    assert all(p.frames == 61 for m in factors.measurements for p in m.pairs)


def test_frame_range_follows_opensim():
    times = np.arange(10) / 10.0
    assert frame_range(times, 0.25, 0.55) == (2, 6)  # last frame <= start, first frame >= end
    assert frame_range(times, 0.3, 0.3) == (3, 3)
    assert frame_range(times, -1.0, -1.0) == (0, 0)  # OpenSim's default: the first frame only
    assert frame_range(times, 0.0, 5.0) == (0, 9)


def test_measurements_with_missing_markers_are_dropped_with_the_reason(gait2354):
    setup, _, model = gait2354
    static = read_markers(setup.scaler.marker_file)
    keep = [n for n in static.names if n != "Top.Head"]
    partial = static.select(keep)
    factors = scale_factors(model, setup.scaler, partial)
    torso = next(m for m in factors.measurements if m.name == "torso")
    assert np.isnan(torso.factor) and "Top.Head" in torso.dropped
    assert factors.bodies["torso"] == pytest.approx([1.0, 1.0, 1.0])  # unscaled, as OpenSim leaves it
    assert {m.name for m in factors.dropped} == {"torso"}
    # a marker never visible in the range is dropped too
    pos = static.positions.copy()
    pos[:, static.names.index("R.ASIS")] = np.nan
    hidden = MarkerTrajectories(static.names, static.times, pos)
    pelvis = next(m for m in scale_factors(model, setup.scaler, hidden).measurements if m.name == "pelvis")
    assert np.isnan(pelvis.factor) and "never both visible" in pelvis.dropped


def test_bad_scale_setups_name_the_file_and_element(tmp_path, gait2354):
    setup, generic, _ = gait2354
    text = setup.source.read_text()
    bad_step = tmp_path / "step.xml"
    bad_step.write_text(text.replace("measurements manualScale", "measurements guesswork"))
    with pytest.raises(FileFormatError, match="guesswork"):
        read_scale_setup(bad_step)
    bad_axes = tmp_path / "axes.xml"
    bad_axes.write_text(text.replace("<axes> X Y Z </axes>", "<axes> X Q </axes>", 1))
    with pytest.raises(FileFormatError, match="axes"):
        read_scale_setup(bad_axes)
    bad_pair = tmp_path / "pair.xml"
    bad_pair.write_text(text.replace("<markers> R.ASIS L.ASIS </markers>", "<markers> R.ASIS </markers>", 1))
    with pytest.raises(FileFormatError, match="two markers"):
        read_scale_setup(bad_pair)
    not_scale = tmp_path / "ik.xml"
    not_scale.write_text('<OpenSimDocument><InverseKinematicsTool name="x"/></OpenSimDocument>')
    with pytest.raises(FileFormatError, match="ScaleTool"):
        read_scale_setup(not_scale)
    markers = tmp_path / "markers.xml"
    markers.write_text(
        '<OpenSimDocument><MarkerSet><objects><Marker name="Nose"><body>head</body>'
        "<location>0 0 0</location></Marker></objects></MarkerSet></OpenSimDocument>"
    )
    with pytest.raises(ModelError, match="head"):
        read_marker_set(markers, generic)


def test_casmocap_scale_factors_command_writes_an_opensim_scale_set(tmp_path, data_dir):
    from casmocap.cli import main

    folder = data_dir / "osim-gait2392-walk"
    out = tmp_path / "factors.xml"
    # the setup names gait2392_simbody.osim; the shared folder holds the same generic model under
    # another name, passed on the command line as a user would
    rc = main(["scale-factors", "--setup", str(folder / "subject01_Setup_Scale.xml"),
               "--model", str(folder / "gait2392_thelen2003muscle.osim"), "-o", str(out), "--quiet"])
    assert rc == 0
    factors = read_scale_set(out)
    assert factors["femur_r"] == pytest.approx([1.14724] * 3)  # the manual scale, applied last
    assert factors["pelvis"] == pytest.approx([1.024577] * 3, abs=1e-6)
    js = tmp_path / "factors.json"
    assert main(["scale-factors", "--setup", str(folder / "subject01_Setup_Scale.xml"),
                 "--model", str(folder / "gait2392_thelen2003muscle.osim"), "-o", str(js), "--quiet"]) == 0
    import json

    payload = json.loads(js.read_text())
    assert {m["name"] for m in payload["measurements"]} == {"torso", "pelvis", "thigh", "shank", "foot"}
    assert all(len(m["pairs"]) >= 1 and m["dropped"] == "" for m in payload["measurements"])
    # without --model the setup's generic model is not there: a clear error naming the file
    assert main(["scale-factors", "--setup", str(folder / "subject01_Setup_Scale.xml"), "--quiet"]) == 2


_OPENSIM_SCALE = """
import sys, opensim as osim
setup, model, out, scaled = sys.argv[1:5]
tool = osim.ScaleTool(setup)
tool.getGenericModelMaker().setModelFileName(model)
tool.getModelScaler().setOutputScaleFileName(out)
tool.getModelScaler().setOutputModelFileName(scaled)
tool.getMarkerPlacer().setApply(False)
tool.run()
"""


@pytest.mark.slow
def test_scale_factors_equal_opensim_46_scaletool_on_gait2392(tmp_path, data_dir):
    """The peer itself: OpenSim 4.6's ScaleTool run on the Gait2392 setup (in its own folder as
    working directory, as the GUI does; output to a temporary folder) gives the factors casmocap
    computes, to its 6 printed digits."""
    import subprocess

    from solvers.opensim_peer import find_opensim_python

    python = find_opensim_python()
    if python is None:
        pytest.skip("no OpenSim 4.6 venv (see solvers.opensim_peer.ensure_opensim_env)")
    folder = data_dir / "osim-gait2392-walk"
    setup_path, generic = folder / "subject01_Setup_Scale.xml", folder / "gait2392_thelen2003muscle.osim"
    work = tmp_path / "work"
    work.mkdir()
    # the setup's relative paths are resolved from its folder: copy it where OpenSim may write its log
    for name in ("subject01_Setup_Scale.xml", "gait2392_Scale_MarkerSet.xml", "subject01_static.trc"):
        (work / name).write_bytes((folder / name).read_bytes())
    out, scaled = tmp_path / "opensim_scale_set.xml", tmp_path / "opensim_scaled.osim"
    subprocess.run([str(python), "-c", _OPENSIM_SCALE, "subject01_Setup_Scale.xml", str(generic), str(out), str(scaled)],
                   cwd=work, check=True, capture_output=True, timeout=600)
    theirs = read_scale_set(out)
    setup = read_scale_setup(setup_path)
    model = load_osim(generic)
    model = merge_markers(model, read_marker_set(setup.marker_set_file, model))
    ours = scale_factors(model, setup.scaler, read_markers(setup.scaler.marker_file))
    for body, factors in ours.bodies.items():
        np.testing.assert_allclose(factors, theirs[body], rtol=6e-6, err_msg=body)
    # the model OpenSim scaled (before marker placement), loaded by casmocap, against casmocap's
    # own scaling of the generic model: every marker at random postures, the masses
    mine = scale_model(model, ours.bodies, mass=setup.mass)
    opensim_model = load_osim(scaled)
    assert opensim_model.marker_names == mine.marker_names and opensim_model.q_names == mine.q_names
    ka, kb = Kinematics(mine), Kinematics(opensim_model)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = mine.default_q() + rng.normal(0.0, 0.3, mine.n_q)
        np.testing.assert_allclose(ka.markers(q), kb.markers(q), atol=1e-12)
    np.testing.assert_allclose([b.mass for b in mine.bodies], [b.mass for b in opensim_model.bodies], rtol=1e-12)


def test_scaled_model_has_the_joint_centres_and_masses_of_opensims_subject_model(gait2354, data_dir):
    """The Gait2354 example's subject model (OpenSim's ScaleTool output, markers then placed):
    casmocap's scaling of the generic model by the setup's factors puts every body where OpenSim's
    does, at any posture (within what its 6-digit factors allow), with the same masses."""
    setup, _, model = gait2354
    factors = scale_factors(model, setup.scaler, read_markers(setup.scaler.marker_file))
    mine = scale_model(model, factors.bodies, mass=setup.mass)
    reference = load_osim(data_dir / "osim-gait2354-walk" / "OutputReference" / "subject01_simbody.osim")
    ka, kb = Kinematics(mine), Kinematics(reference)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = mine.default_q() + rng.normal(0.0, 0.3, mine.n_q)
        ours, theirs = ka.body_poses(q), kb.body_poses(q)
        for body in ours:
            np.testing.assert_allclose(ours[body].translation, theirs[body].translation, atol=1e-6, err_msg=body)
    assert sum(b.mass for b in mine.bodies) == pytest.approx(setup.mass)
    np.testing.assert_allclose([b.mass for b in mine.bodies], [b.mass for b in reference.bodies], rtol=1e-12)


def test_uniform_scaling_scales_every_point_of_the_model(gait2354):
    """Scaling every body by s scales every point of the model by s about the origin, at any
    posture whose translational coordinates are scaled by s too (the knee's coupled translations
    included): a property of the scaling, not of a reference."""
    _, _, model = gait2354
    s = 1.13
    scaled = scale_model(model, {b.name: (s, s, s) for b in model.bodies})
    translational = np.array([not c.is_rotational for c in model.coordinates if c.name in model.q_names])
    ka, kb = Kinematics(model), Kinematics(scaled)
    rng = np.random.default_rng(2)
    for _ in range(5):
        q = model.default_q() + rng.normal(0.0, 0.3, model.n_q)
        q_scaled = np.where(translational, q * s, q)
        np.testing.assert_allclose(kb.markers(q_scaled), s * ka.markers(q), atol=1e-12)
    with pytest.raises(ValueError, match="positive"):
        scale_model(model, {"pelvis": (1.0, -1.0, 1.0)})
    with pytest.raises(ValueError, match="mass"):
        scale_model(model, {}, mass=0.0)


def test_marker_placement_puts_the_markers_on_the_static_pose(gait2354):
    """The scaled model posed by IK on the static trial: every moved marker coincides with the
    averaged static frame at that pose; fixed markers stay; the pose keeps the setup's coordinate
    tasks (subtalar and mtp at their defaults, lumbar extension at its manual 0, weight 1000)."""
    from casmocap.calibration import place_markers

    setup, _, model = gait2354
    static = read_markers(setup.placer.marker_file)
    scaled = scale_model(model, scale_factors(model, setup.scaler, static).bodies, mass=setup.mass)
    fixed_name = scaled.markers[0].name
    scaled = scaled.with_markers([m if m.name != fixed_name else type(m)(m.name, m.body, m.offset, fixed=True)
                                  for m in scaled.markers])
    placement = place_markers(scaled, static, setup.placer)
    assert placement.frames == (60, 60)  # 1.00-1.01 s at 60 Hz: one frame
    assert placement.solve.records[0].success
    kin = Kinematics(placement.model)
    at_pose = dict(zip(placement.model.marker_names, kin.markers(placement.q)))
    frame = dict(zip(static.names, static.positions[60]))
    assert set(placement.moved_mm) == {m.name for m in scaled.markers} - {fixed_name}
    for name in placement.moved_mm:
        np.testing.assert_allclose(at_pose[name], frame[name], atol=1e-9, err_msg=name)
    assert placement.unmoved == {fixed_name: "fixed"}
    original = {m.name: m.offset for m in scaled.markers}
    np.testing.assert_array_equal(dict((m.name, m.offset) for m in placement.model.markers)[fixed_name], original[fixed_name])
    q = dict(zip(scaled.q_names, placement.q))
    for name in ("subtalar_angle_r", "mtp_angle_l", "lumbar_extension"):
        assert abs(q[name]) < np.radians(2.0), name  # held near 0 by its weight-1000 task


def test_a_static_trial_that_moves_too_much_is_refused_naming_the_markers(gait2354):
    from dataclasses import replace

    from casmocap.calibration import average_static_frames
    from casmocap.errors import MarkerError

    setup, _, _ = gait2354
    static = read_markers(setup.placer.marker_file)
    pos = static.positions.copy()
    pos[:, static.names.index("R.Heel")] += np.linspace(0.0, 0.05, len(static.times))[:, None] * np.array([1.0, 0.0, 0.0])
    moving = MarkerTrajectories(static.names, static.times, pos)
    with pytest.raises(MarkerError, match=r"R\.Heel"):
        average_static_frames(moving, (0.0, 4.0), 0.01)
    mean, frames = average_static_frames(moving, (0.0, 4.0), -1.0)  # no bound: averaged
    assert frames == (0, 240) and np.all(np.isfinite(mean))  # 0-4 s at 60 Hz
    placer = replace(setup.placer, time_range=(0.0, 4.0), max_marker_movement=0.01)
    from casmocap.calibration import place_markers

    with pytest.raises(MarkerError, match="max_marker_movement"):
        place_markers(gait2354[2], moving, placer)


_OPENSIM_PLACE = """
import sys, opensim as osim
setup, model, placed, motion = sys.argv[1:5]
tool = osim.ScaleTool(setup)
tool.getGenericModelMaker().setModelFileName(model)
tool.getModelScaler().setOutputModelFileName("")
tool.getModelScaler().setOutputScaleFileName("")
tool.getMarkerPlacer().setOutputModelFileName(placed)
tool.getMarkerPlacer().setOutputMotionFileName(motion)
tool.run()
"""


@pytest.mark.slow
def test_marker_placement_beside_opensim_46_markerplacer(tmp_path, data_dir):
    """OpenSim 4.6's ScaleTool with its MarkerPlacer on the Gait2354 setup, beside casmocap's
    scaling and placement: the static poses agree within 1 deg, and casmocap's pose has the
    lower IK objective of the two (judged on the same scaled model, which both compute alike)."""
    import subprocess

    from casmocap.calibration import average_static_frames, place_markers
    from casmocap.io import read_motion
    from solvers.opensim_peer import find_opensim_python

    python = find_opensim_python()
    if python is None:
        pytest.skip("no OpenSim 4.6 venv (see solvers.opensim_peer.ensure_opensim_env)")
    folder = data_dir / "osim-gait2354-walk"
    work = tmp_path / "work"
    work.mkdir()
    for name in ("subject01_Setup_Scale.xml", "gait2354_Scale_MarkerSet.xml", "subject01_static.trc"):
        (work / name).write_bytes((folder / name).read_bytes())
    placed, motion = tmp_path / "placed.osim", tmp_path / "static.mot"
    subprocess.run([str(python), "-c", _OPENSIM_PLACE, "subject01_Setup_Scale.xml", str(folder / "gait2354_simbody.osim"),
                    str(placed), str(motion)], cwd=work, check=True, capture_output=True, timeout=600)
    setup = read_scale_setup(folder / "subject01_Setup_Scale.xml")
    generic = load_osim(setup.model_file)
    model = merge_markers(generic, read_marker_set(setup.marker_set_file, generic))
    static = read_markers(setup.placer.marker_file)
    scaled = scale_model(model, scale_factors(model, setup.scaler, static).bodies, mass=setup.mass)
    mine = place_markers(scaled, static, setup.placer)
    table = read_motion(motion)
    theirs = {n.split("/")[-2]: float(table.column(n)[0]) for n in table.names if n.endswith("/value")}
    q_theirs = np.array([theirs[n] for n in scaled.q_names])
    rotational = np.array([c.is_rotational for c in scaled.coordinates if c.name in scaled.q_names])
    assert np.degrees(np.abs(mine.q - q_theirs)[rotational]).max() < 1.0
    mean, _ = average_static_frames(static, setup.placer.time_range)
    data = dict(zip(static.names, mean))
    kin = Kinematics(scaled)
    defaults = dict(zip(scaled.q_names, scaled.default_q()))

    def objective(q):
        pos = dict(zip(scaled.marker_names, kin.markers(q)))
        value = sum(t.weight * float(np.sum((pos[t.name] - data[t.name]) ** 2))
                    for t in setup.placer.marker_tasks if t.apply and t.name in pos and t.name in data)
        qq = dict(zip(scaled.q_names, q))
        for t in setup.placer.coordinate_tasks:
            if t.apply:
                target = t.value if t.value_type.value == "manual_value" else defaults[t.name]
                value += t.weight * (qq[t.name] - target) ** 2
        return value

    assert objective(mine.q) <= objective(q_theirs) * (1 + 1e-9)
    assert load_osim(placed).marker_names == mine.model.marker_names


def test_calibrate_subject_writes_a_model_that_reads_back_as_computed(tmp_path, data_dir):
    """`casmocap calibrate-subject` on the Gait2354 setup: the subject model it writes (the generic
    file edited) reads back with the kinematics, masses and placed markers computed in memory, its
    markers lie on the static frame at the static pose, and the report says what was done."""
    import json

    from casmocap.calibration import calibrate_from_setup
    from casmocap.calibration.subject import default_output
    from casmocap.cli import main

    folder = data_dir / "osim-gait2354-walk"
    out = tmp_path / "subject01.osim"
    assert main(["calibrate-subject", "--setup", str(folder / "subject01_Setup_Scale.xml"), "-o", str(out), "--quiet"]) == 0
    written = load_osim(out)
    computed = calibrate_from_setup(folder / "subject01_Setup_Scale.xml", output=tmp_path / "api.osim")
    # without -o the setup's own output (never written here: the shared folder is read-only)
    assert default_output(read_scale_setup(folder / "subject01_Setup_Scale.xml")) == (folder / "subject01_simbody.osim").resolve()
    assert written.name == "subject01" and written.marker_names == computed.model.marker_names
    ka, kb = Kinematics(written), Kinematics(computed.model)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = written.default_q() + rng.normal(0.0, 0.3, written.n_q)
        np.testing.assert_allclose(ka.markers(q), kb.markers(q), atol=1e-12)
    np.testing.assert_allclose([b.mass for b in written.bodies], [b.mass for b in computed.model.bodies], rtol=1e-12)
    assert computed.placement is not None
    static = read_markers(folder / "subject01_static.trc")
    frame = dict(zip(static.names, static.positions[60]))
    at_pose = dict(zip(written.marker_names, ka.markers(computed.placement.q)))
    for name in computed.placement.moved_mm:
        np.testing.assert_allclose(at_pose[name], frame[name], atol=1e-9, err_msg=name)
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["subject"] == "subject01" and report["mass_kg"] == pytest.approx(72.6)
    assert report["scale_factors"]["femur_r"] == pytest.approx([1.14724] * 3)
    assert set(report["placement"]["marker_moved_mm"]) == set(computed.placement.moved_mm)
    assert any("patella" in w for w in report["warnings"])


_OPENSIM_MARKERS = """
import sys, json, opensim as osim
model = osim.Model(sys.argv[1]); state = model.initSystem()
values = json.loads(sys.argv[2])
for name, value in values.items():
    model.getCoordinateSet().get(name).setValue(state, value, False)
model.assemble(state) if model.getConstraintSet().getSize() else None
model.realizePosition(state)
markers = model.getMarkerSet()
print(json.dumps({markers.get(i).getName(): list(markers.get(i).getLocationInGround(state).to_numpy())
                  for i in range(markers.getSize())}))
"""


@pytest.mark.slow
def test_opensim_46_loads_the_subject_model_and_places_its_markers_as_casmocap(tmp_path, data_dir):
    """OpenSim 4.6 reads the subject model casmocap wrote (Gait2392: its knees' translation
    functions wrapped in multipliers) and puts every marker where casmocap does, at the default
    posture and at a bent one."""
    import json
    import subprocess

    from casmocap.calibration import calibrate_from_setup
    from solvers.opensim_peer import find_opensim_python

    python = find_opensim_python()
    if python is None:
        pytest.skip("no OpenSim 4.6 venv (see solvers.opensim_peer.ensure_opensim_env)")
    folder = data_dir / "osim-gait2392-walk"
    out = tmp_path / "subject01.osim"
    calibrate_from_setup(folder / "subject01_Setup_Scale.xml", model_path=folder / "gait2392_thelen2003muscle.osim", output=out)
    model = load_osim(out)
    kin = Kinematics(model)
    bent = dict(zip(model.q_names, model.default_q()))
    bent.update(knee_angle_r=-1.0, knee_angle_l=-0.5, hip_flexion_r=0.6, ankle_angle_l=0.2)
    for values in ({}, bent):
        done = subprocess.run([str(python), "-c", _OPENSIM_MARKERS, str(out), json.dumps(values)],
                              cwd=tmp_path, check=True, capture_output=True, text=True, timeout=600)
        theirs = json.loads(done.stdout.strip().splitlines()[-1])
        q = np.array([values.get(n, d) for n, d in zip(model.q_names, model.default_q())])
        ours = dict(zip(model.marker_names, kin.markers(q)))
        assert set(theirs) == set(ours)
        for name, p in theirs.items():
            np.testing.assert_allclose(p, ours[name], atol=1e-9, err_msg=name)


def test_swapped_markers_in_the_static_trial_are_refused_naming_them(gait2354):
    """A knee marker swapped with a toe marker: the thigh measurement's pair is then over 2.5
    times its model distance on one side: refused, both markers named; a milder mislabel (a
    pair of one measurement disagreeing with the other by over 20 %) is reported."""
    from casmocap.errors import MarkerError

    setup, _, model = gait2354
    static = read_markers(setup.scaler.marker_file)
    names = list(static.names)
    i, j = names.index("R.Knee.Lat"), names.index("R.Toe.Tip")
    names[i], names[j] = names[j], names[i]
    swapped = MarkerTrajectories(tuple(names), static.times, static.positions)
    with pytest.raises(MarkerError, match=r"R\.Knee\.Lat") as caught:
        scale_factors(model, setup.scaler, swapped)
    assert "swapped" in str(caught.value)
    # shift one thigh marker by 12 cm along the thigh: its pair disagrees with the other side's
    pos = static.positions.copy()
    k, hip = static.names.index("L.Knee.Lat"), static.names.index("L.ASIS")
    pos[:, k] += 0.12 * (pos[:, k] - pos[:, hip]) / np.linalg.norm(pos[:, k] - pos[:, hip], axis=1, keepdims=True)
    factors = scale_factors(model, setup.scaler, MarkerTrajectories(static.names, static.times, pos))
    assert any("thigh" in n and "disagree" in n for n in factors.notes)


def test_bad_subject_mass_and_a_foreign_marker_set_are_refused(tmp_path, data_dir):
    from casmocap.calibration import calibrate_from_setup
    from casmocap.errors import MarkerError

    folder = data_dir / "osim-gait2354-walk"
    text = (folder / "subject01_Setup_Scale.xml").read_text()
    zero = tmp_path / "zero.xml"
    zero.write_text(text.replace("<mass>      72.60000000 </mass>", "<mass> 0 </mass>"))
    with pytest.raises(FileFormatError, match="mass"):
        read_scale_setup(zero)
    # a static trial of another marker set (the Arnold2013 markers) with this model
    foreign_folder = tmp_path / "foreign"
    foreign_folder.mkdir()
    for name in ("gait2354_Scale_MarkerSet.xml",):
        (foreign_folder / name).write_bytes((folder / name).read_bytes())
    arnold = data_dir / "nimble-arnold2013-synthetic" / "subject01" / "trials" / "walk2" / "markers.trc"
    (foreign_folder / "subject01_static.trc").write_bytes(arnold.read_bytes())
    setup = foreign_folder / "setup.xml"
    setup.write_text(text)
    with pytest.raises(MarkerError, match="marker set"):
        calibrate_from_setup(setup, model_path=folder / "gait2354_simbody.osim", output=tmp_path / "out.osim")
    assert not (tmp_path / "out.osim").exists()


def test_scaled_forward_kinematics_of_the_joint_fit_equal_the_scaled_model(data_dir):
    """The joint fit's symbolic kinematics (scale factors and marker offsets as unknowns) give, for
    any factors and offsets, the markers of the model :func:`scale_model` builds with them: on
    Gait2392, whose knees translate along functions of the knee angle."""
    from casmocap.calibration.joint_fit import _groups, scaled_marker_function

    folder = data_dir / "osim-gait2392-walk"
    setup = read_scale_setup(folder / "subject01_Setup_Scale.xml")
    generic = load_osim(folder / "gait2392_thelen2003muscle.osim")
    model = merge_markers(generic, read_marker_set(setup.marker_set_file, generic))
    groups = _groups(model, symmetric=False)
    fk = scaled_marker_function(model, groups)
    rng = np.random.default_rng(5)
    for _ in range(3):
        s = rng.uniform(0.8, 1.25, len(groups))
        factors = {b: np.full(3, s[i]) for i, bodies in enumerate(groups.values()) for b in bodies}
        offsets = np.array([m.offset for m in model.markers]) + rng.normal(0, 0.02, (len(model.markers), 3))
        scaled = scale_model(model, factors)
        scaled = scaled.with_markers([type(m)(m.name, m.body, offsets[i], m.fixed) for i, m in enumerate(scaled.markers)])
        q = model.default_q() + rng.normal(0.0, 0.3, model.n_q)
        np.testing.assert_allclose(np.asarray(fk(q, np.tile(s, (3, 1)), offsets.T)).T, Kinematics(scaled).markers(q), atol=1e-12)
    # per axis: each body's X, Y, Z scaled by its own factor
    s3 = rng.uniform(0.8, 1.25, (3, len(groups)))
    factors = {b: s3[:, i] for i, bodies in enumerate(groups.values()) for b in bodies}
    scaled = scale_model(model, factors)
    q = model.default_q() + rng.normal(0.0, 0.3, model.n_q)
    offsets = np.array([m.offset * factors.get(m.body, np.ones(3)) for m in model.markers])
    np.testing.assert_allclose(np.asarray(fk(q, s3, offsets.T)).T, Kinematics(scaled).markers(q), atol=1e-12)


def test_joint_fit_recovers_scales_and_offsets_from_noise_free_frames(gait2354):
    """Markers generated from a subject (the Gait2354 generic model scaled by known factors, its
    markers at their scaled generic places) at 8 postures; the fit starts from the generic model
    (factors 1) and its IK postures, and recovers the subject: every factor within 0.5 %, every
    marker within 1 mm, the markers fitted within 0.1 mm."""
    from dataclasses import replace

    from casmocap.calibration.joint_fit import JointFitSettings, _groups, fit_scales_and_offsets
    from casmocap.hierarchy import single_level
    from casmocap.reconstruct import TrialReconstructor

    _, _, model = gait2354
    groups = _groups(model, symmetric=True)
    rng = np.random.default_rng(7)
    truth = {g: float(rng.uniform(0.9, 1.15)) for g in groups}
    factors = {b: np.full(3, truth[g]) for g, bodies in groups.items() for b in bodies}
    subject = scale_model(model, factors)
    kin = Kinematics(subject)
    q_true = np.array([subject.default_q() + np.clip(rng.normal(0.0, 0.35, subject.n_q), -0.6, 0.6) for _ in range(8)])
    trans = np.array([not c.is_rotational for c in subject.coordinates if c.name in subject.q_names])
    q_true[:, trans] = subject.default_q()[trans] + rng.normal(0.0, 0.05, (8, int(trans.sum())))
    positions = np.array([kin.markers(q) for q in q_true])
    data = MarkerTrajectories(subject.marker_names, np.arange(8) / 100.0, positions)
    start = TrialReconstructor(model, single_level(model, model.marker_names)).run(data)
    fit = fit_scales_and_offsets(model, model, {}, data, np.asarray(start.q), range(8),
                                 JointFitSettings(offset_prior=1e-2, scale_prior=1e-6))
    assert fit.status == "Solve_Succeeded"
    assert fit.marker_rms_mm < 0.1 < fit.start_marker_rms_mm
    for g, bodies in groups.items():
        if any(m.body in bodies for m in model.markers):  # a group no marker is on keeps its prior
            assert fit.factors[bodies[0]][0] == pytest.approx(truth[g], rel=5e-3), g
    recovered = {m.name: m.offset for m in fit.model.markers}
    for m in subject.markers:
        assert np.linalg.norm(recovered[m.name] - m.offset) < 1e-3, m.name
    # holding some markers at their scaled generic places (true here) recovers the same subject
    held_model = model.with_markers([replace(m, fixed=i % 3 == 0) for i, m in enumerate(model.markers)])
    held = fit_scales_and_offsets(held_model, held_model, {}, data, np.asarray(start.q), range(8),
                                  JointFitSettings(offset_prior=1e-2, scale_prior=1e-6, hold_fixed=True))
    assert held.marker_rms_mm < 0.1
    for g, bodies in groups.items():
        if any(m.body in bodies for m in model.markers):
            assert held.factors[bodies[0]][0] == pytest.approx(truth[g], rel=5e-3), g


def test_calibrate_subject_refined_by_the_joint_fit_on_a_movement_trial(tmp_path, data_dir):
    """`calibrate-subject --refine-on WALK.trc`: the Gait2354 setup's subject, refined by the
    joint fit on 6 frames of the walk, fits those frames' markers closer than the ScaleTool model
    did, and the model written reads back as fitted."""
    import json

    from casmocap.cli import main

    folder = data_dir / "osim-gait2354-walk"
    out = tmp_path / "refined.osim"
    assert main(["calibrate-subject", "--setup", str(folder / "subject01_Setup_Scale.xml"), "-o", str(out),
                 "--refine-on", str(folder / "subject01_walk1.trc"), "--refine-frames", "6", "--quiet"]) == 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    fit = report["joint_fit"]
    assert len(fit["frames"]) == 6 and fit["status"] == "Solve_Succeeded"
    assert fit["marker_rms_mm"]["fitted"] < 0.8 * fit["marker_rms_mm"]["start"]
    written = load_osim(out)
    factors = {b.name: fit["scale_factors"][b.name] for b in written.bodies}
    generic = load_osim(folder / "gait2354_simbody.osim")
    poses_w = Kinematics(written).body_poses(written.default_q())
    # the written model's joint frames are the generic ones scaled by the fitted factors
    setup = read_scale_setup(folder / "subject01_Setup_Scale.xml")
    model = merge_markers(generic, read_marker_set(setup.marker_set_file, generic))
    expected = scale_model(model, factors)
    poses_e = Kinematics(expected).body_poses(expected.default_q())
    for body in poses_w:
        np.testing.assert_allclose(poses_w[body].translation, poses_e[body].translation, atol=1e-9, err_msg=body)


def test_calibrate_subject_from_a_movement_trial_alone(tmp_path, data_dir):
    """No Scale setup: the generic Arnold2013 model and subject01's walk, 6 frames fitted. The
    markers of those frames are fitted within 1 mm (37 mm on the generic model) and the thighs
    (hip to knee centre) come within 1 % of the subject's true model."""
    import json

    from casmocap.cli import main

    base = data_dir / "nimble-arnold2013-synthetic"
    out = tmp_path / "s01.osim"
    assert main(["calibrate-subject", "--model", str(base / "unscaled_generic.osim"),
                 "--trial", str(base / "subject01" / "trials" / "walk2" / "markers.trc"),
                 "--refine-frames", "6", "--mass", "70", "-o", str(out), "--quiet"]) == 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["joint_fit"]["marker_rms_mm"]["fitted"] < 1.0 < report["joint_fit"]["marker_rms_mm"]["start"]
    assert report["mass_kg"] == pytest.approx(70.0)
    written, truth = load_osim(out), load_osim(base / "subject01" / "subject01.osim")

    def thigh(model, side):
        poses = Kinematics(model).body_poses(model.default_q())
        return float(np.linalg.norm(poses[f"tibia_{side}"].translation - poses[f"femur_{side}"].translation))

    for side in ("r", "l"):
        assert thigh(written, side) == pytest.approx(thigh(truth, side), rel=0.01)
    assert main(["calibrate-subject", "--model", str(base / "unscaled_generic.osim"), "--quiet"]) == 2


def _without_joint_centres(data_dir, tmp_path):
    """subject01's walk without its joint-centre markers (*JC), as real data comes."""
    from casmocap.io import write_markers

    base = data_dir / "nimble-arnold2013-synthetic"
    walk = read_markers(base / "subject01" / "trials" / "walk2" / "markers.trc")
    path = tmp_path / "walk_no_jc.trc"
    write_markers(path, walk.select([n for n in walk.names if not n.endswith("JC")]))
    return base, path


def test_functional_hip_centres_in_the_fit(tmp_path, data_dir):
    """Without joint-centre markers in the data, the hip centres found functionally (SCoRE on the
    walk) are held in the joint fit: the fitted model puts its hips within 1 mm of them, and the
    pelvis (distance between the hip centres) comes closer to the subject's true model than the
    same fit without them. The written model has no virtual marker."""
    import json

    from casmocap.cli import main

    base, walk = _without_joint_centres(data_dir, tmp_path)
    truth = load_osim(base / "subject01" / "subject01.osim")

    def hip_width(model):
        poses = Kinematics(model).body_poses(model.default_q())
        return float(np.linalg.norm(poses["femur_r"].translation - poses["femur_l"].translation))

    errors = {}
    for label, extra in (("plain", []), ("functional", ["--functional", "hip_r", "--functional", "hip_l"])):
        out = tmp_path / f"{label}.osim"
        assert main(["calibrate-subject", "--model", str(base / "unscaled_generic.osim"), "--trial", str(walk),
                     "--refine-frames", "6", "-o", str(out), "--quiet", *extra]) == 0
        written = load_osim(out)
        assert not any(m.name.endswith("_functional_centre") for m in written.markers)
        errors[label] = abs(hip_width(written) - hip_width(truth))
        report = json.loads(out.with_suffix(".report.json").read_text())
        if label == "functional":
            centres = report["functional_centres"]
            assert [c["joint"] for c in centres] == ["hip_r", "hip_l"]
            assert all(c["frames"] == 223 and c["model_distance_mm"] < 1.0 for c in centres)
        else:
            assert report["functional_centres"] == []
    assert errors["functional"] < errors["plain"]


def test_functional_centre_of_a_hinge_or_unknown_joint_is_refused(tmp_path, data_dir, capsys):
    """A knee (a hinge that rolls a little) has no functional centre: the error says the centre
    slides along the axis; an unknown joint names the model's joints."""
    from casmocap.cli import main

    base, walk = _without_joint_centres(data_dir, tmp_path)
    args = ["calibrate-subject", "--model", str(base / "unscaled_generic.osim"), "--trial", str(walk),
            "--refine-frames", "3", "-o", str(tmp_path / "x.osim"), "--quiet"]
    assert main([*args, "--functional", "walker_knee_r"]) == 2
    err = capsys.readouterr().err
    assert "walker_knee_r" in err and "slide along" in err
    assert main([*args, "--functional", "knee_r"]) == 2
    assert "no joint 'knee_r'" in capsys.readouterr().err
    assert not (tmp_path / "x.osim").exists()


def test_per_axis_scaling_recovers_a_subject_scaled_per_axis(gait2354):
    """Markers generated from the Gait2354 generic model scaled by different factors on X, Y and
    Z of its pelvis and thighs: the per-axis fit recovers every factor within 1 %; the uniform
    fit cannot (one of them off by more than 3 %)."""
    from casmocap.calibration.joint_fit import JointFitSettings, fit_scales_and_offsets
    from casmocap.hierarchy import single_level
    from casmocap.reconstruct import TrialReconstructor

    _, _, model = gait2354
    true = {b.name: np.ones(3) for b in model.bodies}
    true["pelvis"] = np.array([1.08, 0.95, 1.12])
    true["femur_r"] = true["femur_l"] = np.array([0.94, 1.07, 1.0])
    subject = scale_model(model, true)
    kin = Kinematics(subject)
    rng = np.random.default_rng(11)
    q_true = np.array([subject.default_q() + np.clip(rng.normal(0.0, 0.35, subject.n_q), -0.6, 0.6) for _ in range(8)])
    trans = np.array([not c.is_rotational for c in subject.coordinates if c.name in subject.q_names])
    q_true[:, trans] = subject.default_q()[trans] + rng.normal(0.0, 0.05, (8, int(trans.sum())))
    data = MarkerTrajectories(subject.marker_names, np.arange(8) / 100.0, np.array([kin.markers(q) for q in q_true]))
    start = TrialReconstructor(model, single_level(model, model.marker_names)).run(data)
    for per_axis in (True, ()):
        fit = fit_scales_and_offsets(model, model, {}, data, np.asarray(start.q), range(8),
                                     JointFitSettings(per_axis=per_axis, scale_prior=1e-6))
        worst = max(float(np.max(np.abs(fit.factors[b] / true[b] - 1))) for b in ("pelvis", "femur_r", "femur_l"))
        if per_axis:
            assert fit.marker_rms_mm < 0.1 and worst < 0.01, worst
        else:
            assert worst > 0.03, worst


def test_gauge_bodies_are_those_whose_joint_rotation_no_marker_decides(data_dir):
    """Arnold2013's markers: the radii (pronation: markers on the radius, none on the hand) and
    nothing else; a marker on the hand takes the right radius out (the hand's markers then see the
    pronation through the wrist)."""
    from casmocap.calibration.joint_fit import gauge_bodies

    model = load_osim(data_dir / "nimble-arnold2013-synthetic" / "unscaled_generic.osim")
    used = list(model.marker_names)
    assert gauge_bodies(model, used) == ("radius_r", "radius_l")
    hand = Marker("RHAND", "hand_r", np.array([0.0, -0.05, 0.02]))
    with_hand = replace(model, markers=(*model.markers, hand))
    assert gauge_bodies(with_hand, [*used, "RHAND"]) == ("radius_l",)
    # without the right forearm's markers the radius has none (no gauge there), and the ulna's
    # are the only ones below the elbow: its flexion becomes the gauge
    assert {m.body for m in model.markers if m.name.startswith("RFA")} == {"radius_r"}
    assert gauge_bodies(model, [m for m in used if not m.startswith("RFA")]) == ("ulna_r", "radius_l")


def test_the_gauge_of_the_forearm_is_held_by_its_landmarks(data_dir):
    """The joint fit on subject01's walk (6 frames) from the generic model, per-axis factors:
    holding the radius's anatomical markers (the gauge, by default) brings the fitted frames' pronation closer to the
    truth than the offset prior alone, which leaves it to whatever the data's noise-free residuals
    of the generic places say."""
    from casmocap.calibration.joint_fit import JointFitSettings, fit_scales_and_offsets
    from casmocap.hierarchy import single_level
    from casmocap.io import read_motion
    from casmocap.reconstruct import TrialReconstructor

    base = data_dir / "nimble-arnold2013-synthetic"
    generic = load_osim(base / "unscaled_generic.osim")
    walk = read_markers(base / "subject01" / "trials" / "walk2" / "markers.trc")
    truth = read_motion(base / "subject01" / "coordinates.sto")
    frames = list(np.linspace(0, len(walk.times) - 1, 6).round().astype(int))
    used = [m for m in generic.marker_names if m in walk.names]
    start = np.asarray(TrialReconstructor(generic, single_level(generic, used)).run(walk).q)[frames]
    errors = {}
    for hold in (True, False):
        fit = fit_scales_and_offsets(generic, generic, {}, walk, start, frames,
                                     settings=JointFitSettings(hold_gauge=hold, per_axis=True))
        errors[hold] = max(
            float(np.degrees(np.sqrt(np.mean((fit.q[:, generic.q_index(n)] - truth.column(n)[frames]) ** 2))))
            for n in ("pro_sup_r", "pro_sup_l"))
    assert errors[True] < 0.7 * errors[False]


def test_frames_spread_over_the_range_of_motion_reach_its_extremes():
    """A trial that stands still for 80 % of its frames and swings one joint in the rest: evenly
    spaced frames are mostly the standing posture, frames spread over the range of motion
    include both extremes of the swing and no second standing frame."""
    from casmocap.calibration.subject import spread_over_range

    n = 200
    t = np.linspace(0.0, 1.0, 40)
    q = np.zeros((n, 3))
    q[160:, 1] = 0.8 * np.sin(2 * np.pi * t)  # a swing of +-0.8 rad at the end
    q[:, 2] = np.linspace(0.0, 5.0, n)  # a translation (not rotational): ignored
    q[:, 0] = 1e-3 * np.random.default_rng(0).normal(size=n)  # noise on a joint that does not move
    rotational = np.array([True, True, False])
    chosen = spread_over_range(q, 6, rotational)
    assert len(chosen) == 6 and np.all(np.diff(chosen) > 0)
    assert np.argmax(q[:, 1]) in chosen and np.argmin(q[:, 1]) in chosen
    assert np.sum(chosen < 160) == 1  # one standing frame: the trial's median posture
    even = np.linspace(0, n - 1, 6).round().astype(int)
    assert np.sum(even < 160) == 5
    q[7, 1] = np.nan  # an unsolved frame is never chosen
    assert 7 not in spread_over_range(q, 6, rotational)


def test_height_prior_scales_the_bodies_no_marker_measures(tmp_path, data_dir, capsys):
    """subject01's walk (no hand markers) calibrated with its height against a generic height:
    the hands, which no marker measures, are scaled by height / generic height instead of staying
    generic, while the lengths the markers measure come out as without the prior (thighs within
    0.5 %); the report says what was used; a height without the generic one is refused."""
    import json

    from casmocap.cli import main

    base = data_dir / "nimble-arnold2013-synthetic"
    walk = base / "subject01" / "trials" / "walk2" / "markers.trc"
    args = ["calibrate-subject", "--model", str(base / "unscaled_generic.osim"), "--trial", str(walk),
            "--refine-frames", "4", "--frames-from", "even", "--quiet"]
    assert main([*args, "-o", str(tmp_path / "plain.osim")]) == 0
    assert main([*args, "--height", "1.808", "--generic-height", "1.70", "-o", str(tmp_path / "tall.osim")]) == 0
    plain = json.loads((tmp_path / "plain.report.json").read_text())
    tall = json.loads((tmp_path / "tall.report.json").read_text())
    ratio = 1.808 / 1.70
    assert tall["height_prior"] == {"subject_m": 1.808, "generic_m": 1.70, "ratio": pytest.approx(ratio)}
    assert plain["height_prior"] is None
    for hand in ("hand_r", "hand_l"):
        np.testing.assert_allclose(tall["joint_fit"]["scale_factors"][hand], ratio, rtol=1e-3)
        np.testing.assert_allclose(plain["joint_fit"]["scale_factors"][hand], 1.0, rtol=1e-3)
    for femur in ("femur_r", "femur_l"):  # the thigh's length (its Y factor); its depth and width follow the prior more
        assert tall["joint_fit"]["scale_factors"][femur][1] == pytest.approx(plain["joint_fit"]["scale_factors"][femur][1],
                                                                             rel=5e-3)
    assert main([*args, "--height", "1.808", "-o", str(tmp_path / "x.osim")]) == 2
    assert "--generic-height" in capsys.readouterr().err
    assert main([*args, "--height", "-1", "--generic-height", "1.7", "-o", str(tmp_path / "x.osim")]) == 2
    assert "--height must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "x.osim").exists()


def test_calibrate_then_ik_recovers_the_true_coordinates(tmp_path, data_dir):
    """subject02's walk alone, 6 frames fitted from the generic model, then IK of the whole walk
    on the subject model: the coordinates of the subject's true model within the calibration
    issue's goal (1 deg RMS mean, its bar 2; the truth file's mtp columns are not coordinates of
    the true model, whose toes are welded) and the segment lengths within 2 %."""
    from casmocap.calibration import calibrate_from_trials
    from casmocap.hierarchy import single_level
    from casmocap.io import read_motion
    from casmocap.reconstruct import TrialReconstructor

    base = data_dir / "nimble-arnold2013-synthetic"
    walk = read_markers(base / "subject02" / "trials" / "walk2" / "markers.trc")
    truth, true_model = read_motion(base / "subject02" / "coordinates.sto"), load_osim(base / "subject02" / "subject02.osim")
    subject = calibrate_from_trials(base / "unscaled_generic.osim", [base / "subject02" / "trials" / "walk2" / "markers.trc"],
                                    frames=6).model
    q = TrialReconstructor(subject, single_level(subject, [m for m in subject.marker_names if m in walk.names])).run(walk).q
    rms = [float(np.degrees(np.sqrt(np.mean((q[:, subject.q_index(n)] - truth.column(n)[: len(q)]) ** 2))))
           for n in true_model.q_names if subject.coordinate(n).is_rotational]
    assert np.mean(rms) < 1.0
    for a, b in (("femur_r", "tibia_r"), ("tibia_l", "talus_l"), ("femur_r", "femur_l")):
        def length(model, a=a, b=b):
            poses = Kinematics(model).body_poses(model.default_q())
            return float(np.linalg.norm(poses[a].translation - poses[b].translation))
        assert length(subject) == pytest.approx(length(true_model), rel=0.02)
