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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from casmocap.errors import CoordinateError, MarkerError
from casmocap.fk import markers_along_motion
from casmocap.kinematics import Kinematics
from casmocap.model.human import FOOT_MARKERS, human
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion

#: Name prefix of unlabelled ghost markers (as Vicon writes unlabelled trajectories: ``*12``).
GHOST_PREFIX = "*"
_DEG = np.pi / 180.0


# -- postures and generic motions ---------------------------------------------------------------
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


# -- activities of the built-in human -----------------------------------------------------------
Keys = tuple[tuple[float, float], ...]  # (phase in [0, 1], value [deg]) of a periodic curve


def _periodic(keys: Keys) -> CubicSpline:
    """Periodic cubic spline (continuous up to the second derivative) through (phase, value [deg])
    keys over one cycle."""
    x, y = np.array(keys).T
    return CubicSpline(x, y * _DEG, bc_type="periodic")


# Sagittal gait curves (degrees over one stride from heel strike), shaped after the normative
# curves of Winter (2009, Biomechanics and Motor Control of Human Movement, 4th ed., ch. 1) and
# Perry & Burnfield (2010, Gait Analysis, 2nd ed.), rounded.
# fmt: off
_GAIT: Mapping[str, Keys] = MappingProxyType({
    "hip_flexion": ((0, 30), (0.12, 27), (0.5, -10), (0.62, 0), (0.85, 35), (1, 30)),
    "knee_angle": ((0, 3), (0.15, 18), (0.4, 4), (0.6, 40), (0.72, 66), (0.88, 28), (1, 3)),
    "ankle_angle": ((0, 0), (0.07, -5), (0.3, 5), (0.45, 9), (0.52, 6), (0.62, -13), (0.72, -5),
                    (0.85, 1), (1, 0)),
    "mtp_angle": ((0, 0), (0.35, 3), (0.55, 25), (0.65, 15), (0.75, 0), (1, 0)),
    "hip_adduction": ((0, 2), (0.15, 6), (0.5, -2), (0.7, -6), (0.9, 0), (1, 2)),
    "hip_rotation": ((0, 3), (0.25, 0), (0.5, -3), (0.75, 0), (1, 3)),
    "subtalar_angle": ((0, 2), (0.2, -3), (0.5, 0), (0.75, 3), (1, 2)),
    "arm_flex": ((0, -13), (0.5, 17), (1, -13)),  # opposite to the hip of the same side
    "elbow_flex": ((0, 10), (0.5, 30), (1, 10)),
})
_PELVIS_GAIT: Mapping[str, Keys] = MappingProxyType({  # phase from the right heel strike
    "pelvis_tilt": ((0, 1.5), (0.25, -1.5), (0.5, 1.5), (0.75, -1.5), (1, 1.5)),
    "pelvis_list": ((0, 0), (0.1, -4), (0.35, 0), (0.6, 4), (0.85, 0), (1, 0)),
    "pelvis_rotation": ((0, 5), (0.25, 0), (0.5, -5), (0.75, 0), (1, 5)),
    "thoracic_rotation": ((0, -4), (0.25, 0), (0.5, 4), (0.75, 0), (1, -4)),
})
# fmt: on


def _require(model: Model, names: list[str], activity: str) -> None:
    missing = [n for n in names if n not in model.q_names]
    if missing:
        raise CoordinateError(
            f"{activity} drives the built-in human's coordinates; model '{model.name}' lacks "
            f"{missing}: use casmocap.model.human() or a model with these coordinates",
            coordinate=missing[0],
        )


