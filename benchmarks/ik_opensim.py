"""casmocap's lexicographic IK beside OpenSim 4.6's InverseKinematicsTool, measured in one run.

Usage::

    python benchmarks/ik_opensim.py [--data DIR] [--json results/ik_opensim.json] [--skip-opensim]

Sections (each prints a table; ratios compare figures measured in this same run):

1. accuracy and speed on the nimble-arnold2013-synthetic subjects (ground truth known): coordinate
   RMS error [deg], pelvis translation error [mm], median/p90 ms per frame, iterations, whole
   command wall time; casmocap single level and default 3-level hierarchy (IPOPT and the
   Gauss-Newton path), OpenSim at accuracy 1e-6 and 1e-5;
2. optimality on the Gait2392 walk with its setup (0.5-2.5 s): the setup's objective (weighted
   squared marker errors from OpenSim's own kinematics plus its coordinate tasks) per frame, ours
   against OpenSim's output and its OutputReference; coordinate RMS differences; speed.

OpenSim runs in its own virtual environment in a subprocess (``solvers.opensim_peer``; it cannot
share a process with casadi). Every timing is on this machine in this run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.fk import q_from_motion  # noqa: E402
from casmocap.hierarchy import default_marker_hierarchy, pelvis_feet_hierarchy, single_level  # noqa: E402
from casmocap.ik.gauss_newton import GaussNewtonSettings  # noqa: E402
from casmocap.ik.lexicographic import IpoptSettings  # noqa: E402
from casmocap.io import read_markers, read_motion, write_motion  # noqa: E402
from casmocap.io.opensim_setup import read_ik_setup  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.session import hierarchy_from_setup  # noqa: E402
from solvers import opensim_peer  # noqa: E402


@dataclass
class Row:
    label: str
    mean_deg: float = math.nan
    worst_deg: float = math.nan
    worst_name: str = ""
    pelvis_mm: float = math.nan
    ms_median: float = math.nan
    ms_p90: float = math.nan
    iterations: float = math.nan
    wall_s: float = math.nan
    success: float = math.nan

    def line(self) -> str:
        return (
            f"| {self.label:<34} | {self.mean_deg:9.5f} | {self.worst_deg:9.5f} {self.worst_name:<16} | "
            f"{self.pelvis_mm:8.5f} | {self.ms_median:7.2f} | {self.ms_p90:7.2f} | {self.iterations:5.1f} | "
            f"{self.wall_s:7.2f} | {self.success:5.3f} |"
        )


HEADER = (
    "| method | mean RMS [deg] | worst RMS [deg] | pelvis [mm] | ms/frame median | p90 | iter | command wall [s] | solved |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def coordinate_errors(model, estimate_q, truth, times):
    """Per-coordinate RMS error of estimate_q (n, n_q) against a truth motion at the given times."""
    q_true = q_from_motion(model, truth)
    idx = [int(np.argmin(np.abs(truth.times - t))) for t in times]
    err = estimate_q - q_true[idx]
    rms = np.sqrt(np.mean(err**2, axis=0))
    return dict(zip(model.q_names, rms))


def summarise_errors(model, rms: dict[str, float]) -> tuple[float, float, str, float]:
    rot = {n: math.degrees(v) for n, v in rms.items() if model.coordinate(n).is_rotational}
    trans = [v * 1e3 for n, v in rms.items() if not model.coordinate(n).is_rotational]
    worst = max(rot, key=rot.get)
    return float(np.mean(list(rot.values()))), rot[worst], worst, max(trans) if trans else math.nan


def command_wall(args: list[str]) -> float:
    t0 = time.perf_counter()
    args = [*args, "--hessian", SETTINGS.hessian]
    subprocess.run([sys.executable, "-m", "casmocap.cli", *args], check=True, capture_output=True)
    return time.perf_counter() - t0


SETTINGS = IpoptSettings()


def run_casmocap(model, trajectories, hierarchy, method, start=None, end=None):
    codegen = method.endswith("+c")
    rec = TrialReconstructor(
        model, hierarchy, SETTINGS, method=method.replace("+c", ""), gauss_newton=GaussNewtonSettings(codegen=codegen)
    )
    t0 = time.perf_counter()
    result = rec.run(trajectories, start=start, end=end)
    wall = time.perf_counter() - t0 + rec.setup_seconds
    walls = np.array([r.wall_ms for r in result.records])
    iters = np.array([r.iterations for r in result.records])
    return result, walls, iters, wall


def arnold_section(data: Path, with_opensim: bool, tmp: Path) -> dict:
    out: dict = {}
    for subject in ("subject01", "subject02"):
        folder = data / "nimble-arnold2013-synthetic" / subject
        model_path = folder / f"{subject}.osim"
        markers_path = folder / "trials" / "walk2" / "markers.trc"
        model = load_osim(model_path)
        traj = read_markers(markers_path)
        truth = read_motion(folder / "coordinates.sto", rotational=model)
        used = [m for m in model.marker_names if m in traj.names]
        rows: list[Row] = []
        configs = [
            ("casmocap single level, IPOPT", single_level(model, used), "ipopt", ["--single-level"]),
            ("casmocap single level, Gauss-Newton", single_level(model, used), "gauss-newton", ["--single-level"]),
            ("casmocap single level, Gauss-Newton + C", single_level(model, used), "gauss-newton+c", ["--single-level", "--codegen"]),
            ("casmocap default 2 levels, IPOPT", default_marker_hierarchy(model, used), "ipopt", []),
            ("casmocap default 2 levels, Gauss-Newton", default_marker_hierarchy(model, used), "gauss-newton", []),
            ("casmocap pelvis/feet 3 levels, IPOPT", pelvis_feet_hierarchy(model, used), "ipopt", ["--pelvis-feet"]),
        ]
        for label, hierarchy, method, cli in configs:
            result, walls, iters, _ = run_casmocap(model, traj, hierarchy, method)
            rms = coordinate_errors(model, result.q, truth, traj.times)
            mean, worst, worst_name, pelvis = summarise_errors(model, rms)
            wall = command_wall(["ik", str(markers_path), "--model", str(model_path), "-o", str(tmp / f"{subject}.mot"), "--quiet", "--method", method.replace("+c", ""), *cli])
            rows.append(Row(label, mean, worst, worst_name, pelvis, float(np.median(walls)), float(np.percentile(walls, 90)), float(np.median(iters)), wall, result.success_rate))
        if with_opensim:
            for accuracy in (1e-6, 1e-5):
                res = opensim_peer.run_opensim_ik(model_path, markers_path, output_dir=tmp / f"os_{subject}_{accuracy:g}", accuracy=accuracy)
                motion = res.motion
                q = q_from_motion(model, motion)
                rms = coordinate_errors(model, q, truth, motion.times)
                mean, worst, worst_name, pelvis = summarise_errors(model, rms)
                per_frame = res.timings.per_frame_s * 1e3
                rows.append(Row(f"OpenSim {res.opensim_version.split('-')[0]} accuracy {accuracy:g}", mean, worst, worst_name, pelvis, per_frame, math.nan, math.nan, res.timings.wall_s, 1.0))
        print(f"\n### {subject}: {traj.n_frames} frames, {len(used)} markers, {model.n_q} coordinates\n")
        print(HEADER)
        for r in rows:
            print(r.line())
        if with_opensim:
            os_ref = next(r for r in rows if "1e-06" in r.label)
            for r in rows[:6]:
                print(f"  {r.label}: {os_ref.ms_median / r.ms_median:5.1f}x faster per frame than OpenSim at 1e-6, "
                      f"{os_ref.wall_s / r.wall_s:5.1f}x faster whole command")
        out[subject] = [r.__dict__ for r in rows]
    return out


def gait2392_section(data: Path, with_opensim: bool, tmp: Path) -> dict:
    folder = data / "osim-gait2392-walk"
    setup_path = folder / "subject01_Setup_IK.xml"
    setup = read_ik_setup(setup_path)
    model_path = folder / "subject01_simbody.osim"
    markers_path = folder / "subject01_walk1.trc"
    model = load_osim(model_path)
    traj = read_markers(markers_path)
    hierarchy = hierarchy_from_setup(model, setup)
    start, end = 0.5, 2.5
    out: dict = {}
    ours: dict[str, Path] = {}
    rows = []
    for label, h, method in (
        ("casmocap setup (1 level), IPOPT", hierarchy, "ipopt"),
        ("casmocap setup (1 level), Gauss-Newton", hierarchy, "gauss-newton"),
        ("casmocap setup (1 level), Gauss-Newton + C", hierarchy, "gauss-newton+c"),
        ("casmocap default 2 levels, IPOPT", default_marker_hierarchy(model, [m for m in model.marker_names if m in traj.names]), "ipopt"),
        ("casmocap default 2 levels, Gauss-Newton", default_marker_hierarchy(model, [m for m in model.marker_names if m in traj.names]), "gauss-newton"),
        ("casmocap pelvis/feet 3 levels, IPOPT", pelvis_feet_hierarchy(model, [m for m in model.marker_names if m in traj.names]), "ipopt"),
    ):
        result, walls, iters, _ = run_casmocap(model, traj, h, method, start, end)
        path = tmp / f"g2392_{len(ours)}.mot"
        write_motion(path, result.motion, rotational=model)
        ours[label] = path
        cli = ["ik", "--setup", str(setup_path), "-o", str(tmp / "g2392_cli.mot"), "--quiet"]
        if "levels" in label:
            cli = ["ik", str(markers_path), "--model", str(model_path), "--start", "0.5", "--end", "2.5", "-o", str(tmp / "g2392_cli.mot"), "--quiet"]
            if "pelvis" in label:
                cli.append("--pelvis-feet")
        cli += ["--method", method.replace("+c", "")]
        if method.endswith("+c"):
            cli.append("--codegen")
        rows.append(Row(label, ms_median=float(np.median(walls)), ms_p90=float(np.percentile(walls, 90)), iterations=float(np.median(iters)), wall_s=command_wall(cli), success=result.success_rate))
    reference = folder / "OutputReference" / "subject01_walk1_ik.mot"
    print(f"\n### Gait2392 walk with its setup, {start}-{end} s\n")
    if with_opensim:
        res = opensim_peer.run_opensim_ik(model_path, markers_path, output_dir=tmp / "os_g2392", setup=setup_path, time_range=(start, end))
        rows.append(Row(f"OpenSim {res.opensim_version.split('-')[0]} (setup, accuracy {res.accuracy:g})", ms_median=res.timings.per_frame_s * 1e3, wall_s=res.timings.wall_s, success=1.0))
        # only the entries that solve the setup's own problem (its weights and coordinate tasks)
        setup_entries = {k: v for k, v in ours.items() if k.startswith("casmocap setup")}
        candidates = {"OpenSim 4.6 output": res.motion_path, "OutputReference": reference, **setup_entries}
        coordinate_term = {}
        objectives = {}
        for name, path in candidates.items():
            ev = opensim_peer.evaluate_opensim_marker_errors(model_path, markers_path, path, setup=setup_path, time_range=(start, end))
            motion = read_motion(path, rotational=model)
            sel = [i for i, t in enumerate(motion.times) if start - 1e-6 <= t <= end + 1e-6]
            coord = np.zeros(len(sel))
            for task in setup.coordinate_tasks:
                if task.apply and task.weight > 0 and task.name in motion.names:
                    target = model.coordinate(task.name).default if task.value_type.value == "default_value" else task.value
                    coord += task.weight * (motion.column(task.name)[sel] - target) ** 2
            coordinate_term[name] = coord
            objectives[name] = ev.weighted_squared_error + coord
        base = objectives["OpenSim 4.6 output"]
        refobj = objectives["OutputReference"]
        print("| solution | objective median [m^2] | frames <= OpenSim 4.6 (rel 1e-7) | frames <= OutputReference (rel 1e-7) | max rel. excess |")
        print("|---|---|---|---|---|")
        for name, obj in objectives.items():
            n = min(len(obj), len(base), len(refobj))
            le_os = int(np.sum(obj[:n] <= base[:n] * (1 + 1e-7)))
            le_ref = int(np.sum(obj[:n] <= refobj[:n] * (1 + 1e-7)))
            excess = float(np.max((obj[:n] - np.minimum(base[:n], refobj[:n])) / np.minimum(base[:n], refobj[:n])))
            print(f"| {name} | {np.median(obj):.8g} | {le_os}/{n} | {le_ref}/{n} | {excess:+.2e} |")
        out["objectives"] = {k: v.tolist() for k, v in objectives.items()}
        os_motion = res.motion
        for label, path in setup_entries.items():
            m = read_motion(path, rotational=model)
            rms = opensim_peer.coordinate_rms_errors(m, read_motion(reference, rotational=model), [n for n in model.q_names])
            rot = [math.degrees(v) for n, v in rms.items() if model.coordinate(n).is_rotational]
            rms46 = opensim_peer.coordinate_rms_errors(m, os_motion, [n for n in model.q_names])
            rot46 = [math.degrees(v) for n, v in rms46.items() if model.coordinate(n).is_rotational]
            print(f"  {label}: coordinate RMS vs OutputReference mean {np.mean(rot):.4f} deg (worst {max(rot):.4f}), vs OpenSim 4.6 run mean {np.mean(rot46):.4f} (worst {max(rot46):.4f})")
    print()
    print(HEADER)
    for r in rows:
        print(r.line())
    if with_opensim:
        os_row = rows[-1]
        for r in rows[:-1]:
            print(f"  {r.label}: {os_row.ms_median / r.ms_median:5.1f}x faster per frame than OpenSim, {os_row.wall_s / r.wall_s:5.1f}x faster whole command")
    out["rows"] = [r.__dict__ for r in rows]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(ROOT.parent / "shared" / "data")))
    parser.add_argument("--json", help="write the figures to this JSON file")
    parser.add_argument("--skip-opensim", action="store_true", help="casmocap only")
    parser.add_argument("--section", choices=["arnold", "gait2392", "all"], default="all")
    parser.add_argument("--hessian", choices=["exact", "gauss-newton"], default=IpoptSettings().hessian)
    args = parser.parse_args()
    global SETTINGS
    SETTINGS = IpoptSettings(hessian=args.hessian)
    data = Path(args.data)
    with_opensim = not args.skip_opensim
    if with_opensim and opensim_peer.find_opensim_python() is None:
        print("OpenSim venv not found: creating it (pip install opensim) ...", flush=True)
        opensim_peer.ensure_opensim_env()
    results = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if args.section in ("arnold", "all"):
            results["arnold"] = arnold_section(data, with_opensim, tmp)
        if args.section in ("gait2392", "all"):
            results["gait2392"] = gait2392_section(data, with_opensim, tmp)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
