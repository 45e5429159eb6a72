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
swap), or a starting posture must be given: this does not find a skeleton in an unlabelled cloud
from nothing. A frame on which the assignment changed the file's labels is reported, with the
labels it changed.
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

#: a point farther than this from a marker's predicted place is not that marker [m]
GATE_M = 0.05
#: a marker's offset from the model is learnt only when it moves by less than this per frame [m]
OFFSET_STEP_M = 0.01
EXTRAPOLATE = True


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
) -> Labelling:
    """Relabel a trial's markers frame by frame from the skeleton's prediction (module docstring).

    Args:
        trajectories: the trial; its labels are trusted on the first frame only (unless
            ``q_initial`` gives the starting posture), later labels only name the points.
        gate_m: the gate [m].

    Raises:
        MarkerError: no marker of the model in the data.
    """
    from casmocap.tracker import Tracker

    names = [m for m in model.marker_names if m in trajectories.names]
    if not names:
        raise MarkerError(f"{trajectories.source or 'marker data'}: no marker of model '{model.name}' in the data",
                          markers=())
    data = trajectories.select(tuple(names)).positions  # (n_frames, k, 3)
    tracker = Tracker(model, rate_hz=trajectories.rate or 100.0)
    order = [tracker.marker_names.index(n) for n in names]  # data column -> tracker column
    kin = Kinematics(model)
    rows = np.array([model.marker_names.index(n) for n in names])
    if q_initial is not None:
        tracker.reset(q_initial)
    out = np.full_like(data, np.nan)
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
        if not history:  # the first frame: its labels as given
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
            cost = np.linalg.norm(predicted[:, None, :] - points[None, seen, :], axis=2)
            big = 1e6
            cost = np.where(cost <= gate_m, cost, big)
            r, c = linear_sum_assignment(cost)
            assign = {int(i): int(seen[j]) for i, j in zip(r, c) if cost[i, j] < big}
        labelled = np.full_like(points, np.nan)
        for marker, point in assign.items():
            labelled[marker] = points[point]
        out[f] = labelled
        last = np.stack([last[1], labelled])
        changed.append(tuple((names[m], names[p]) for m, p in assign.items() if m != p))
        taken = set(assign.values())
        unassigned.append(tuple(names[j] for j in seen if j not in taken))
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
