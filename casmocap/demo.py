"""The embedded demo: a synthetic walking trial on the built-in human, reconstructed and scored.

Nothing is downloaded. The trial is generated on the spot (seeded): a walking motion of the built-in
47-DOF human, its markers by forward kinematics, 1 mm of Gaussian noise and a gap in one marker.
Files written to the output folder: ``truth.mot`` (ground-truth coordinates), ``markers.trc``
(the noisy markers, as a lab would export them), ``reconstructed.mot`` and
``reconstructed.frames.csv`` (the per-frame record) and ``view.html`` (the 3D viewer of the
reconstruction with its markers: open it in a browser). The report compares the reconstruction
with the ground truth.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from casmocap.fk import q_from_motion
from casmocap.io import read_markers, write_markers, write_motion
from casmocap.io.atomic import write_text_atomic
from casmocap.io.records import write_rows_csv
from casmocap.model.human import human
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import add_gap, add_noise, markers_from_motion, walking


def run_demo(output: Path, *, n_frames: int = 60, seed: int = 0, progress: bool = True) -> list[str]:
    """Generate, write, reconstruct and score the demo trial. Returns the report lines."""
    output.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    model = human()
    rate = 100.0
    truth = walking(model, n_frames, rate, 1.3, rng)
    clean = markers_from_motion(model, truth)
    noisy, _ = add_noise(clean, 1e-3, rng)
    gap_marker = "LWRA"
    noisy, _ = add_gap(noisy, gap_marker, n_frames // 3, n_frames // 3 + max(n_frames // 6, 1))
    write_motion(output / "truth.mot", replace(truth, source=None), rotational=model)
    write_markers(output / "markers.trc", noisy, units="mm")
    markers = read_markers(output / "markers.trc")  # what a user's file gives back
    reconstructor = TrialReconstructor(model, method="gauss-newton")
    result = reconstructor.run(markers, progress=progress)
    write_motion(output / "reconstructed.mot", result.motion, rotational=model)
    write_rows_csv(output / "reconstructed.frames.csv", [r.as_row() for r in result.records])
    from casmocap.viewer import build_viewer, viewer_data

    page = build_viewer(viewer_data(model, result.motion, markers=markers, flags=[";".join(r.flags) for r in result.records]),
                        "casmocap demo: the reconstructed walk")
    write_text_atomic(output / "view.html", page)

    q_true = q_from_motion(model, truth)
    err = result.q - q_true
    rotational = np.array([model.coordinate(n).is_rotational for n in model.q_names])
    rms = np.sqrt(np.mean(err**2, axis=0))
    rot_deg = np.degrees(rms[rotational])
    names = np.array(model.q_names)[rotational]
    order = np.argsort(rot_deg)[::-1]
    walls = np.array([r.wall_ms for r in result.records])
    lines = [
        f"casmocap demo: built-in human ({model.n_q} DOF, {len(model.markers)} markers), "
        f"{n_frames} frames of synthetic walking at {rate:g} Hz, 1 mm noise, "
        f"gap in {gap_marker}",
        f"wrote {output}/: truth.mot markers.trc reconstructed.mot reconstructed.frames.csv view.html",
        f"solved {sum(r.success for r in result.records)}/{len(result.records)} frames, "
        f"median {np.median(walls):.2f} ms/frame (default hierarchy: all markers, then hold the posture; fast path)",
        f"joint-angle error vs ground truth: mean RMS {rot_deg.mean():.3f} deg, "
        f"worst {rot_deg[order[0]]:.3f} deg ({names[order[0]]})",
        "largest errors: " + ", ".join(f"{names[i]} {rot_deg[i]:.2f}" for i in order[:5]),
        f"root translation error: {1e3 * rms[~rotational].max():.2f} mm; marker RMS median "
        f"{np.nanmedian([r.marker_rms_mm for r in result.records]):.2f} mm",
    ]
    return lines
