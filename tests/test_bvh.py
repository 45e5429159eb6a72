"""BVH export: an independent reading of the file (this test's own parser and forward
kinematics) puts every joint where casmocap's model puts its body."""

from __future__ import annotations

import numpy as np
import pytest

from casmocap.io.bvh import write_bvh
from casmocap.kinematics import Kinematics


def _read_bvh(path):
    """(joint names, parents, offsets, channels per joint, frames (n, k), frame time) of a BVH."""
    tokens = path.read_text().split()
    names, parents, offsets, channels = [], [], [], []
    stack, i = [], 0
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            depth = 0
            while True:  # skip the End Site block
                i += 1
                if tokens[i] == "{":
                    depth += 1
                elif tokens[i] == "}":
                    depth -= 1
                    if depth == 0:
                        break
            i += 1
        elif t == "{":
            stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            offsets.append([float(v) for v in tokens[i + 1: i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels.append(tokens[i + 2: i + 2 + n])
            i += 2 + n
        else:
            i += 1
    n_frames = int(tokens[i + 2])
    frame_time = float(tokens[i + 5])
    values = np.array([float(v) for v in tokens[i + 6:]]).reshape(n_frames, -1)
    return names, parents, np.array(offsets), channels, values, frame_time


def _rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _bvh_fk(names, parents, channels, values):
    """World positions (n_frames, n_joints, 3) of every joint, from the channels as BVH defines them."""
    out = np.zeros((len(values), len(names), 3))
    for f, row in enumerate(values):
        at, world = 0, []
        for j, chans in enumerate(channels):
            t, r = np.zeros(3), np.eye(3)
            for c in chans:
                v = row[at]
                at += 1
                if c.endswith("position"):
                    t["XYZ".index(c[0])] = v
                else:
                    r = r @ _rot(c[0], v)
            if parents[j] < 0:
                world.append((r, t))
            else:
                rp, tp = world[parents[j]]
                world.append((rp @ r, rp @ t + tp))
            out[f, j] = world[j][1]
    return out


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 100.0)])
def test_bvh_round_trip_on_gait2392(data_dir, tmp_path, units, scale):
    """OpenSim's Gait2392 subject (knees that translate with their angle, a patella-free
    CustomJoint model) moved along random postures: the BVH's joints, by the file alone, are at
    the model's body origins to 1e-6 m, and no angle jumps by 180 deg or more between frames."""
    from casmocap.model.osim import load_osim

    model = load_osim(data_dir / "osim-gait2392-walk" / "subject01_simbody.osim")
    rng = np.random.default_rng(0)
    lo, hi = model.q_bounds()
    lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
    steps = rng.normal(0, 0.05, (40, model.n_q)).cumsum(axis=0)
    q = np.clip(model.default_q() + steps, lo, hi)
    path = tmp_path / "walk.bvh"
    write_bvh(path, model, q, 0.01, units=units)
    names, parents, _, channels, values, frame_time = _read_bvh(path)
    assert frame_time == pytest.approx(0.01) and values.shape[0] == 40
    assert set(names) == set(model.body_names)
    positions = _bvh_fk(names, parents, channels, values) / scale
    kin = Kinematics(model)
    for f in range(40):
        poses = kin.body_poses(q[f])
        for j, n in enumerate(names):
            assert np.linalg.norm(positions[f, j] - poses[n].translation) < 1e-6, (f, n)
    angles = values.reshape(40, len(names), 6)[:, :, 3:]
    assert np.max(np.abs(np.diff(angles, axis=0))) < 180.0


def test_export_command(data_dir, tmp_path):
    """`casmocap export` of OpenSim's own IK result of the Gait2392 walk: BVH (joints at the
    model's body origins), model markers as TRC (at the model's markers), coordinates as CSV."""
    from casmocap.cli import main
    from casmocap.fk import markers_along_motion, q_from_motion
    from casmocap.io import read_markers, read_motion
    from casmocap.io.records import read_rows_csv
    from casmocap.model.osim import load_osim

    folder = data_dir / "osim-gait2392-walk"
    model_path = folder / "subject01_simbody.osim"
    model = load_osim(model_path)
    mot = next((data_dir / "opensim46-reference" / "osim-gait2392-walk").rglob("*.mot"))
    motion = read_motion(mot, rotational=model)
    for fmt in ("bvh", "trc", "csv"):
        assert main(["export", str(mot), "--model", str(model_path), "-o", str(tmp_path / f"x.{fmt}"), "--quiet"]) == 0
    names, parents, _, channels, values, _ = _read_bvh(tmp_path / "x.bvh")
    positions = _bvh_fk(names, parents, channels, values[:5])
    kin = Kinematics(model)
    q = q_from_motion(model, motion)
    for f in range(5):
        poses = kin.body_poses(q[f])
        assert max(np.linalg.norm(positions[f, j] - poses[n].translation) for j, n in enumerate(names)) < 1e-6
    markers = read_markers(tmp_path / "x.trc")
    expected = markers_along_motion(model, motion)
    assert np.max(np.abs(markers.positions - expected.select(markers.names).positions)) < 1e-6
    rows = read_rows_csv(tmp_path / "x.csv")
    assert len(rows) == motion.n_frames and "knee_angle_r_deg" in rows[0]
