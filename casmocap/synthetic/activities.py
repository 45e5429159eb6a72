"""Activities of the built-in human: walking, reaching and squatting, with the feet on the floor.

:func:`walking`, :func:`reaching` and :func:`squatting` drive the coordinates of the built-in
human (:func:`casmocap.model.human`); like every motion of :mod:`casmocap.synthetic`, they stay
within the joint limits and are smooth. Walking follows sagittal gait curves tabulated over one
stride; reaches and squats follow minimum-jerk profiles out and back.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from casmocap.errors import CoordinateError
from casmocap.kinematics import Kinematics
from casmocap.model.human import FOOT_MARKERS, human
from casmocap.model.model import Model
from casmocap.motion import Motion
from casmocap.synthetic.motions import _times

_DEG = np.pi / 180.0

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
