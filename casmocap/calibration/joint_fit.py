"""Segment scales, marker offsets and postures fitted together, as one NLP (CasADi, IPOPT).

The idea is AddBiomechanics' (Werling et al., PLoS Comput. Biol. 2023): instead of scale factors
from a few marker pairs and marker offsets from one posture, fit the scale factor of every body
group, the offset of every marker in its body and the postures of a set of frames to all the
markers of those frames at once. Written here as one nonlinear least-squares problem:

    min   sum_k sum_m w_m |x_m(q_k, s, c) - y_mk|^2                      (markers, frames k)
        + offset_prior * sum_m |c_m - s_b(m) * c0_m|^2                    (toward the generic places)
        + scale_prior * sum_g (s_g - s0_g)^2                              (toward the start's scales)
    s.t.  joint limits on every q_k, 0.5 <= s_g <= 2

with ``x_m`` the forward kinematics of the model scaled by ``s`` as :func:`scale_model` scales it
(joint frames and translation functions by their body's, or parent's, factor), ``c_m`` the marker's
offset in its scaled body, ``c0_m`` its generic offset. The offset prior fixes what the markers
alone cannot (a cluster turned about a limb's axis with the joint turned back leaves every marker
where it was); optionally, markers the generic model marks ``fixed`` (anatomical landmarks, which
OpenSim's marker placer does not move) are held at their scaled generic places; the scale prior
keeps a body no marker measures at the start's scale. One factor per
body group (uniform on X, Y, Z); with ``symmetric``, a body and its mirror (``_r``/``_l``) share it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.calibration.scaling import scale_model, scaled_translation_axes
from casmocap.errors import SolverError
from casmocap.kinematics import _compose, joint_transform
from casmocap.model.elements import GROUND, AxisKind
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories


@dataclass(frozen=True)
class JointFitSettings:
    """Settings of :func:`fit_scales_and_offsets`.

    Attributes:
        frames: frames fitted (spread evenly over the trial).
        offset_prior: weight of the offsets' pull toward their generic places [per m^2, against
            marker weights of 1 per m^2 on each frame].
        scale_prior: weight of the scales' pull toward the start's.
        hold_fixed: markers the generic model marks ``fixed`` (anatomical landmarks, as OpenSim's
            MarkerPlacer leaves them) are held at their scaled generic places (by ``fixed_prior``).
            Off by default: on the Arnold2013 subjects, with one uniform factor per body, holding
            their 34 fixed markers turned the forearms' pronation error from 16 to 8 deg but left
            the markers 7.6 mm off and the pelvis 5 % narrow (uniformly scaled landmarks are not
            the subject's).
        fixed_prior: weight of that hold [per m^2].
        held: markers held at their scaled generic places (by ``fixed_prior``) whatever
            ``hold_fixed`` says: e.g. the virtual markers of functional joint centres
            (:mod:`casmocap.calibration.functional`), or landmarks a user trusts.
        hold_gauge: the ``fixed`` markers of bodies scaled per axis whose rotation about their
            joint no marker data determines (:func:`gauge_bodies`) are held at their scaled
            generic places (by ``fixed_prior``): there the fit has an exact gauge (the body's
            markers turned about the joint's axis with the coordinate turned back leave every
            marker where it was), which only the offset prior decides. Measured on the Arnold2013 subjects' forearms
            (BENCHMARKS.md section 8): pronation 15.4 -> 8.8 deg RMS on subject01.
        symmetric: mirror bodies (``_r``/``_l``) share a factor.
        per_axis: body groups (a body's name, or ``<name>_rl`` for a mirrored pair when
            ``symmetric``) scaled by one factor per axis of the body's frame instead of one
            uniform factor; True: every group.
        max_iter: IPOPT iterations.
        tol: IPOPT's tolerance.
    """

    frames: int = 12
    offset_prior: float = 1e-2
    scale_prior: float = 1e-3
    hold_fixed: bool = False
    fixed_prior: float = 1e3
    held: tuple[str, ...] = ()
    hold_gauge: bool = True
    symmetric: bool = True
    per_axis: tuple[str, ...] | bool = ()
    max_iter: int = 300
    tol: float = 1e-9


@dataclass(frozen=True)
class JointFit:
    """The fit: the subject model, its factors, the fitted frames' postures and diagnostics."""

    model: Model
    factors: dict[str, NDArray[np.float64]]
    frames: tuple[int, ...]
    q: NDArray[np.float64]
    marker_rms_mm: float
    start_marker_rms_mm: float
    iterations: int
    status: str
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)


