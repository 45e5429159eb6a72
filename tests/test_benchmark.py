"""The comparison harness end to end on a small subset, and its scoring against known postures.

The scoring is checked with entrants that return known postures (the ground truth, the truth
moved by a known angle, a posture beyond a joint limit): the harness must find the errors that
geometry predicts for them, whatever the entrant claims about itself.
"""

from __future__ import annotations

import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from casmocap.benchmark import (
    EntrantResult,
    ProblemData,
    compare,
    compare_main,
    load_entrants,
    load_problems,
    select,
    write_results,
)
from casmocap.kinematics import Kinematics

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
SOLVERS = ROOT / "solvers"
REQUIRED_COLUMNS = (
    "problem", "solver", "supported", "success_rate", "rms_error_mm", "max_error_mm",
    "joint_rms_deg", "priority_violation", "time_median_ms", "time_p90_ms", "iterations_median",
)  # fmt: skip
LEXICOGRAPHIC = ["casmocap-ipopt-1level", "casmocap-ipopt-levels"]


@dataclass(frozen=True)
class KnownPostures:
    """Returns the ground truth plus ``offset`` [rad] on every coordinate; claims success and
    an objective of 0 whatever the postures are."""

    name: str
    offset: float = 0.0

    def supports(self, problem: ProblemData) -> bool | str:
        return True if problem.q_truth is not None else "needs a ground truth"

    def run(self, problem: ProblemData) -> EntrantResult:
        n = problem.n_frames
        assert problem.q_truth is not None
        return EntrantResult(problem.q_truth + self.offset, np.ones(n), np.zeros(n),
                             np.ones(n, dtype=bool), np.zeros((n, 1)))  # fmt: skip


@dataclass(frozen=True)
class WrongShape:
    name: str = "wrong-shape"

    def supports(self, problem: ProblemData) -> bool | str:
        return True

    def run(self, problem: ProblemData) -> EntrantResult:
        return EntrantResult(np.zeros((1, 1)), np.zeros(1), np.zeros(1), np.ones(1, dtype=bool))


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _row(rows: list[dict[str, str]], problem: str, solver: str) -> dict[str, str]:
    return next(r for r in rows if r["problem"] == problem and r["solver"] == solver)


@pytest.fixture(scope="module")
def registry():
    return load_problems(PROBLEMS), load_entrants(SOLVERS)


def test_registries_hold_the_issue_scenarios_and_entrants(registry):
    problems, entrants = registry
    names = {p.name for p in problems}
    assert {"sine-1d", "planar-2link", "arm-7dof-grid", "human-walk", "human-reach",
            "arnold2013-subject01", "arnold2013-subject02", "gait2392-walk"} <= names  # fmt: skip
    solvers = {e.name for e in entrants}
    assert {"casmocap-ipopt-1level", "casmocap-ipopt-levels", "casmocap-ipopt-1level-codegen",
            "casmocap-ipopt-levels-codegen", "analytic-limb", "fabrik", "ccd", "dls-priorities",
            "opensim-ik", "ikpy"} <= solvers  # fmt: skip


def test_select_keeps_the_order_asked_for_and_names_what_exists(registry):
    problems, _ = registry
    chosen = select(problems, ["planar-*", "sine-1d"], "problem")
    assert [p.name for p in chosen] == ["planar-2link", "sine-1d"]
    with pytest.raises(KeyError, match="sine-1d"):
        select(problems, ["no-such-problem"], "problem")