def _ground_feet(
    model: Model, q: NDArray[np.float64], rate: float, horizontal: bool
) -> NDArray[np.float64]:
    """Shift the root so that the lowest foot marker stands where it does in the default posture.

    The lowest height is a soft minimum (1 cm temperature) smoothed over 30 ms (Gaussian), so the
    shift has no kink when the support passes from heel to toe or from foot to foot. With
    ``horizontal``, the mid-point of the foot markers also keeps its default x and z.
    """
    feet = [i for i, m in enumerate(model.marker_names) if m in FOOT_MARKERS]
    if not feet:
        return q
    kin = Kinematics(model)
    rest = kin.markers(model.default_q())[feet]
    now = kin.markers(q)[:, feet]  # (n_frames, n_feet, 3)
    tau = 0.01
    drop = now[:, :, 1] - rest[None, :, 1]
    floor = drop.min(axis=1)
    lowest = floor - tau * np.log(np.exp(-(drop - floor[:, None]) / tau).sum(axis=1))
    out = q.copy()
    out[:, model.q_index("pelvis_ty")] -= gaussian_filter1d(lowest, 0.03 * rate, mode="nearest")
    if horizontal:
        shift = now.mean(axis=1) - rest.mean(axis=0)
        out[:, model.q_index("pelvis_tx")] -= shift[:, 0]
        out[:, model.q_index("pelvis_tz")] -= shift[:, 2]
    return out


def _clip(model: Model, q: NDArray[np.float64]) -> NDArray[np.float64]:
    lo, hi = model.q_bounds()
    return np.clip(q, lo, hi)


def walking(
    model: Model | None = None,
    n_frames: int = 200,
    rate: float = 100.0,
    speed: float = 1.3,
    rng: np.random.Generator | None = None,
    *,
    variability: float = 0.1,
) -> Motion:
    """Level walking along +X at ``speed`` [m/s], legs half a stride apart, arms swinging.

    The stride length is 1.5 hip heights (1.4 m for the 1.75 m human); each joint's curve gets a
    random amplitude factor in ``1 +- variability`` and the stride a random starting phase. The
    pelvis height follows the feet: the lowest foot marker stays at its standing height. As for
    :func:`reaching` and :func:`squatting`, ``model=None`` is :func:`casmocap.model.human` and
    ``rng=None`` a generator seeded with 0.

    Raises:
        CoordinateError: the model lacks a coordinate of the built-in human that walking drives.
    """
    model = human() if model is None else model
    rng = np.random.default_rng(0) if rng is None else rng
    names = [f"{c}{s}" for c in _GAIT for s in ("_r", "_l")] + list(_PELVIS_GAIT)
    _require(model, [*names, "pelvis_tx", "pelvis_ty"], "walking()")
    times = _times(n_frames, rate)
    stride = 1.5 * model.coordinate("pelvis_ty").default
    phase = rng.random() + times * speed / stride
    q = np.tile(model.default_q(), (n_frames, 1))
    for base, keys in _GAIT.items():
        curve = _periodic(keys)
        for side, offset in (("_r", 0.0), ("_l", 0.5)):
            gain = 1.0 + variability * rng.uniform(-1, 1)
            q[:, model.q_index(base + side)] += gain * curve((phase + offset) % 1.0)
    for name, keys in _PELVIS_GAIT.items():
        gain = 1.0 + variability * rng.uniform(-1, 1)
        q[:, model.q_index(name)] += gain * _periodic(keys)(phase % 1.0)
    q[:, model.q_index("pelvis_tx")] += speed * times
    return Motion(
        model.q_names, times, _clip(model, _ground_feet(model, q, rate, horizontal=False))
    )


def _minimum_jerk(tau: NDArray[np.float64]) -> NDArray[np.float64]:
    """Flash & Hogan's (1985, J Neurosci 5:1688) minimum-jerk profile on [0, 1], flat outside."""
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t**2)


def _out_and_back(times: NDArray, n_moves: int) -> NDArray[np.float64]:
    """0 -> 1 -> 0 per move: 40 % of each move's time out, 20 % held, 40 % back."""
    u = times / (times[-1] + (times[1] - times[0] if len(times) > 1 else 1.0)) * n_moves
    tau = u % 1.0
    return _minimum_jerk(tau / 0.4) - _minimum_jerk((tau - 0.6) / 0.4)


