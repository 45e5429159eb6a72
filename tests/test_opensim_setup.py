"""OpenSim IK setups: the shared setups read as their PROVENANCE.md describes them, OpenSim's defaults
and document variants, and refusals that name the file and line."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from casmocap.errors import FileFormatError
from casmocap.io.opensim_setup import CoordinateValueType, read_ik_setup
from casmocap.model.osim import load_osim


def test_gait2392_setup_reads_as_documented(data_dir):
    folder = data_dir / "osim-gait2392-walk"
    setup = read_ik_setup(folder / "subject01_Setup_IK.xml")
    # PROVENANCE.md: weights 0.1-10 (ASIS/Sacral 10), constraint_weight 20, accuracy 1e-5, 0.5-2.5 s
    assert setup.time_range == (0.5, 2.5)
    assert setup.accuracy == 1e-5 and setup.constraint_weight == 20.0
    assert not setup.constraints_enforced
    weights = setup.marker_weights
    assert min(weights.values()) == 0.1 and max(weights.values()) == 10.0
    assert weights["R.ASIS"] == weights["L.ASIS"] == weights["V.Sacral"] == 10.0
    for path in (setup.model_file, setup.marker_file):
        assert path is not None and path.is_absolute() and path.parent == folder.resolve()
        assert path.is_file()
    assert setup.coordinate_file is None
    assert setup.output_motion_file == folder.resolve() / "subject01_walk1_ik.mot"
    assert setup.results_directory == folder.resolve()
    model = load_osim(setup.model_file)
    assert set(weights) <= set(model.marker_names)
    tasks = setup.applied_coordinate_tasks
    assert tasks and all(t.value_type is CoordinateValueType.DEFAULT_VALUE for t in tasks)
    assert {t.name for t in tasks} <= set(model.coordinate_names)


def test_legacy_setup_with_task_set_file_and_misspelled_tool(data_dir, monkeypatch, tmp_path):
    folder = data_dir / "osim-core-ik-tests"
    monkeypatch.chdir(tmp_path)  # paths resolve against the setup's folder, not the working one
    setup = read_ik_setup(
        folder / "subject01_Setup_InverseKinematics.xml"
    )  # InverseKinemtaticsTool
    assert setup.model_file == (folder / "subject01_simbody.osim").resolve()
    assert setup.time_range == (0.4, 1.6) and setup.constraint_weight == 10.0
    assert setup.report_marker_locations and not setup.report_errors
    # gait2354_IK_Tasks_uniform.xml: the 31 markers of the synthetic trial, one weight for all
    assert len(setup.marker_tasks) == 31 and len(set(setup.marker_weights.values())) == 1
    bare = read_ik_setup(folder / "subject01_Setup_InverseKinematics_NoModel.xml")
    assert bare.model_file is None and bare.marker_weights == setup.marker_weights


def test_enforced_constraints_unassigned_files_and_unapplied_tasks(data_dir):
    setup = read_ik_setup(data_dir / "osim-core-ik-tests" / "setup_ik_abdbonepin.xml")
    assert math.isinf(setup.constraint_weight) and setup.constraints_enforced
    assert setup.coordinate_file is None  # "Unassigned"
    assert "ijc" in {t.name for t in setup.marker_tasks} and "ijc" not in setup.marker_weights


def test_every_shared_ik_setup_reads(data_dir):
    setups = [
        p for p in sorted(data_dir.rglob("*.xml"))
        if "<InverseKinem" in p.read_text(encoding="utf-8", errors="replace")
    ]  # fmt: skip
    assert len(setups) >= 8
    for path in setups:
        setup = read_ik_setup(path)
        assert setup.marker_file is not None and setup.marker_file.is_absolute(), path
        assert setup.time_range[0] <= setup.time_range[1] and setup.marker_weights, path


def _setup(tmp_path: Path, body: str, name: str = "setup.xml") -> Path:
    path = tmp_path / name
    path.write_text(
        f'<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">\n'
        f'<InverseKinematicsTool name="trial">\n{body}\n</InverseKinematicsTool>\n</OpenSimDocument>\n',
        encoding="utf-8",
    )
    return path


def test_opensim_defaults_and_coordinate_value_types(tmp_path):
    empty = read_ik_setup(_setup(tmp_path, ""))
    assert empty.time_range == (-math.inf, math.inf) and empty.accuracy == 1e-5
    assert math.isinf(empty.constraint_weight) and empty.report_errors
    assert empty.model_file is None and empty.results_directory == tmp_path.resolve()
    tasks = (
        "<IKTaskSet><objects>"
        '<IKMarkerTask name="a"/>'
        '<IKCoordinateTask name="k"><weight>5</weight><value_type>manual_value</value_type>'
        "<value>0.25</value></IKCoordinateTask>"
        '<IKCoordinateTask name="f"><from_file>true</from_file></IKCoordinateTask>'
        '<IKCoordinateTask name="d"><apply>false</apply></IKCoordinateTask>'
        "</objects></IKTaskSet><model_file>models/m.osim</model_file>"
    )
    setup = read_ik_setup(_setup(tmp_path, tasks))
    assert setup.marker_weights == {"a": 0.0}  # OpenSim: applied, weight 0
    by_name = {t.name: t for t in setup.coordinate_tasks}
    assert (
        by_name["k"].value_type is CoordinateValueType.MANUAL_VALUE and by_name["k"].value == 0.25
    )
    assert by_name["f"].value_type is CoordinateValueType.FROM_FILE
    assert by_name["d"].value_type is CoordinateValueType.DEFAULT_VALUE
    assert [t.name for t in setup.applied_coordinate_tasks] == ["k", "f"]
    assert setup.model_file == (tmp_path / "models" / "m.osim").resolve()


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ("<time_range>2 1</time_range>", ("time_range", "the start must not follow the end")),
        ("<accuracy>fast</accuracy>", ("expected numbers",)),
        ("<constraint_weight>-1</constraint_weight>", ("constraint_weight", "> 0")),
        (
            '<IKTaskSet><objects><IKCoordinateTask name="k"><value_type>guess</value_type>'
            "</IKCoordinateTask></objects></IKTaskSet>",
            ("guess", "manual_value"),
        ),
        ('<IKTaskSet><objects><IKFrameTask name="x"/></objects></IKTaskSet>', ("IKFrameTask",)),
        (
            '<IKTaskSet><objects><IKMarkerTask name="a"/><IKMarkerTask name="a"/></objects></IKTaskSet>',
            ("listed twice",),
        ),
        ("<report_errors>maybe</report_errors>", ("true or false",)),
    ],
)
def test_malformed_setups_name_file_line_and_remedy(tmp_path, body, words):
    path = _setup(tmp_path, body)
    with pytest.raises(FileFormatError) as info:
        read_ik_setup(path)
    assert str(path) in str(info.value) and info.value.line is not None
    for word in words:
        assert word in str(info.value)


def test_other_documents_are_refused(tmp_path):
    scale = tmp_path / "scale.xml"
    scale.write_text('<OpenSimDocument Version="40000"><ScaleTool name="s"/></OpenSimDocument>')
    with pytest.raises(FileFormatError, match="ScaleTool"):
        read_ik_setup(scale)
    with pytest.raises(FileFormatError, match=r"absent_tasks\.xml"):
        read_ik_setup(_setup(tmp_path, '<IKTaskSet file="absent_tasks.xml"/>'))


def test_opensim_2_ik_setup_reads_as_opensim_4_converts_it(data_dir, tmp_path):
    """An OpenSim 2.x setup (<IKTool> with its trial in <IKTrialSet>, as OpenSim's old walking
    examples ship) reads as OpenSim 4.6 converts it: the first trial's files, time range and
    output, the tool's tasks, accuracy and constraint weight defaulted to 1e-5 and 100."""
    import xml.etree.ElementTree as ET

    folder = data_dir / "osim-gait2354-walk"
    modern = read_ik_setup(folder / "subject01_Setup_IK.xml")
    tree = ET.parse(folder / "subject01_Setup_IK.xml")
    root = tree.getroot()
    root.set("Version", "20201")
    tool = root.find("InverseKinematicsTool")
    tool.tag = "IKTool"
    trial_set = ET.SubElement(tool, "IKTrialSet")
    trial = ET.SubElement(ET.SubElement(trial_set, "objects"), "IKTrial", name="walk")
    for tag in ("marker_file", "coordinate_file", "time_range", "output_motion_file"):
        el = tool.find(tag)
        if el is not None:
            tool.remove(el)
            trial.append(el)
    for tag in ("accuracy", "constraint_weight"):
        tool.remove(tool.find(tag))
    ET.SubElement(tool, "optimizer_algorithm").text = "ipopt"
    legacy = tmp_path / "legacy_Setup_IK.xml"  # its relative paths resolve from its own folder
    for name in ("subject01_simbody.osim", "subject01_walk1.trc"):
        (tmp_path / name).symlink_to(folder / name)
    tree.write(legacy)
    old = read_ik_setup(legacy)
    assert old.marker_file.name == modern.marker_file.name and old.model_file.name == modern.model_file.name
    assert old.time_range == modern.time_range
    assert old.output_motion_file.name == modern.output_motion_file.name
    assert [(t.name, t.weight) for t in old.marker_tasks] == [(t.name, t.weight) for t in modern.marker_tasks]
    assert old.accuracy == 1e-5 and old.constraint_weight == 100