def test_end_to_end_small_subset(registry, tmp_path):
    problems, entrants = registry
    chosen = select(problems, ["sine-1d", "planar-2link", "human-walk"])
    solvers = select(entrants, [*LEXICOGRAPHIC, "opensim-ik"])
    comparison = compare(chosen, solvers, max_frames=4)
    written = write_results(comparison, tmp_path)
    assert (tmp_path / "summary.csv") in written and (tmp_path / "summary.md") in written
    rows = _read_csv(tmp_path / "summary.csv")
    assert set(REQUIRED_COLUMNS) <= set(rows[0])
    assert len(rows) == len(chosen) * len(solvers)  # every combination is listed
    for problem in ("sine-1d", "planar-2link", "human-walk"):
        for solver in LEXICOGRAPHIC:
            row = _row(rows, problem, solver)
            assert row["supported"] == "yes" and float(row["success_rate"]) == 1.0
            assert int(row["frames"]) == 4
            # noise-free targets of a known posture: the truth is recovered
            assert float(row["joint_rms_deg"]) < 0.1
            assert float(row["rms_error_mm"]) < 0.1
            assert float(row["time_p90_ms"]) >= float(row["time_median_ms"]) > 0
        # OpenSim reads files: the synthetic problems have none, and the table says so
        row = _row(rows, problem, "opensim-ik")
        assert row["supported"] == "no" and "data problems only" in row["note"]
    walk = _row(rows, "human-walk", "casmocap-ipopt-levels")
    assert float(walk["priority_violation"]) < 1e-6  # levels 2, 3 keep level 1's optimum
    assert _row(rows, "sine-1d", "casmocap-ipopt-levels")["priority_violation"] == ""  # one level
    markdown = (tmp_path / "summary.md").read_text()
    for problem in ("sine-1d", "planar-2link", "human-walk"):
        assert f"## {problem}" in markdown
    assert markdown.count("| opensim-ik | no |") == 3
    # the same tables as one self-contained page, with each problem's plot embedded
    page = (tmp_path / "summary.html").read_text()
    assert "http://" not in page and "https://" not in page
    for problem in ("sine-1d", "planar-2link", "human-walk"):
        assert f"<h2>{problem}</h2>" in page
        assert f'alt="{problem}: tracking error' in page  # its plot
    assert page.count("<td>opensim-ik</td><td>no</td>") == 3
    frames = _read_csv(tmp_path / "frames.csv")
    assert len(frames) == 3 * 4 * len(LEXICOGRAPHIC)
    if any(p.suffix == ".png" for p in written):
        assert (tmp_path / "human-walk.png").stat().st_size > 0


def test_scores_come_from_forward_kinematics_not_from_the_entrant(registry):
    problems, _ = registry
    sine = select(problems, ["sine-1d"])
    delta = np.radians(2.0)
    comparison = compare(sine, [KnownPostures("truth"), KnownPostures("moved", delta)])
    truth, moved = (o.summary() for o in comparison.outcomes)
    assert truth["joint_rms_deg"] == pytest.approx(0.0, abs=1e-12)
    assert truth["rms_error_mm"] == pytest.approx(0.0, abs=1e-9)
    # a point at L0 turned by delta about the hinge moves by the chord 2 L0 sin(delta / 2)
    chord_mm = 2 * 0.5 * np.sin(delta / 2) * 1e3
    assert moved["joint_rms_deg"] == pytest.approx(2.0, rel=1e-9)
    assert moved["rms_error_mm"] == pytest.approx(chord_mm, rel=1e-9)
    assert moved["max_error_mm"] == pytest.approx(chord_mm, rel=1e-9)
    frame_objectives = comparison.outcomes[1].metrics.level_objectives[:, 0]
    assert np.allclose(frame_objectives, (chord_mm * 1e-3) ** 2, rtol=1e-9)  # not the claimed 0


def test_limit_violation_is_the_excursion_beyond_the_range(registry):
    problems, _ = registry
    sine = select(problems, ["sine-1d"])
    data = sine[0].load()
    beyond = 0.05  # the truth peaks at 1.3 rad; the hinge stops at pi/2
    offset = np.pi / 2 - 1.3 + beyond
    outcome = compare(sine, [KnownPostures("beyond", offset)]).outcomes[0]
    peak = float(np.max(data.q_truth))
    assert outcome.summary()["limit_violation"] == pytest.approx(peak + offset - np.pi / 2)
    assert outcome.summary()["limit_violation"] == pytest.approx(beyond, abs=1e-3)


