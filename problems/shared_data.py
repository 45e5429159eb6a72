"""Scenarios on the shared real data sets (read in place, never copied; see each PROVENANCE.md).

- ``arnold2013-subject01`` / ``-subject02`` (nimble-arnold2013-synthetic): noise-free synthetic
  walking markers (64, 200 Hz, m) of a scaled Rajagopal-type model moved along
  ``coordinates.sto``, which is therefore the exact ground truth.
- ``gait2392-walk`` (osim-gait2392-walk): OpenSim's subject01 treadmill walk (41 markers, 60 Hz,
  mm) on the scaled Gait2392 model with its weighted IK setup, over 0.5-2.5 s (the markers end at
  2.5 s). No ground truth; the single-level form is the setup's objective (OpenSim's IK problem).

The prioritised hierarchy is casmocap's default for marker reconstruction (every marker, then hold
the previous posture) over the markers the model and the file share.
"""

from __future__ import annotations

import numpy as np

from casmocap.benchmark import OpenSimFiles, Problem, ProblemData
from casmocap.fk import q_from_motion
from casmocap.hierarchy import default_marker_hierarchy, single_level
from casmocap.io import read_markers, read_motion
from casmocap.io.opensim_setup import read_ik_setup
from casmocap.model.osim import load_osim
from casmocap.session import hierarchy_from_setup
from casmocap.tasks import frame_data_from_markers
from problems._data import data_file

ARNOLD = "nimble-arnold2013-synthetic"
GAIT2392 = "osim-gait2392-walk"
GAIT2392_TIME_RANGE_S = (0.5, 2.5)


def build_arnold(subject: str) -> ProblemData:
    model_path = data_file(ARNOLD, subject, f"{subject}.osim")
    markers_path = data_file(ARNOLD, subject, "trials", "walk2", "markers.trc")
    truth_path = data_file(ARNOLD, subject, "coordinates.sto")
    model = load_osim(model_path)
    trajectories = read_markers(markers_path)
    truth = read_motion(truth_path, rotational=model)
    rows = [int(np.argmin(np.abs(truth.times - t))) for t in trajectories.times]
    if np.max(np.abs(truth.times[rows] - trajectories.times)) > 1e-6:
        raise ValueError(f"{truth_path}: its times do not match the frames of {markers_path}")
    used = [m for m in model.marker_names if m in trajectories.names]
    frames = tuple(frame_data_from_markers(trajectories.names, p) for p in trajectories.positions)
    return ProblemData(
        f"arnold2013-{subject}", model, default_marker_hierarchy(model, used), frames,
        trajectories.times, single_level=single_level(model, used),
        q_truth=q_from_motion(model, truth)[rows], trajectories=trajectories,
        files=OpenSimFiles(model_path, markers_path),
        description=f"Arnold2013 synthetic walk {subject}: {len(used)} markers, "
        f"{model.n_q} coordinates, ground truth known",
    )  # fmt: skip


def build_gait2392() -> ProblemData:
    model_path = data_file(GAIT2392, "subject01_simbody.osim")
    markers_path = data_file(GAIT2392, "subject01_walk1.trc")
    setup_path = data_file(GAIT2392, "subject01_Setup_IK.xml")
    model = load_osim(model_path)
    trajectories = read_markers(markers_path).slice_time(*GAIT2392_TIME_RANGE_S)
    setup_level = hierarchy_from_setup(model, read_ik_setup(setup_path))
    weights = dict(setup_level.levels[0].tasks[0].marker_weights)
    used = [m for m in model.marker_names if m in trajectories.names]
    frames = tuple(frame_data_from_markers(trajectories.names, p) for p in trajectories.positions)
    return ProblemData(
        "gait2392-walk", model, default_marker_hierarchy(model, used, weights), frames,
        trajectories.times, single_level=setup_level, trajectories=trajectories,
        files=OpenSimFiles(model_path, markers_path, setup_path, GAIT2392_TIME_RANGE_S),
        description=f"OpenSim Gait2392 subject01 walk {GAIT2392_TIME_RANGE_S[0]}-"
        f"{GAIT2392_TIME_RANGE_S[1]} s with its IK setup; no ground truth",
    )  # fmt: skip


PROBLEMS = (
    Problem("arnold2013-subject01", "Arnold2013 synthetic walk, subject01, ground truth",
            lambda: build_arnold("subject01")),
    Problem("arnold2013-subject02", "Arnold2013 synthetic walk, subject02, ground truth",
            lambda: build_arnold("subject02")),
    Problem("gait2392-walk", "OpenSim Gait2392 walk with its IK setup, 0.5-2.5 s", build_gait2392),
)  # fmt: skip
