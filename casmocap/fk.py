"""Forward kinematics along a motion: the marker trajectories a model would produce.

This is a user feature (``casmocap fk``) and the oracle of the model import: moving an imported
model along a reference motion must reproduce the reference markers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import CoordinateError
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion


def q_from_motion(model: Model, motion: Motion) -> NDArray[np.float64]:
    """(n_frames, n_q) independent coordinates from a motion's columns (SI units).

    Locked coordinates absent from the motion take their default value.

    Raises:
        CoordinateError: an unlocked independent coordinate has no column.
    """
    q = np.tile(model.default_q(), (motion.n_frames, 1))
    absent = []
    for i, name in enumerate(model.q_names):
        if name in motion.names:
            q[:, i] = motion.column(name)
        elif not model.coordinate(name).locked:
            absent.append(name)
    if absent:
        raise CoordinateError(
            f"{motion.source or 'motion'}: no column for coordinates {absent} of model "
            f"'{model.name}'; give a motion with every unlocked coordinate",
            coordinate=absent[0],
        )
    return q


def markers_along_motion(model: Model, motion: Motion, kinematics: Kinematics | None = None) -> MarkerTrajectories:
    """Model marker positions [m] at every frame of ``motion`` (one vectorised evaluation)."""
    kin = kinematics or Kinematics(model)
    q = q_from_motion(model, motion)
    positions = kin.markers(q) if motion.n_frames else np.zeros((0, len(model.markers), 3))
    return MarkerTrajectories(model.marker_names, motion.times, positions, None)
