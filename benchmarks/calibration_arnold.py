"""Calibrate-then-IK on the Arnold2013 synthetic subjects, beside OpenSim 4.6's pipeline.

Usage::

    python benchmarks/calibration_arnold.py [--data ../shared/data] [--subjects subject01 subject02]

The subjects ship a generic model (``unscaled_generic.osim``), each subject's true model and the
true coordinates of its walking trial. From the generic model and the walking trial alone, each
pipeline calibrates a subject model and solves IK on the whole trial:

- a ScaleTool setup written here for this marker set (the measurements: joint-centre markers where
  the set has them, hip to knee, knee to ankle, shoulder to elbow; ASIS, PSIS and hip centres for
  the pelvis; acromia and sternum to C7 for the torso; heel to toe and fifth metatarsal for the
  foot; elbow to the forearm's wrist markers; each averaged over the trial), marker placement on
  the trial's first frame (1 ms of it: OpenSim needs a time range longer than zero) with every
  marker at weight 1;
- **casmocap**: ``calibrate_from_setup`` then its IK (one level, every marker at weight 1:
  OpenSim's problem); and the same start refined by the joint fit
  (``casmocap.calibration.joint_fit``: scales, offsets and 12 frames' postures in one NLP, default
  settings) before the IK;
- **OpenSim 4.6**: its ScaleTool on the same setup, then its IK tool (every marker at weight 1,
  accuracy 1e-6);
- **casmocap from the walk alone** (no Scale setup: ``calibrate_from_trials``, the joint fit
  started from the generic model), per-axis scale factors (the default) and uniform ones;
- the same **without the joint-centre markers** (the walk's ``*JC`` markers removed, as real data
  comes), with and without the hip centres found functionally on the walk (SCoRE,
  ``--functional hip_r --functional hip_l``) and held in the fit;
- **no calibration**: casmocap's IK on the generic model.

Printed per subject and pipeline: coordinate RMS against the truth (mean and worst over the
coordinates of the subject's true model; its truth file's mtp_angle_r/l columns are left out: the
true models weld the toes to the calcanei, so those columns are not the motion the markers saw)
[deg], the mean without the forearms' pronation (``pro_sup_r/l``: turning the three
forearm markers about the pronation axis and the coordinate back leaves every marker where it was,
so no marker data determines it; only the generic marker places do), pelvis translation RMS [mm], marker RMS [mm], segment lengths (distances
between joint centres at the default posture: pelvis width, thighs, shanks, upper arms) against the
true model's, worst relative error [%], and the calibration's time.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.calibration import calibrate_from_setup, calibrate_from_trials  # noqa: E402
from casmocap.calibration.joint_fit import fit_scales_and_offsets  # noqa: E402
from casmocap.hierarchy import single_level  # noqa: E402
from casmocap.io import read_markers, read_motion, write_markers  # noqa: E402
from casmocap.kinematics import Kinematics  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.motion import MarkerTrajectories  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from solvers.opensim_peer import find_opensim_python, run_opensim_ik  # noqa: E402

MEASUREMENTS = (  # name, marker pairs, bodies (scaled X Y Z)
    ("pelvis", (("RASI", "LASI"), ("RPSI", "LPSI"), ("RHJC", "LHJC")), ("pelvis",)),
    ("thigh_r", (("RHJC", "RKJC"),), ("femur_r", "patella_r")),
    ("thigh_l", (("LHJC", "LKJC"),), ("femur_l", "patella_l")),
    ("shank_r", (("RKJC", "RAJC"),), ("tibia_r",)),
    ("shank_l", (("LKJC", "LAJC"),), ("tibia_l",)),
    ("foot_r", (("RCAL", "RTOE"), ("RCAL", "RMT5")), ("talus_r", "calcn_r", "toes_r")),
    ("foot_l", (("LCAL", "LTOE"), ("LCAL", "LMT5")), ("talus_l", "calcn_l", "toes_l")),
    ("torso", (("RACR", "LACR"), ("CLAV", "C7")), ("torso",)),
    ("upper_arm_r", (("RSJC", "REJC"),), ("humerus_r",)),
    ("upper_arm_l", (("LSJC", "LEJC"),), ("humerus_l",)),
    ("forearm_r", (("REJC", "RFAradius"), ("REJC", "RFAulna")), ("ulna_r", "radius_r", "hand_r")),
    ("forearm_l", (("LEJC", "LFAradius"), ("LEJC", "LFAulna")), ("ulna_l", "radius_l", "hand_l")),
)
SEGMENTS = (("pelvis width", "femur_r", "femur_l"), ("thigh_r", "femur_r", "tibia_r"), ("thigh_l", "femur_l", "tibia_l"),
            ("shank_r", "tibia_r", "talus_r"), ("shank_l", "tibia_l", "talus_l"),
            ("upper arm_r", "humerus_r", "ulna_r"), ("upper arm_l", "humerus_l", "ulna_l"))


def write_setup(path: Path, generic: Path, trial: Path, marker_names: list[str], t0: float, t1: float) -> None:
    measurements = "".join(
        f"<Measurement name=\"{name}\"><apply>true</apply><MarkerPairSet><objects>"
        + "".join(f"<MarkerPair><markers>{a} {b}</markers></MarkerPair>" for a, b in pairs)
        + "</objects></MarkerPairSet><BodyScaleSet><objects>"
        + "".join(f"<BodyScale name=\"{b}\"><axes>X Y Z</axes></BodyScale>" for b in bodies)
        + "</objects></BodyScaleSet></Measurement>"
        for name, pairs, bodies in MEASUREMENTS
    )
    tasks = "".join(f"<IKMarkerTask name=\"{m}\"><apply>true</apply><weight>1</weight></IKMarkerTask>" for m in marker_names)
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><ScaleTool name="subject">
<mass>-1</mass>
<GenericModelMaker><model_file>{generic}</model_file><marker_set_file>Unassigned</marker_set_file></GenericModelMaker>
<ModelScaler><apply>true</apply><scaling_order>measurements</scaling_order>
<MeasurementSet><objects>{measurements}</objects></MeasurementSet>
<marker_file>{trial}</marker_file><time_range>{t0} {t1}</time_range><preserve_mass_distribution>true</preserve_mass_distribution>
</ModelScaler>
<MarkerPlacer><apply>true</apply><IKTaskSet><objects>{tasks}</objects></IKTaskSet>
<marker_file>{trial}</marker_file><time_range>{t0} {t0 + 1e-3}</time_range><max_marker_movement>-1</max_marker_movement>
</MarkerPlacer>
</ScaleTool></OpenSimDocument>
""")


