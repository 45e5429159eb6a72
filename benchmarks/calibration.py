"""Subject calibration beside OpenSim 4.6's ScaleTool, on the same setups, in one run.

Usage::

    python benchmarks/calibration.py [--data ../shared/data] [--repeat 3]

For the shared Gait2354 and Gait2392 Scale setups (the Gait2392 one names
``gait2392_simbody.osim``; the shared folder holds that generic model as
``gait2392_thelen2003muscle.osim``, given to both): ``casmocap.calibration.calibrate_from_setup``
and OpenSim 4.6's ScaleTool (in a temporary copy of the setup's folder, its scaled-only model, its
placed model and its static pose written to a temporary folder). Printed per setup:

- the largest difference in any body's scale factor (OpenSim prints its ScaleSet with 6 digits);
- the scaled kinematics: the largest distance between the two scaled models' markers (before
  placement) at 10 random postures;
- the static pose: the largest coordinate difference, and each side's IK objective (the placer's
  marker and coordinate tasks) judged on the same scaled model;
- the placed markers: median and largest distance between the two subject models' marker
  locations in their bodies;
- time: casmocap's whole calibration in process (reading, scaling, placing, writing the model)
  against OpenSim's ``ScaleTool.run()`` (the same work), best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.calibration import average_static_frames, calibrate_from_setup  # noqa: E402
from casmocap.io import read_markers, read_motion  # noqa: E402
from casmocap.io.opensim_scale import read_scale_set, read_scale_setup  # noqa: E402
from casmocap.kinematics import Kinematics  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from solvers.opensim_peer import find_opensim_python  # noqa: E402

CASES = (
    ("Gait2354 subject01", "osim-gait2354-walk", "gait2354_simbody.osim"),
    ("Gait2392 subject01", "osim-gait2392-walk", "gait2392_thelen2003muscle.osim"),
)

_SCRIPT = """
import sys, time, opensim as osim
setup, model, out = sys.argv[1:4]
tool = osim.ScaleTool(setup)
tool.getGenericModelMaker().setModelFileName(model)
tool.getModelScaler().setOutputScaleFileName(out + "/scale_set.xml")
tool.getModelScaler().setOutputModelFileName(out + "/scaled.osim")
tool.getMarkerPlacer().setOutputModelFileName(out + "/placed.osim")
tool.getMarkerPlacer().setOutputMotionFileName(out + "/static.mot")
t = time.perf_counter()
tool.run()
print("RUN_S", time.perf_counter() - t)
"""


def opensim_run(python: Path, setup_path: Path, model_path: Path, out: Path) -> float:
    setup = read_scale_setup(setup_path)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for path in {setup_path, setup.marker_set_file, setup.scaler.marker_file, setup.placer.marker_file}:
            assert path is not None
            shutil.copy(path, work / path.name)
        done = subprocess.run([str(python), "-c", _SCRIPT, setup_path.name, str(model_path), str(out)],
                              cwd=work, capture_output=True, text=True, check=True, timeout=600)
    return float(next(line.split()[1] for line in done.stdout.splitlines() if line.startswith("RUN_S")))


def objective(model, setup, q: np.ndarray) -> float:
    mean, _ = average_static_frames(read_markers(setup.placer.marker_file), setup.placer.time_range)
    data = dict(zip(read_markers(setup.placer.marker_file).names, mean))
    pos = dict(zip(model.marker_names, Kinematics(model).markers(q)))
    value = sum(t.weight * float(np.sum((pos[t.name] - data[t.name]) ** 2))
                for t in setup.placer.marker_tasks if t.apply and t.name in pos and t.name in data)
    qq, defaults = dict(zip(model.q_names, q)), dict(zip(model.q_names, model.default_q()))
    for t in setup.placer.coordinate_tasks:
        if t.apply and t.name in qq:
            target = t.value if t.value_type.value == "manual_value" else defaults[t.name]
            value += t.weight * (qq[t.name] - target) ** 2
    return value


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    python = find_opensim_python()
    if python is None:
        print("no OpenSim 4.6 venv: see solvers.opensim_peer.ensure_opensim_env")
        return 1
    rows = []
    for label, folder, model_name in CASES:
        setup_path, model_path = args.data / folder / "subject01_Setup_Scale.xml", args.data / folder / model_name
        setup = read_scale_setup(setup_path)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            times = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                mine = calibrate_from_setup(setup_path, model_path=model_path, output=out / "casmocap.osim")
                times.append(time.perf_counter() - t)
            t_theirs = min(opensim_run(python, setup_path, model_path, out) for _ in range(args.repeat))
            factors = read_scale_set(out / "scale_set.xml")
            d_factor = max(float(np.abs(mine.factors.bodies[b] - factors[b]).max()) for b in mine.factors.bodies)
            scaled_theirs, placed_theirs = load_osim(out / "scaled.osim"), load_osim(out / "placed.osim")
            assert mine.placement is not None
            scaled_mine = calibrate_scaled(setup_path, model_path)
            ka, kb = Kinematics(scaled_mine), Kinematics(scaled_theirs)
            rng = np.random.default_rng(0)
            d_kin = max(float(np.abs(ka.markers(q) - kb.markers(q)).max())
                        for q in (scaled_mine.default_q() + rng.normal(0, 0.3, scaled_mine.n_q) for _ in range(10)))
            table = read_motion(out / "static.mot")
            theirs_q = {n.split("/")[-2]: float(table.column(n)[0]) for n in table.names if n.endswith("/value")}
            q_theirs = np.array([theirs_q[n] for n in scaled_mine.q_names])
            rot = np.array([c.is_rotational for c in scaled_mine.coordinates if c.name in scaled_mine.q_names])
            d_pose = float(np.degrees(np.abs(mine.placement.q - q_theirs)[rot]).max())
            f_mine, f_theirs = objective(scaled_mine, setup, mine.placement.q), objective(scaled_mine, setup, q_theirs)
            offsets = {m.name: m.offset for m in placed_theirs.markers}
            moved = [float(np.linalg.norm(m.offset - offsets[m.name])) * 1e3 for m in mine.model.markers if m.name in offsets]
            rows.append((label, d_factor, d_kin, d_pose, f_mine, f_theirs, float(np.median(moved)), max(moved), min(times), t_theirs))
    print("| setup | largest factor difference | scaled markers, largest difference [m] | static pose, largest difference [deg] "
          "| IK objective casmocap / OpenSim | placed markers, median / largest difference [mm] | casmocap [s] | OpenSim ScaleTool.run() [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.1e} | {r[2]:.1e} | {r[3]:.2f} | {r[4]:.6g} / {r[5]:.6g} | {r[6]:.2f} / {r[7]:.1f} | {r[8]:.3f} | {r[9]:.3f} |")
    print(json.dumps({"rows": rows}))
    return 0


def calibrate_scaled(setup_path: Path, model_path: Path):
    """casmocap's scaled model before placement (the same factors, no marker moved)."""
    from casmocap.calibration import merge_markers, scale_factors, scale_model
    from casmocap.io.opensim_scale import read_marker_set

    setup = read_scale_setup(setup_path)
    generic = load_osim(model_path)
    model = merge_markers(generic, read_marker_set(setup.marker_set_file, generic))
    factors = scale_factors(model, setup.scaler, read_markers(setup.scaler.marker_file))
    return scale_model(model, factors.bodies, mass=setup.mass)


if __name__ == "__main__":
    raise SystemExit(main())
