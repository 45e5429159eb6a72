"""Small hand-built models for solver tests (no data files needed)."""

from __future__ import annotations

import numpy as np

from casmocap.model import Body, Marker, Model, joints
from casmocap.spatial import Transform


def leg_model() -> Model:
    """Pelvis (free) + one 3-DOF hip, knee hinge, 2-DOF ankle; 3 markers per segment, Y-up."""
    j0, c0 = joints.free(
        "root", "ground", "pelvis", ["rz", "rx", "ry", "tx", "ty", "tz"],
        rotation_ranges=((-np.pi, np.pi),) * 3,
    )
    j1, c1 = joints.ball(
        "hip", "pelvis", "thigh", ["hip_flex", "hip_add", "hip_rot"],
        ranges=((-0.5, 2.0), (-0.8, 0.5), (-0.7, 0.7)), frame_in_parent=Transform.from_xyz((0, -0.07, 0.08)),
    )
    j2, c2 = joints.hinge(
        "knee", "thigh", "shank", "knee_angle", axis="z", range=(-2.1, 0.0),
        frame_in_parent=Transform.from_xyz((0, -0.42, 0)),
    )
    j3, c3 = joints.universal(
        "ankle", "shank", "foot", ["ankle_angle", "subtalar"], axes=("z", "x"),
        ranges=((-0.7, 0.5), (-0.35, 0.35)), frame_in_parent=Transform.from_xyz((0, -0.41, 0)),
    )
    bodies = (
        Body("pelvis", 11.0, (0, 0, 0)),
        Body("thigh", 9.0, (0, -0.18, 0)),
        Body("shank", 3.5, (0, -0.18, 0)),
        Body("foot", 1.2, (0.08, -0.03, 0)),
    )
    markers = (
        Marker("RASI", "pelvis", (0.03, 0.0, 0.12)),
        Marker("LASI", "pelvis", (0.03, 0.0, -0.12)),
        Marker("SACR", "pelvis", (-0.15, 0.02, 0.0)),
        Marker("THI1", "thigh", (0.05, -0.2, 0.04)),
        Marker("THI2", "thigh", (0.0, -0.3, 0.07)),
        Marker("KNE", "thigh", (0.0, -0.42, 0.06)),
        Marker("TIB1", "shank", (0.05, -0.2, 0.04)),
        Marker("TIB2", "shank", (0.0, -0.3, 0.06)),
        Marker("ANK", "shank", (0.0, -0.41, 0.045)),
        Marker("HEE", "foot", (-0.05, -0.04, 0.0)),
        Marker("TOE", "foot", (0.17, -0.05, 0.0)),
        Marker("MT5", "foot", (0.12, -0.05, 0.05)),
    )
    return Model("test_leg", bodies, (j0, j1, j2, j3), c0 + c1 + c2 + c3, markers)


def random_q(model: Model, rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    """A posture inside the joint limits (root rotations within +-1 rad, translations +-1 m)."""
    lo, hi = model.q_bounds()
    lo = np.where(np.isfinite(lo), lo, -1.0)
    hi = np.where(np.isfinite(hi), hi, 1.0)
    lo = np.maximum(lo, -1.0)
    hi = np.minimum(hi, 1.0)
    span = hi - lo
    return lo + margin * span + (1 - 2 * margin) * span * rng.random(model.n_q)


def beyond_limits(model: Model, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A posture with two to five of the model's limited coordinates beyond their limits (by
    0.1-0.6 rad) and a start inside them (the posture clipped 0.05 inside each limit): the
    markers of such a posture ask for several bounds at once. Returns (posture, start)."""
    lo, hi = model.q_bounds()
    limited = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 4.0))
    q = random_q(model, rng)
    beyond = rng.choice(limited, size=int(rng.integers(2, 6)), replace=False)
    side = rng.random(beyond.size) < 0.5
    q[beyond] = np.where(side, lo[beyond] - rng.uniform(0.1, 0.6, beyond.size), hi[beyond] + rng.uniform(0.1, 0.6, beyond.size))
    return q, np.clip(q, lo + 0.05, hi - 0.05)
