"""Small planar scenarios with closed-form ground truth.

- ``sine-1d``: the seed's 1D example. One hinge about z carries a point at distance L0; its
  effector height is ``y_E = L0 sin(theta)``. The target is given as the full point
  ``(L0 cos theta, L0 sin theta, 0)`` of a smooth trajectory of theta inside (-pi/2, pi/2), where
  ``y_E`` alone fixes theta; the truth is that theta.
- ``planar-2link``: a 2-link arm in the x-y plane (shoulder and elbow hinges about z). Targets are
  the effector positions of random postures with the elbow bent one way (elbow range (0.05, 2.8)
  rad), so the inverse kinematics has exactly one solution: the posture the target came from.
  Each pose is solved on its own from the rest posture.
"""

from __future__ import annotations

import numpy as np

from casmocap.benchmark import Problem, ProblemData
from casmocap.hierarchy import Hierarchy, Level
from casmocap.model import Body, Model, joints
from casmocap.spatial import Transform
from casmocap.tasks import FrameData, PointTask

L0_M = 0.5  # 1D example: effector distance from the hinge [m]
UPPER_M, FORE_M = 0.4, 0.3  # 2-link arm segment lengths [m]
ELBOW_RANGE_RAD = (0.05, 2.8)


def sine_model() -> Model:
    """One link on a hinge about z, range (-pi/2, pi/2)."""
    joint, coords = joints.hinge("hinge", "ground", "link", "theta", axis="z",
                                 range=(-np.pi / 2, np.pi / 2))  # fmt: skip
    return Model("sine_1d", (Body("link", 1.0, (L0_M / 2, 0.0, 0.0)),), (joint,), coords)


def build_sine_1d(n_frames: int = 41) -> ProblemData:
    model = sine_model()
    times = np.linspace(0.0, 2.0, n_frames)
    theta = 1.3 * np.sin(np.pi * times)  # one period, |theta| <= 1.3 rad < pi/2
    task = PointTask("effector", "link", (L0_M, 0.0, 0.0))
    frames = tuple(
        FrameData(targets={"effector": (L0_M * np.cos(t), L0_M * np.sin(t), 0.0)}) for t in theta
    )
    return ProblemData(
        "sine-1d", model, Hierarchy((Level((task,), "effector"),)), frames, times,
        q_truth=theta[:, None], q_initial=np.zeros(1), sequence=True,
        reachable=np.ones(n_frames, dtype=bool),
        description="1 hinge, effector y_E = L0 sin(theta) tracked along a trajectory",
    )  # fmt: skip


def planar_arm_model() -> Model:
    """Shoulder and elbow hinges about z; the effector is the point (FORE_M, 0, 0) of the forearm."""
    j1, c1 = joints.hinge("shoulder", "ground", "upper", "shoulder", axis="z")
    j2, c2 = joints.hinge("elbow", "upper", "fore", "elbow", axis="z", range=ELBOW_RANGE_RAD,
                          default=0.5, frame_in_parent=Transform.from_xyz((UPPER_M, 0.0, 0.0)))  # fmt: skip
    bodies = (Body("upper", 2.0, (UPPER_M / 2, 0, 0)), Body("fore", 1.5, (FORE_M / 2, 0, 0)))
    return Model("planar_2link", bodies, (j1, j2), c1 + c2)


def build_planar_2link(n_poses: int = 40, seed: int = 0) -> ProblemData:
    model = planar_arm_model()
    rng = np.random.default_rng(seed)
    shoulder = rng.uniform(-np.pi, np.pi, n_poses)
    elbow = rng.uniform(ELBOW_RANGE_RAD[0] + 0.05, ELBOW_RANGE_RAD[1] - 0.05, n_poses)
    x = UPPER_M * np.cos(shoulder) + FORE_M * np.cos(shoulder + elbow)
    y = UPPER_M * np.sin(shoulder) + FORE_M * np.sin(shoulder + elbow)
    task = PointTask("effector", "fore", (FORE_M, 0.0, 0.0))
    frames = tuple(FrameData(targets={"effector": (xi, yi, 0.0)}) for xi, yi in zip(x, y))
    return ProblemData(
        "planar-2link", model, Hierarchy((Level((task,), "effector"),)), frames,
        np.arange(n_poses, dtype=float), q_truth=np.column_stack([shoulder, elbow]),
        q_initial=model.default_q(), sequence=False, reachable=np.ones(n_poses, dtype=bool),
        description="2-link planar arm, random reachable targets, one IK solution each, cold starts",
    )  # fmt: skip


PROBLEMS = (
    Problem("sine-1d", "1 hinge, effector y_E = L0 sin(theta) along a trajectory", build_sine_1d),
    Problem("planar-2link", "2-link planar arm, 40 random reachable targets", build_planar_2link),
)