def reaching(
    model: Model | None = None,
    n_frames: int = 300,
    rate: float = 100.0,
    rng: np.random.Generator | None = None,
    *,
    side: Literal["right", "left"] = "right",
    n_reaches: int = 3,
) -> Motion:
    """Standing reaches with one arm to random targets in front, with trunk lean and twist.

    Each reach moves from the default posture to a random arm and trunk posture along a
    minimum-jerk profile, holds, and returns.
    """
    model = human() if model is None else model
    rng = np.random.default_rng(0) if rng is None else rng
    s = "_r" if side == "right" else "_l"
    # fmt: off
    target_deg = {  # uniform ranges of the reach postures
        f"arm_flex{s}": (40, 110), f"arm_add{s}": (-40, 10), f"arm_rot{s}": (-20, 40),
        f"elbow_flex{s}": (10, 90), f"pro_sup{s}": (-30, 60), f"wrist_flex{s}": (-20, 20),
        f"clavicle_protraction{s}": (0, 15), f"clavicle_elevation{s}": (0, 10),
        "lumbar_extension": (-15, 0), "thoracic_extension": (-15, 0),
        "thoracic_rotation": (-10, 10), "neck_extension": (-15, 5),
    }
    # fmt: on
    _require(model, list(target_deg), "reaching()")
    times = _times(n_frames, rate)
    profile = _out_and_back(times, n_reaches)
    move = np.minimum((times / (times[-1] + 1.0 / rate) * n_reaches).astype(int), n_reaches - 1)
    q = np.tile(model.default_q(), (n_frames, 1))
    for name, (lo, hi) in target_deg.items():
        i = model.q_index(name)
        targets = rng.uniform(lo, hi, n_reaches) * _DEG
        q[:, i] += (targets[move] - q[:, i]) * profile
    return Motion(model.q_names, times, _clip(model, q))


def squatting(
    model: Model | None = None,
    n_frames: int = 300,
    rate: float = 100.0,
    rng: np.random.Generator | None = None,
    *,
    n_squats: int = 2,
) -> Motion:
    """Squats with flat feet: knees to a random 70-100 deg, the trunk leaning forward, arms raised.

    The ankles dorsiflex and the pelvis tilts forward in proportion to the knee so that the feet
    stay flat; the root is shifted so that the feet keep their place on the floor.
    """
    model = human() if model is None else model
    rng = np.random.default_rng(0) if rng is None else rng
    legs = [f"{c}{s}" for c in ("hip_flexion", "knee_angle", "ankle_angle") for s in ("_r", "_l")]
    arms = [f"arm_flex{s}" for s in ("_r", "_l")]
    _require(model, [*legs, *arms, "pelvis_tilt", "lumbar_extension", "pelvis_tx"], "squatting()")
    times = _times(n_frames, rate)
    move = np.minimum((times / (times[-1] + 1.0 / rate) * n_squats).astype(int), n_squats - 1)
    depth = rng.uniform(70.0, 100.0, n_squats)[move] * _DEG * _out_and_back(times, n_squats)
    knee, ankle, pelvis = depth, 0.18 * depth, -0.35 * depth  # pelvis leans forward
    q = np.tile(model.default_q(), (n_frames, 1))
    for s in ("_r", "_l"):
        q[:, model.q_index("knee_angle" + s)] = knee
        q[:, model.q_index("ankle_angle" + s)] = ankle
        # flat foot: pelvis tilt + hip flexion - knee + ankle = 0 in the sagittal plane
        q[:, model.q_index("hip_flexion" + s)] = knee - ankle - pelvis
        q[:, model.q_index("arm_flex" + s)] = 0.8 * depth
    q[:, model.q_index("pelvis_tilt")] = pelvis
    q[:, model.q_index("lumbar_extension")] = 0.1 * depth  # the trunk straightens a little
    return Motion(model.q_names, times, _clip(model, _ground_feet(model, q, rate, horizontal=True)))


# -- faults -------------------------------------------------------------------------------------
class FaultKind(Enum):
    """The kinds of injected faults."""

    NOISE = "noise"
    RANDOM_DROPOUT = "random_dropout"
    BURST_DROPOUT = "burst_dropout"
    GAP = "gap"
    SWAP = "swap"
    GHOST = "ghost"
    LABELLED_GHOST = "labelled_ghost"
    UNITS = "units"
    AXES = "axes"