_SCALE = """
import sys, time, opensim as osim
tool = osim.ScaleTool(sys.argv[1])
tool.getModelScaler().setOutputModelFileName("")
tool.getModelScaler().setOutputScaleFileName("")
tool.getMarkerPlacer().setOutputModelFileName(sys.argv[2])
t = time.perf_counter(); tool.run(); print("RUN_S", time.perf_counter() - t)
"""


def segment_lengths(model) -> dict[str, float]:
    poses = Kinematics(model).body_poses(model.default_q())
    return {name: float(np.linalg.norm(poses[a].translation - poses[b].translation)) for name, a, b in SEGMENTS}


#: coordinates no marker of this set determines (see the module docstring)
GAUGE = ("pro_sup_r", "pro_sup_l")


def scores(q: np.ndarray, names: tuple[str, ...], truth, model, markers,
           judged: set[str]) -> tuple[float, float, float, float, float]:
    """(mean coordinate RMS [deg], worst [deg], pelvis translation RMS [mm], marker RMS [mm],
    mean without the GAUGE coordinates [deg]), over the coordinates in ``judged`` (those of the
    subject's true model: its truth file also has mtp_angle_r/l columns, but the true models weld
    the toes to the calcanei, and the true model with the truth's own coordinates reproduces
    every marker to 1e-12 mm: those columns are not the motion the markers saw)."""
    rms_deg, trans_mm, observed = [], [], []
    for i, n in enumerate(names):
        if n not in truth.names or n not in judged:
            continue
        err = q[:, i] - truth.column(n)[: len(q)]
        if n in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
            trans_mm.append(float(np.sqrt(np.mean(err**2))) * 1e3)
        else:
            rms_deg.append(float(np.degrees(np.sqrt(np.mean(err**2)))))
            if n not in GAUGE:
                observed.append(rms_deg[-1])
    kin = Kinematics(model)
    data = markers.select(model.marker_names).positions
    marker = float(np.sqrt(np.nanmean(np.sum((np.array([kin.markers(qk) for qk in q]) - data) ** 2, axis=2)))) * 1e3
    return float(np.mean(rms_deg)), float(np.max(rms_deg)), float(np.mean(trans_mm)), marker, float(np.mean(observed))


