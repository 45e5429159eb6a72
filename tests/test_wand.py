"""Extrinsics from a wand and the world frame from an L-frame, on a simulated rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from casmocap.cameras import Camera, Rig
from casmocap.cameras.observations import Observations
from casmocap.cameras.synthetic import ring_rig
from casmocap.cameras.wand import WandError, calibrate_wand, world_from_markers
from casmocap.errors import MarkerError

WAND = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.5, 0.0, 0.0]])  # three markers on a 50 cm wand
LFRAME = {"O": [0.0, 0.0, 0.0], "X": [0.6, 0.0, 0.0], "Z": [0.0, 0.0, 0.45], "Y": [0.0, 0.0, 0.25]}  # on the floor


def _recording(truth: Rig, rng, n_frames=150, noise=0.5):
    rot = Rotation.random(n_frames, random_state=rng.integers(1 << 30))
    centre = rng.uniform([-0.6, 0.4, -0.6], [0.6, 1.8, 0.6], (n_frames, 3))
    wand = np.einsum("kij,mj->kmi", rot.as_matrix(), WAND - WAND.mean(axis=0)) + centre[:, None]
    lframe = np.broadcast_to(np.array(list(LFRAME.values())), (n_frames, len(LFRAME), 3))
    world = np.concatenate([wand, lframe], axis=1)  # (f, m, 3)
    pix = np.stack([c.project(world.reshape(-1, 3)).reshape(n_frames, -1, 2) for c in truth.cameras], axis=2)
    pix = pix + rng.normal(0, noise, pix.shape)
    inside = np.stack([(p[..., 0] >= 0) & (p[..., 0] < c.size[0]) & (p[..., 1] >= 0) & (p[..., 1] < c.size[1])
                       for p, c in zip(np.moveaxis(pix, 2, 0), truth.cameras)], axis=2)
    pix[~inside] = np.nan
    conf = np.where(inside, 1.0, np.nan)
    markers = ("W1", "W2", "W3", *LFRAME)
    return Observations(np.arange(n_frames), np.arange(n_frames) / 100.0, markers, pix, conf, truth.names)


def test_wand_then_lframe_recovers_the_rig():
    """Six cameras of known intrinsics and unknown poses, a 3-marker wand waved for 150 frames
    (0.5 px noise), an L-frame on the floor: the rig comes back in the L-frame's world within
    5 mm and 0.1 deg per camera, the wand's length within 1 mm."""
    rng = np.random.default_rng(0)
    truth = ring_rig(6, rng=rng)
    obs = _recording(truth, rng)
    unknown = Rig(tuple(Camera(c.name, c.size, c.matrix, c.distortion, np.zeros(3), np.zeros(3)) for c in truth.cameras))
    wand = calibrate_wand(unknown, obs, {("W1", "W2"): 0.25, ("W2", "W3"): 0.25, ("W1", "W3"): 0.5})
    assert wand.wand_length_rms_mm < 1.0
    assert wand.adjustment.after_px < 1.0
    rig, misfit = world_from_markers(wand.rig, obs, LFRAME)
    assert misfit < 2e-3
    for a, b in zip(rig.cameras, truth.cameras):
        assert np.linalg.norm(a.centre - b.centre) < 5e-3, a.name
        assert np.degrees(np.linalg.norm(cv2.Rodrigues(a.rotation @ b.rotation.T)[0])) < 0.1, a.name
    assert {c for c, _, _ in wand.chain} == set(truth.names[1:])


def test_wand_errors():
    rng = np.random.default_rng(1)
    truth = ring_rig(4, rng=rng)
    obs = _recording(truth, rng, n_frames=40)
    with pytest.raises(MarkerError, match="W9"):
        calibrate_wand(truth, obs, {("W1", "W9"): 0.5})
    few = Observations(obs.frames[:3], obs.times[:3], obs.markers, obs.pixels[:3], obs.confidence[:3], obs.cameras)
    with pytest.raises(WandError, match="share at most"):
        calibrate_wand(truth, few, {("W1", "W3"): 0.5})


def test_wand_command(tmp_path):
    """The wand and L-frame through the command line: observations in a CSV, lengths in mm, the
    L-frame in mm: the written rig is the truth's within 5 mm."""
    from casmocap.cameras import read_calibration, write_calibration
    from casmocap.cli import main

    rng = np.random.default_rng(2)
    truth = ring_rig(5, rng=rng)
    obs = _recording(truth, rng, n_frames=120)
    unknown = Rig(tuple(Camera(c.name, c.size, c.matrix, c.distortion, np.zeros(3), np.zeros(3)) for c in truth.cameras))
    write_calibration(tmp_path / "intrinsics.toml", unknown)
    lines = ["frame,camera,marker,x,y"]
    for f in range(obs.pixels.shape[0]):
        for j, m in enumerate(obs.markers):
            for c, cam in enumerate(truth.cameras):
                x, y = obs.pixels[f, j, c]
                if np.isfinite(x):
                    lines.append(f"{f},{cam.name},{m},{float(x)!r},{float(y)!r}")
    (tmp_path / "wand.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "lframe.csv").write_text("marker,x,y,z\n" + "".join(
        f"{m},{p[0] * 1e3},{p[1] * 1e3},{p[2] * 1e3}\n" for m, p in LFRAME.items()))
    out = tmp_path / "rig.toml"
    assert main(["calibrate-cameras", "--wand", str(tmp_path / "wand.csv"), "--intrinsics-from", str(tmp_path / "intrinsics.toml"),
                 "--wand-length", "W1-W3=500", "--wand-length", "W1-W2=250", "--units", "mm",
                 "--world-markers", str(tmp_path / "lframe.csv"), "-o", str(out), "--quiet"]) == 0
    rig = read_calibration(out)
    for a, b in zip(rig.cameras, truth.cameras):
        assert np.linalg.norm(a.centre - b.centre) < 5e-3
    assert main(["calibrate-cameras", "--wand", str(tmp_path / "wand.csv"), "--intrinsics-from", str(tmp_path / "intrinsics.toml"),
                 "--wand-length", "W1W3=500", "-o", str(out), "--quiet"]) == 2
