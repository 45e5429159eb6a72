"""BVH export of a reconstructed motion (for animation tools: Blender, MotionBuilder).

The hierarchy is the model's bodies: each body a BVH joint under its parent body (ground's
children are roots; a model with several is written under one root at the origin). Every joint
has six channels, ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``: the body's
pose relative to its parent body on each frame, translation first, then the rotation as intrinsic
Z, X, Y Euler angles (BVH's usual order; ``R = Rz Rx Ry``) in degrees. Six channels everywhere
carry exactly what an OpenSim joint does, including translations coupled to angles (a knee's
rolling, a patella), which a rotation-only BVH joint cannot; OFFSETs are the default posture's
translations (what a BVH reader shows before the first frame). Angles are unwrapped over frames
(no jump of 180 deg or more between frames). Lengths in metres by default, or centimetres
(``units="cm"``); the axes are the model's (OpenSim: Y up, as Blender's BVH importer expects by
default).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.io.atomic import write_text_atomic
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND
from casmocap.model.model import Model

CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def euler_zxy(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, 3, 3) rotations -> (n, 3) angles (z, x, y) [rad] with R = Rz(z) Rx(x) Ry(y)."""
    # R = Rz Rx Ry: R[2,1] = sin x; R[0,1] = -sin z cos x; R[1,1] = cos z cos x;
    # R[2,0] = -cos x sin y; R[2,2] = cos x cos y
    x = np.arcsin(np.clip(r[:, 2, 1], -1.0, 1.0))
    z = np.arctan2(-r[:, 0, 1], r[:, 1, 1])
    y = np.arctan2(-r[:, 2, 0], r[:, 2, 2])
    return np.stack([z, x, y], axis=1)


def write_bvh(path: str | Path, model: Model, q: NDArray[np.float64], frame_time: float, *, units: str = "m") -> None:
    """Write postures ``q`` (n_frames, n_q) of ``model`` as a BVH file (atomically).

    Raises:
        ValueError: unknown units, a frame time that is not positive, q of the wrong width.
    """
    scale = {"m": 1.0, "cm": 100.0}.get(units)
    if scale is None:
        raise ValueError(f"units must be 'm' or 'cm', got {units!r}")
    if not frame_time > 0:
        raise ValueError(f"frame time must be > 0 s, got {frame_time}")
    q = np.asarray(q, dtype=float).reshape(-1, model.n_q)
    kin = Kinematics(model)
    parent = {j.child: j.parent for j in model.joints}
    bodies = [j.child for j in model.joints_in_order]
    children: dict[str, list[str]] = {}
    for b in bodies:
        children.setdefault(parent[b], []).append(b)

    def local(qs: NDArray) -> dict[str, tuple[NDArray, NDArray]]:
        """Per body: (rotations (n, 3, 3), translations (n, 3)) relative to its parent body."""
        world = [kin.body_poses(qk) for qk in qs]
        out = {}
        for b in bodies:
            rb = np.array([w[b].rotation for w in world])
            tb = np.array([w[b].translation for w in world])
            if parent[b] == GROUND:
                out[b] = (rb, tb)
            else:
                rp = np.array([w[parent[b]].rotation for w in world])
                tp = np.array([w[parent[b]].translation for w in world])
                out[b] = (np.einsum("kji,kjl->kil", rp, rb), np.einsum("kji,kj->ki", rp, tb - tp))
        return out

    rest = local(model.default_q()[None])
    motion = local(q)
    lines = ["HIERARCHY"]
    order: list[str] = []

    def joint(b: str, depth: int, root: bool) -> None:
        pad = "  " * depth
        off = rest[b][1][0] * scale
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {b}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {off[0]:.9f} {off[1]:.9f} {off[2]:.9f}")
        lines.append(f"{pad}  CHANNELS 6 {' '.join(CHANNELS)}")
        order.append(b)
        kids = children.get(b, [])
        for c in kids:
            joint(c, depth + 1, False)
        if not kids:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 0 0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    roots = children.get(GROUND, [])
    if len(roots) == 1:
        joint(roots[0], 0, True)
    else:  # several bodies on the ground: one fixed root at the origin above them
        lines += ["ROOT world", "{", "  OFFSET 0 0 0", "  CHANNELS 6 " + " ".join(CHANNELS)]
        order.append("__world__")
        for r in roots:
            joint(r, 1, False)
        lines.append("}")
    lines += ["MOTION", f"Frames: {len(q)}", f"Frame Time: {frame_time:.9f}"]
    columns = []
    for b in order:
        if b == "__world__":
            columns.append(np.zeros((len(q), 6)))
            continue
        rotations, translations = motion[b]
        angles = np.degrees(np.unwrap(euler_zxy(rotations), axis=0))
        columns.append(np.hstack([translations * scale, angles]))
    data = np.hstack(columns)
    lines += [" ".join(f"{v:.9f}" for v in row) for row in data]
    write_text_atomic(path, "\n".join(lines) + "\n")