def test_priority_violation_of_one_level_exceeds_the_hierarchy_on_the_arm(registry):
    problems, entrants = registry
    arm = select(problems, ["arm-7dof-grid"])
    comparison = compare(arm, select(entrants, LEXICOGRAPHIC), max_frames=12)
    flat, levels = (o.summary() for o in comparison.outcomes)
    # one weighted level trades wrist error for fingertip error; the hierarchy does not
    assert levels["priority_violation"] < 1e-5
    assert flat["priority_violation"] > 10 * levels["priority_violation"]
    assert levels["joint_rms_deg"] is None  # a redundant arm has no ground-truth posture


def test_entrant_errors_and_unavailable_data_are_rows_not_crashes(registry, tmp_path, monkeypatch):
    problems, _ = registry
    monkeypatch.setenv("CASMOCAP_DATA", str(tmp_path / "absent"))
    chosen = select(problems, ["sine-1d", "gait2392-walk"])
    comparison = compare(chosen, [WrongShape()])
    wrong, unavailable = (o.summary() for o in comparison.outcomes)
    assert wrong["supported"] is False and wrong["note"].startswith("error: SolverError")
    assert "q has shape (1, 1)" in wrong["note"]
    assert unavailable["supported"] is False and unavailable["note"].startswith("unavailable")
    assert "CASMOCAP_DATA" in unavailable["note"]


def test_results_without_matplotlib_skip_plots_with_a_note(registry, tmp_path, monkeypatch):
    problems, _ = registry
    comparison = compare(select(problems, ["sine-1d"]), [KnownPostures("truth")])
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)
    written = write_results(comparison, tmp_path)
    assert not any(p.suffix == ".png" for p in written)
    assert "matplotlib is not installed" in (tmp_path / "summary.md").read_text()


def test_compare_main_filters_and_writes(tmp_path, capsys):
    out = tmp_path / "results"
    args = ["--problems", str(PROBLEMS), "--solvers", str(SOLVERS), "-o", str(out),
            "-p", "sine-1d", "-s", "casmocap-ipopt-levels", "-s", "ikpy", "--no-plots"]  # fmt: skip
    assert compare_main(args) == 0
    rows = _read_csv(out / "summary.csv")
    assert [(r["problem"], r["solver"]) for r in rows] == [
        ("sine-1d", "casmocap-ipopt-levels"),
        ("sine-1d", "ikpy"),
    ]
    assert compare_main([*args[:6], "-p", "nothing-like-this"]) == 2
    assert "nothing-like-this" in capsys.readouterr().err


def test_ikpy_chain_reproduces_the_model_kinematics():
    pytest.importorskip("ikpy")
    from problems.arm import HAND_M, arm_model
    from solvers.ikpy_peer import build_chain

    rng = np.random.default_rng(7)
    model = arm_model()
    kin = Kinematics(model)
    chain = build_chain(model, "hand", (0.0, -HAND_M, 0.0))
    fingertip = kin.point_function("hand", (0.0, -HAND_M, 0.0))
    lo, hi = model.q_bounds()
    for q in lo + (hi - lo) * rng.random((20, model.n_q)):
        frame = chain.chain.forward_kinematics(chain.to_full(model, q))
        assert np.allclose(frame[:3, 3], np.asarray(fingertip(q)).ravel(), atol=1e-12)


def test_data_problem_recovers_the_arnold_ground_truth(registry, data_dir):
    problems, entrants = registry
    subject = select(problems, ["arnold2013-subject01"])
    comparison = compare(subject, select(entrants, ["casmocap-ipopt-1level"]), max_frames=3)
    row = comparison.outcomes[0].summary()
    assert row["supported"] is True and row["success_rate"] == 1.0
    assert row["joint_rms_deg"] < 0.1  # PROVENANCE: OpenSim at 1e-6 lands 0.03-0.09 deg away
    data = subject[0].load(3)
    assert data.files is not None and data.files.time_range == (data.times[0], data.times[-1])


