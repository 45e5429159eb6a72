"""How the IPOPT options and the Hessian choice were made: ms/frame and iterations per setting.

Usage::

    python benchmarks/ipopt_options.py [--data DIR] [--frames N]

Trials: Arnold2013 subject01 (noise-free, 64 markers, 31 DOF) with one level and with the default
two levels, and the Gait2392 walk with its OpenSim setup (real markers, 2 cm residuals). Each
setting is run on the same frames in this one process; the first row is the library default.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.hierarchy import default_marker_hierarchy, single_level  # noqa: E402
from casmocap.ik.lexicographic import IpoptSettings  # noqa: E402
from casmocap.io import read_markers  # noqa: E402
from casmocap.io.opensim_setup import read_ik_setup  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.session import hierarchy_from_setup  # noqa: E402

SETTINGS = {
    "default (Gauss-Newton Hessian, tol 1e-8, mu_init 1e-4, warm start)": IpoptSettings(),
    "exact Hessian": IpoptSettings(hessian="exact"),
    "tol 1e-10": IpoptSettings(tol=1e-10),
    "mu_init 1e-1 (IPOPT's default)": IpoptSettings(mu_init=1e-1),
    "no warm start of multipliers": IpoptSettings(warm_start=False),
    "no freezing of unobserved variables": IpoptSettings(freeze_unobserved=False),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(ROOT.parent / "shared" / "data")))
    parser.add_argument("--frames", type=int, default=80)
    args = parser.parse_args()
    data = Path(args.data)
    arnold = data / "nimble-arnold2013-synthetic" / "subject01"
    a_model = load_osim(arnold / "subject01.osim")
    a_markers = read_markers(arnold / "trials" / "walk2" / "markers.trc")
    a_markers = a_markers.slice_time(None, float(a_markers.times[args.frames - 1]))
    gait = data / "osim-gait2392-walk"
    g_model = load_osim(gait / "subject01_simbody.osim")
    g_markers = read_markers(gait / "subject01_walk1.trc").slice_time(0.5, 2.5)
    g_hierarchy = hierarchy_from_setup(g_model, read_ik_setup(gait / "subject01_Setup_IK.xml"))
    trials = [
        ("Arnold s01, 1 level", a_model, a_markers, single_level(a_model)),
        ("Arnold s01, default 2 levels", a_model, a_markers, default_marker_hierarchy(a_model)),
        ("Gait2392, setup (1 level)", g_model, g_markers, g_hierarchy),
    ]
    print("| trial | IPOPT setting | ms/frame median | p90 | iterations median | retried frames | solved |")
    print("|---|---|---|---|---|---|---|")
    for trial, model, markers, hierarchy in trials:
        for label, settings in SETTINGS.items():
            rec = TrialReconstructor(model, hierarchy, replace(settings), method="ipopt")
            result = rec.run(markers)
            walls = np.array([r.wall_ms for r in result.records[1:]])  # frame 0: cold start
            iters = np.array([r.iterations for r in result.records[1:]])
            retried = sum("fallback" in r.flags for r in result.records[1:])
            print(
                f"| {trial} | {label} | {np.median(walls):.2f} | {np.percentile(walls, 90):.2f} | "
                f"{np.median(iters):.0f} | {retried} | {result.success_rate:.3f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
