"""Speed on real residuals beside OpenSim 4.6, idle and busy, in one run.

Usage::

    python benchmarks/real_data_speed.py [--data DIR] [--busy 1] [--json results/real_data_speed.json]
                                         [--skip-opensim] [--sections all|ik|jobs|tracker|profile]

Sections (every ratio compares figures measured in this same run):

1. ``ik``: per-frame and whole-command times of casmocap (single level or the OpenSim setup,
   default two levels, pelvis/feet three levels; fallback counts) beside OpenSim's IK tool on
   models that do not fit their markers exactly: both Arnold2013 subjects' markers on
   ``unscaled_generic.osim`` (centimetre residuals) and the Gait2392 walk with its setup; once on an
   idle machine and once beside ``--busy`` CPU-bound processes. Whole commands with a cold
   (empty) and a warm function cache. Then the objective of each solution judged by OpenSim's own
   forward kinematics, and the ground-truth error on the exact Arnold2013 models.
2. ``jobs``: ``casmocap ik --jobs 2`` against ``--jobs 1`` on a 1000-frame trial (the Arnold2013
   subject01 walk on the generic model, played back and forth), and whether the outputs agree.
3. ``tracker``: streaming latency of :class:`casmocap.Tracker` (median and p99) on the built-in
   human (47 markers) and on an Arnold2013 subject (64 markers), SX virtual machine and compiled C.
4. ``profile``: where the time of a cold and of a warm ``casmocap ik`` goes.
"""

from __future__ import annotations

import argparse
import compileall
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.fk import q_from_motion  # noqa: E402
from casmocap.hierarchy import default_marker_hierarchy, pelvis_feet_hierarchy, single_level  # noqa: E402
from casmocap.io import read_markers, read_motion, write_markers, write_motion  # noqa: E402
from casmocap.io.opensim_setup import read_ik_setup  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.motion import MarkerTrajectories  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.session import hierarchy_from_setup  # noqa: E402
from solvers import opensim_peer  # noqa: E402

BUSY_LOOP = "import time\nend = time.time() + 3600\nwhile time.time() < end:\n    pass\n"