def gauge_bodies(model: Model, markers: Sequence[str]) -> tuple[str, ...]:
    """Bodies whose rotation about their joint the markers cannot determine in a fit of marker
    offsets: the child of a joint with one free coordinate, a rotation about a constant axis by
    the coordinate itself, whose subtree carries markers (of ``markers``) on that child only.
    Turning the child's marker offsets about the axis by an angle and the coordinate back by it
    leaves every marker where it was on every frame, whatever the postures: an exact gauge of the
    fit (the forearm's pronation with markers on the radius and none on the hand)."""
    used = set(markers)
    on_body: dict[str, int] = {}
    for m in model.markers:
        if m.name in used:
            on_body[m.body] = on_body.get(m.body, 0) + 1
    children: dict[str, list[str]] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j.child)

    def subtree_markers(body: str) -> int:
        return on_body.get(body, 0) + sum(subtree_markers(c) for c in children.get(body, ()))

    free = {c.name for c in model.coordinates if not c.locked and c.name in model.q_names}
    out = []
    for j in model.joints:
        driven = [a for a in j.axes if a.coordinates and a.coordinates[0] in free]
        if j.parent == GROUND or len(driven) != 1:
            continue
        axis = driven[0]
        if axis.kind is not AxisKind.ROTATION or axis.function is not None:
            continue
        if on_body.get(j.child, 0) and subtree_markers(j.child) == on_body[j.child]:
            out.append(j.child)
    return tuple(out)


def _groups(model: Model, symmetric: bool) -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for b in model.bodies:
        key = b.name
        if symmetric and (b.name.endswith("_r") or b.name.endswith("_l")):
            key = b.name[:-2] + "_rl"
        out.setdefault(key, []).append(b.name)
    return {k: tuple(v) for k, v in out.items()}


def scaled_marker_function(model: Model, groups: Mapping[str, Sequence[str]]) -> ca.Function:
    """(q (n_q,), s (3, n_groups), c (3, n_markers)) -> marker positions (3, n_markers) of
    ``model`` scaled by group factors ``s`` (per axis X, Y, Z of the bodies' frames; see
    :func:`casmocap.calibration.scale_model`), each marker at offset ``c`` in its (scaled) body."""
    q = ca.SX.sym("q", model.n_q)
    s = ca.SX.sym("s", 3, len(groups))
    c = ca.SX.sym("c", 3, len(model.markers))
    index = {body: i for i, bodies in enumerate(groups.values()) for body in bodies}

    def factor(body: str) -> ca.SX:
        return ca.SX.ones(3, 1) if body == GROUND else s[:, index[body]]

    values: dict[str, ca.SX] = {name: q[i] for i, name in enumerate(model.q_names)}
    for cp in model.couplers:
        values[cp.dependent] = cp.function.expression(values[cp.independent[0]])
    poses = {GROUND: (ca.SX.eye(3), ca.SX.zeros(3, 1))}
    for joint in model.joints_in_order:
        parent_s = factor(joint.parent)
        scaled = replace(joint, axes=scaled_translation_axes(joint, parent_s))
        r_pf = ca.SX(ca.DM(joint.frame_in_parent.rotation))
        x_pf = (r_pf, ca.SX(ca.DM(joint.frame_in_parent.translation.reshape(3, 1))) * parent_s)
        r_cf = ca.SX(ca.DM(joint.frame_in_child.rotation))
        t_cf = ca.SX(ca.DM(joint.frame_in_child.translation.reshape(3, 1))) * factor(joint.child)
        x_mb = (r_cf.T, -r_cf.T @ t_cf)
        poses[joint.child] = _compose(_compose(_compose(poses[joint.parent], x_pf), joint_transform(scaled, values)), x_mb)
    columns = [poses[m.body][0] @ c[:, i] + poses[m.body][1] for i, m in enumerate(model.markers)]
    return ca.Function("scaled_markers", [q, s, c], [ca.horzcat(*columns)])


