"""Checks that the marker data and the model describe the same thing, before the solve.

Two mistakes a solver cannot see (it fits the wrong data as well as it can and reports success):

- **units**: the distances between markers that ride on one body are rigid and known from the
  model; in the data they come out 10, 100 or 1000 times larger or smaller when the file's unit
  is wrong (millimetres read as metres, or centimetres as millimetres). A ratio near a power of
  ten is refused with the likely unit (:class:`casmocap.errors.UnitsError`); any other ratio far
  from 1 is noted (another subject, another model).
- **axes**: the model's up axis against the data's, found from the markers themselves: the
  markers high on the model (head, shoulders) are above those low on it (feet) in an upright
  posture, so the mean vector from the low to the high markers over the trial points up. When it
  points along another axis of the file, the data are flagged ``axes_suspected`` with the axes
  string that would bring that axis up (:mod:`casmocap.io.axes`). A trial lying down would be
  flagged too: it is a suspicion stated, not a refusal.
"""

from __future__ import annotations

import warnings

import numpy as np

from casmocap._arrays import median, quantile
from casmocap.errors import UnitsError
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories

#: a body-distance ratio within this factor of 10**k (k = +-1, 2, 3) is a unit mistake
UNIT_TOLERANCE = 2.0
#: ratios outside [1 / OTHER_SIZE, OTHER_SIZE] (and not a unit mistake) are noted
OTHER_SIZE = 1.6
#: the up direction found must make at least this cosine with a file axis to suggest it
AXIS_COSINE = 0.8


def _same_body_pairs(model: Model, names: tuple[str, ...], kin: Kinematics | None = None,
                     ) -> list[tuple[int, int, int, int, float]]:
    """(data i, data j, model i, model j, model distance) of marker pairs on one body."""
    at = (kin or Kinematics(model)).markers(model.default_q())
    out = []
    index = {m: k for k, m in enumerate(model.marker_names)}
    by_body: dict[str, list[str]] = {}
    for m in model.markers:
        if m.name in names:
            by_body.setdefault(m.body, []).append(m.name)
    for markers in by_body.values():
        for a in range(len(markers)):
            for b in range(a + 1, len(markers)):
                d = float(np.linalg.norm(at[index[markers[a]]] - at[index[markers[b]]]))
                if d > 0.02:  # close pairs carry their placement error more than their length
                    out.append((names.index(markers[a]), names.index(markers[b]), index[markers[a]], index[markers[b]], d))
    return out


def size_ratio(model: Model, trajectories: MarkerTrajectories, kin: Kinematics | None = None) -> float | None:
    """Median ratio of same-body marker distances in the data to the model's (None when no pair)."""
    pairs = _same_body_pairs(model, trajectories.names, kin)
    ratios = []
    for i, j, _, _, d in pairs:
        dd = np.linalg.norm(trajectories.positions[:, i] - trajectories.positions[:, j], axis=1)
        dd = dd[np.isfinite(dd)]
        if dd.size:
            ratios.append(median(dd) / d)
    return median(ratios) if ratios else None


def check_units(model: Model, trajectories: MarkerTrajectories, kin: Kinematics | None = None) -> list[str]:
    """Refuse a unit mistake; return notes for other size mismatches.

    Raises:
        UnitsError: the markers' body distances are 10, 100 or 1000 times the model's (or a
            tenth, hundredth, thousandth), naming the file and the likely unit.
    """
    ratio = size_ratio(model, trajectories, kin)
    if ratio is None or not np.isfinite(ratio) or ratio <= 0:
        return []
    likely = {1000.0: ("millimetres read as metres", "mm"), 100.0: ("centimetres read as metres", "cm"),
              10.0: ("millimetres read as centimetres", "mm"), 0.1: ("centimetres read as millimetres", "cm"),
              0.01: ("metres read as centimetres", "m"), 0.001: ("metres read as millimetres", "m")}
    for power, (what, unit) in likely.items():
        if power / UNIT_TOLERANCE < ratio < power * UNIT_TOLERANCE:
            raise UnitsError(trajectories.source or "marker data",
                             f"distances between markers of one body are {ratio:.3g} times the model's "
                             f"'{model.name}': a unit mistake, likely {what}; give the unit the numbers are in "
                             f"(e.g. casmocap ik --units {unit})")
    if not 1 / OTHER_SIZE < ratio < OTHER_SIZE:
        return [f"the markers' body distances are {ratio:.2f} times the model's: is it this subject's model?"]
    return []


def suspected_axes(model: Model, trajectories: MarkerTrajectories, kin: Kinematics | None = None) -> str | None:
    """The axes string that would turn the data's up direction into the model's, when the data's
    up direction is another axis; None when it agrees (or cannot be told)."""
    names = [m for m in model.marker_names if m in trajectories.names]
    if len(names) < 4:
        return None
    at = (kin or Kinematics(model)).markers(model.default_q())
    up_index = "xyz".index(model.up_axis)
    heights = np.array([at[model.marker_names.index(m)][up_index] for m in names])
    lo, hi = quantile(heights, 0.25), quantile(heights, 0.75)
    if hi - lo < 0.1:  # a model without height spread (a hand, a single limb) tells nothing
        return None
    cols = [trajectories.names.index(m) for m in names]
    pos = trajectories.positions[:, cols]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames that see no low or no high marker
        low = np.nanmean(np.where((heights <= lo)[None, :, None], pos, np.nan), axis=1)
        high = np.nanmean(np.where((heights >= hi)[None, :, None], pos, np.nan), axis=1)
        v = np.nanmean(high - low, axis=0)
    if not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        return None
    v = v / np.linalg.norm(v)
    axis = int(np.argmax(np.abs(v)))
    if abs(v[axis]) < AXIS_COSINE:
        return None
    sign = 1 if v[axis] > 0 else -1
    if axis == up_index and sign > 0:
        return None
    # a rotation taking file axis `axis` (signed) to the world's up axis: choose the world's
    # axes as a cyclic (right-handed) permutation of the file's with that axis in the up slot
    letters = "XYZ"
    shift = (axis - up_index) % 3
    perm = [(k + shift) % 3 for k in range(3)]  # world k <- file perm[k]
    signs = [1, 1, 1]
    if sign < 0:  # upside down: reverse the up axis and one other to keep a rotation
        signs[up_index] = -1
        signs[(up_index + 1) % 3] = -1
    return "".join(("-" if s < 0 else "") + letters[p] for p, s in zip(perm, signs))