@contextlib.contextmanager
def busy(n: int) -> Iterator[None]:
    """``n`` CPU-bound processes beside the measurement (killed at the end)."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(n)]
    try:
        time.sleep(0.5 if n else 0.0)
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def trials(data: Path) -> list[dict]:
    arnold = data / "nimble-arnold2013-synthetic"
    gait = data / "osim-gait2392-walk"
    out = [
        {"name": f"Arnold2013 {s} on unscaled_generic", "model": arnold / "unscaled_generic.osim",
         "markers": arnold / s / "trials" / "walk2" / "markers.trc", "accuracy": 1e-6}
        for s in ("subject01", "subject02")
    ]
    out.append({"name": "Gait2392 walk with its setup, 0.5-2.5 s", "model": gait / "subject01_simbody.osim",
                "markers": gait / "subject01_walk1.trc", "setup": gait / "subject01_Setup_IK.xml",
                "range": (0.5, 2.5)})
    # the same walk as a new user would run it: every marker at weight 1, no coordinate tasks
    out.append({"name": "Gait2392 walk, every marker at weight 1, 0.5-2.5 s", "model": gait / "subject01_simbody.osim",
                "markers": gait / "subject01_walk1.trc", "range": (0.5, 2.5), "accuracy": 1e-6})
    return out


def hierarchies(trial: dict, model, used) -> list[tuple[str, object, list[str]]]:
    if "setup" in trial:
        first = ("setup (1 level)", hierarchy_from_setup(model, read_ik_setup(trial["setup"])), ["--setup", str(trial["setup"])])
    else:
        first = ("single level", single_level(model, used), ["--single-level"])
    return [
        first,
        ("default 2 levels", default_marker_hierarchy(model, used), []),
        ("pelvis/feet 3 levels", pelvis_feet_hierarchy(model, used), ["--pelvis-feet"]),
    ]


def command(trial: dict, extra: list[str], out: Path, cache: Path, jobs: int = 1) -> float:
    args = [sys.executable, "-m", "casmocap.cli", "ik"]
    if "--setup" in extra:
        args += [*extra, "-o", str(out), "--quiet"]
    else:
        args += [str(trial["markers"]), "--model", str(trial["model"]), "-o", str(out), "--quiet", *extra]
        if "range" in trial:
            args += ["--start", str(trial["range"][0]), "--end", str(trial["range"][1])]
    if jobs > 1:
        args += ["--jobs", str(jobs)]
    env = {**os.environ, "CASMOCAP_CACHE": str(cache)}
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=env, cwd=ROOT)
    return time.perf_counter() - t0


def ik_section(data: Path, n_busy: int, with_opensim: bool, tmp: Path) -> dict:
    results: dict = {}
    for load in (0, n_busy):
        label = "idle" if load == 0 else f"busy ({load} CPU-bound process{'es' if load > 1 else ''} beside)"
        print(f"\n### {label}\n")
        print("| trial | method | ms/frame median | p90 | iterations | fallbacks | solved | command cold [s] | command warm [s] |")
        print("|---|---|---|---|---|---|---|---|---|")
        rows = []
        with busy(load):
            for trial in trials(data):
                model = load_osim(trial["model"])
                traj = read_markers(trial["markers"])
                used = [m for m in model.marker_names if m in traj.names]
                start, end = trial.get("range", (None, None))
                os_row = None
                if with_opensim:
                    res = opensim_peer.run_opensim_ik(
                        trial["model"], trial["markers"], output_dir=tmp / f"os_{len(rows)}_{load}",
                        setup=trial.get("setup"), accuracy=trial.get("accuracy"),
                        time_range=trial.get("range"),
                    )
                    os_row = {"trial": trial["name"], "method": f"OpenSim 4.6 (accuracy {res.accuracy:g})",
                              "ms": res.timings.per_frame_s * 1e3, "wall": res.timings.wall_s,
                              "motion": str(res.motion_path)}
                for name, h, extra in hierarchies(trial, model, used):
                    rec = TrialReconstructor(model, h)
                    recon = rec.run(traj, start=start, end=end)
                    walls = np.array([r.wall_ms for r in recon.records])
                    iters = np.array([r.iterations for r in recon.records])
                    mot = tmp / f"ours_{len(rows)}_{load}.mot"
                    write_motion(mot, recon.motion, rotational=model)
                    cache = Path(tempfile.mkdtemp(dir=tmp))
                    cold = command(trial, extra, tmp / "cli.mot", cache)
                    warm = command(trial, extra, tmp / "cli.mot", cache)
                    row = {"trial": trial["name"], "method": f"casmocap {name}", "ms": float(np.median(walls)),
                           "p90": float(np.percentile(walls, 90)), "iterations": float(np.median(iters)),
                           "fallbacks": sum("fallback" in r.flags for r in recon.records),
                           "frames": len(recon.records), "solved": recon.success_rate,
                           "cold": cold, "warm": warm, "motion": str(mot)}
                    rows.append(row)
                    print(f"| {row['trial']} | {row['method']} | {row['ms']:.2f} | {row['p90']:.2f} | {row['iterations']:.0f} | "
                          f"{row['fallbacks']}/{row['frames']} | {row['solved']:.3f} | {cold:.2f} | {warm:.2f} |")
                if os_row:
                    rows.append(os_row)
                    print(f"| {os_row['trial']} | {os_row['method']} | {os_row['ms']:.2f} | | | | | {os_row['wall']:.2f} (process) | |")
                    for row in rows[-4:-1]:
                        print(f"|  | ratio {row['method']} | {os_row['ms'] / row['ms']:.1f}x per frame | | | | | "
                              f"{os_row['wall'] / row['cold']:.1f}x | {os_row['wall'] / row['warm']:.1f}x |")
        results[label] = rows
    if with_opensim:
        results["objectives"] = objective_check(data, results["idle"])
    results["truth"] = truth_check(data)
    return results


def objective_check(data: Path, rows: list[dict]) -> list[dict]:
    """Each solution's objective, from OpenSim's own forward kinematics, against OpenSim's."""
    print("\n### Objective judged by OpenSim's forward kinematics (idle run's solutions)\n")
    print("| trial | solution | frames <= OpenSim (rel 1e-6) | max relative excess | median objective [m^2] |")
    print("|---|---|---|---|---|")
    out = []
    for trial in trials(data):
        mine = [r for r in rows if r["trial"] == trial["name"] and "motion" in r]
        values = {}
        for r in mine:
            if "pelvis" in r["method"] or ("setup" in trial and "default" in r["method"]):
                continue  # another problem (pelvis and feet alone first; no setup weights)
            ev = opensim_peer.evaluate_opensim_marker_errors(
                trial["model"], trial["markers"], r["motion"], setup=trial.get("setup"), time_range=trial.get("range"),
            )
            objective = ev.weighted_squared_error.copy()
            if "setup" in trial:  # the setup's coordinate tasks are part of its objective
                setup = read_ik_setup(trial["setup"])
                model = load_osim(trial["model"])
                motion = read_motion(r["motion"], rotational=model)
                for task in setup.coordinate_tasks:
                    if task.apply and task.weight > 0 and task.name in motion.names:
                        target = model.coordinate(task.name).default if task.value_type.value == "default_value" else task.value
                        objective += task.weight * (motion.column(task.name)[: len(objective)] - target) ** 2
            values[r["method"]] = objective
        base = next(v for k, v in values.items() if k.startswith("OpenSim"))
        for name, obj in values.items():
            n = min(len(obj), len(base))
            ok = int(np.sum(obj[:n] <= base[:n] * (1 + 1e-6)))
            excess = float(np.max((obj[:n] - base[:n]) / base[:n]))
            out.append({"trial": trial["name"], "solution": name, "ok": ok, "n": n, "excess": excess})
            print(f"| {trial['name']} | {name} | {ok}/{n} | {excess:+.2e} | {np.median(obj):.8g} |")
    return out


