"""What a solve gives to look at and to take away: time and size of the report, the 3D viewer and
the exports for a 1000-frame trial, and the time the viewer page takes to open in a headless
Chromium.

    python benchmarks/exports.py [--json results/exports.json]

The trial: Arnold2013 subject01's walk played back and forth to 1000 frames (64 markers), solved
on the generic model (real residuals: 29-48 mm marker RMS). Each command runs in a new process,
as a user runs it (interpreter start and imports included); best of 3.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from casmocap.io import read_markers, write_markers
from casmocap.motion import MarkerTrajectories


def run(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "casmocap.cli", *args, "--quiet"], check=True)
    return time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(Path(__file__).resolve().parents[1].parent / "shared" / "data")))
    args = parser.parse_args()
    folder = Path(args.data) / "nimble-arnold2013-synthetic"
    model = folder / "unscaled_generic.osim"
    traj = read_markers(folder / "subject01" / "trials" / "walk2" / "markers.trc")
    order: list[int] = []
    while len(order) < 1000:
        order.extend(range(traj.n_frames) if len(order) // traj.n_frames % 2 == 0 else range(traj.n_frames - 1, -1, -1))
    idx = np.array(order[:1000])
    tmp = Path(tempfile.mkdtemp())
    markers = tmp / "long.trc"
    write_markers(markers, MarkerTrajectories(traj.names, np.arange(1000) / traj.rate, traj.positions[idx], None, traj.rate))
    mot = tmp / "long.mot"
    solve = run(["ik", str(markers), "--model", str(model), "-o", str(mot)])
    jobs = {
        "viewer": (["view", str(mot), "--model", str(model), "--markers", str(markers), "-o", str(tmp / "view.html")], tmp / "view.html"),
        "report (with the viewer)": (["report", str(mot), "--model", str(model), "--markers", str(markers), "-o", str(tmp / "report.html")], tmp / "report.html"),
        "report --no-viewer": (["report", str(mot), "--model", str(model), "--markers", str(markers), "--no-viewer", "-o", str(tmp / "plain.html")], tmp / "plain.html"),
        "export bvh": (["export", str(mot), "--model", str(model), "-o", str(tmp / "long.bvh")], tmp / "long.bvh"),
        "export c3d": (["export", str(mot), "--model", str(model), "-o", str(tmp / "fk.c3d")], tmp / "fk.c3d"),
    }
    rows = []
    print(f"1000 frames, 64 markers; the solve itself: {solve:.2f} s (whole command)\n")
    print("| output | whole command [s], best of 3 | file size [MB] |")
    print("|---|---|---|")
    for label, (cmd, out) in jobs.items():
        best = min(run(cmd) for _ in range(3))
        size = out.stat().st_size / 1e6
        rows.append({"output": label, "seconds": best, "megabytes": size})
        print(f"| {label} | {best:.2f} | {size:.2f} |")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    opened = None
    if browser:
        # the page's own loading (unpacking three.js and the arrays, building the scene, first
        # frame drawn) as the browser reports it; best of 3 headless starts
        flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1000,700", "--virtual-time-budget=20000"]
        walls = []
        for _ in range(3):
            with tempfile.TemporaryDirectory() as profile:
                t0 = time.perf_counter()
                done = subprocess.run([browser, *flags, f"--user-data-dir={profile}", "--dump-dom", (tmp / "view.html").as_uri()],
                                      capture_output=True, text=True, timeout=180)
                walls.append(time.perf_counter() - t0)
            assert re.search(r'data-ready="1"', done.stdout), done.stdout[-500:]
        opened = min(walls)
        print(f"\nheadless Chromium, start to the viewer drawn and its DOM dumped: {opened:.2f} s (best of 3)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"solve_s": solve, "rows": rows, "browser_open_s": opened}, indent=1))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
