"""Ground truth for tests and benchmarks: seeded motions, markers from forward kinematics, faults.

Motions are :class:`~casmocap.motion.Motion` objects over a model's independent coordinates
(:attr:`Model.q_names`), always within the joint limits and smooth:

- :func:`random_posture` draws postures uniformly inside the limits (any model);
- :func:`smooth_motion` sums a few low-frequency sinusoids around the default posture (any model),
  with bounds on value, velocity and acceleration stated in its docstring;
- :func:`walking`, :func:`reaching` and :func:`squatting` drive the coordinates of the built-in
  human (:func:`casmocap.model.human`), with the feet kept on the floor.

:func:`markers_from_motion` turns a motion into marker trajectories through
:class:`~casmocap.kinematics.Kinematics` in one vectorised call. The fault injectors are pure
functions: each returns new trajectories and a :class:`Fault`, the record of what it changed, which
is the ground truth a detector or a robust solver is scored against.

The modules: :mod:`~casmocap.synthetic.motions` (postures and generic motions, markers from a
motion), :mod:`~casmocap.synthetic.activities` (the built-in human's activities and their gait
tables), :mod:`~casmocap.synthetic.faults` (the fault injectors).
"""

from __future__ import annotations

from casmocap.synthetic.activities import Keys, reaching, squatting, walking
from casmocap.synthetic.faults import (
    GHOST_PREFIX,
    Fault,
    FaultKind,
    add_gap,
    add_ghosts,
    add_noise,
    drop_bursts,
    drop_random,
    permute_axes,
    scale_units,
    swap_markers,
)
from casmocap.synthetic.motions import markers_from_motion, random_posture, smooth_motion

__all__ = [
    "GHOST_PREFIX",
    "Fault",
    "FaultKind",
    "Keys",
    "add_gap",
    "add_ghosts",
    "add_noise",
    "drop_bursts",
    "drop_random",
    "markers_from_motion",
    "permute_axes",
    "random_posture",
    "reaching",
    "scale_units",
    "smooth_motion",
    "squatting",
    "swap_markers",
    "walking",
]
