"""A Model's spherical-revolute-spherical limbs, located and solved in closed form.

Walking up from an end body (hand, foot): the *distal group* is every joint whose rotation axes
pass through the distal centre W (the end body's joint centre; for the built-in human's arm the
pro_sup axis runs through the wrist, so radioulnar and wrist joints form a 3-DOF group), the next
joint up must be a hinge (elbow, knee) and the one above it a 3-rotation joint (shoulder, hip).
Each group becomes a :class:`~casmocap.ik.baselines._chains.RotationGroup`, so the closed form answers in the
model's own Euler sequences, and every candidate (two hinge branches, two Euler branches per
3-rotation group, swivel choices) is evaluated at once as arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.ik.baselines._chains import RotationGroup, rotation_group
from casmocap.ik.baselines._limb_geometry import LimbGeometry, swivel_angle
from casmocap.ik.baselines._rotations import euler_angles, rotation_matrices, solve_trig, wrap_angle
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind, Joint
from casmocap.spatial import Transform

#: A distal joint's axis passes through the distal centre when closer than this [m].
ON_AXIS_TOL_M = 1e-9
#: The feasible swivel boundary: nested grids of this many points, this many levels deep (63
#: intervals each: the bracket shrinks to 6e-8 of the arc).
_BOUNDARY_POINTS = 64
_BOUNDARY_STAGES = 4


@dataclass(frozen=True)
class ModelLimb:
    """One limb of a model (see the module docstring).

    Attributes:
        end_body: the end body; parent_body: the parent of the proximal joint.
        proximal_joint: the 3-rotation joint (its frame_in_parent places S).
        proximal, hinge, distal: the rotation groups (upper, lower and end bodies are their children).
        geometry: segment vectors and hinge axis in the upper body frame.
        wrist_in_end: W in the end body frame (3,) [m].
        reference_in_parent: swivel zero direction in the parent body frame (3,).
        q_indices: limb coordinates in q: proximal, hinge, distal.
    """

    end_body: str
    parent_body: str
    upper_body: str
    proximal_joint: Joint
    hinge_joint: Joint
    proximal: RotationGroup
    hinge: RotationGroup
    distal: RotationGroup
    geometry: LimbGeometry
    wrist_in_end: NDArray[np.float64]
    reference_in_parent: NDArray[np.float64]
    q_indices: NDArray[np.intp]


def _centre(poses: dict[str, Transform], joint: Joint) -> NDArray[np.float64]:
    parent = Transform.identity() if joint.parent == GROUND else poses[joint.parent]
    return parent.apply(joint.frame_in_parent.translation)


def _passes_through(
    poses: dict, group: RotationGroup, joint: Joint, q: NDArray, point: NDArray
) -> bool:
    rotation_parent = np.eye(3) if joint.parent == GROUND else poses[joint.parent].rotation
    centre = _centre(poses, joint)
    angles = q[group.q_indices]
    for i in range(group.size):  # at most 3 axes
        prefix = group.rotation(np.concatenate([angles[:i], np.zeros(group.size - i)]))
        direction = rotation_parent @ prefix @ group.axes[i]
        if np.linalg.norm(np.cross(point - centre, direction)) > ON_AXIS_TOL_M:
            return False
    return True


def model_limb(kin: Kinematics, end_body: str, purpose: str) -> ModelLimb:
    """Locate the limb ending at ``end_body``.

    Raises:
        UnsupportedProblem: the joints above ``end_body`` are not a 2-3 DOF distal group through one
            centre, a hinge and a 3-rotation joint, or have couplings or translations.
    """
    model = kin.model
    q = model.default_q()
    poses = kin.body_poses(q)
    end_joint = model.joint_of_body(end_body)
    wrist = _centre(poses, end_joint)
    distal_joints: list[Joint] = []
    node = end_body
    while node != GROUND:
        joint = model.joint_of_body(node)
        group = rotation_group(model, [joint], purpose) if _no_translation(joint) else None
        if group is None or not _passes_through(poses, group, joint, q, wrist):
            break
        distal_joints.insert(0, joint)
        node = joint.parent
    if node == GROUND:
        raise UnsupportedProblem(f"{purpose}: no hinge above the distal joints of '{end_body}'")
    hinge_joint = model.joint_of_body(node)
    hinge = rotation_group(model, [hinge_joint], purpose)
    if hinge.size != 1 or hinge_joint.parent == GROUND:
        raise UnsupportedProblem(
            f"{purpose}: joint '{hinge_joint.name}' above the distal joints of '{end_body}' has "
            f"{hinge.size} rotations; a spherical-revolute-spherical limb needs a hinge there"
        )
    proximal_joint = model.joint_of_body(hinge_joint.parent)
    proximal = rotation_group(model, [proximal_joint], purpose)
    distal = rotation_group(model, distal_joints, purpose)
    if proximal.size != 3 or distal.size not in (2, 3):
        raise UnsupportedProblem(
            f"{purpose}: limb of '{end_body}' has {proximal.size} rotations at "
            f"'{proximal_joint.name}' and {distal.size} about the distal centre; analytic limb IK "
            "needs 3 and 2-3"
        )
    upper, lower = hinge_joint.parent, hinge_joint.child
    s, e = _centre(poses, proximal_joint), _centre(poses, hinge_joint)
    rotation_u, rotation_l = poses[upper].rotation, poses[lower].rotation
    geometry = LimbGeometry(rotation_u.T @ (e - s), hinge.tail @ rotation_l.T @ (wrist - e),
                            hinge.axes[0], hinge.tail)  # fmt: skip
    parent = proximal_joint.parent
    rotation_p = np.eye(3) if parent == GROUND else poses[parent].rotation
    reference = np.cross(wrist - s, rotation_u @ hinge.axes[0])
    if np.linalg.norm(reference) < 1e-9 * max(float(np.linalg.norm(wrist - s)), 1e-300):
        raise UnsupportedProblem(
            f"{purpose}: the hinge axis of '{hinge_joint.name}' lies along the limb"
        )
    reference = rotation_p.T @ (reference / np.linalg.norm(reference))
    end = poses[end_body]
    return ModelLimb(
        end_body, parent, upper, proximal_joint, hinge_joint, proximal, hinge, distal, geometry,
        end.rotation.T @ (wrist - end.translation), reference,
        np.concatenate([proximal.q_indices, hinge.q_indices, distal.q_indices]),
    )  # fmt: skip


def _no_translation(joint: Joint) -> bool:
    return not any(ax.coordinates and ax.kind is AxisKind.TRANSLATION for ax in joint.axes)


@dataclass(frozen=True)
class _Candidates:
    q: NDArray[np.float64]  # (..., n) limb coordinates
    violation: NDArray[np.float64]  # (...,) summed limit excess [rad]
    miss: NDArray[np.float64]  # (...,) Frobenius distance of the distal rotation from its target


def _evaluate(limb: ModelLimb, rotation_p: NDArray, s: NDArray, w: NDArray, thetas: NDArray,
              swivels: NDArray, reference: NDArray, rotation_end: NDArray | None,
              distal_fixed: NDArray) -> _Candidates:  # fmt: skip
    """Limb coordinates for hinge angles (T,) and swivels (T, M): (P, D, T, M, n)."""
    geo = limb.geometry
    rotation_u = np.stack(
        [geo.upper_rotations(s, w, t, swivels[i], reference) for i, t in enumerate(thetas)]
    )
    relative = rotation_p.T @ rotation_u @ limb.proximal.tail.T
    proximal = np.stack([euler_angles(limb.proximal.axes, relative, b) for b in (1, -1)])
    rotation_l = rotation_u @ (rotation_matrices(geo.hinge_axis, thetas) @ limb.hinge.tail)[:, None]
    miss = np.zeros((1, *swivels.shape))
    if rotation_end is None:
        distal = np.broadcast_to(distal_fixed, (1, *swivels.shape, limb.distal.size))
    else:
        relative_d = np.swapaxes(rotation_l, -1, -2) @ rotation_end @ limb.distal.tail.T
        branches = (1, -1) if limb.distal.size == 3 else (1,)
        distal = np.stack([euler_angles(limb.distal.axes, relative_d, b) for b in branches])
        miss = np.linalg.norm(limb.distal.rotation(distal) - relative_d, axis=(-2, -1))
    p_n, d_n = proximal.shape[0], distal.shape[0]
    shape = (p_n, d_n, *swivels.shape)
    hinge = np.broadcast_to(thetas[:, None, None], (*swivels.shape, 1))
    q = np.concatenate([np.broadcast_to(proximal[:, None], (*shape, 3)),
                        np.broadcast_to(hinge, (*shape, 1)),
                        np.broadcast_to(distal[None], (*shape, limb.distal.size))], axis=-1)  # fmt: skip
    lower = np.concatenate([limb.proximal.lower, limb.hinge.lower, limb.distal.lower])
    upper = np.concatenate([limb.proximal.upper, limb.hinge.upper, limb.distal.upper])
    violation = (np.maximum(lower - q, 0.0) + np.maximum(q - upper, 0.0)).sum(axis=-1)
    return _Candidates(q, violation, np.broadcast_to(miss[None], shape))


def limb_candidates(
    limb: ModelLimb, poses: dict[str, Transform], q0: NDArray, target_origin: NDArray,
    target_rotation: NDArray | None, swivel: float | None, samples: int,
) -> tuple[NDArray[np.float64], list[str]]:  # fmt: skip
    """Limb coordinates (n,) for a target pose of the end body (or distal-centre position), and flags.

    Among all closed-form candidates, those within the joint limits are preferred, then the one
    nearest ``q0``. Flags: ``unreachable`` (the nearest reachable distal centre was used),
    ``orientation_unreachable`` (no swivel gives the end orientation through a 2-DOF distal
    group), ``swivel_limited`` (the requested swivel violated a limit), ``limit_active`` (no
    candidate within limits: clamped).
    """
    flags: list[str] = []
    parent = limb.parent_body
    rotation_p = np.eye(3) if parent == GROUND else poses[parent].rotation
    s = _centre(poses, limb.proximal_joint)
    reference = rotation_p @ limb.reference_in_parent
    w = (
        target_origin
        if target_rotation is None
        else target_origin + target_rotation @ limb.wrist_in_end
    )
    d = float(np.linalg.norm(w - s))
    d_min, d_max = limb.geometry.distance_range(limb.hinge.lower[0], limb.hinge.upper[0])
    if not d_min * (1 - 1e-9) - 1e-12 <= d <= d_max * (1 + 1e-9):  # round-off at the boundary
        flags.append("unreachable")
        direction = (w - s) / d if d > 0 else reference
        w = s + direction * float(np.clip(d, d_min, d_max))
    thetas, _ = limb.geometry.hinge_angles(float(np.linalg.norm(w - s)))
    q_now = q0[limb.q_indices]
    e_now = _centre(poses, limb.hinge_joint)
    w_now = poses[limb.end_body].apply(limb.wrist_in_end)
    wanted = float(swivel_angle(s, e_now, w_now, reference)) if swivel is None else float(swivel)
    distal_fixed = q0[limb.distal.q_indices]

    def evaluate(swivels: NDArray) -> _Candidates:
        return _evaluate(
            limb, rotation_p, s, w, thetas, swivels, reference, target_rotation, distal_fixed
        )

    if target_rotation is not None and limb.distal.size == 2:
        swivels, expressible = _orientation_swivels(limb, s, w, thetas, reference, target_rotation)
        if not expressible:
            flags.append("orientation_unreachable")
        found = evaluate(swivels)
    else:
        found = evaluate(np.full((2, 1), wanted))
        if not np.any(found.violation <= 1e-9):
            grid = np.linspace(-np.pi, np.pi, samples, endpoint=False)
            on_grid = evaluate(np.broadcast_to(grid, (2, samples)))
            ok = (on_grid.violation <= 1e-9).any(axis=(0, 1, 2))
            if ok.any():
                flags.append("swivel_limited")
                gap = np.abs(wrap_angle(grid - wanted))
                best = grid[np.argmin(np.where(ok, gap, np.inf))]
                # the feasible boundary nearest the requested swivel, on the arc from the best
                # feasible grid swivel toward it: nested grids, each one vectorised evaluation
                arc = float(wrap_angle(wanted - best))
                start, stop = 0.0, 1.0  # fractions of the arc: feasible at start, not at stop
                for _ in range(_BOUNDARY_STAGES):
                    fractions = np.linspace(start, stop, _BOUNDARY_POINTS)
                    trial = evaluate(np.broadcast_to(best + fractions * arc, (2, len(fractions))))
                    feasible = np.asarray((trial.violation <= 1e-9).any(axis=(0, 1, 2)))
                    if feasible.all():  # feasible up to stop: keep the bracket's end
                        start = float(fractions[-1])
                        break
                    first_bad = int(np.argmin(feasible))
                    if first_bad == 0:  # round-off at the bracket's feasible end: keep it
                        break
                    start, stop = float(fractions[first_bad - 1]), float(fractions[first_bad])
                found = evaluate(np.full((2, 1), best + start * arc))
            else:
                found = on_grid
    q = found.q.reshape(-1, len(limb.q_indices))
    violation = found.violation.reshape(-1)
    miss = found.miss.reshape(-1)
    distance = (wrap_angle(q - q_now) ** 2).sum(axis=-1)
    choice = np.lexsort((distance, violation > 1e-9, miss > 1e-7))[0]
    chosen = q[choice]
    if violation[choice] > 1e-9:
        flags.append("limit_active")
        lower = np.concatenate([limb.proximal.lower, limb.hinge.lower, limb.distal.lower])
        upper = np.concatenate([limb.proximal.upper, limb.hinge.upper, limb.distal.upper])
        chosen = np.clip(chosen, lower, upper)
    return chosen, flags


def _lower_at_zero_swivel(
    limb: ModelLimb, s: NDArray, w: NDArray, thetas: NDArray, reference: NDArray
) -> NDArray:
    """Lower-body rotations P (T, 3, 3) with ``rotation_lower(swivel) = R(u, swivel) @ P``."""
    geo = limb.geometry
    upper0 = np.stack([geo.upper_rotations(s, w, t, 0.0, reference) for t in thetas])
    return upper0 @ rotation_matrices(geo.hinge_axis, thetas) @ limb.hinge.tail


def _orientation_swivels(
    limb: ModelLimb,
    s: NDArray,
    w: NDArray,
    thetas: NDArray,
    reference: NDArray,
    rotation_end: NDArray,
) -> tuple[NDArray[np.float64], bool]:
    """Swivels (T, 2) at which a 2-DOF distal group reaches the end orientation, and whether any
    does (else the swivels that come closest)."""
    u = (w - s) / np.linalg.norm(w - s)
    a1, a2 = limb.distal.axes
    p = _lower_at_zero_swivel(limb, s, w, thetas, reference) @ a1  # (T, 3)
    t = rotation_end @ limb.distal.tail.T @ a2
    t_par = (u @ t) * u
    # p . R(u, -phi) t = p . t_par + cos(phi) p . t_perp - sin(phi) p . (u x t)
    plus, minus, feasible = solve_trig(p @ (t - t_par), -(p @ np.cross(u, t)), a1 @ a2 - p @ t_par)
    return np.stack([plus, minus], axis=-1), bool(np.any(feasible))
