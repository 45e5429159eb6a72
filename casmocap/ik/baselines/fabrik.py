"""FABRIK on a Model: chains and multi-effector trees, joint constraints, answers as coordinates.

The iteration itself (Aristidou & Lasenby 2011) is :func:`casmocap.ik.baselines._fabrik_core.fabrik`. Here
the model provides its points and constraints and gets joint coordinates back:

- Points: the joint centres of every joint between a fixed base body (default: the root body,
  held at ``q_initial``) and the effector bodies, plus one effector point per end body, all from
  the model's forward kinematics at ``q_initial``.
- Constraints (Aristidou & Lasenby 2011, sec. 5), on the direction of each bone relative to the
  current estimate of its parent body's orientation: a hinge keeps its bone in the plane normal
  to its axis and its angle within the coordinate's range; a 2- or 3-rotation joint keeps its bone
  inside a cone about the bone's direction at zero angles, whose half-angle covers the directions
  that the coordinate ranges allow (sampled once at construction).
- Back to coordinates, joint by joint from the base: the body rotation that takes its bone
  direction at ``q_initial`` to the new one (shortest arc, so the twist about the bone comes from
  ``q_initial``; a best-fit rotation where a body has several child bones), then the joint's own
  angles (Euler angles for 3 rotations, the two rotations that take the bone direction exactly
  where it must go for 2, the angle about the axis for 1), clamped to the ranges. Each joint uses
  its parent's actual rotation, so clamping errors do not accumulate unseen.
- A joint-space finish (``refine_iterations``, 0 to turn it off): the conversion to angles and the
  clamping move the effectors off FABRIK's points, so a few bounded Levenberg-Marquardt
  iterations on the effector errors over the chain's coordinates
  (:class:`~casmocap.ik.baselines._evaluation.PointRefiner`) start from the converted posture; the result
  is flagged ``refined`` when they ran.

What is reported (objective, success) comes from the forward kinematics of the returned q, never
from FABRIK's points.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.baselines._chains import (
    RotationGroup,
    joints_between,
    periodic_coordinates,
    rotation_group,
)
from casmocap.ik.baselines._evaluation import PointRefiner, TaskEvaluator
from casmocap.ik.baselines._fabrik_core import Constraint, fabrik
from casmocap.ik.baselines._limb_geometry import HingeBelow, twist_for_hinge
from casmocap.ik.baselines._rotations import (
    angle_about_axis,
    cross,
    euler_angles,
    minimal_rotation,
    rotation_matrices,
    solve_trig,
    wrap_angle,
)
from casmocap.ik.baselines.ccd import effectors_of, targets_and_weights
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind, Joint
from casmocap.model.model import Model
from casmocap.spatial import Transform, rigid_fit
from casmocap.tasks import FrameData, Task


@dataclass(frozen=True)
class FabrikSettings:
    """Settings of :class:`FabrikSolver`.

    Attributes:
        base_body: the fixed body (default: the root body when its joint translates, a free
            floating root held at ``q_initial``; ground otherwise, so that a root hinge or ball
            joint takes part).
        tolerance: FABRIK stops when every effector is this close [m]; success is judged on FK.
        stall: ... or when no effector moves more than this per iteration [m].
        max_iter: iteration cap (with joint constraints the point iteration creeps: on the test
            leg 32 mm after 50 iterations and 8 mm after 200; the joint-space finish takes over).
        constraints: apply the joint constraints during the iteration.
        cone_half_angles: override of a joint's cone half-angle [rad], by joint name.
        cone_samples: grid size per coordinate for the cone half-angles.
        refine_iterations: cap on the joint-space finish (0: FABRIK's posture as converted).
    """

    base_body: str | None = None
    tolerance: float = 1e-6
    stall: float = 1e-12
    max_iter: int = 40
    constraints: bool = True
    cone_half_angles: Mapping[str, float] = field(default_factory=dict)
    cone_samples: int = 15
    refine_iterations: int = 30


@dataclass(frozen=True)
class _JointNode:
    """A joint centre: the point where the bone of ``joint``'s parent body ends."""

    joint: Joint
    body: str  # the child body of ``joint``
    group: RotationGroup


class FabrikSolver:
    """FABRIK on a Model (see the module docstring).

    Args:
        tasks: :class:`PointTask` and :class:`MarkerTask`, one effector point per end body, no
            end body below another.

    Raises:
        UnsupportedProblem: other tasks, two effectors on a body, an effector above another, or
            joints with couplings or translations between the base and the effectors.
    """

    name = "fabrik"

    def __init__(self, model: Model, tasks: Sequence[Task], settings: FabrikSettings | None = None,
                 kinematics: Kinematics | None = None):  # fmt: skip
        self.model = model
        self.settings = settings or FabrikSettings()
        self.kin = kinematics or Kinematics(model)
        self.tasks = tuple(tasks)
        self.effectors = effectors_of(model, self.tasks, "FABRIK")
        self.evaluator = TaskEvaluator(self.kin, self.tasks)
        bodies = [e.body for e in self.effectors]
        if len(set(bodies)) != len(bodies):
            dup = sorted({b for b in bodies if bodies.count(b) > 1})
            raise UnsupportedProblem(
                f"FABRIK moves one effector point per end body; bodies {dup} carry several "
                "(use the Jacobian or lexicographic solver for marker sets)"
            )
        base = self.settings.base_body or _default_base(model, bodies[0])
        joints: dict[str, Joint] = {}
        for b in bodies:
            for j in joints_between(model, base, b):
                joints[j.name] = j
        ordered = [j for j in model.joints_in_order if j.name in joints]
        if not ordered:
            raise UnsupportedProblem(
                f"FABRIK: no joint between the base body '{base}' and the effector bodies {bodies}"
            )
        moved_bodies = {j.child for j in ordered}
        for b in bodies:
            below = [c for c in bodies if c != b and b in _ancestors(model, c)]
            if below:
                raise UnsupportedProblem(
                    f"FABRIK: effector body '{b}' lies above effector bodies {below}"
                )
        self.base = base
        # points: the joint centres (nodes 0 .. n_joints-1), then one per effector
        self.nodes = [
            _JointNode(j, j.child, rotation_group(model, [j], f"FABRIK ('{j.name}')"))
            for j in ordered
        ]
        n_joints = len(self.nodes)
        index = {n.joint.name: i for i, n in enumerate(self.nodes)}
        self.parents = np.array(
            [index[model.joint_of_body(n.joint.parent).name] if n.joint.parent in moved_bodies else -1
             for n in self.nodes]
            + [index[model.joint_of_body(e.body).name] for e in self.effectors]
        )  # fmt: skip
        self.effector_nodes = np.arange(n_joints, n_joints + len(self.effectors))
        # a bone of zero length (radius and ulna share the elbow centre) carries no direction: the
        # bones below it belong to the nearest body above with a bone of non-zero length
        rest_points = self._points(self.kin.body_poses(model.default_q()))
        self._children: dict[str, list[int]] = {}
        for i, par in enumerate(self.parents):
            if par < 0:
                continue
            owner = int(par)
            while (
                self.parents[owner] >= 0
                and np.linalg.norm(rest_points[owner] - rest_points[self.parents[owner]]) < 1e-12
            ):
                owner = int(self.parents[owner])
            if np.linalg.norm(rest_points[i] - rest_points[owner]) >= 1e-12:
                self._children.setdefault(self.nodes[owner].body, []).append(i)
        self._owner = {i: b for b, kids in self._children.items() for i in kids}
        self._node_of_body = {n.body: n for n in self.nodes}
        # a 3-rotation body whose bone ends at a hinge: (hinge body, the hinge's child node)
        self._hinge_below: dict[str, tuple[str, int]] = {}
        for body, kids in self._children.items():
            if self._node_of_body[body].group.size == 3 and kids[0] < n_joints:
                lower = self.nodes[kids[0]].body
                if lower in self._children and self._node_of_body[lower].group.size == 1:
                    self._hinge_below[body] = (lower, self._children[lower][0])
        self.lower, self.upper = model.q_bounds()
        chain = np.concatenate([n.group.q_indices for n in self.nodes]).astype(np.intp)
        chain = chain[self.lower[chain] < self.upper[chain]]
        self.refiner = PointRefiner(
            self.kin, [(e.body, e.point) for e in self.effectors], chain, self.lower, self.upper,
            periodic_coordinates(model),
        )  # fmt: skip
        self._cones = {
            n.joint.name: self._cone_half_angle(n, rest_points)
            for n in self.nodes if n.group.size >= 2 and n.body in self._children
        }  # fmt: skip

    # -- geometry at q_initial --------------------------------------------------------------------
    def _points(self, poses: dict[str, Transform]) -> NDArray[np.float64]:
        out = [_centre(poses, n.joint) for n in self.nodes]
        out += [poses[e.body].apply(e.point) for e in self.effectors]
        return np.array(out)

    def _bone_in_body(self, body: str, points: NDArray, poses: dict[str, Transform]) -> NDArray:
        """Child bone vectors (c, 3) of a body in its frame, from its joint centre."""
        centre = _centre(poses, self.model.joint_of_body(body))
        return (points[self._children[body]] - centre) @ poses[body].rotation

    def _cone_half_angle(self, node: _JointNode, rest_points: NDArray) -> float:
        joint, group = node.joint, node.group
        if joint.name in self.settings.cone_half_angles:
            return float(self.settings.cone_half_angles[joint.name])
        lo, hi = np.maximum(group.lower[:2], -np.pi), np.minimum(group.upper[:2], np.pi)
        grid = np.meshgrid(*[np.linspace(a, b, self.settings.cone_samples) for a, b in zip(lo, hi)])
        angles = np.zeros((grid[0].size, group.size))
        angles[:, 0], angles[:, 1] = grid[0].ravel(), grid[1].ravel()
        poses = self.kin.body_poses(self.model.default_q())
        bone = self._bone_in_body(node.body, rest_points, poses)[0]
        bone = group.tail @ bone / np.linalg.norm(bone)
        directions = group.rotation(angles) @ bone
        return float(np.max(np.arccos(np.clip(directions @ bone, -1.0, 1.0)))) + 1e-9

    # -- solve ------------------------------------------------------------------------------------
    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        st = self.settings
        q0 = np.clip(np.asarray(q_initial, dtype=float), self.lower, self.upper)
        poses = self.kin.body_poses(q0)
        points = self._points(poses)
        p = self.evaluator.parameters(frame)
        targets, weights = targets_and_weights(self.tasks, self.model, p)
        seen = weights > 0
        rotations = {n.body: poses[n.body].rotation.copy() for n in self.nodes}
        bones = {b: self._bone_in_body(b, points, poses) for b in self._children}
        constrain = self._constraint(poses, rotations, bones) if st.constraints else None
        result = fabrik(points, self.parents, self.effector_nodes[seen], targets[seen],
                        constrain=constrain, tolerance=st.tolerance, stall=st.stall, max_iter=st.max_iter)  # fmt: skip
        q = self._coordinates(result.positions, q0, poses, bones, rotations)
        iterations = result.iterations
        flags: list[str] = []
        if st.refine_iterations > 0 and seen.any():
            finish = self.refiner.refine(q, targets, weights, st.tolerance, st.refine_iterations)
            if finish.iterations:
                q, iterations = finish.q, iterations + finish.iterations
                flags.append("refined")
        objectives = self.evaluator.objectives(q, p)
        allowed = 3.0 * weights.sum() * st.tolerance**2
        success = bool(objectives.sum() <= allowed)
        if not success:
            flags.append("not_reached")
        free = self.lower < self.upper
        if np.any(free & ((q <= self.lower + 1e-12) | (q >= self.upper - 1e-12))):
            flags.append("limit_active")
        status = "Converged" if success else "Target_Not_Reached"
        wall = (time.perf_counter() - t0) * 1e3
        level = LevelStats(float(objectives.sum()), status, success, iterations)
        return IKResult(q, success, status, iterations, wall, (level,), tuple(flags))

    def _constraint(
        self,
        poses: dict[str, Transform],
        rotations: dict[str, NDArray[np.float64]],
        bones: dict[str, NDArray[np.float64]],
    ) -> Constraint:
        """The per-bone constraint callback of one solve; it also tracks body orientations."""

        def parent_rotation(joint: Joint) -> NDArray:
            return rotations.get(
                joint.parent, np.eye(3) if joint.parent == GROUND else poses[joint.parent].rotation
            )

        def constrain(i: int, positions: NDArray, direction: NDArray) -> NDArray:
            if i not in self._owner:
                return direction
            owner = self._node_of_body[self._owner[i]]  # the bone lies in the owner's body
            joint, group = owner.joint, owner.group
            rotation_parent = parent_rotation(joint)
            bone = bones[owner.body][self._children[owner.body].index(i)]
            rest = rotation_parent @ group.tail @ bone / np.linalg.norm(bone)
            if group.size == 1:
                axis = rotation_parent @ group.axes[0]
                angle = float(
                    np.clip(angle_about_axis(axis, rest, direction), group.lower[0], group.upper[0])
                )
                direction = rotation_matrices(axis, angle) @ rest
            elif group.size >= 2:
                half = self._cones[joint.name]
                cos_angle = float(np.clip(direction @ rest, -1.0, 1.0))
                if np.arccos(cos_angle) > half:
                    side = direction - cos_angle * rest
                    norm = np.linalg.norm(side)
                    side = side / norm if norm > 1e-12 else _perpendicular(rest)
                    direction = np.cos(half) * rest + np.sin(half) * side
            if self._children[owner.body][0] == i:  # the first bone carries the body's orientation
                current = rotations[owner.body]
                rotation = minimal_rotation(current @ bone, direction) @ current
                hinge = self._hinge_below.get(owner.body)
                if hinge is not None:  # twist so that the hinge below can bend toward its child
                    lower, k = hinge
                    joint_end = positions[self.parents[i]] + np.linalg.norm(bone) * direction
                    rotation = twist_for_hinge(
                        rotation, direction, positions[k] - joint_end,
                        HingeBelow(self._node_of_body[lower].group, bones[lower][0]),
                        group, rotation_parent,
                    )  # fmt: skip
                rotations[owner.body] = rotation
            return direction

        return constrain

    def _coordinates(
        self,
        positions: NDArray[np.float64],
        q0: NDArray[np.float64],
        poses: dict[str, Transform],
        bones: dict[str, NDArray[np.float64]],
        tracked: dict[str, NDArray[np.float64]],
    ) -> NDArray[np.float64]:
        q = q0.copy()
        actual: dict[str, Transform] = {}
        for node in self.nodes:
            joint, group = node.joint, node.group
            parent = actual.get(joint.parent) or (
                Transform.identity() if joint.parent == GROUND else poses[joint.parent]
            )
            centre = parent.apply(joint.frame_in_parent.translation)
            children = self._children.get(node.body, [])
            wanted = positions[children] - centre
            local = bones.get(node.body, np.zeros((0, 3)))
            keep = np.linalg.norm(local, axis=1) > 1e-12
            wanted, local = wanted[keep], local[keep]
            # the body's orientation as FABRIK tracked it, relative to its parent's
            parent_tracked = tracked.get(
                joint.parent, np.eye(3) if joint.parent == GROUND else poses[joint.parent].rotation
            )
            guess = parent.rotation @ parent_tracked.T @ tracked[node.body]
            if len(local) >= 2 and np.linalg.matrix_rank(local, tol=1e-9) >= 2:
                rotation_b, _ = rigid_fit(
                    np.vstack([local, np.zeros(3)]), np.vstack([wanted, np.zeros(3)])
                )
            elif len(local) >= 1:
                rotation_b = minimal_rotation(guess @ local[0], wanted[0]) @ guess
            else:
                rotation_b = guess
            relative = parent.rotation.T @ rotation_b @ group.tail.T
            now = q0[group.q_indices]
            if group.size == 3:
                options = np.stack([euler_angles(group.axes, relative, b) for b in (1, -1)])
            elif group.size >= 1 and len(local):
                options = _aim(group, group.tail @ local[0], relative @ group.tail @ local[0])
            elif group.size >= 1:
                options = euler_angles(group.axes, relative)[None]
            else:
                options = np.zeros((1, 0))
            options = now + wrap_angle(options - now)
            best = options[np.argmin(np.sum((options - now) ** 2, axis=-1))]
            q[group.q_indices] = np.clip(best, group.lower, group.upper)
            rotation = parent.rotation @ group.rotation(q[group.q_indices]) @ group.tail
            actual[node.body] = Transform(
                rotation, centre - rotation @ joint.frame_in_child.translation
            )
        return q


def _aim(group: RotationGroup, bone_at_zero: NDArray, bone_wanted: NDArray) -> NDArray:
    """Angles (options, k) of a 1- or 2-rotation group taking ``bone_at_zero`` along ``bone_wanted``."""
    w0 = bone_at_zero / np.linalg.norm(bone_at_zero)
    w = bone_wanted / np.linalg.norm(bone_wanted)
    if group.size == 1:
        return np.array([[float(angle_about_axis(group.axes[0], w0, w))]])
    e1, e2 = group.axes[:2]
    par = (e2 @ w0) * e2
    plus, minus, _ = solve_trig(e1 @ (w0 - par), e1 @ cross(e2, w0), e1 @ w - e1 @ par)
    out = []
    for t2 in (float(plus), float(minus)):
        t1 = float(angle_about_axis(e1, rotation_matrices(e2, t2) @ w0, w))
        out.append([t1, t2])
    return np.array(out)


def _perpendicular(v: NDArray) -> NDArray:
    helper = np.eye(3)[np.argmin(np.abs(v))]
    p = cross(v, helper)
    return p / np.linalg.norm(p)


def _centre(poses: dict[str, Transform], joint: Joint) -> NDArray:
    parent = Transform.identity() if joint.parent == GROUND else poses[joint.parent]
    return parent.apply(joint.frame_in_parent.translation)


def _ancestors(model: Model, body: str) -> set[str]:
    out, node = set(), body
    while node != GROUND:
        node = model.joint_of_body(node).parent
        out.add(node)
    return out


def _default_base(model: Model, body: str) -> str:
    """The root body above ``body`` when its joint translates (a floating base), else ground."""
    node = body
    while model.joint_of_body(node).parent != GROUND:
        node = model.joint_of_body(node).parent
    root_joint = model.joint_of_body(node)
    translates = any(ax.kind is AxisKind.TRANSLATION and ax.coordinates for ax in root_joint.axes)
    return node if translates else GROUND