def casmocap_ik(model, markers) -> np.ndarray:
    hierarchy = single_level(model, tuple(m for m in model.marker_names if m in markers.names))
    return np.asarray(TrialReconstructor(model, hierarchy).run(markers).q)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--subjects", nargs="+", default=["subject01", "subject02"])
    args = parser.parse_args()
    base = args.data / "nimble-arnold2013-synthetic"
    generic_path = base / "unscaled_generic.osim"
    generic = load_osim(generic_path)
    python = find_opensim_python()
    print("| subject | pipeline | coordinate RMS mean / worst [deg] | mean without pro_sup [deg] "
          "| pelvis translation RMS [mm] | marker RMS [mm] | segment lengths, worst error [%] | calibration [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for subject in args.subjects:
        trial = base / subject / "trials" / "walk2" / "markers.trc"
        markers = read_markers(trial)
        truth = read_motion(base / subject / "coordinates.sto")
        true_model = load_osim(base / subject / f"{subject}.osim")
        true_lengths = segment_lengths(true_model)
        judged = set(true_model.q_names)

        def lengths_error(model, true_lengths=true_lengths) -> float:
            mine = segment_lengths(model)
            return max(abs(mine[k] / true_lengths[k] - 1.0) for k in mine) * 100

        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            setup = work / "Setup_Scale.xml"
            write_setup(setup, generic_path, trial, list(markers.names), float(markers.times[0]), float(markers.times[-1]))
            t = time.perf_counter()
            calibration = calibrate_from_setup(setup, output=work / "casmocap_subject.osim")
            t_ours = time.perf_counter() - t
            subject_model = calibration.model
            q = casmocap_ik(subject_model, markers)
            rows = [("casmocap: calibrate-subject + IK", scores(q, subject_model.q_names, truth, subject_model, markers, judged),
                     lengths_error(subject_model), t_ours)]
            frames = np.linspace(0, len(markers.times) - 1, 12).round().astype(int)
            chosen = MarkerTrajectories(markers.names, markers.times[frames], markers.positions[frames])
            t = time.perf_counter()
            fit = fit_scales_and_offsets(generic, subject_model, calibration.factors.bodies, markers,
                                         casmocap_ik(subject_model, chosen), frames)
            t_fit = t_ours + time.perf_counter() - t
            q_fit = casmocap_ik(fit.model, markers)
            rows.append(("casmocap: calibrate-subject, then the joint fit (12 frames) + IK",
                         scores(q_fit, fit.model.q_names, truth, fit.model, markers, judged), lengths_error(fit.model), t_fit))
            if python is not None:
                placed = work / "opensim_subject.osim"
                # (OpenSim prefixes the setup's folder to its output paths: give both relative)
                done = subprocess.run([str(python), "-c", _SCALE, setup.name, placed.name], cwd=work,
                                      capture_output=True, text=True, check=False, timeout=600)
                if done.returncode != 0:
                    raise RuntimeError(f"OpenSim's ScaleTool failed: {done.stderr[-2000:]}{done.stdout[-2000:]}")
                t_theirs = float(next(line.split()[1] for line in done.stdout.splitlines() if line.startswith("RUN_S")))
                ik = run_opensim_ik(placed, trial, output_dir=work / "ik", accuracy=1e-6)
                opensim_model = load_osim(placed)
                q_os = np.array([[ik.motion.column(n)[k] for n in opensim_model.q_names] for k in range(ik.motion.n_frames)])
                rows.append(("OpenSim 4.6: ScaleTool + IK", scores(q_os, opensim_model.q_names, truth, opensim_model, markers, judged),
                             lengths_error(opensim_model), t_theirs))
            no_jc = markers.select([n for n in markers.names if not n.endswith("JC")])
            write_markers(work / "no_jc.trc", no_jc)
            for label, source, data, options in (
                ("walk alone (joint fit from the generic model, 12 frames, per-axis factors)", trial, markers, {}),
                ("walk alone, uniform factors", trial, markers, {"per_axis": ()}),
                ("walk alone without the *JC markers", work / "no_jc.trc", no_jc, {}),
                ("walk alone without the *JC markers, functional hip centres", work / "no_jc.trc", no_jc,
                 {"functional": ("hip_r", "hip_l")}),
            ):
                t = time.perf_counter()
                alone = calibrate_from_trials(generic_path, [source], output=work / "alone.osim", **options)
                t_alone = time.perf_counter() - t
                q_alone = casmocap_ik(alone.model, data)
                rows.append((f"casmocap: calibrate-subject from the {label} + IK",
                             scores(q_alone, alone.model.q_names, truth, alone.model, data, judged), lengths_error(alone.model), t_alone))
            q_generic = casmocap_ik(generic, markers)
            rows.append(("no calibration (casmocap IK on the generic model)",
                         scores(q_generic, generic.q_names, truth, generic, markers, judged), lengths_error(generic), 0.0))
        for label, (mean_deg, worst_deg, trans, marker, observed), seg, seconds in rows:
            print(f"| {subject} | {label} | {mean_deg:.3f} / {worst_deg:.2f} | {observed:.3f} | {trans:.1f} | {marker:.2f} "
                  f"| {seg:.2f} | " + (f"{seconds:.2f} |" if seconds else "- |"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