@dataclass(frozen=True)
class Fault:
    """What one injector changed: the ground truth of the fault.

    Attributes:
        kind: the fault.
        affected: (n_frames, n_markers) samples of the returned trajectories that it changed.
        markers: the markers concerned, in the returned trajectories.
        frames: [start, end) frame range of a gap or swap.
        displacement: (n_frames, n_markers, 3) noise added [m].
        factor: the unit mistake's scale factor.
        axes: output axis k is ``signs[k] * input axis axes[k]``; ``signs`` below.
        signs: see ``axes``.
    """

    kind: FaultKind
    affected: NDArray[np.bool_]
    markers: tuple[str, ...] = ()
    frames: tuple[int, int] | None = None
    displacement: NDArray[np.float64] | None = None
    factor: float | None = None
    axes: tuple[int, int, int] | None = None
    signs: tuple[float, float, float] | None = None


def _with(
    traj: MarkerTrajectories, positions: NDArray, names: tuple[str, ...] | None = None
) -> MarkerTrajectories:
    return MarkerTrajectories(names or traj.names, traj.times, positions, traj.source, traj.rate)


def _frame_range(traj: MarkerTrajectories, start: int, end: int, what: str) -> None:
    if not 0 <= start < end <= traj.n_frames:
        raise ValueError(
            f"{what}: frames [{start}, {end}) are not inside the {traj.n_frames} frames of "
            f"{traj.source or 'the trajectories'}: give 0 <= start < end <= {traj.n_frames}"
        )


def add_noise(
    traj: MarkerTrajectories, sigma_m: float, rng: np.random.Generator
) -> tuple[MarkerTrajectories, Fault]:
    """Isotropic Gaussian noise, ``sigma_m`` [m] per axis, on the visible samples."""
    noise = rng.normal(0.0, sigma_m, traj.positions.shape)
    noise[~traj.visibility] = 0.0
    fault = Fault(FaultKind.NOISE, traj.visibility.copy(), traj.names, displacement=noise)
    return _with(traj, traj.positions + noise), fault


def _markers(traj: MarkerTrajectories, markers: tuple[str, ...] | None) -> list[int]:
    return list(range(traj.n_markers)) if markers is None else [traj.index(m) for m in markers]


