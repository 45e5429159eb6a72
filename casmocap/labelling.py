"""Labelling markers from the skeleton: swapped labels undone, lost labels given back.

Frame by frame, the skeleton's posture on the previous frames predicts where every model marker
is (the last solved posture, extrapolated by its velocity); the frame's points are assigned to the
predicted markers by minimum total distance (the linear assignment problem, solved by
:func:`scipy.optimize.linear_sum_assignment`), a pairing farther apart than ``gate_m`` being
forbidden (the marker is then missing on that frame, the point left unassigned); the frame is then
solved with the markers so labelled (:class:`casmocap.Tracker`), which gives the next prediction
(plus each marker's last residual, in the world frame: a marker the model fits poorly is
predicted where it actually sits). A marker seen on the previous frames is predicted by its own
motion instead (constant velocity): on real data, a posture solved with some markers missing can
move more than the markers do.
A marker hidden for a while is predicted all the same and is taken back when it reappears within
the gate.

The first frame's labels must be right (a labelled trial whose labels went wrong later, e.g. a
swap), or a starting posture must be given; or, for data whose labels mean nothing (an unlabelled
C3D's ``*12`` points), the first frame is labelled from nothing by :func:`initial_labels`: the
default posture turned about the up axis to several headings, each matched to the points and
solved, then matched again with tighter gates (an iterative closest point over the skeleton). A
frame on which the assignment changed the file's labels is reported, with the labels it changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from casmocap.errors import MarkerError
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.spatial import axis_vector, rotation_about_axis

#: a point farther than this from a marker's predicted place is not that marker [m]
GATE_M = 0.05
#: a marker's offset from the model is learnt only when it moves by less than this per frame [m]
OFFSET_STEP_M = 0.01
EXTRAPOLATE = True


def _gated_assignment(predicted: NDArray, points: NDArray, seen: NDArray[np.intp], gate_m: float) -> dict[int, int]:
    """Marker (row of ``predicted``) -> point (index into ``points``, among ``seen``) by minimum
    total distance, no pair farther apart than ``gate_m`` (the marker is then left without one)."""
    cost = np.linalg.norm(predicted[:, None, :] - points[None, seen, :], axis=2)
    big = 1e6
    cost = np.where(cost <= gate_m, cost, big)
    r, c = linear_sum_assignment(cost)
    return {int(i): int(seen[j]) for i, j in zip(r, c) if cost[i, j] < big}


@dataclass(frozen=True)
class Labelling:
    """Markers labelled from the skeleton.

    Attributes:
        trajectories: the trial with the markers relabelled (the model's markers that the data
            had, in the data's order).
        changed: per frame, the labels the assignment changed, as (new label, the point's label
            in the file) pairs.
        unassigned: per frame, the labels of the points no marker took (outside every gate).
        q: (n_frames, n_q) the postures solved on the way.
    """

    trajectories: MarkerTrajectories
    changed: tuple[tuple[tuple[str, str], ...], ...]
    unassigned: tuple[tuple[str, ...], ...]
    q: NDArray[np.float64]

    @property
    def frames_changed(self) -> list[int]:
        return [i for i, c in enumerate(self.changed) if c]


def relabel(
    model: Model, trajectories: MarkerTrajectories, *, gate_m: float = GATE_M, q_initial: ArrayLike | None = None,
    unlabelled: bool = False,
) -> Labelling:
    """Relabel a trial's markers frame by frame from the skeleton's prediction (module docstring).

    Args:
        trajectories: the trial; its labels are trusted on the first frame only (unless
            ``q_initial`` gives the starting posture), later labels only name the points.
        gate_m: the gate [m].
        unlabelled: the data's labels mean nothing (the ``*12`` points of an unlabelled C3D, a
            trial whose labels were removed): every point is a candidate for every model marker,
            and the first frame with at least 4 points is labelled from nothing
            (:func:`initial_labels`). The result's columns are the model's markers.

    Raises:
        MarkerError: no marker of the model in the data (labelled), or no skeleton found.
    """
    from casmocap.tracker import Tracker

    if unlabelled:
        names = list(model.marker_names)
        data = trajectories.positions  # (n_frames, n_points, 3): any points, in the file's order
        point_names = list(trajectories.names)
    else:
        names = [m for m in model.marker_names if m in trajectories.names]
        if not names:
            raise MarkerError(f"{trajectories.source or 'marker data'}: no marker of model '{model.name}' in the data",
                              markers=())
        data = trajectories.select(tuple(names)).positions  # (n_frames, k, 3)
        point_names = names
    tracker = Tracker(model, rate_hz=trajectories.rate or 100.0)
    order = [tracker.marker_names.index(n) for n in names]  # data column -> tracker column
    kin = Kinematics(model)
    rows = np.array([model.marker_names.index(n) for n in names])
    if q_initial is not None:
        tracker.reset(q_initial)
    out = np.full((len(data), len(names), 3), np.nan)
    changed: list[tuple[tuple[str, str], ...]] = []
    unassigned: list[tuple[str, ...]] = []
    qs = np.zeros((len(data), model.n_q))
    history: list[NDArray] = [] if q_initial is None else [np.asarray(q_initial, dtype=float)]
    # each marker's own offset from the model (its last residual): a marker the model does not fit
    # well (a subject's acromion on a rigid torso) is predicted where it sits, not where the model
    # would put it
    offset = np.zeros((len(names), 3))
    last = np.full((2, len(names), 3), np.nan)  # each marker's positions on the two previous frames
    for f in range(len(data)):
        points = data[f]
        seen = np.flatnonzero(np.isfinite(points).all(axis=1))
        assign: dict[int, int]
        if not history and unlabelled:  # the first frame that can carry a skeleton: from nothing
            if len(seen) < 4:
                changed.append(())
                unassigned.append(tuple(point_names[j] for j in seen))
                continue
            first = initial_labels(model, points, tuple(names))
            assign = first.assignment
            tracker.reset(first.q)
        elif not history:  # the first frame: its labels as given
            assign = {int(j): int(j) for j in seen}
        else:
            q_pred = history[-1] if (len(history) < 2 or not EXTRAPOLATE) else 2 * history[-1] - history[-2]
            predicted = kin.markers(q_pred)[rows] + offset  # (k, 3) in data order
            # a marker seen on the previous frame is followed by its own motion (constant
            # velocity when seen on the two previous frames): a posture solved on real data moves
            # by more than the markers do when some drop out; the skeleton re-acquires the others
            seen1 = np.isfinite(last[1]).all(axis=1)
            seen2 = seen1 & np.isfinite(last[0]).all(axis=1)
            predicted[seen1] = last[1][seen1]
            predicted[seen2] = 2 * last[1][seen2] - last[0][seen2]
            assign = _gated_assignment(predicted, points, seen, gate_m)
        labelled = np.full((len(names), 3), np.nan)
        for marker, point in assign.items():
            labelled[marker] = points[point]
        out[f] = labelled
        last = np.stack([last[1], labelled])
        changed.append(tuple((names[m], point_names[p]) for m, p in assign.items() if names[m] != point_names[p]))
        taken = set(assign.values())
        unassigned.append(tuple(point_names[j] for j in seen if j not in taken))
        row = np.full((len(tracker.marker_names), 3), np.nan)
        row[order] = labelled
        result = tracker.update(row)
        qs[f] = result.q
        if result.success:
            fitted = kin.markers(result.q)[rows]
            have = np.isfinite(labelled).all(axis=1)
            new = labelled - fitted
            # an offset changes slowly (skin motion); a jump is a wrong pairing or an outlier, and
            # is not learnt (it would carry the mistake into the next frames)
            steady = have & ((f == 0) | (np.linalg.norm(new - offset, axis=1) < OFFSET_STEP_M))
            offset[steady] = new[steady]
            history = [*history, np.asarray(result.q, dtype=float)][-2:]
    labelled_traj = MarkerTrajectories(tuple(names), trajectories.times, out, trajectories.source, trajectories.rate)
    return Labelling(labelled_traj, tuple(changed), tuple(unassigned), qs)


#: yaw angles (about the model's up axis) tried for a skeleton in an unlabelled cloud [deg]
YAWS_DEG = tuple(range(0, 360, 30))
#: the gates of the successive assignments of :func:`initial_labels` [m]: loose while the posture
#: is the default one, tight once solved
INITIAL_GATES_M = (0.5, 0.2, 0.1, GATE_M)
#: starts refined after the first assignment (the others are dropped)
REFINED_STARTS = 3
#: further rounds at the last gate (assignment and solve again, as the posture settles)
FINAL_ROUNDS = 2


@dataclass(frozen=True)
class InitialLabels:
    """A skeleton found in one frame's unlabelled points.

    Attributes:
        assignment: model marker (index into ``names``) -> point (index into the frame's points).
        q: the posture solved with those labels.
        rms_mm: the labelled points' RMS distance from their model markers there [mm].
        names: the model markers considered.
    """

    assignment: dict[int, int]
    q: NDArray[np.float64]
    rms_mm: float
    names: tuple[str, ...]


def initial_labels(model: Model, points: ArrayLike, names: tuple[str, ...] | None = None) -> InitialLabels:
    """Label one frame's unlabelled points with the model's markers, from nothing.

    The model in its default posture is turned about the world's up axis to each of
    :data:`YAWS_DEG` and put on the points' centroid; its markers take the points by minimum total
    distance (linear assignment, loose gate); the frame is solved with those labels (a root fit,
    then the markers' level) and the points assigned again, with tighter gates
    (:data:`INITIAL_GATES_M`): an iterative closest point over the skeleton rather than over a
    rigid shape. The start whose last solve leaves the smallest RMS, counting every marker left
    without a point at the last gate, wins. Assumes the subject stands or walks roughly upright
    along the model's up axis (a lab's usual first frame); a mirror-image subject is told apart
    by the solve, not by the start.

    Raises:
        MarkerError: fewer than 4 finite points, or no marker.
    """
    from casmocap.hierarchy import single_level
    from casmocap.reconstruct import FrameState, TrialReconstructor

    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    seen = np.flatnonzero(np.isfinite(pts).all(axis=1))
    names = tuple(names if names is not None else model.marker_names)
    if len(seen) < 4 or not names:
        raise MarkerError(f"a skeleton needs at least 4 points and some markers to label them "
                          f"(got {len(seen)} points, {len(names)} markers)", markers=())
    rows = np.array([model.marker_names.index(n) for n in names])
    kin = Kinematics(model)
    rest = kin.markers(model.default_q())[rows]
    centre = pts[seen].mean(axis=0)
    driver = TrialReconstructor(model, single_level(model, names), check_plausibility=False)

    def assign_and_solve(predicted: NDArray, gate: float, q: NDArray | None) -> tuple[dict[int, int], NDArray | None]:
        assign = _gated_assignment(predicted, pts, seen, gate)
        if len(assign) < 4:
            return assign, None
        row = np.full((len(model.marker_names), 3), np.nan)
        for a, b in assign.items():
            row[rows[a]] = pts[b]
        driver.reset()
        result, _ = driver.step(FrameState(q), 0, 0.0, row)
        return assign, np.asarray(result.q, dtype=float)

    def score(assign: dict[int, int], q: NDArray) -> tuple[float, float]:
        """(RMS counting a marker without a point as a gate's distance, RMS of the labelled)."""
        predicted = kin.markers(q)[rows]
        err = np.array([np.linalg.norm(predicted[a] - pts[b]) for a, b in assign.items()])
        missing = len(names) - len(assign)
        return float(np.sqrt((np.sum(err**2) + missing * GATE_M**2) / len(names))), float(np.sqrt(np.mean(err**2)))

    # every start solved once at the loosest gate; the best few refined with the tighter gates
    starts = []
    for yaw in YAWS_DEG:
        r = rotation_about_axis(axis_vector(model.up_axis), np.radians(yaw))
        assign0, q0 = assign_and_solve((rest - rest.mean(axis=0)) @ r.T + centre, INITIAL_GATES_M[0], None)
        if q0 is not None:
            starts.append((score(assign0, q0)[0], q0))
    best: InitialLabels | None = None
    best_score = np.inf
    for _, q_start in sorted(starts, key=lambda s: s[0])[:REFINED_STARTS]:
        q: NDArray | None = q_start
        assign: dict[int, int] = {}
        for gate in (*INITIAL_GATES_M[1:], *(INITIAL_GATES_M[-1],) * FINAL_ROUNDS):
            assert q is not None
            assign, q = assign_and_solve(kin.markers(q)[rows], gate, q)
            if q is None:
                break
        if q is None:
            continue
        total, rms = score(assign, q)
        if total < best_score:
            best_score = total
            best = InitialLabels(assign, q, rms * 1e3, names)
    if best is None:
        raise MarkerError("no skeleton found in the points: fewer than 4 of them near the model's markers at any start",
                          markers=())
    return best
