"""Wrong input, damaged input: is it refused, flagged, or solved right? (the messy-data fault table)

Usage::

    python benchmarks/faults.py [--data ../shared/data]

The Arnold2013 subject01 walk on its own (exact) model, with ground-truth coordinates; each fault is
applied to the marker data and the trial is reconstructed with the default hierarchy. Printed per
fault: the outcome (refused with a typed error, or solved), the frames flagged, the frames reported
solved and unflagged, and the worst coordinate error against the truth on those frames [deg]:
a clean success that is wrong is what must not happen.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.errors import CasmocapError  # noqa: E402
from casmocap.io import read_markers, read_motion  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.motion import MarkerTrajectories  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.synthetic import drop_random, swap_markers  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = parser.parse_args()
    folder = args.data / "nimble-arnold2013-synthetic" / "subject01"
    model = load_osim(folder / "subject01.osim")
    walk = read_markers(folder / "trials" / "walk2" / "markers.trc")
    truth = read_motion(folder / "coordinates.sto")
    rot = [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational and n in truth.names]
    ref = np.array([truth.column(model.q_names[i])[: walk.n_frames] for i in rot]).T
    rng = np.random.default_rng(0)
    p = walk.positions

    def trial(positions: np.ndarray) -> MarkerTrajectories:
        return MarkerTrajectories(walk.names, walk.times, positions, walk.source, walk.rate)

    outlier = p.copy()
    outlier[100, walk.names.index("RTOE")] += np.array([0.5, 0.0, 0.0])
    few = p.copy()
    few[50:60] = np.nan
    few[50:60, :2] = p[50:60, :2]
    swapped, _ = swap_markers(walk, "RTH1", "RTH3", 60, 90)
    dropped, _ = drop_random(walk, 0.2, rng)
    faults = [
        ("none", trial(p)),
        ("millimetres read as centimetres (x10)", trial(p * 10.0)),
        ("centimetres read as millimetres (x0.1)", trial(p * 0.1)),
        ("Z-up data on the Y-up model", trial(np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1))),
        ("every sample missing", trial(np.full_like(p, np.nan))),
        ("two markers only on 10 frames", trial(few)),
        ("20 % of the samples missing", dropped),
        ("one 50 cm outlier (RTOE, frame 100)", trial(outlier)),
        ("RTH1/RTH3 swapped on frames 60-89", swapped),
    ]
    faults.append(("one 50 cm outlier, --reject-outliers", trial(outlier)))
    rec = TrialReconstructor(model)
    robust = TrialReconstructor(model, reject_outliers=True)
    print("| fault | outcome | frames flagged | solved, unflagged | worst error there [deg] | worst error, all solved frames [deg] |")
    print("|---|---|---|---|---|---|")
    for label, data in faults:
        try:
            result = (robust if "reject" in label else rec).run(data)
        except CasmocapError as exc:
            print(f"| {label} | refused: {type(exc).__name__}: {str(exc).split(': ', 1)[-1][:90]}... | - | - | - | - |")
            continue
        q = np.asarray(result.q)[:, rot]
        clean = np.array([r.success and not r.flags for r in result.records])
        flagged = int(sum(bool(r.flags) for r in result.records))
        err = np.degrees(np.abs(q - ref)).max(axis=1)
        worst = float(err[clean].max()) if clean.any() else float("nan")
        solved = np.array([r.success for r in result.records])
        worst_all = float(err[solved].max()) if solved.any() else float("nan")
        print(f"| {label} | solved | {flagged} | {int(clean.sum())} | {worst:.3g} | {worst_all:.3g} |")
    relabel_section(args.data)
    return 0


def _scores(lab, truth: np.ndarray, present: np.ndarray) -> tuple[float, float]:
    got = lab.trajectories.positions
    found = np.isfinite(got).all(axis=2)
    right = found & (np.linalg.norm(got - truth, axis=2) < 1e-9)
    return float(right.sum() / max(found.sum(), 1)), float(right.sum() / max(present.sum(), 1))


def relabel_section(data: Path) -> None:
    """Precision and recall of `casmocap label` (casmocap.labelling) on injected label faults."""
    import time

    from casmocap.labelling import relabel
    from casmocap.synthetic import add_noise

    print("\n### Relabelling from the skeleton (`casmocap label`, `casmocap ik --relabel`), gate 50 mm\n")
    print("| trial | fault | frames | label precision | label recall | ms per frame |")
    print("|---|---|---|---|---|---|")
    trials = [
        ("Arnold2013 subject01 walk (synthetic, exact model)",
         load_osim(data / "nimble-arnold2013-synthetic" / "subject01" / "subject01.osim"),
         read_markers(data / "nimble-arnold2013-synthetic" / "subject01" / "trials" / "walk2" / "markers.trc")),
        ("OpenSim Gait2392 walk (real markers, its subject model)",
         load_osim(data / "osim-gait2392-walk" / "subject01_simbody.osim"),
         read_markers(data / "osim-gait2392-walk" / "subject01_walk1.trc")),
    ]
    for label, model, walk in trials:
        rng = np.random.default_rng(1)
        names = tuple(n for n in model.marker_names if n in walk.names)
        base = walk.select(names)
        n_f, n_m = base.positions.shape[:2]
        cases = []
        swapped = base.positions.copy()
        for _ in range(3):  # three swaps of random pairs over random windows
            a, b = rng.choice(n_m, 2, replace=False)
            lo = int(rng.integers(1, n_f - 40))
            hi = lo + int(rng.integers(20, 40))
            swapped[lo:hi, [a, b]] = swapped[lo:hi, [b, a]]
        cases.append(("3 swaps of 20-40 frames", swapped, base.positions, False))
        noisy = add_noise(base, 1e-3, rng)[0].positions if "synthetic" in label else base.positions
        shuffled = noisy.copy()
        for k in range(1, n_f):
            shuffled[k] = shuffled[k, rng.permutation(n_m)]
            shuffled[k, rng.random(n_m) < 0.1] = np.nan
        cases.append(("every label shuffled after frame 0, 10 % missing" + (", 1 mm noise" if "synthetic" in label else ""),
                      shuffled, noisy, False))
        # no label at all: the first frame shuffled too and the points named *0, *1, ... (an
        # unlabelled C3D's): `casmocap label --unlabelled` finds the skeleton from nothing
        anonymous = shuffled.copy()
        anonymous[0] = anonymous[0, rng.permutation(n_m)]
        cases.append(("no labels: every frame shuffled, 10 % missing" + (", 1 mm noise" if "synthetic" in label else "")
                      + " (--unlabelled)", anonymous, noisy, True))
        for fault, positions, truth_pos, unlabelled in cases:
            point_names = tuple(f"*{i}" for i in range(n_m)) if unlabelled else names
            trial = MarkerTrajectories(point_names, base.times, positions, base.source, base.rate)
            t = time.perf_counter()
            lab = relabel(model, trial, unlabelled=unlabelled)
            ms = (time.perf_counter() - t) / n_f * 1e3
            if unlabelled:  # the result has every model marker; those of the data are scored
                lab = replace(lab, trajectories=lab.trajectories.select(names))
                present = np.isfinite(positions).all(axis=2)
                truth = truth_pos
            else:
                order = [names.index(n) for n in lab.trajectories.names]
                truth = truth_pos[:, order]
                present = np.isfinite(positions[:, order]).all(axis=2)
            precision, recall = _scores(lab, truth, present)
            print(f"| {label} | {fault} | {n_f} | {precision:.4f} | {recall:.4f} | {ms:.1f} |")


if __name__ == "__main__":
    raise SystemExit(main())
