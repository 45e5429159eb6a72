"""Instructions per tracker frame, counted by valgrind's callgrind: a measure of the fast path's
per-frame work that the machine's load does not change (the same count whatever runs beside it).

    python benchmarks/tracker_instructions.py [--tree PATH] [--frames 100]
    python benchmarks/tracker_instructions.py --gait2392 [--tree PATH] [--frames 40]

Replays Arnold2013 subject01's walk through :class:`casmocap.Tracker` (64 markers, the default
hierarchy) twice under callgrind, once with 0 frames after the first two and once with
``--frames``; the difference divided by the frames is the count per frame, imports, model loading
and the first frames excluded. ``--tree`` runs another checkout of casmocap (e.g. an earlier commit
made with ``git worktree add``) for a comparison; each tree gets its own warm function cache (the
first, uncounted run fills it). Needs valgrind (``apt-get install valgrind``); a run takes a few
minutes (Python under callgrind is about 50 times slower).

``--gait2392``: instead, the trial driver on OpenSim's Gait2392 walk (its scaled model, 14-20 mm
marker residuals: real curvature) from frame 50, with the single level and with pelvis/feet first
(SX VM only).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPLAY = """
import sys
from pathlib import Path
from casmocap.io import read_markers
from casmocap.model.osim import load_osim
from casmocap.tracker import Tracker
from casmocap.ik.gauss_newton import GaussNewtonSettings
n, codegen, data = int(sys.argv[1]), sys.argv[2] == "1", Path(sys.argv[3])
folder = data / "nimble-arnold2013-synthetic" / "subject01"
model = load_osim(folder / "subject01.osim")
markers = read_markers(folder / "trials" / "walk2" / "markers.trc")
tracker = Tracker(model, gauss_newton=GaussNewtonSettings(codegen=codegen))
stream = markers.select(tracker.marker_names).positions
for p in stream[:2 + n]:
    tracker.update(p)
"""


GAIT = """
import sys
from pathlib import Path
from casmocap.hierarchy import pelvis_feet_hierarchy, single_level
from casmocap.io import read_markers
from casmocap.model.osim import load_osim
from casmocap.reconstruct import TrialReconstructor
n, kind, data = int(sys.argv[1]), sys.argv[2], Path(sys.argv[3]) / "osim-gait2392-walk"
model = load_osim(data / "subject01_simbody.osim")
markers = read_markers(data / "subject01_walk1.trc")
used = [m for m in model.marker_names if m in markers.names]
rec = TrialReconstructor(model, (single_level if kind == "single" else pelvis_feet_hierarchy)(model, used))
rec.run(markers, start=float(markers.times[50]), end=float(markers.times[52 + n]))
"""


def count(tree: Path, cache: Path, frames: int, codegen: bool | str, data: Path, script: str = REPLAY) -> int:
    # run outside any checkout: ``python -c`` puts the working folder first on the path, which
    # would shadow ``tree`` when this is started from a checkout's root
    env = dict(os.environ, PYTHONPATH=str(tree), CASMOCAP_CACHE=str(cache))
    mode = codegen if isinstance(codegen, str) else ("1" if codegen else "0")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-c", script,
                               str(frames), mode, str(data)], env=env, capture_output=True, text=True, cwd=tmp)
    found = re.search(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or found is None:
        raise RuntimeError(done.stderr[-2000:])
    return int(found.group(1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", default=str(Path(__file__).resolve().parents[1]), help="checkout of casmocap to measure")
    parser.add_argument("--frames", type=int, default=None, help="frames counted (default 100; 40 with --gait2392)")
    parser.add_argument("--gait2392", action="store_true", help="the Gait2392 walk through the trial driver instead")
    parser.add_argument("--data", default=os.environ.get("CASMOCAP_DATA", str(Path(__file__).resolve().parents[1].parent / "shared" / "data")))
    args = parser.parse_args()
    tree, data = Path(args.tree).resolve(), Path(args.data)
    cache = Path(tempfile.mkdtemp(prefix="casmocap-cg-cache-"))
    env = dict(os.environ, PYTHONPATH=str(tree), CASMOCAP_CACHE=str(cache))
    if args.gait2392:
        frames = args.frames or 40
        print(f"tree: {tree}\n\n| Gait2392 walk, hierarchy | instructions per frame [millions] |\n|---|---|")
        for kind in ("single", "pelvis_feet"):
            subprocess.run([sys.executable, "-c", GAIT, "1", kind, str(data)], env=env, check=True, cwd=cache)  # fill the cache
            base = count(tree, cache, 0, kind, data, GAIT)
            full = count(tree, cache, frames, kind, data, GAIT)
            print(f"| {kind.replace('_', '/')} | {(full - base) / frames / 1e6:.2f} |")
        return 0
    args.frames = args.frames or 100
    for codegen in ("0", "1"):  # fill the cache (functions, compiled libraries) outside the count
        subprocess.run([sys.executable, "-c", REPLAY, "1", codegen, str(data)], env=env, check=True, cwd=cache)
    print(f"tree: {tree}\n\n| functions | instructions per frame [millions] |\n|---|---|")
    for codegen in (False, True):
        base = count(tree, cache, 0, codegen, data)
        full = count(tree, cache, args.frames, codegen, data)
        print(f"| {'compiled C' if codegen else 'SX VM'} | {(full - base) / args.frames / 1e6:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
