"""Triangulation and camera calibration: real data beside Pose2Sim, synthetic rigs against ground truth.

Usage::

    python benchmarks/triangulation.py [--data ../shared/data] [--quick]

Sections (markdown tables on stdout):

1. **Pose2Sim demo** (4 Qualisys-calibrated video cameras, OpenPose BODY_25B keypoints after
   person association, the balancing trial): casmocap with Pose2Sim's rule (likelihood >= 0.3, a
   point's RMS reprojection within 15 px) against Pose2Sim's own triangulation (a peer, not ground
   truth): median and 90th-percentile distance, points reconstructed, median reprojection error of
   both on the cameras casmocap used; time per frame beside a plain weighted DLT of all cameras
   (no robustness, no refinement) in the same run.
2. **Synthetic rigs** (4, 8, 12 cameras on a ring, 1920x1080, the built-in human's walking
   markers): 1 px noise (and 0.5, 2 px on 8 cameras), 20 % of the detections missing, 0-30 % of
   the others replaced by gross outliers (uniform within +-200 px): points reconstructed, median
   and 95th-percentile 3D error, gross errors accepted (> 5 cm), beside a DLT that is told which
   detections are inliers (the oracle) and the same DLT on every detection.
3. **Linear sensors**: 4 stations of 2 sensors each, 0.5 units of noise, 0-20 % outliers.
4. **Unlabelled detections**: epipolar matching on 4-12 cameras with ghost detections.
5. **Bundle adjustment**: an 8-camera rig perturbed by 1-3 deg and 2-5 cm per camera, recovered on
   400 points' correspondences (1 px noise); and the Pose2Sim calibration adjusted on the
   balancing trial's keypoints (before/after, time).
6. **Throughput**: point-views per second on 20 000 points x 8 cameras (clean, 1 px noise).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.cameras import TriangulationSettings, triangulate  # noqa: E402
from casmocap.cameras.bundle import adjust_points  # noqa: E402
from casmocap.cameras.linear import linear_rig, triangulate_linear  # noqa: E402
from casmocap.cameras.model import Rig  # noqa: E402
from casmocap.cameras.pipeline import refine_calibration, triangulate_trial  # noqa: E402
from casmocap.cameras.synthetic import perturbed_rig, ring_rig  # noqa: E402
from casmocap.io import read_markers  # noqa: E402
from casmocap.model.human import human  # noqa: E402
from casmocap.synthetic import markers_from_motion, walking  # noqa: E402

GROSS_M = 0.05


def pose2sim_section(data: Path) -> None:
    base = data / "pose2sim-demo" / "S00_Demo_Session"
    trial = base / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
    calib = base / "S00_Calibration" / "Calib_qualisys.toml"
    folders = sorted((trial / "pose-associated").glob("cam*_json"))
    ref = read_markers(trial / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc", axes="ZXY")
    rule = TriangulationSettings(min_confidence=0.3, criterion="rms", max_reprojection_px=15.0)
    plain = TriangulationSettings(min_confidence=0.3, robust="none", refine=False)
    result = triangulate_trial(calib, folders, keypoints="body_25b", rate=60, settings=rule)
    obs, rig = result.observations, result.rig
    times = {}
    for label, st in (("casmocap", rule), ("plain DLT", plain)):
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            triangulate(rig, obs.pixels, obs.confidence, st)
            best = min(best, time.perf_counter() - t)
        times[label] = best / obs.pixels.shape[0] * 1e3
    cols = [result.markers.names.index(n) for n in ref.names]
    mine = result.markers.positions[:, cols]
    dist = np.linalg.norm(mine - ref.positions, axis=2)
    used = result.result.used[:, cols]
    pix = obs.pixels[:, cols]
    theirs = np.stack([np.linalg.norm(c.project(ref.positions.reshape(-1, 3)).reshape((*pix.shape[:2], 2)) - pix[:, :, i],
                                      axis=2) for i, c in enumerate(rig.cameras)], axis=2)
    n_used = used.sum(axis=2)
    theirs_rms = np.where(n_used > 0, np.sqrt(np.sum(np.where(used, theirs**2, 0.0), axis=2) / np.maximum(n_used, 1)), np.nan)
    ours = result.result.error_px[:, cols]
    ok = np.isfinite(ours) & np.isfinite(theirs_rms)
    print("\n### Pose2Sim demo, balancing trial (100 frames, 21 keypoints compared, 4 cameras)\n")
    print("| figure | casmocap | Pose2Sim |")
    print("|---|---|---|")
    print(f"| distance to Pose2Sim's points, median / 90th percentile [mm] | {np.nanmedian(dist) * 1e3:.2f} / "
          f"{np.nanpercentile(dist, 90) * 1e3:.1f} | - |")
    print(f"| points reconstructed | {np.isfinite(mine).all(axis=2).mean():.1%} | "
          f"{np.isfinite(ref.positions).all(axis=2).mean():.1%} (gaps interpolated) |")
    print(f"| median reprojection error on the cameras casmocap used [px] | {np.median(ours[ok]):.2f} | "
          f"{np.median(theirs_rms[ok]):.2f} |")
    print(f"| time per frame [ms] (plain weighted DLT, same run: {times['plain DLT']:.3f}) | {times['casmocap']:.3f} | - |")


def _synthetic(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    model = human()
    traj = markers_from_motion(model, walking(model, n_frames, 100.0, 1.3, rng))
    x = traj.positions.reshape(-1, 3)
    return x - np.array([x[:, 0].mean(), 0.0, x[:, 2].mean()])  # walking through the volume's centre


def synthetic_section(quick: bool) -> None:
    rng = np.random.default_rng(0)
    n_frames = 60 if quick else 200
    x = _synthetic(rng, n_frames)

    def trial(px: np.ndarray) -> np.ndarray:
        return px.reshape(n_frames, -1, *px.shape[1:])

    print(f"\n### Synthetic rigs ({len(x)} points: the built-in human's walking markers; 20 % of the detections "
          "missing unless said; threshold 1 + 5 sigma px)\n")
    print("| cameras | noise [px] | outliers | min cameras | reconstructed | median [mm] | p95 [mm] | gross (> 5 cm) "
          "| oracle DLT median [mm] | points with 2 inlier views or more | all-detection DLT median [mm] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    configs = [(n, 1.0, r, 2, 0.2) for n in (4, 8, 12) for r in (0.0, 0.05, 0.1, 0.2, 0.3)]
    configs += [(n, 1.0, r, 3, 0.2) for n in (4, 8, 12) for r in (0.2, 0.3)]
    configs += [(8, s, 0.2, 2, 0.2) for s in (0.5, 2.0)]
    # the 4-camera ring without occlusions: two inlier views or more for 97 % of the points at 20 %
    # outliers (87 % with 20 % of the detections missing)
    configs += [(4, 1.0, 0.2, 2, 0.0)]
    contested: dict[tuple[int, float], tuple[Rig, np.ndarray]] = {}
    for n_cams, sigma, rate, min_cameras, missing_rate in configs:
        rig = ring_rig(n_cams, rng=rng)
        px = np.stack([c.project(x) for c in rig.cameras], axis=1) + rng.normal(0, sigma, (len(x), n_cams, 2))
        missing = rng.random((len(x), n_cams)) < missing_rate
        outlier = (rng.random((len(x), n_cams)) < rate) & ~missing
        px[outlier] += rng.uniform(-200, 200, (int(outlier.sum()), 2))
        px[missing] = np.nan
        st = TriangulationSettings(max_reprojection_px=1.0 + 5.0 * sigma, min_cameras=min_cameras)
        res = triangulate(rig, trial(px), settings=st)  # as a trial (frames, markers): as triangulate_trial does
        err = np.linalg.norm(res.points.reshape(-1, 3) - x, axis=1)
        oracle = triangulate(rig, px, (~outlier).astype(float),
                             TriangulationSettings(robust="none", refine=False, min_confidence=0.5))
        plain = triangulate(rig, px, settings=TriangulationSettings(robust="none", refine=False))
        e_o = np.linalg.norm(oracle.points - x, axis=1)
        e_p = np.linalg.norm(plain.points - x, axis=1)
        occluded = "" if missing_rate == 0.2 else f", {missing_rate:.0%} missing"
        print(f"| {n_cams}{occluded} | {sigma:g} | {rate:.0%} | {min_cameras} | {np.isfinite(err).mean():.1%} | {np.nanmedian(err) * 1e3:.2f} "
              f"| {np.nanpercentile(err, 95) * 1e3:.2f} | {int(np.sum(err > GROSS_M))} | {np.nanmedian(e_o) * 1e3:.2f} "
              f"| {np.mean(((~outlier & ~missing).sum(axis=1)) >= 2):.1%} | {np.nanmedian(e_p) * 1e3:.1f} |")
        if min_cameras == 2 and rate in (0.2, 0.3) and sigma == 1.0 and missing_rate == 0.2:
            contested[(n_cams, rate)] = (rig, px)
    print("\nTwo-camera points against the other cameras that see them (`max_pair_dissent`) and against their "
          "marker's trajectory (`trajectory_gate_m`), min cameras 2, the same rigs and detections as the rows above:\n")
    print("| cameras | outliers | trajectory gate | max pair dissent | reconstructed | median [mm] | gross (> 5 cm) |")
    print("|---|---|---|---|---|---|---|")
    for (n_cams, rate), (rig, px) in contested.items():
        for gate, dissent in ((None, None), (None, 1), (None, 0), (0.02, None), (0.02, 0)):
            st = TriangulationSettings(max_reprojection_px=6.0, max_pair_dissent=dissent, trajectory_gate_m=gate)
            res = triangulate(rig, trial(px), settings=st)
            err = np.linalg.norm(res.points.reshape(-1, 3) - x, axis=1)
            default = gate == TriangulationSettings().trajectory_gate_m and dissent is None
            print(f"| {n_cams} | {rate:.0%} | {'off' if gate is None else f'{gate * 1e3:g} mm'} | "
                  f"{'none' if dissent is None else dissent}{' (default)' if default else ''} | {np.isfinite(err).mean():.1%} "
                  f"| {np.nanmedian(err) * 1e3:.2f} | {int(np.sum(err > GROSS_M))} |")


def linear_section(quick: bool) -> None:
    rng = np.random.default_rng(1)
    n_frames = 60 if quick else 200
    x = _synthetic(rng, n_frames)
    sensors = linear_rig(4, rng=rng)
    print("\n### Linear sensors (4 stations x 2 sensors, 0.5 units of noise, threshold 3 units; readings as a trial)\n")
    print("| outliers | max leverage | trajectory gate | reconstructed | median [mm] | p95 [mm] | gross (> 5 cm) |")
    print("|---|---|---|---|---|---|---|")
    for rate in (0.0, 0.1, 0.2):
        u = np.stack([s.read(x) for s in sensors], axis=1) + rng.normal(0, 0.5, (len(x), len(sensors)))
        out = rng.random(u.shape) < rate
        u[out] += rng.uniform(-300, 300, int(out.sum()))
        for lev, gate in ((0.95, 0.02), (0.95, None), (1.0, None)):
            got, _, _, _ = triangulate_linear(sensors, u.reshape(n_frames, -1, len(sensors)), max_residual=3.0,
                                              max_leverage=lev, trajectory_gate_m=gate)
            err = np.linalg.norm(got.reshape(-1, 3) - x, axis=1)
            default = lev == 0.95 and gate == 0.02
            print(f"| {rate:.0%} | {lev:g}{' (off)' if lev == 1.0 else ''} | {'off' if gate is None else f'{gate * 1e3:g} mm'}"
                  f"{' (default)' if default else ''} | {np.isfinite(err).mean():.1%} "
                  f"| {np.nanmedian(err) * 1e3:.2f} | {np.nanpercentile(err, 95) * 1e3:.2f} | {int(np.sum(err > GROSS_M))} |")


def matching_section(quick: bool) -> None:
    from casmocap.cameras.matching import match_frame

    rng = np.random.default_rng(2)
    frames = _synthetic(rng, 10 if quick else 40).reshape(-1, 47, 3)
    print("\n### Unlabelled detections (the built-in human's 47 markers shuffled in every view, 0.5 px noise, 10 % "
          "missing, ghost detections; thresholds 3 px, at least 3 cameras)\n")
    print("| cameras | ghosts per view | markers found | wrong points (> 1 cm from every marker) | duplicates | median [mm] "
          "| ms per frame |")
    print("|---|---|---|---|---|---|---|")
    for n_cams, ghosts in ((4, 0), (8, 0), (8, 10), (12, 10)):
        rig = ring_rig(n_cams, rng=rng)
        found = wrong = dup = total = 0
        errs: list[float] = []
        t = time.perf_counter()
        for x in frames:
            views = []
            for cam in rig.cameras:
                p = cam.project(x) + rng.normal(0, 0.5, (len(x), 2))
                p = p[rng.random(len(x)) >= 0.1]
                p = np.vstack([p, rng.uniform([0, 0], cam.size, (ghosts, 2))]) if ghosts else p
                views.append(p[rng.permutation(len(p))])
            got = match_frame(rig, views)
            d = np.linalg.norm(got.points[:, None] - x[None], axis=2)
            near = d.min(axis=1)
            good = near < 0.01
            wrong += int((~good).sum())
            idx = d.argmin(axis=1)[good]
            dup += len(idx) - len(set(idx))
            found += len(set(idx))
            total += len(x)
            errs += list(near[good])
        dt = (time.perf_counter() - t) / len(frames) * 1e3
        print(f"| {n_cams} | {ghosts} | {found / total:.1%} | {wrong} | {dup} | {np.median(errs) * 1e3:.2f} | {dt:.0f} |")


def bundle_section(data: Path) -> None:
    import cv2

    rng = np.random.default_rng(5)
    truth = ring_rig(8, rng=rng)
    x = rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (400, 3))
    views = np.stack([c.project(x) for c in truth.cameras], axis=1) + rng.normal(0, 1.0, (400, 8, 2))
    start = perturbed_rig(truth, rng)
    guess = triangulate(start, views, settings=TriangulationSettings(robust="none")).points
    point, camera = np.nonzero(np.ones((400, 8), dtype=bool))
    t = time.perf_counter()
    adj = adjust_points(start, camera, point, views[point, camera], guess)
    dt = time.perf_counter() - t

    def worst(rig: Rig) -> tuple[float, float]:
        moved = max(float(np.linalg.norm(a.centre - b.centre)) for a, b in zip(rig.cameras, truth.cameras))
        turned = max(float(np.degrees(np.linalg.norm(cv2.Rodrigues(a.rotation @ b.rotation.T)[0])))
                     for a, b in zip(rig.cameras, truth.cameras))
        return moved * 1e3, turned

    print("\n### Bundle adjustment\n")
    print("| case | observations | median reprojection before / after [px] | worst camera before / after | time [s] |")
    print("|---|---|---|---|---|")
    (m0, r0), (m1, r1) = worst(start), worst(adj.rig)
    print(f"| synthetic 8 cameras, perturbed 1-3 deg / 2-5 cm, 1 px noise | {adj.observations} | "
          f"{adj.before_px:.2f} / {adj.after_px:.2f} | {m0:.1f} mm, {r0:.2f} deg / {m1:.1f} mm, {r1:.3f} deg | {dt:.2f} |")
    base = data / "pose2sim-demo" / "S00_Demo_Session"
    trial = base / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
    t = time.perf_counter()
    rig, report = refine_calibration(base / "S00_Calibration" / "Calib_qualisys.toml",
                                     sorted((trial / "pose-associated").glob("cam*_json")), keypoints="body_25b", rate=60,
                                     settings=TriangulationSettings(min_confidence=0.3, criterion="rms"))
    dt = time.perf_counter() - t
    moved = max(c["moved_m"] for c in report["cameras"]) * 1e3
    print(f"| Pose2Sim's Qualisys calibration on the balancing trial's keypoints | {report['observations']} | "
          f"{report['median_px']['before']:.2f} / {report['median_px']['after']:.2f} | cameras moved up to {moved:.0f} mm | "
          f"{dt:.2f} |")
    del rig


def throughput_section() -> None:
    rng = np.random.default_rng(3)
    rig = ring_rig(8, rng=rng)
    x = rng.uniform([-0.8, 0.1, -0.8], [0.8, 1.9, 0.8], (20000, 3))
    px = np.stack([c.project(x) for c in rig.cameras], axis=1) + rng.normal(0, 1.0, (20000, 8, 2))
    print("\n### Throughput (20 000 points x 8 cameras, 1 px noise, best of 3) [point-views per second]\n")
    print("| settings | point-views / s |")
    print("|---|---|")
    for label, st in (("plain weighted DLT (no robustness, no refinement)", TriangulationSettings(robust="none", refine=False)),
                      ("DLT + refinement", TriangulationSettings(robust="none")),
                      ("default (LO-RANSAC where a camera disagrees, exclusion, refinement)",
                       TriangulationSettings(max_reprojection_px=6.0))):
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            triangulate(rig, px, settings=st)
            best = min(best, time.perf_counter() - t)
        print(f"| {label} | {px.shape[0] * px.shape[1] / best:,.0f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--quick", action="store_true", help="fewer synthetic frames")
    parser.add_argument("--sections", default="all",
                        help="comma list of pose2sim, synthetic, linear, matching, bundle, throughput")
    args = parser.parse_args()
    sections = {"pose2sim": lambda: pose2sim_section(args.data), "synthetic": lambda: synthetic_section(args.quick),
                "linear": lambda: linear_section(args.quick), "matching": lambda: matching_section(args.quick),
                "bundle": lambda: bundle_section(args.data), "throughput": throughput_section}
    chosen = list(sections) if args.sections == "all" else args.sections.split(",")
    unknown = [c for c in chosen if c not in sections]
    if unknown:
        parser.error(f"unknown sections {unknown}: choose from {', '.join(sections)}")
    for name in chosen:
        sections[name]()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
