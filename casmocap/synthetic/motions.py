"""Seeded postures and smooth motions of any model, and the markers they produce.

Motions are :class:`~casmocap.motion.Motion` objects over a model's independent coordinates
(:attr:`Model.q_names`), always within the joint limits and smooth:

- :func:`random_posture` draws postures uniformly inside the limits (any model);
- :func:`smooth_motion` sums a few low-frequency sinusoids around the default posture (any model),
  with bounds on value, velocity and acceleration stated in its docstring.

:func:`markers_from_motion` turns a motion into marker trajectories through
:class:`~casmocap.kinematics.Kinematics` in one vectorised call.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from casmocap.fk import markers_along_motion
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion


def _box(model: Model, margin: float, translation_spread_m: float) -> tuple[NDArray, NDArray]:
    """(lower, upper) (n_q,) for generation: ranges shrunk by ``margin`` of their span, locked
    coordinates at their default, translations within ``translation_spread_m`` of the default."""
    lo, hi = np.empty(model.n_q), np.empty(model.n_q)
    for i, name in enumerate(model.q_names):
        c = model.coordinate(name)
        a, b = c.range
        if not c.is_rotational:
            a, b = (
                max(a, c.default - translation_spread_m),
                min(b, c.default + translation_spread_m),
            )
        if not (np.isfinite(a) and np.isfinite(b)):
            a, b = c.default - 1.0, c.default + 1.0  # an unbounded coordinate: 1 unit around it
        if c.locked:
            a = b = c.default
        lo[i], hi[i] = a + margin * (b - a), b - margin * (b - a)
    return lo, hi


def random_posture(
    model: Model,
    rng: np.random.Generator,
    *,
    n: int | None = None,
    margin: float = 0.05,
    translation_spread_m: float = 0.5,
) -> NDArray[np.float64]:
    """Postures drawn uniformly inside the joint limits.

    Args:
        model: any model.
        rng: the random generator (seed it for reproducible postures).
        n: number of postures; ``None`` for one.
        margin: fraction of each range kept free at both ends.
        translation_spread_m: translations are drawn within this distance [m] of their default.

    Returns:
        q (n_q,) or (n, n_q) [rad, m]; locked coordinates at their default.
    """
    lo, hi = _box(model, margin, translation_spread_m)
    shape = (model.n_q,) if n is None else (n, model.n_q)
    return lo + (hi - lo) * rng.random(shape)


def _times(n_frames: int, rate: float) -> NDArray[np.float64]:
    if n_frames < 1 or not rate > 0:
        raise ValueError(f"need n_frames >= 1 and rate > 0 Hz, got {n_frames} and {rate}")
    return np.arange(n_frames) / rate


def smooth_motion(
    model: Model,
    n_frames: int,
    rate: float,
    rng: np.random.Generator,
    *,
    amplitude: float = 0.3,
    translation_amplitude_m: float = 0.1,
    max_frequency_hz: float = 1.0,
    n_components: int = 4,
    margin: float = 0.05,
) -> Motion:
    """A smooth random motion of any model: sums of sinusoids around the default posture.

    Each coordinate is ``q_i(t) = c_i + a_i s_i(t)`` where ``s_i`` is a sum of ``n_components``
    sinusoids of random frequency in ``[0.1, 1] * max_frequency_hz`` and phase, normalised so that
    ``|s_i| <= 1``. The amplitude ``a_i`` is ``amplitude`` [rad] (``translation_amplitude_m`` [m]
    for translations), reduced to fit half the range shrunk by ``margin``; the centre ``c_i`` is the
    default moved inside far enough for the motion to stay in range. Hence, for all t:
    ``|q_i - c_i| <= a_i``, ``|dq_i/dt| <= 2 pi f a_i`` and ``|d2q_i/dt2| <= (2 pi f)^2 a_i`` with
    ``f = max_frequency_hz``.

    Returns:
        Motion over ``model.q_names``, times ``k / rate`` [s].
    """
    times = _times(n_frames, rate)
    lo, hi = _box(model, margin, np.inf)
    amp = np.array([amplitude if model.coordinate(n).is_rotational else translation_amplitude_m
                    for n in model.q_names])  # fmt: skip
    amp = np.minimum(amp, (hi - lo) / 2.0)
    centre = np.clip(model.default_q(), lo + amp, hi - amp)
    weights = rng.uniform(0.5, 1.0, (n_components, model.n_q))
    freqs = rng.uniform(0.1, 1.0, (n_components, model.n_q)) * max_frequency_hz
    phases = rng.uniform(0.0, 2.0 * np.pi, (n_components, model.n_q))
    waves = np.sin(2.0 * np.pi * freqs[None] * times[:, None, None] + phases[None])
    signal = (weights[None] * waves).sum(axis=1) / weights.sum(axis=0)
    return Motion(model.q_names, times, centre + amp * signal)


def markers_from_motion(
    model: Model, motion: Motion, kinematics: Kinematics | None = None
) -> MarkerTrajectories:
    """Marker trajectories [m] of a model moved along a motion (all frames in one call).

    The same as :func:`casmocap.fk.markers_along_motion`, with the motion's sampling rate.

    Raises:
        CoordinateError: the motion lacks one of the model's unlocked independent coordinates.
    """
    traj = markers_along_motion(model, motion, kinematics)
    rate = 1.0 / float(np.median(np.diff(motion.times))) if motion.n_frames > 1 else None
    return MarkerTrajectories(traj.names, traj.times, traj.positions, rate=rate)