def truth_check(data: Path) -> list[dict]:
    """Nothing traded for speed: the default hierarchy on the exact Arnold2013 models."""
    print("\n### Ground truth on the exact Arnold2013 models (default hierarchy)\n")
    print("| subject | mean RMS [deg] | worst RMS [deg] | worst max [deg] | fallbacks |")
    print("|---|---|---|---|---|")
    out = []
    for s in ("subject01", "subject02"):
        folder = data / "nimble-arnold2013-synthetic" / s
        model = load_osim(folder / f"{s}.osim")
        traj = read_markers(folder / "trials" / "walk2" / "markers.trc")
        truth = read_motion(folder / "coordinates.sto", rotational=model)
        recon = TrialReconstructor(model).run(traj)
        q_true = q_from_motion(model, truth)
        idx = [int(np.argmin(np.abs(truth.times - t))) for t in traj.times]
        rot = [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational]
        err = np.degrees(np.abs(recon.q[:, rot] - q_true[idx][:, rot]))
        rms = np.sqrt(np.mean(err**2, axis=0))
        fb = sum("fallback" in r.flags for r in recon.records)
        out.append({"subject": s, "mean": float(rms.mean()), "worst": float(rms.max()), "max": float(err.max()), "fallbacks": fb})
        print(f"| {s} | {rms.mean():.2e} | {rms.max():.2e} | {err.max():.2e} | {fb}/{len(recon.records)} |")
    return out


