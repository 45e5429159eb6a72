"""Non-penetration scenarios: every method's penetration, discrepancy and time, with and without
the scene, idle and beside a CPU-bound process, in one run.

Usage::

    python benchmarks/contact.py [--frames N] [--busy 1] [--skip-opensim] [--far-only | --timing-only] [--json results/contact.json]

For each scenario of ``problems/contact.py`` (obstacles placed from the motion so that markers or
proxies go a few centimetres into them):

- casmocap's fast path (default) and IPOPT per level with the scene; the god-object method; Jacobian
  IK with repulsion rows; OpenSim's IK tool (on the Gait2392 scenario, without the scene: it has
  no obstacles) -- scored from forward kinematics by the harness;
- the independent check of casmocap's postures: proxy cores placed from the body frames, the
  signed distance of trimesh (meshes: ``trimesh.proximity.signed_distance``, negated) or of the
  analytic obstacle sampled at 801 points per core; its worst penetration, and its difference
  from the per-frame record's ``min_clearance_mm``;
- time per frame of casmocap's fast path with and without the scene, measured in the same run,
  alternating, idle and beside ``--busy`` CPU-bound processes: the ratio is the cost of the scene;
- level 1 against IPOPT per level started from the fast path's solution of each frame, the
  contacts settled as the reconstructor settles them (where IPOPT finds it lower, the fast path
  stopped short of the optimum; a frame IPOPT cannot settle is not compared);
- (without ``-p``; alone with ``--far-only``) the same for a scene whose obstacles are all far
  away, with the postures and iterations compared with no scene.

``--timing-only``: the times with and without each scene (and the far scene) alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.optimality import ipopt_from_solution  # noqa: E402
from benchmarks.real_data_speed import busy  # noqa: E402
from casmocap.benchmark import ProblemUnavailable, compare, load_entrants, select  # noqa: E402
from casmocap.collision import Contacts, MeshObstacle  # noqa: E402
from casmocap.kinematics import Kinematics  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from problems import contact  # noqa: E402

ENTRANTS = ["casmocap-gn-levels", "casmocap-ipopt-levels", "god-object", "dls-repulsion", "fabrik"]


def independent_penetration(problem, q: np.ndarray, n: int = 801) -> np.ndarray:
    """Per frame, the smallest clearance [m] of any proxy by an independent computation."""
    import trimesh

    contacts = Contacts(problem.model, problem.environment)
    kin = Kinematics(problem.model)
    frames = {p.body: kin.frame_function(p.body) for p in contacts.proxies}
    t = np.linspace(0.0, 1.0, n)[:, None]
    out = np.full(len(q), np.inf)
    for k, qk in enumerate(q):
        for p in contacts.proxies:
            rotation, origin = (np.asarray(v) for v in frames[p.body](qk))
            a, b = origin.ravel() + rotation @ p.a, origin.ravel() + rotation @ p.b
            pts = a + t * (b - a)
            for o in contacts.scene.obstacles:
                if isinstance(o, MeshObstacle):
                    lo, hi = o.bounds
                    if np.any(np.maximum(a, b) + p.radius + 0.05 < lo) or np.any(np.minimum(a, b) - p.radius - 0.05 > hi):
                        continue
                    sd = -trimesh.proximity.signed_distance(o.mesh, pts)
                else:
                    sd = o.signed_distance(pts)
                out[k] = min(out[k], float(sd.min()) - p.radius)
    return out


def _alternating(with_scene: TrialReconstructor, without: TrialReconstructor, trajectories, loads: list[int],
                 repeats: int) -> dict:
    """ms/frame of the two drivers on the same trajectories, run one after the other ``repeats``
    times (best of them), per load: {"idle" | "busyN": {scene, none, ratio}}."""
    out = {}
    for load in loads:
        times: dict[str, list[float]] = {"scene": [], "none": []}
        with busy(load):
            for _ in range(repeats):
                for key, driver in (("scene", with_scene), ("none", without)):
                    t0 = time.perf_counter()
                    rec = driver.run(trajectories)
                    times[key].append((time.perf_counter() - t0) * 1e3 / len(rec.records))
        scene, none = min(times["scene"]), min(times["none"])
        out["idle" if load == 0 else f"busy{load}"] = {"scene_ms_per_frame": scene, "none_ms_per_frame": none,
                                                      "ratio": scene / none}
    return out


def timing(problem, loads: list[int], repeats: int = 2) -> dict:
    """ms/frame of the fast path with and without the scene, alternating, per load."""
    assert problem.trajectories is not None
    with_scene = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    without = TrialReconstructor(problem.model, problem.hierarchy)
    for driver in (with_scene, without):  # warm-up: graphs built, caches filled
        driver.run(problem.trajectories)
    return _alternating(with_scene, without, problem.trajectories, loads, repeats)


def far_scene(loads: list[int], repeats: int = 3) -> dict:
    """A scene whose obstacles are all far away (a plane 50 m below, a sphere 80 m up, a box 30 m
    and a mesh 40 m away) on a 100-frame walk of the built-in human: the postures and iterations
    against no scene, and ms/frame of both (alternating, best of ``repeats``) per load."""
    import trimesh

    from casmocap.collision import Box, Environment, HalfSpace, Scene, Sphere
    from casmocap.model import human
    from casmocap.synthetic import markers_from_motion, walking

    model = human()
    markers = markers_from_motion(model, walking(model, 100, 100.0, 1.3, np.random.default_rng(1)))
    shed = trimesh.creation.box([1.0, 1.0, 1.0])
    shed.apply_translation([40.0, 0.0, 0.0])
    scene = Scene((
        HalfSpace("deep", np.array([0.0, -50.0, 0.0]), np.array([0.0, 1.0, 0.0])),
        Sphere("moon", np.array([0.0, 80.0, 0.0]), 1.0),
        Box("crate", np.array([0.0, 0.0, 30.0]), np.ones(3), np.eye(3)),
        MeshObstacle("shed", shed),
    ))
    with_scene = TrialReconstructor(model, environment=Environment(scene))
    without = TrialReconstructor(model)
    far, free = with_scene.run(markers), without.run(markers)
    out: dict = {
        "max_coordinate_difference_deg": float(np.degrees(np.max(np.abs(far.q - free.q)))),
        "same_iterations": [r.iterations for r in far.records] == [r.iterations for r in free.records],
    }
    out.update(_alternating(with_scene, without, markers, loads, repeats))
    return out


def _print_timing(timings: dict) -> None:
    for label, t in timings.items():
        print(f"fast path {label}: {t['scene_ms_per_frame']:.2f} ms/frame with the scene, "
              f"{t['none_ms_per_frame']:.2f} without: {t['ratio']:.2f}x", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, help="first frames of each scenario (default: all)")
    parser.add_argument("--busy", type=int, default=1, help="CPU-bound processes beside the busy run")
    parser.add_argument("--skip-opensim", action="store_true")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("-p", "--problem", action="append", help="scenario name or glob")
    parser.add_argument("--far-only", action="store_true", help="only the scene whose obstacles are all far away")
    parser.add_argument("--repeats", type=int, default=2,
                        help="runs with and without each scene, alternating, per load (best of them)")
    parser.add_argument("--timing-only", action="store_true",
                        help="only the cost of each scene (with / without it, idle and busy) and the far scene")
    args = parser.parse_args()
    entrants = select(load_entrants(ROOT / "solvers"), ENTRANTS)
    opensim = [] if args.skip_opensim else select(load_entrants(ROOT / "solvers"), ["opensim-ik"])
    results: dict = {}
    for spec in [] if args.far_only else select(contact.PROBLEMS, args.problem, "problem"):
        try:
            problem = spec.load(args.frames)
        except ProblemUnavailable as exc:
            print(f"{spec.name}: unavailable ({exc})")
            continue
        print(f"## {problem.name} ({problem.n_frames} frames): {problem.description}", flush=True)
        if args.timing_only:
            results[problem.name] = {"frames": problem.n_frames, "timing": timing(problem, [0, args.busy], args.repeats)}
            _print_timing(results[problem.name]["timing"])
            continue
        comparison = compare([spec], entrants, max_frames=args.frames)
        rows = {r["solver"]: r for r in comparison.rows()}
        if opensim and problem.files is not None:
            # OpenSim has no obstacles: solved without the scene, scored with it
            bare = replace(spec, build=lambda p=problem: replace(p, environment=None))
            peer = compare([bare], opensim, max_frames=args.frames).outcomes[0]
            row = peer.summary()
            if peer.result is not None:
                clear = np.array([Contacts(problem.model, problem.environment).clearances(q).min()
                                  for q in peer.result.q if np.all(np.isfinite(q))])
                row["max_penetration_mm"] = float(max(0.0, -clear.min()) * 1e3) if clear.size else None
                row["note"] = "solved without the scene (no obstacles in OpenSim), scored with it"
            rows["opensim-ik"] = row
        # casmocap's records against the independent check
        reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
        rec = reconstructor.run(problem.trajectories)
        check = independent_penetration(problem, rec.q)
        reported = np.array([r.contact.min_clearance_mm for r in rec.records])
        near = check < 0.04  # the records give a lower bound for pairs beyond the broad phase's reach
        results[problem.name] = {
            "frames": problem.n_frames,
            "rows": rows,
            "independent_max_penetration_mm": float(max(0.0, -check.min()) * 1e3),
            "record_vs_independent_max_diff_mm": float(np.max(np.abs(reported - check * 1e3)[near])) if near.any() else None,
            "clearance_error_max_mm": float(max(r.contact.clearance_error_mm for r in rec.records)),
            "frames_flagged": {flag: sum(any(f.startswith(flag) for f in r.flags) for r in rec.records)
                               for flag in ("contact", "infeasible_contact", "contact_unsettled", "fallback")},
            "timing": timing(problem, [0, args.busy], args.repeats),
            "against_ipopt": ipopt_from_solution(
                reconstructor, problem.model, problem.trajectories, rec,
                judge=TrialReconstructor(problem.model, problem.hierarchy, method="ipopt", environment=problem.environment)),
        }
        res = results[problem.name]
        print("| method | max penetration [mm] | discrepancy [mm] | frames in contact | success | ms/frame (median) |")
        print("|---|---|---|---|---|---|")
        for name, r in rows.items():
            if r["supported"]:
                print(f"| {name} | {r['max_penetration_mm']:.4g} | {r['discrepancy_mm'] or 0:.4g} | "
                      f"{r['frames_in_contact']} | {r['success_rate']:.2f} | {r['time_median_ms']:.3g} |"
                      if r["max_penetration_mm"] is not None else f"| {name} | - | - | - | - | - |")
            else:
                print(f"| {name} | - | - | - | - | {r['note']} |")
        print(f"independent check (trimesh / analytic, 801 points per core): max penetration "
              f"{res['independent_max_penetration_mm']:.2e} mm; record vs check max (frames within 4 cm) "
              f"{res['record_vs_independent_max_diff_mm'] or 0:.2e} mm; solver-vs-exact clearance "
              f"{res['clearance_error_max_mm']:.2e} mm; flags {res['frames_flagged']}")
        _print_timing(res["timing"])
        a = res["against_ipopt"]
        print(f"IPOPT per level from the fast path's solutions (contacts settled as the reconstructor does) finds level 1 "
              f"lower by > 1e-6 on {a['frames_ipopt_lower']} of {problem.n_frames} frames (worst {a['worst_relative']:.2e}, "
              f"frame {a['worst_frame']}); {a['not_compared']} not compared (unsettled)")
        print(flush=True)
    if not args.problem:
        far = far_scene([0, args.busy])
        results["far scene"] = far
        print("## a far scene (4 obstacles 30-80 m away), built-in human walk, 100 frames")
        print(f"postures against no scene: {far['max_coordinate_difference_deg']:.1e} deg at most; "
              f"same iterations on every frame: {far['same_iterations']}")
        _print_timing({label: far[label] for label in ("idle", f"busy{args.busy}")})
        print(flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
