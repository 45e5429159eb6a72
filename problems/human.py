"""The built-in human (:func:`casmocap.model.human`, 1.75 m, 75 kg) reconstructing synthetic
motions from its own markers, noise-free: the generating motion is the ground truth.

Hierarchy: casmocap's default for marker reconstruction (pelvis and feet markers, other markers,
rest posture); the single-level form tracks every marker at weight 1. The first frame starts from
each solver's own initialisation (casmocap: a root fit from the rest posture).
"""

from __future__ import annotations

import numpy as np

from casmocap.benchmark import Problem, ProblemData
from casmocap.hierarchy import default_marker_hierarchy, single_level
from casmocap.model import human
from casmocap.motion import Motion
from casmocap.synthetic import markers_from_motion, reaching, walking
from casmocap.tasks import frame_data_from_markers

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


PROBLEMS = (
    Problem("human-walk", "built-in human, synthetic walk, noise-free markers", build_walk),
    Problem("human-reach", "built-in human, synthetic reaches, noise-free markers", build_reach),
)
