"""Subject calibration beside OpenSim 4.6's ScaleTool: measurement-based scale factors.

Usage::

    python benchmarks/calibration.py [--data ../shared/data] [--repeat 3]

For the shared Gait2354 and Gait2392 Scale setups (the Gait2392 one names
``gait2392_simbody.osim``; the shared folder holds that generic model as
``gait2392_thelen2003muscle.osim``, passed instead): casmocap's factors from the setup, and OpenSim
4.6's ScaleTool run on the same setup (marker placement off; in a temporary copy of the setup's
folder, output to a temporary file), in the same run. Printed: the largest difference in any body's
factor (OpenSim writes its ScaleSet with 6 significant digits), and the time of casmocap's
computation (model, marker set, markers, factors: in this process) against OpenSim's
``ScaleTool.run()``, best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.calibration import merge_markers, scale_factors  # noqa: E402
from casmocap.io import read_markers  # noqa: E402
from casmocap.io.opensim_scale import read_marker_set, read_scale_set, read_scale_setup  # noqa: E402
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
tool.getModelScaler().setOutputScaleFileName(out)
tool.getModelScaler().setOutputModelFileName("")
tool.getMarkerPlacer().setApply(False)
t = time.perf_counter()
tool.run()
print("RUN_S", time.perf_counter() - t)
"""


def ours(setup_path: Path, model_path: Path) -> tuple[dict, float]:
    t = time.perf_counter()
    setup = read_scale_setup(setup_path)
    model = load_osim(model_path)
    model = merge_markers(model, read_marker_set(setup.marker_set_file, model))
    factors = scale_factors(model, setup.scaler, read_markers(setup.scaler.marker_file))
    return factors.bodies, time.perf_counter() - t


def theirs(python: Path, setup_path: Path, model_path: Path) -> tuple[dict, float]:
    setup = read_scale_setup(setup_path)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for path in (setup_path, setup.marker_set_file, setup.scaler.marker_file):
            assert path is not None
            shutil.copy(path, work / path.name)
        out = work / "scale_set.xml"
        done = subprocess.run([str(python), "-c", _SCRIPT, setup_path.name, str(model_path), str(out)],
                              cwd=work, capture_output=True, text=True, check=True, timeout=600)
        seconds = float(next(line.split()[1] for line in done.stdout.splitlines() if line.startswith("RUN_S")))
        return read_scale_set(out), seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    python = find_opensim_python()
    print("| setup | bodies | largest factor difference | casmocap [s] | OpenSim ScaleTool.run() [s] |")
    print("|---|---|---|---|---|")
    for label, folder, model_name in CASES:
        setup_path, model_path = args.data / folder / "subject01_Setup_Scale.xml", args.data / folder / model_name
        runs = [ours(setup_path, model_path) for _ in range(args.repeat)]
        bodies, t_ours = runs[0][0], min(r[1] for r in runs)
        if python is None:
            print(f"| {label} | {len(bodies)} | (no OpenSim venv) | {t_ours:.3f} | - |")
            continue
        peer = [theirs(python, setup_path, model_path) for _ in range(args.repeat)]
        reference, t_theirs = peer[0][0], min(p[1] for p in peer)
        diff = max(float(np.abs(bodies[b] - reference[b]).max()) for b in bodies)
        print(f"| {label} | {len(bodies)} | {diff:.1e} | {t_ours:.3f} | {t_theirs:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
