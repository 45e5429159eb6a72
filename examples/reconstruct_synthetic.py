"""Reconstruct a synthetic walking trial on the built-in human and compare with its ground truth.

    python examples/reconstruct_synthetic.py [N_FRAMES]
"""

import sys

import numpy as np

import casmocap
from casmocap.fk import q_from_motion
from casmocap.model.human import human
from casmocap.synthetic import add_noise, drop_random, markers_from_motion, walking

n_frames = int(sys.argv[1]) if len(sys.argv) > 1 else 50
rng = np.random.default_rng(0)
model = human(height=1.80)
truth = walking(model, n_frames, 100.0, 1.3, rng)  # ground-truth coordinates
markers, _ = add_noise(markers_from_motion(model, truth), 1e-3, rng)  # 1 mm noise
markers, dropout = drop_random(markers, 0.1, rng)  # 10 % of samples missing

result = casmocap.reconstruct(model, markers)  # every marker, then hold the posture

error = np.degrees(np.abs(result.q - q_from_motion(model, truth)))
rotational = [model.coordinate(n).is_rotational for n in model.q_names]
print(f"{result.success_rate:.0%} of {n_frames} frames solved")
print(f"mean joint-angle error {error[:, rotational].mean():.2f} deg")
print("first frame:", result.records[0].marker_rms_mm, "mm RMS,", len(result.records[0].markers_missing), "markers missing")
