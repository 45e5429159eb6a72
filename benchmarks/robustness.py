"""Accuracy on degraded markers: dropout 0/10/20/30 % and noise 1/2/5 mm, casmocap beside OpenSim.

Usage::

    python benchmarks/robustness.py [--data DIR] [--frames N] [--skip-opensim]

Base trial: nimble-arnold2013-synthetic subject01 (ground-truth coordinates known). Faults are
injected with ``casmocap.synthetic`` (seeded); the degraded markers are written to a TRC (NaN for
missing samples) that both casmocap and OpenSim read. Reported per condition: % frames solved and
joint-angle RMS / max error [deg] over frames and rotational coordinates, and median ms/frame.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.fk import q_from_motion  # noqa: E402
from casmocap.hierarchy import default_marker_hierarchy, pelvis_feet_hierarchy, single_level  # noqa: E402
from casmocap.io import read_markers, read_motion, write_markers  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.motion import MarkerTrajectories  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.synthetic import add_noise, drop_random  # noqa: E402
from solvers import opensim_peer  # noqa: E402


def errors_deg(model, q, truth, times):
    q_true = q_from_motion(model, truth)
    rows = [int(np.argmin(np.abs(truth.times - t))) for t in times]
    rot = np.array([model.coordinate(n).is_rotational for n in model.q_names])
    err = np.degrees(np.abs(q - q_true[rows]))[:, rot]
    return float(np.sqrt(np.mean(err**2))), float(err.max())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(ROOT.parent / "shared" / "data")))
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--skip-opensim", action="store_true")
    args = parser.parse_args()
    folder = Path(args.data) / "nimble-arnold2013-synthetic" / "subject01"
    model_path = folder / "subject01.osim"
    model = load_osim(model_path)
    clean = read_markers(folder / "trials" / "walk2" / "markers.trc")
    clean = MarkerTrajectories(clean.names, clean.times[: args.frames], clean.positions[: args.frames], rate=clean.rate)
    truth = read_motion(folder / "coordinates.sto", rotational=model)
    used = [m for m in model.marker_names if m in clean.names]
    conditions = [(0.0, 0.0), (0.1, 0.0), (0.2, 0.0), (0.3, 0.0), (0.0, 1e-3), (0.0, 2e-3), (0.0, 5e-3), (0.2, 2e-3)]
    methods = [
        ("casmocap 1 level GN", single_level(model, used), "gauss-newton"),
        ("casmocap 1 level IPOPT", single_level(model, used), "ipopt"),
        ("casmocap default 2 levels GN", default_marker_hierarchy(model, used), "gauss-newton"),
        ("casmocap default 2 levels IPOPT", default_marker_hierarchy(model, used), "ipopt"),
        ("casmocap pelvis/feet 3 levels IPOPT", pelvis_feet_hierarchy(model, used), "ipopt"),
    ]
    solvers = {label: TrialReconstructor(model, h, method=m) for label, h, m in methods}
    print(f"subject01, first {clean.n_frames} frames, {len(used)} markers\n")
    print("| dropout | noise [mm] | method | solved [%] | joint RMS [deg] | joint max [deg] | ms/frame |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (dropout, sigma) in enumerate(conditions):
            rng = np.random.default_rng(100 + k)
            traj = clean
            if sigma > 0:
                traj, _ = add_noise(traj, sigma, rng)
            if dropout > 0:
                traj, _ = drop_random(traj, dropout, rng)
            trc = Path(tmp) / f"cond{k}.trc"
            write_markers(trc, traj, units="m")
            traj = read_markers(trc)
            for label, rec in solvers.items():
                result = rec.run(traj)
                rms, mx = errors_deg(model, result.q, truth, traj.times)
                ms = float(np.median([r.wall_ms for r in result.records]))
                print(f"| {dropout:.0%} | {sigma * 1e3:g} | {label} | {100 * result.success_rate:.1f} | {rms:.3f} | {mx:.2f} | {ms:.2f} |", flush=True)
            if not args.skip_opensim:
                try:
                    res = opensim_peer.run_opensim_ik(model_path, trc, output_dir=Path(tmp) / f"os{k}", accuracy=1e-6)
                    q = q_from_motion(model, res.motion)
                    rms, mx = errors_deg(model, q, truth, res.motion.times)
                    solved = 100.0 * res.n_frames / traj.n_frames
                    print(f"| {dropout:.0%} | {sigma * 1e3:g} | OpenSim 4.6 (1e-6) | {solved:.1f} | {rms:.3f} | {mx:.2f} | {res.timings.per_frame_s * 1e3:.2f} |", flush=True)
                except Exception as exc:  # a peer failure is a result, reported as such
                    print(f"| {dropout:.0%} | {sigma * 1e3:g} | OpenSim 4.6 (1e-6) | failed: {str(exc)[:80]} | | | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