def fit_scales_and_offsets(
    generic: Model,
    start: Model,
    start_factors: Mapping[str, NDArray[np.float64]],
    trajectories: MarkerTrajectories,
    start_q: NDArray[np.float64],
    frames: Sequence[int],
    settings: JointFitSettings | None = None,
    weights: Mapping[str, float] | None = None,
) -> JointFit:
    """Fit scales, offsets and the postures of ``frames`` together (see the module docstring).

    Args:
        generic: the generic model with its markers (the offsets' priors).
        start: the starting subject model (scaled and placed: e.g. a ScaleTool setup's result);
            its markers are the starting offsets.
        start_factors: its per-body factors (their group means start the group factors).
        trajectories: the marker data.
        start_q: (len(frames), n_q) starting postures of those frames (IK on ``start``).
        frames: indices of the frames fitted.
        weights: per-marker weights (default 1).

    Raises:
        SolverError: IPOPT failed.
    """
    st = settings or JointFitSettings()
    groups = _groups(generic, st.symmetric)
    fk = scaled_marker_function(generic, groups)
    names = generic.marker_names
    column = {n: i for i, n in enumerate(trajectories.names)}
    y = np.full((len(frames), 3, len(names)), np.nan)
    for j, n in enumerate(names):
        if n in column:
            y[:, :, j] = trajectories.positions[list(frames), column[n]]
    w = np.array([0.0 if np.isnan(y[:, 0, j]).all() else (weights or {}).get(n, 1.0) for j, n in enumerate(names)])
    seen = np.isfinite(y)
    n_q, n_m, n_k = generic.n_q, len(names), len(frames)
    Q = ca.SX.sym("Q", n_q, n_k)
    unknown = ({k: st.per_axis is True or k in tuple(st.per_axis or ()) for k in groups})
    bad = [k for k in (() if isinstance(st.per_axis, bool) else st.per_axis) if k not in groups]
    if bad:
        raise ValueError(f"per_axis: no body group {bad} (groups: {', '.join(groups)})")
    S = ca.SX.sym("S", sum(3 if unknown[k] else 1 for k in groups))  # the factors' unknowns
    columns, at = [], 0
    for key in groups:
        columns.append(S[at: at + 3] if unknown[key] else ca.repmat(S[at], 3, 1))
        at += 3 if unknown[key] else 1
    S3 = ca.horzcat(*columns)  # (3, n_g)
    C = ca.SX.sym("C", 3, n_m)
    objective = ca.SX(0)
    for k in range(n_k):
        diff = fk(Q[:, k], S3, C) - ca.DM(np.nan_to_num(y[k]))
        mask = ca.DM((seen[k] * w[None, :]).astype(float))
        objective += ca.sumsqr(diff * ca.sqrt(mask))
    body_group = {b: i for i, bodies in enumerate(groups.values()) for b in bodies}
    c0 = np.array([m.offset for m in generic.markers]).T  # (3, n_m)
    prior_c = ca.horzcat(*[S3[:, body_group[m.body]] * ca.DM(c0[:, i]) if m.body != GROUND else ca.DM(c0[:, i])
                          for i, m in enumerate(generic.markers)])
    held = set(st.held)
    if st.hold_gauge:
        # only where the body is scaled per axis: a landmark at its uniformly scaled generic place
        # is not the subject's (held there, it drags the segment's one factor: measured on the
        # Arnold2013 subjects, segment lengths 2.6 -> 4.3 % and 4.5 -> 7.5 % off)
        group_of = {b: k for k, bodies in groups.items() for b in bodies}
        gauge = {b for b in gauge_bodies(generic, [n for j, n in enumerate(names) if w[j] > 0]) if unknown[group_of[b]]}
        held |= {m.name for m in generic.markers if m.fixed and m.body in gauge}
    alpha = ca.DM(np.array([[st.fixed_prior if ((m.fixed and st.hold_fixed) or m.name in held) else st.offset_prior
                             for m in generic.markers]]))
    objective += ca.sumsqr((C - prior_c) * ca.repmat(ca.sqrt(alpha), 3, 1))
    s0_3 = np.array([np.mean([np.asarray(start_factors.get(b, np.ones(3)), dtype=float) * np.ones(3) for b in bodies], axis=0)
                     for bodies in groups.values()]).T  # (3, n_g)
    s0 = np.concatenate([s0_3[:, i] if unknown[k] else [float(np.mean(s0_3[:, i]))] for i, k in enumerate(groups)])
    objective += st.scale_prior * ca.sumsqr(S - ca.DM(s0))
    x = ca.vertcat(ca.vec(Q), S, ca.vec(C))
    by_name = {c.name: c for c in generic.coordinates}
    independent = [by_name[n] for n in generic.q_names]
    lb_q = np.array([c.default if c.locked else (c.range[0] if c.clamped else -np.inf) for c in independent])
    ub_q = np.array([c.default if c.locked else (c.range[1] if c.clamped else np.inf) for c in independent])
    lbx = np.concatenate([np.tile(lb_q, n_k), np.full(S.shape[0], 0.5), np.full(3 * n_m, -np.inf)])
    ubx = np.concatenate([np.tile(ub_q, n_k), np.full(S.shape[0], 2.0), np.full(3 * n_m, np.inf)])
    start_offsets = np.array([{m.name: m for m in start.markers}[n].offset for n in names]).T
    x0 = np.concatenate([np.asarray(start_q, dtype=float).T.ravel(order="F"), s0, start_offsets.ravel(order="F")])
    x0 = np.clip(x0, lbx, ubx)
    solver = ca.nlpsol("joint_fit", "ipopt", {"x": x, "f": objective},
                       {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": st.max_iter,
                        "ipopt.tol": st.tol})
    sol = solver(x0=x0, lbx=lbx, ubx=ubx)
    stats = solver.stats()
    if not stats.get("success", False) and stats.get("return_status") not in ("Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded"):
        raise SolverError(f"subject fit: IPOPT {stats.get('return_status')}")
    xs = np.asarray(sol["x"]).ravel()
    q = xs[: n_q * n_k].reshape(n_k, n_q)
    n_s = S.shape[0]
    s_fit = np.asarray(ca.Function("s3", [S], [S3])(xs[n_q * n_k: n_q * n_k + n_s]))  # (3, n_g)
    offsets = xs[n_q * n_k + n_s:].reshape(n_m, 3)
    factors = {b: s_fit[:, i].copy() for i, bodies in enumerate(groups.values()) for b in bodies}
    subject = scale_model(generic, factors, mass=sum(b.mass for b in start.bodies) or None, name=start.name)
    subject = subject.with_markers([replace(m, offset=offsets[i]) for i, m in enumerate(subject.markers)])
    n_obs = float(seen[:, 0, :][:, w > 0].sum())

    def rms(qs: NDArray, s_vals: NDArray, c_vals: NDArray) -> float:
        total = 0.0
        for k in range(n_k):
            d = np.asarray(fk(qs[k], s_vals, c_vals)) - y[k]
            total += float(np.nansum((d**2)[:, w > 0]))
        return float(np.sqrt(total / max(n_obs, 1.0))) * 1e3

    return JointFit(
        model=subject, factors=factors, frames=tuple(int(f) for f in frames), q=q,
        marker_rms_mm=rms(q, s_fit, offsets.T), start_marker_rms_mm=rms(np.asarray(start_q), s0_3, start_offsets),
        iterations=int(stats.get("iter_count", 0)), status=str(stats.get("return_status")), groups=groups,
    )
