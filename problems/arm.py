"""A 7-DOF arm reaching a grid of targets, some beyond its reach.

The arm hangs from a shoulder at the world origin (Y-up, forward +x): a 3-DOF shoulder
(flexion about z, adduction about x, rotation about y), an elbow hinge, forearm pronation about the
forearm's long axis, and a 2-DOF wrist. Three priority levels: 1 the wrist reaches its target,
2 the fingertip reaches its own target (the hand points along the line from the shoulder to the
wrist target), 3 the rest posture takes the redundancy. The wrist targets are a regular grid in
front of the shoulder; those farther than upper arm + forearm cannot be reached (``reachable``
holds that distance test, joint limits aside). The arm is redundant, so no ground-truth posture
exists; every pose is solved on its own from the rest posture.
"""

from __future__ import annotations

import itertools

import numpy as np

from casmocap.benchmark import Problem, ProblemData
from casmocap.hierarchy import Hierarchy, Level
from casmocap.model import Body, Model, joints
from casmocap.spatial import Transform
from casmocap.tasks import FrameData, PointTask, PostureTask

UPPER_M, FORE_M, HAND_M = 0.30, 0.25, 0.18  # segment lengths [m]
REACH_M = UPPER_M + FORE_M  # farthest wrist position from the shoulder [m]
GRID_X_M = (0.1, 0.3, 0.5, 0.7)
GRID_Y_M = (-0.45, -0.15, 0.15)
GRID_Z_M = (-0.2, 0.1, 0.35)


def arm_model() -> Model:
    """The 7-DOF arm; bodies upper_arm, forearm, radius, hand (wrist at the hand's origin)."""
    j1, c1 = joints.ball(
        "shoulder",
        "ground",
        "upper_arm",
        ["shoulder_flex", "shoulder_add", "shoulder_rot"],
        sequence="zxy",
        ranges=((-1.0, 3.0), (-1.5, 1.0), (-1.5, 1.5)),
    )
    j2, c2 = joints.hinge(
        "elbow",
        "upper_arm",
        "forearm",
        "elbow_flex",
        axis="z",
        range=(0.0, 2.6),
        default=0.3,
        frame_in_parent=Transform.from_xyz((0.0, -UPPER_M, 0.0)),
    )
    j3, c3 = joints.hinge("pronation", "forearm", "radius", "pro_sup", axis="y", range=(-1.5, 1.5))
    j4, c4 = joints.universal(
        "wrist",
        "radius",
        "hand",
        ["wrist_flex", "wrist_dev"],
        axes=("z", "x"),
        ranges=((-1.2, 1.2), (-0.4, 0.6)),
        frame_in_parent=Transform.from_xyz((0.0, -FORE_M, 0.0)),
    )
    bodies = (
        Body("upper_arm", 2.0, (0.0, -UPPER_M / 2, 0.0)),
        Body("forearm", 1.2, (0.0, -FORE_M / 2, 0.0)),
        Body("radius", 0.1, (0.0, -FORE_M / 2, 0.0)),
        Body("hand", 0.4, (0.0, -HAND_M / 2, 0.0)),
    )
    return Model("arm_7dof", bodies, (j1, j2, j3, j4), c1 + c2 + c3 + c4)  # fmt: skip


def arm_hierarchy(model: Model) -> Hierarchy:
    return Hierarchy((
        Level((PointTask("wrist", "hand"),), "wrist"),
        Level((PointTask("fingertip", "hand", (0.0, -HAND_M, 0.0)),), "fingertip"),
        Level((PostureTask("rest", model.q_names, weight=1e-3),), "rest_posture"),
    ))  # fmt: skip


def build_arm_grid() -> ProblemData:
    model = arm_model()
    wrist = np.array(list(itertools.product(GRID_X_M, GRID_Y_M, GRID_Z_M)))  # (n, 3)
    distance = np.linalg.norm(wrist, axis=1)
    fingertip = wrist + HAND_M * wrist / distance[:, None]
    frames = tuple(FrameData(targets={"wrist": tuple(w), "fingertip": tuple(f)})
                   for w, f in zip(wrist, fingertip))  # fmt: skip
    return ProblemData(
        "arm-7dof-grid", model, arm_hierarchy(model), frames, np.arange(len(wrist), dtype=float),
        q_initial=model.default_q(), sequence=False, reachable=distance <= REACH_M,
        description=f"7-DOF arm, {len(wrist)} grid targets ({int(np.sum(distance > REACH_M))} "
        "beyond reach): wrist, then fingertip, then rest posture",
    )  # fmt: skip


PROBLEMS = (
    Problem("arm-7dof-grid", "7-DOF arm, 36 grid targets incl. unreachable; 3 levels",
            build_arm_grid),
)  # fmt: skip