def drop_random(
    traj: MarkerTrajectories,
    fraction: float,
    rng: np.random.Generator,
    markers: tuple[str, ...] | None = None,
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``round(fraction * visible)`` visible samples of ``markers`` (all), chosen at random."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"dropout fraction must be in [0, 1], got {fraction}")
    cols = _markers(traj, markers)
    candidates = np.zeros_like(traj.visibility)
    candidates[:, cols] = traj.visibility[:, cols]
    flat = np.flatnonzero(candidates)
    chosen = rng.choice(flat, size=round(fraction * len(flat)), replace=False)
    dropped = np.zeros(traj.visibility.shape, dtype=bool)
    dropped.flat[chosen] = True
    positions = traj.positions.copy()
    positions[dropped] = np.nan
    names = tuple(traj.names[c] for c in cols)
    return _with(traj, positions), Fault(FaultKind.RANDOM_DROPOUT, dropped, names)


def drop_bursts(
    traj: MarkerTrajectories,
    n_bursts: int,
    length: int,
    rng: np.random.Generator,
    markers: tuple[str, ...] | None = None,
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``n_bursts`` runs of ``length`` frames, each on a random marker of ``markers`` (all)."""
    _frame_range(traj, 0, length, "drop_bursts")
    cols = _markers(traj, markers)
    dropped = np.zeros_like(traj.visibility)
    for _ in range(n_bursts):
        start = int(rng.integers(0, traj.n_frames - length + 1))
        dropped[start : start + length, cols[int(rng.integers(len(cols)))]] = True
    dropped &= traj.visibility
    positions = traj.positions.copy()
    positions[dropped] = np.nan
    names = tuple(traj.names[c] for c in sorted(set(np.flatnonzero(dropped.any(axis=0)))))
    return _with(traj, positions), Fault(FaultKind.BURST_DROPOUT, dropped, names)


def add_gap(
    traj: MarkerTrajectories, marker: str, start: int, end: int
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``marker`` over frames [start, end)."""
    k = traj.index(marker)
    _frame_range(traj, start, end, f"add_gap on '{marker}'")
    positions = traj.positions.copy()
    positions[start:end, k] = np.nan
    affected = np.zeros_like(traj.visibility)
    affected[start:end, k] = traj.visibility[start:end, k]
    return _with(traj, positions), Fault(FaultKind.GAP, affected, (marker,), (start, end))


def swap_markers(
    traj: MarkerTrajectories, a: str, b: str, start: int, end: int
) -> tuple[MarkerTrajectories, Fault]:
    """Exchange the labels of markers ``a`` and ``b`` over frames [start, end)."""
    ia, ib = traj.index(a), traj.index(b)
    if ia == ib:
        raise MarkerError(
            f"swap_markers needs two different markers, got '{a}' twice", markers=(a,)
        )
    _frame_range(traj, start, end, f"swap_markers '{a}'/'{b}'")
    positions = traj.positions.copy()
    positions[start:end, [ia, ib]] = traj.positions[start:end, [ib, ia]]
    affected = np.zeros_like(traj.visibility)
    affected[start:end, [ia, ib]] = True
    return _with(traj, positions), Fault(FaultKind.SWAP, affected, (a, b), (start, end))


def add_ghosts(
    traj: MarkerTrajectories,
    n: int,
    rng: np.random.Generator,
    *,
    labelled: bool = False,
    distance_m: float = 0.05,
    length: int = 10,
) -> tuple[MarkerTrajectories, Fault]:
    """Spurious points ``distance_m`` [m] from a random real marker, following it for ``length``
    frames (a reflection, a marker seen twice).

    Unlabelled ghosts (default) are new columns named ``*1``, ``*2``, ... (NaN outside their run);
    labelled ghosts replace the samples of the real marker they follow, as a mislabelling would.
    """
    _frame_range(traj, 0, length, "add_ghosts")
    positions = traj.positions.copy()
    extra = np.full((traj.n_frames, 0 if labelled else n, 3), np.nan)
    affected = np.zeros((traj.n_frames, traj.n_markers + extra.shape[1]), dtype=bool)
    concerned: list[str] = []
    for g in range(n):
        source = int(rng.integers(traj.n_markers))
        start = int(rng.integers(0, traj.n_frames - length + 1))
        offset = rng.normal(size=3)
        offset *= distance_m / np.linalg.norm(offset)
        ghost = traj.positions[start : start + length, source] + offset
        if labelled:
            positions[start : start + length, source] = ghost
            affected[start : start + length, source] = np.isfinite(ghost[:, 0])
            concerned.append(traj.names[source])
        else:
            extra[start : start + length, g] = ghost
            affected[start : start + length, traj.n_markers + g] = np.isfinite(ghost[:, 0])
            concerned.append(f"{GHOST_PREFIX}{g + 1}")
    names = traj.names + tuple(f"{GHOST_PREFIX}{g + 1}" for g in range(extra.shape[1]))
    kind = FaultKind.LABELLED_GHOST if labelled else FaultKind.GHOST
    out = _with(traj, np.concatenate([positions, extra], axis=1), names)
    return out, Fault(kind, affected, tuple(dict.fromkeys(concerned)))


def scale_units(traj: MarkerTrajectories, factor: float) -> tuple[MarkerTrajectories, Fault]:
    """A unit mistake: every position times ``factor`` (1000: millimetres read as metres)."""
    fault = Fault(FaultKind.UNITS, traj.visibility.copy(), traj.names, factor=float(factor))
    return _with(traj, traj.positions * factor), fault


def permute_axes(
    traj: MarkerTrajectories,
    axes: tuple[int, int, int] = (0, 2, 1),
    signs: tuple[float, float, float] = (1.0, 1.0, -1.0),
) -> tuple[MarkerTrajectories, Fault]:
    """An axis mistake: output axis k is ``signs[k]`` times input axis ``axes[k]``.

    The default, (x, z, -y), is Z-up data read as Y-up.
    """
    if sorted(axes) != [0, 1, 2] or any(abs(s) != 1.0 for s in signs):
        raise ValueError(f"axes must permute (0, 1, 2) and signs be +-1, got {axes} and {signs}")
    positions = traj.positions[:, :, list(axes)] * np.asarray(signs, dtype=float)
    a0, a1, a2 = (int(a) for a in axes)
    s0, s1, s2 = (float(s) for s in signs)
    fault = Fault(FaultKind.AXES, traj.visibility.copy(), traj.names, axes=(a0, a1, a2),
                  signs=(s0, s1, s2))  # fmt: skip
    return _with(traj, positions), fault