def test_contact_scenarios_rank_the_methods_by_penetration(registry, tmp_path):
    """On problems with obstacles the table has the penetration and discrepancy of every method
    that keeps the body out, and a row with the reason for every one that cannot."""
    problems, entrants = registry
    ours = ["casmocap-gn-levels", "casmocap-ipopt-levels"]
    floor = compare(select(problems, ["contact-floor-mesh"]),
                    select(entrants, [*ours, "god-object", "dls-repulsion", "fabrik"]), max_frames=6)
    # the hand reaches the wall after about 15 frames
    wall = compare(select(problems, ["contact-wall-push"]), select(entrants, [*ours, "fabrik"]), max_frames=24)
    write_results(floor, tmp_path / "floor")
    write_results(wall, tmp_path / "wall")
    rows = _read_csv(tmp_path / "floor" / "summary.csv") + _read_csv(tmp_path / "wall" / "summary.csv")
    for problem in ("contact-wall-push", "contact-floor-mesh"):
        for solver in ours:
            row = _row(rows, problem, solver)
            assert row["supported"] == "yes" and float(row["success_rate"]) == 1.0
            assert float(row["max_penetration_mm"]) <= 0.1  # the issue's bar
            assert int(row["frames_in_contact"]) >= 1 and float(row["discrepancy_mm"]) > 0
        row = _row(rows, problem, "fabrik")
        assert row["supported"] == "no" and "obstacles" in row["note"]
    for solver in ("god-object", "dls-repulsion"):
        row = _row(rows, "contact-floor-mesh", solver)
        assert row["supported"] == "yes" and row["max_penetration_mm"] != ""
    # the god-object keeps the markers on the surface, not the body's volume
    floor = _row(rows, "contact-floor-mesh", "god-object")
    assert float(floor["max_penetration_mm"]) > float(_row(rows, "contact-floor-mesh", "casmocap-gn-levels")["max_penetration_mm"])
    frames = _read_csv(tmp_path / "floor" / "frames.csv")
    assert frames and all(f["penetration_mm"] != "" for f in frames)


def test_compare_finds_its_problems_from_any_folder(tmp_path, monkeypatch, capsys):
    """`casmocap compare` run outside the repository root finds the repository's problems and
    solvers (a source checkout), and says where it looked when there are none."""
    from casmocap.benchmark.cli import compare_main

    monkeypatch.chdir(tmp_path)
    assert compare_main(["--list"]) == 0
    out = capsys.readouterr().out
    assert "problems:" in out and "solvers:" in out
    assert compare_main(["--list", "--problems", str(tmp_path / "none")]) != 0
    assert "none" in capsys.readouterr().err


def test_compare_finds_or_creates_the_opensim_environment_and_can_be_told_not_to(tmp_path, monkeypatch, capsys):
    """With no OpenSim environment and --no-install, nothing is installed and the OpenSim rows say
    how to get one; --opensim-python must name a file; with OpenSim's python given (where this
    machine has one), OpenSim's IK tool runs as an entrant."""
    from casmocap.benchmark.cli import compare_main

    monkeypatch.setenv("CASMOCAP_OPENSIM_PYTHON", "")  # unset for the test (compare_main sets it; undone after)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # no venv there
    out = tmp_path / "results"
    args = ["--problems", str(PROBLEMS), "--solvers", str(SOLVERS), "-p", "gait2392-walk", "-s", "opensim-ik",
            "--max-frames", "3", "--no-plots", "-o", str(out)]
    assert compare_main([*args, "--no-install"]) == 0
    (row,) = _read_csv(out / "summary.csv")
    assert row["supported"] == "no" and "--no-install" in row["note"] and "--opensim-python" in row["note"]
    assert not (tmp_path / "cache").exists()  # nothing was created
    assert compare_main([*args, "--opensim-python", str(tmp_path / "no-python")]) == 2
    assert "no such file" in capsys.readouterr().err
    from solvers.opensim_peer import default_opensim_venv

    monkeypatch.delenv("XDG_CACHE_HOME")
    python = default_opensim_venv() / "bin" / "python"
    if not python.is_file():
        pytest.skip("no OpenSim environment on this machine to run the entrant with")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the option alone must find it
    assert compare_main([*args, "--opensim-python", str(python)]) == 0
    (row,) = _read_csv(out / "summary.csv")
    assert row["supported"] == "yes" and float(row["success_rate"]) == 1.0 and int(row["frames"]) == 3
