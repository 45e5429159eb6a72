"""Replay a synthetic trial as a stream through the tracker and report its latency.

    python examples/stream_tracker.py [N_FRAMES] [BUDGET_MS]

The built-in human walks with 1 mm marker noise and 10 % of the samples missing; each frame is
handed to ``Tracker.update`` as it would arrive from a live system.
"""

import sys

import numpy as np

import casmocap
from casmocap.model.human import human
from casmocap.synthetic import add_noise, drop_random, markers_from_motion, walking

n_frames = int(sys.argv[1]) if len(sys.argv) > 1 else 200
budget = float(sys.argv[2]) if len(sys.argv) > 2 else None
rng = np.random.default_rng(0)
model = human(height=1.75)
markers, _ = add_noise(markers_from_motion(model, walking(model, n_frames, 100.0, 1.3, rng)), 1e-3, rng)
markers, _ = drop_random(markers, 0.1, rng)

tracker = casmocap.Tracker(model, budget_ms=budget)
stream = markers.select(tracker.marker_names).positions  # (n_frames, n_markers, 3), NaN = missing
latency = []
for positions in stream:
    result = tracker.update(positions)
    latency.append(result.wall_ms)
steady = np.array(latency[1:])  # the first frame includes the root fit
print(f"{len(latency)} frames streamed, first {latency[0]:.1f} ms (root fit)")
print(f"latency median {np.median(steady):.2f} ms, p99 {np.percentile(steady, 99):.2f} ms")
print(f"last frame: marker RMS {result.record.marker_rms_mm:.2f} mm, flags {list(result.flags)}")
