"""The built-in human (:func:`casmocap.model.human`, 1.75 m, 75 kg) on synthetic motions.

``human-walk`` and ``human-reach`` reconstruct the motions from their own markers, noise-free:
the generating motion is the ground truth. Hierarchy: casmocap's default for marker
reconstruction (every marker, then hold the posture); the single-level form tracks every marker at
weight 1. The first frame starts from each solver's own initialisation (casmocap: a root fit from
the rest posture).

``human-effectors`` drives the whole body by five effector points instead of markers, the setting
of character animation and of FABRIK's multi-end-effector trees: level 1 both ankle centres,
level 2 both hands and the head, level 3 the rest posture. The targets are the points of
a synthetic reaching motion, so every target is reachable; the body is redundant for them, so
there is no unique ground truth and the tracking error is the measure.
"""

from __future__ import annotations

import numpy as np

from casmocap.benchmark import Problem, ProblemData
from casmocap.hierarchy import Hierarchy, Level, default_marker_hierarchy, single_level
from casmocap.kinematics import Kinematics
from casmocap.model import human
from casmocap.motion import Motion
from casmocap.synthetic import markers_from_motion, reaching, walking
from casmocap.tasks import FrameData, PointTask, PostureTask, frame_data_from_markers

N_FRAMES = 100
RATE_HZ = 100.0


def _marker_problem(name: str, motion: Motion, description: str) -> ProblemData:
    model = human()
    trajectories = markers_from_motion(model, motion)
    frames = tuple(frame_data_from_markers(trajectories.names, p) for p in trajectories.positions)
    q_truth = np.column_stack([motion.column(n) for n in model.q_names])
    return ProblemData(
        name, model, default_marker_hierarchy(model), frames, trajectories.times,
        single_level=single_level(model), q_truth=q_truth, trajectories=trajectories,
        description=description,
    )  # fmt: skip


def build_walk() -> ProblemData:
    motion = walking(human(), N_FRAMES, RATE_HZ, rng=np.random.default_rng(1))
    return _marker_problem("human-walk", motion, f"built-in human, synthetic walk, {N_FRAMES} "
                           f"frames at {RATE_HZ:g} Hz, noise-free markers")  # fmt: skip


def build_reach() -> ProblemData:
    motion = reaching(human(), N_FRAMES, RATE_HZ, rng=np.random.default_rng(2), n_reaches=2)
    return _marker_problem("human-reach", motion, f"built-in human, 2 right-arm reaches, "
                           f"{N_FRAMES} frames at {RATE_HZ:g} Hz, noise-free markers")  # fmt: skip


#: (task name, body, point in the body [m]) of the effector problem
EFFECTORS = (
    ("ankle_r", "foot_r", (0.0, 0.0, 0.0)),
    ("ankle_l", "foot_l", (0.0, 0.0, 0.0)),
    ("hand_r", "hand_r", (0.0, -0.08, 0.0)),
    ("hand_l", "hand_l", (0.0, -0.08, 0.0)),
    ("head", "head", (0.0, 0.12, 0.0)),
)


def build_effectors() -> ProblemData:
    model = human()
    kin = Kinematics(model)
    motion = reaching(model, N_FRAMES, RATE_HZ, rng=np.random.default_rng(3), n_reaches=2)
    q_motion = np.column_stack([motion.column(n) for n in model.q_names])
    tasks = {name: PointTask(name, body, point) for name, body, point in EFFECTORS}
    points = {name: kin.point_function(body, point) for name, body, point in EFFECTORS}
    frames = tuple(
        FrameData(targets={name: np.asarray(points[name](q)).ravel() for name in tasks})
        for q in q_motion
    )
    hierarchy = Hierarchy(
        (
            Level((tasks["ankle_r"], tasks["ankle_l"]), "feet"),
            Level((tasks["hand_r"], tasks["hand_l"], tasks["head"]), "hands_head"),
            Level((PostureTask("rest", weight=1e-3),), "rest"),
        )
    )
    return ProblemData(
        "human-effectors", model, hierarchy, frames, motion.times,
        single_level=Hierarchy((Level(tuple(tasks.values()), "effectors"),)),
        q_initial=q_motion[0],
        description=f"built-in human driven by 5 effector points (ankles, hands, head) of "
        f"a synthetic reaching motion, {N_FRAMES} frames; 3 levels",
    )  # fmt: skip


PROBLEMS = (
    Problem("human-walk", "built-in human, synthetic walk, noise-free markers", build_walk),
    Problem("human-reach", "built-in human, synthetic reaches, noise-free markers", build_reach),
    Problem("human-effectors", "built-in human, 5 effector points, 3 levels", build_effectors),
)