def jobs_section(data: Path, tmp: Path) -> dict:
    folder = data / "nimble-arnold2013-synthetic"
    model_path = folder / "unscaled_generic.osim"
    traj = read_markers(folder / "subject01" / "trials" / "walk2" / "markers.trc")
    order = []
    while len(order) < 1000:  # back and forth: a continuous motion of 1000 frames
        order.extend(range(traj.n_frames) if len(order) // traj.n_frames % 2 == 0 else range(traj.n_frames - 1, -1, -1))
    order = np.array(order[:1000])
    long = MarkerTrajectories(traj.names, np.arange(1000) / traj.rate, traj.positions[order], None, traj.rate)
    markers = tmp / "long.trc"
    write_markers(markers, long)
    trial = {"model": model_path, "markers": markers}
    cache = Path(tempfile.mkdtemp(dir=tmp))
    command(trial, [], tmp / "warmup.mot", cache)  # both measured with a warm cache
    walls = {}
    for jobs in (1, 2):
        walls[jobs] = command(trial, [], tmp / f"jobs{jobs}.mot", cache, jobs=jobs)
    model = load_osim(model_path)
    a = read_motion(tmp / "jobs1.mot", rotational=model)
    b = read_motion(tmp / "jobs2.mot", rotational=model)
    diff = max(float(np.max(np.abs(np.degrees(a.column(n) - b.column(n))))) for n in model.q_names if model.coordinate(n).is_rotational)
    flags = [(tmp / f"jobs{j}.frames.csv").read_text().splitlines() for j in (1, 2)]
    col = flags[0][0].split(",").index("flags")
    same_flags = [r.split(",")[col] for r in flags[0]] == [r.split(",")[col] for r in flags[1]]
    print("\n### --jobs on a 1000-frame trial (Arnold2013 subject01 on the generic model, warm cache)\n")
    print("| jobs | whole command [s] | speed-up | max coordinate difference [deg] | same flags |")
    print("|---|---|---|---|---|")
    print(f"| 1 | {walls[1]:.2f} | 1.00x | | |")
    print(f"| 2 | {walls[2]:.2f} | {walls[1] / walls[2]:.2f}x | {diff:.1e} | {same_flags} |")
    return {"walls": walls, "max_diff_deg": diff, "same_flags": same_flags}


def tracker_section(data: Path) -> dict:
    from casmocap.ik.gauss_newton import GaussNewtonSettings
    from casmocap.model.human import human
    from casmocap.synthetic import add_noise, markers_from_motion, walking
    from casmocap.tracker import Tracker

    rng = np.random.default_rng(0)
    hm = human()
    hmarkers, _ = add_noise(markers_from_motion(hm, walking(hm, 300, 100.0, 1.3, rng)), 1e-3, rng)
    folder = data / "nimble-arnold2013-synthetic" / "subject01"
    am = load_osim(folder / "subject01.osim")
    amarkers = read_markers(folder / "trials" / "walk2" / "markers.trc")
    print("\n### Tracker latency (one frame per update, first frame with its root fit excluded)\n")
    print("| model | markers | functions | median [ms] | p99 [ms] | max [ms] | solved |")
    print("|---|---|---|---|---|---|---|")
    out = []
    for label, model, markers in (("built-in human, 1 mm noise", hm, hmarkers), ("Arnold2013 subject01 (exact)", am, amarkers)):
        for codegen in (False, True):
            tracker = Tracker(model, gauss_newton=GaussNewtonSettings(codegen=codegen))
            stream = markers.select(tracker.marker_names).positions
            results = [tracker.update(p) for p in stream]
            lat = np.array([r.wall_ms for r in results[1:]])
            kind = "compiled C" if codegen else "SX VM"
            solved = float(np.mean([r.success for r in results]))
            out.append({"model": label, "functions": kind, "median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "solved": solved})
            print(f"| {label} | {len(tracker.marker_names)} | {kind} | {np.median(lat):.2f} | {np.percentile(lat, 99):.2f} | {lat.max():.2f} | {solved:.3f} |")
    return {"rows": out}


PROFILE_SCRIPT = """
import sys, time, json
t0 = time.perf_counter()
import casmocap
from casmocap.io import read_markers, write_motion
from casmocap.io.records import write_rows_csv
from casmocap.model.osim import load_osim
from casmocap.reconstruct import TrialReconstructor
from casmocap.hierarchy import default_marker_hierarchy
t1 = time.perf_counter()
model = load_osim(sys.argv[1]); t2 = time.perf_counter()
markers = read_markers(sys.argv[2]); t3 = time.perf_counter()
rec = TrialReconstructor(model, default_marker_hierarchy(model, [m for m in model.marker_names if m in markers.names]))
t4 = time.perf_counter()
recon = rec.run(markers); t5 = time.perf_counter()
first = recon.records[0].wall_ms / 1e3
write_motion(sys.argv[3], recon.motion, rotational=model)
write_rows_csv(sys.argv[3] + ".frames.csv", [r.as_row() for r in recon.records]); t6 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "load model": t2 - t1, "read markers": t3 - t2, "build solver": t4 - t3,
                  "first frame (root fit)": first, "other frames": t5 - t4 - first, "write": t6 - t5}))
"""


def profile_section(data: Path, tmp: Path) -> dict:
    folder = data / "nimble-arnold2013-synthetic"
    args = [str(folder / "unscaled_generic.osim"), str(folder / "subject01" / "trials" / "walk2" / "markers.trc"), str(tmp / "p.mot")]
    cache = Path(tempfile.mkdtemp(dir=tmp))
    env = {**os.environ, "CASMOCAP_CACHE": str(cache)}
    out = {}
    for label in ("cold cache", "warm cache"):
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", PROFILE_SCRIPT, *args], check=True, capture_output=True, text=True, env=env, cwd=ROOT)
        total = time.perf_counter() - t0
        phases = json.loads(done.stdout.strip().splitlines()[-1])
        phases["interpreter start and rest"] = total - sum(phases.values())
        out[label] = {"total": total, **phases}
    print("\n### Where a `casmocap ik` goes (Arnold2013 subject01 on the generic model, default hierarchy, 223 frames) [s]\n")
    names = list(out["cold cache"])
    print("| phase | " + " | ".join(out) + " |")
    print("|---|" + "---|" * len(out))
    for n in names:
        print(f"| {n} | " + " | ".join(f"{out[k][n]:.3f}" for k in out) + " |")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(ROOT.parent / "shared" / "data")))
    parser.add_argument("--busy", type=int, default=1, help="CPU-bound processes beside the busy run")
    parser.add_argument("--json", help="write the figures to this JSON file")
    parser.add_argument("--skip-opensim", action="store_true")
    parser.add_argument("--sections", default="all", help="comma list of ik, jobs, tracker, profile")
    args = parser.parse_args()
    data = Path(args.data)
    sections = {"ik", "jobs", "tracker", "profile"} if args.sections == "all" else set(args.sections.split(","))
    with_opensim = not args.skip_opensim
    if with_opensim and opensim_peer.find_opensim_python() is None:
        print("OpenSim venv not found: creating it (pip install opensim) ...", flush=True)
        opensim_peer.ensure_opensim_env()
    print(f"machine: {os.cpu_count()} cores; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    # casmocap's modules byte-compiled before any command is timed, as an installation from a
    # wheel leaves them (and as OpenSim's Python package is installed): without it, in an
    # environment that sets PYTHONDONTWRITEBYTECODE, every command compiles its sources again
    # (about 0.1 s of its start-up)
    compileall.compile_dir(ROOT / "casmocap", quiet=1)
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if "ik" in sections:
            results["ik"] = ik_section(data, args.busy, with_opensim, tmp)
        if "jobs" in sections:
            results["jobs"] = jobs_section(data, tmp)
        if "tracker" in sections:
            results["tracker"] = tracker_section(data)
        if "profile" in sections:
            results["profile"] = profile_section(data, tmp)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1, default=lambda o: o if not isinstance(o, float) or math.isfinite(o) else None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
