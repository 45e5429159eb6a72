"""Analytic IK: closed forms for the planar 2-link chain and the 3D limb with its swivel angle.

- :func:`two_link_planar`: the law-of-cosines solution of a planar 2-link chain, either elbow
  branch, with targets out of reach moved to the nearest reachable point and flagged.
- :func:`limb_ik`: a spherical-revolute-spherical limb (arm: 3-DOF shoulder, elbow, wrist; leg:
  hip, knee, ankle) from the position and orientation of its end segment and a swivel angle, the
  one redundant degree of freedom (Korein 1985; Tolani, Goswami & Badler 2000; Kallmann 2008; see
  :mod:`casmocap.ik.baselines._limb_geometry`). :func:`swivel_angle` measures it, :func:`reach` projects a
  target onto the reach workspace.
- :class:`AnalyticLimbSolver`: the same closed form on a Model's limbs, found in the model from
  their end bodies (:mod:`casmocap.ik.baselines._limbs`), answering in the model's own coordinates. With a
  3-DOF distal group (the arm: pro_sup and a 2-DOF wrist, all axes through the wrist centre) the
  swivel is free: it is kept from ``q_initial`` or set, and joint limits are respected by choosing
  the swivel nearest to it within the feasible range (Tolani et al. 2000, sec. 4). With a 2-DOF
  distal group (the leg's universal ankle) the end orientation fixes the swivel: its two roots
  solve ``a1 . (R_distal a2) = a1 . a2``, the condition for a rotation to be a product of rotations
  about ``a1`` then ``a2``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.baselines._evaluation import TaskEvaluator
from casmocap.ik.baselines._limb_geometry import LimbGeometry, swivel_angle
from casmocap.ik.baselines._limbs import ModelLimb, limb_candidates, model_limb
from casmocap.ik.baselines._rotations import rotation_matrices
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import FrameData, FramePoseTask, PointTask, Task

__all__ = [
    "AnalyticLimbSolver",
    "AnalyticSettings",
    "LimbSolution",
    "ReachResult",
    "TwoLinkSolution",
    "limb_ik",
    "reach",
    "swivel_angle",
    "two_link_planar",
]

Elbow = Literal[1, -1]


@dataclass(frozen=True)
class TwoLinkSolution:
    """Joint angles of a planar 2-link chain (..., for targets (..., 2)).

    Attributes:
        theta1: angle of link 1 from the x axis [rad].
        theta2: angle of link 2 relative to link 1 [rad]; its sign is the elbow branch.
        reached: the target was within reach (else the nearest reachable point was solved for).
        target_xy: the target solved for (..., 2) [m].
    """

    theta1: NDArray[np.float64]
    theta2: NDArray[np.float64]
    reached: NDArray[np.bool_]
    target_xy: NDArray[np.float64]


def two_link_planar(
    l1: float, l2: float, target_xy: ArrayLike, elbow: Elbow = 1
) -> TwoLinkSolution:
    """Closed-form IK of a planar 2-link chain based at the origin.

    The end point is ``l1 (cos t1, sin t1) + l2 (cos(t1 + t2), sin(t1 + t2))``.

    Args:
        l1, l2: link lengths [m], > 0.
        target_xy: targets (..., 2) [m].
        elbow: +1 for ``theta2 >= 0``, -1 for ``theta2 <= 0``.
    """
    if not (l1 > 0 and l2 > 0):
        raise ValueError(f"link lengths must be > 0, got {l1}, {l2}")
    if elbow not in (1, -1):
        raise ValueError(f"elbow must be +1 or -1, got {elbow!r}")
    target = np.asarray(target_xy, dtype=float)
    r = np.linalg.norm(target, axis=-1)
    r_min, r_max = abs(l1 - l2), l1 + l2
    reached = (r <= r_max * (1 + 1e-12)) & (r >= r_min * (1 - 1e-12))
    r_used = np.clip(r, r_min, r_max)
    direction = np.where(r[..., None] > 0, target / np.where(r > 0, r, 1.0)[..., None], [1.0, 0.0])
    used = direction * r_used[..., None]
    cos2 = np.clip((r_used**2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
    theta2 = elbow * np.arccos(cos2)
    theta1 = np.arctan2(used[..., 1], used[..., 0]) - np.arctan2(
        l2 * np.sin(theta2), l1 + l2 * np.cos(theta2)
    )
    return TwoLinkSolution(theta1, theta2, reached, used)


@dataclass(frozen=True)
class ReachResult:
    """Nearest reachable point (..., 3) [m] of a limb and whether the target itself was reachable."""

    point: NDArray[np.float64]
    reachable: NDArray[np.bool_]


def reach(
    shoulder_pos: ArrayLike, upper_len: float, lower_len: float, target_pos: ArrayLike
) -> ReachResult:
    """Analytic reach test of a 2-segment limb: the workspace is the shell ``|l1 - l2| <= r <= l1 + l2``.

    A target outside is moved radially onto the shell (the nearest reachable point). A target at
    the shoulder of an unequal limb has no unique nearest point: +x is used.
    """
    s = np.asarray(shoulder_pos, dtype=float)
    d = np.asarray(target_pos, dtype=float) - s
    r = np.linalg.norm(d, axis=-1)
    r_min, r_max = abs(upper_len - lower_len), upper_len + lower_len
    reachable = (r <= r_max * (1 + 1e-12)) & (r >= r_min * (1 - 1e-12))
    unit = np.where(r[..., None] > 0, d / np.where(r > 0, r, 1.0)[..., None], [1.0, 0.0, 0.0])
    return ReachResult(s + unit * np.clip(r, r_min, r_max)[..., None], reachable)


@dataclass(frozen=True)
class LimbSolution:
    """A solved limb (canonical segment frames, see :meth:`LimbGeometry.canonical`).

    Attributes:
        rotation_upper: upper segment frame -> world (3, 3).
        elbow_angle: hinge angle [rad] about the upper frame's z axis (0: straight).
        rotation_wrist: end segment frame -> lower segment frame (3, 3), the distal joints' rotation.
        elbow_pos, wrist_pos: hinge and distal centres (3,) [m].
        swivel: the swivel angle of the solution [rad].
        reached: the target was in reach (else the nearest reachable point was used).
    """

    rotation_upper: NDArray[np.float64]
    elbow_angle: float
    rotation_wrist: NDArray[np.float64]
    elbow_pos: NDArray[np.float64]
    wrist_pos: NDArray[np.float64]
    swivel: float
    reached: bool


def limb_ik(
    shoulder_pos: ArrayLike, upper_len: float, lower_len: float, target_pos: ArrayLike,
    target_rot: ArrayLike, swivel: float, *, reference: ArrayLike = (0.0, -1.0, 0.0),
    elbow: Elbow = 1,
) -> LimbSolution:  # fmt: skip
    """Closed-form IK of a 7-DOF limb from the wrist position and end orientation.

    Args:
        shoulder_pos: proximal joint centre (3,) [m].
        upper_len, lower_len: shoulder-elbow and elbow-wrist lengths [m].
        target_pos: wrist centre target (3,) [m]; out of reach, the nearest reachable point.
        target_rot: end segment frame -> world (3, 3).
        swivel: swivel angle [rad] about the shoulder-wrist line, from ``reference``.
        reference: world direction (3,) of swivel 0 (default: down in a Y-up world; choose one away
            from the shoulder-wrist line).
        elbow: +1 flexes the elbow about +z (the human elbow), -1 the other branch.
    """
    geometry = LimbGeometry.canonical(upper_len, lower_len)
    s = np.asarray(shoulder_pos, dtype=float)
    reached = reach(s, upper_len, lower_len, target_pos)
    w = reached.point
    angles, _ = geometry.hinge_angles(float(np.linalg.norm(w - s)))
    theta = float(angles[0] if elbow * angles[0] >= elbow * angles[1] else angles[1])
    rotation_upper = geometry.upper_rotations(s, w, theta, swivel, reference)
    rotation_lower = rotation_upper @ rotation_matrices(geometry.hinge_axis, theta)
    elbow_pos = s + rotation_upper @ geometry.upper
    return LimbSolution(
        rotation_upper, theta, rotation_lower.T @ np.asarray(target_rot, dtype=float), elbow_pos,
        elbow_pos + rotation_lower @ geometry.lower,
        float(swivel_angle(s, elbow_pos, w, reference)), bool(reached.reachable),
    )  # fmt: skip


# -- the Solver on a Model's limbs ------------------------------------------------------------
@dataclass(frozen=True)
class AnalyticSettings:
    """Settings of :class:`AnalyticLimbSolver`.

    Attributes:
        swivel: swivel angle [rad] of 7-DOF limbs; None keeps the swivel of ``q_initial``.
        swivel_samples: grid over [-pi, pi) searched for the feasible swivel range when the
            requested swivel violates a joint limit (then refined by bisection).
        tolerance: a task counts as reached below this residual [m] (position) or sin(angle).
    """

    swivel: float | None = None
    swivel_samples: int = 720
    tolerance: float = 1e-6


class AnalyticLimbSolver:
    """Closed-form limb IK on a Model: one FramePoseTask or PointTask per limb end body.

    Supported tasks: :class:`FramePoseTask` on a limb's end body (hand, foot) and
    :class:`PointTask` whose point is the limb's distal joint centre (then the distal joints keep
    their ``q_initial`` values). Coordinates outside the limbs keep their ``q_initial`` values.

    Raises:
        UnsupportedProblem: any other task, a task on a body that ends no
            spherical-revolute-spherical limb, or limb joints with couplings or translations.
    """

    name = "analytic-limb"

    def __init__(self, model: Model, tasks: Sequence[Task], settings: AnalyticSettings | None = None,
                 kinematics: Kinematics | None = None):  # fmt: skip
        self.model = model
        self.settings = settings or AnalyticSettings()
        self.kin = kinematics or Kinematics(model)
        self.tasks = tuple(tasks)
        self.limbs: list[ModelLimb] = []
        for task in self.tasks:
            if not isinstance(task, (FramePoseTask, PointTask)):
                raise UnsupportedProblem(
                    f"analytic limb IK cannot express task '{task.name}' ({type(task).__name__}): "
                    "it solves one limb from the pose (FramePoseTask) or distal-centre position "
                    "(PointTask) of its end body"
                )
            limb = model_limb(self.kin, task.body, f"analytic limb IK, task '{task.name}'")
            if isinstance(task, PointTask):
                gap = np.linalg.norm(np.asarray(task.point_in_body) - limb.wrist_in_end)
                if gap > 1e-9:
                    raise UnsupportedProblem(
                        f"analytic limb IK: task '{task.name}' targets a point {gap:.4g} m from "
                        f"the distal joint centre of '{task.body}' {limb.wrist_in_end.round(6)}; "
                        "without orientation only that point is solved in closed form"
                    )
            self.limbs.append(limb)
        used = [i for limb in self.limbs for i in limb.q_indices]
        if len(used) != len(set(used)):
            raise UnsupportedProblem(
                "analytic limb IK: two tasks drive the same limb; give one per limb"
            )
        self.evaluator = TaskEvaluator(self.kin, self.tasks)

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        q0 = np.asarray(q_initial, dtype=float)
        q = q0.copy()
        poses = self.kin.body_poses(q0)
        p = self.evaluator.parameters(frame)
        flags: list[str] = []
        allowed = np.zeros(
            len(self.tasks)
        )  # objective of a task whose residuals are all at tolerance
        offset = 0
        for i, (task, limb) in enumerate(zip(self.tasks, self.limbs)):
            values = p[offset : offset + task.n_params(self.model)]
            offset += task.n_params(self.model)
            if isinstance(task, FramePoseTask):
                target_origin, weights = values[0:3], values[12:14]
                target_rotation = values[3:12].reshape(3, 3, order="F")
            else:
                target_origin, weights, target_rotation = values[0:3], values[3:4], None
            allowed[i] = 3.0 * weights.sum() * self.settings.tolerance**2
            if not np.any(weights > 0):
                flags.append(f"no_target:{task.name}")
                continue
            q_limb, limb_flags = limb_candidates(limb, poses, q0, target_origin, target_rotation,
                                                 self.settings.swivel, self.settings.swivel_samples)  # fmt: skip
            q[limb.q_indices] = q_limb
            flags.extend(f"{f}:{task.name}" for f in limb_flags)
        objectives = self.evaluator.objectives(q, p)
        # success is judged from FK of the returned posture: the flags say why a target was
        # missed, they do not decide it (a target on the workspace boundary is reached although
        # round-off may call it out of reach)
        success = bool(np.all(objectives <= allowed))
        status = "Solve_Succeeded" if success else "Target_Not_Reached"
        wall = (time.perf_counter() - t0) * 1e3
        level = LevelStats(float(objectives.sum()), status, success, 1)
        return IKResult(q, success, status, 1, wall, (level,), tuple(dict.fromkeys(flags)))
