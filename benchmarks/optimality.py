"""Whether the fast path stops short: every frame judged by IPOPT per level from its own solution.

Usage::

    python benchmarks/optimality.py [--data DIR] [--json results/optimality.json]

The hierarchical Newton fast path reports a frame converged where its steps vanish; a step rule
that holds the wrong bounds or rows, or a model that is indefinite where it is taken for convex,
ends such a frame at a point that is no minimum, with nothing in its own figures to say so. Here
each frame's solution is handed to IPOPT per level (the judge, the same objectives and
constraints, started from that posture): where IPOPT finds a level-1 objective lower by more
than 1e-6 relative (both evaluated by the same function), the fast path stopped short.

Trials (every figure counts, not times: the machine's load does not change them):

- real residuals: both Arnold2013 subjects' markers on ``unscaled_generic.osim`` and the Gait2392
  walk (0.5-2.5 s) with its setup and with every marker at weight 1, each with the single or setup
  level, the default two levels and the pelvis/feet three levels;
- a leg beyond its limits: 200 frames of a hand-built leg (``tests/_models.py``) whose markers
  come from postures two to five joint limits beyond (by 0.1-0.6 rad, 2 mm noise), each solved
  alone from inside the limits.

The contact scenarios are judged the same way by ``benchmarks/contact.py`` (IPOPT then solves
each frame as the reconstructor solves a frame with contacts, from the fast path's posture).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from casmocap.io import read_markers  # noqa: E402
from casmocap.model.osim import load_osim  # noqa: E402
from casmocap.reconstruct import TrialReconstructor  # noqa: E402
from casmocap.tasks import FrameData, MarkerPositions  # noqa: E402

#: relative excess of the fast path's level-1 objective over IPOPT's from it that counts
EXCESS = 1e-6


def ipopt_from_solution(reconstructor: TrialReconstructor, model, trajectories, rec,
                        judge: TrialReconstructor | None = None) -> dict:
    """Per frame of ``rec`` (the reconstructor's solution of ``trajectories``), IPOPT per level
    started from the fast path's posture with the frame's markers and the previous frame's
    posture (the hold level's target): the frames where IPOPT's level-1 objective is lower by
    more than ``EXCESS`` relative, the worst of them, where it is, and how many frames were not
    compared.

    With contacts, ``judge`` is a reconstructor of the same problem by IPOPT per level
    (``method="ipopt"``, the same environment): each frame is solved by it as a frame is solved
    with contacts (rows taken at the start, re-taken at each solution until they settle, a
    frame held by a separating plane solved again without it), from the fast path's posture. A
    frame it cannot settle is not compared."""
    solver = reconstructor.solver
    ipopt = solver._ipopt_solver()
    positions = trajectories.select(model.marker_names).positions
    index = {m: k for k, m in enumerate(model.marker_names)}
    worse, worst, at, skipped = 0, 0.0, None, 0
    for i, q in enumerate(rec.q):
        frame = FrameData(MarkerPositions(index, positions[i]), {}, rec.q[i - 1] if i else q)
        if judge is not None:
            judge.solver.reset_warm_start()
            res, _ = judge._solve_settled(frame, q, None)
            if "contact_unsettled" in res.flags or not res.success:
                skipped += 1
                continue
        else:
            ipopt.reset_warm_start()
            res = ipopt.solve(frame, q)
        f_fast, f_ipopt = solver.objectives(q, frame)[0], solver.objectives(res.q, frame)[0]
        rel = (f_fast - f_ipopt) / max(f_ipopt, 1e-12)
        if rel > EXCESS:
            worse += 1
            if rel > worst:
                worst, at = rel, i
    return {"frames_ipopt_lower": worse, "worst_relative": float(worst), "worst_frame": at, "not_compared": skipped}


def real_trials(data: Path) -> list[dict]:
    from benchmarks.real_data_speed import hierarchies, trials

    print("\n### Real residuals: frames where IPOPT from the fast path's solution finds level 1 lower\n")
    print("| trial | hierarchy | frames | fast-path fallbacks | frames IPOPT lower (> 1e-6 rel.) | worst | frame |")
    print("|---|---|---|---|---|---|---|")
    out = []
    for trial in trials(data):
        model = load_osim(trial["model"])
        markers = read_markers(trial["markers"])
        start, end = trial.get("range", (None, None))
        traj = markers.slice_time(start, end)
        used = [m for m in model.marker_names if m in markers.names]
        for label, hierarchy, _ in hierarchies(trial, model, used):
            reconstructor = TrialReconstructor(model, hierarchy)
            rec = reconstructor.run(traj)
            fallbacks = sum("fallback" in r.flags for r in rec.records)
            judged = ipopt_from_solution(reconstructor, model, traj, rec)
            row = {"trial": trial["name"], "hierarchy": label, "frames": len(rec.records), "fallbacks": fallbacks, **judged}
            out.append(row)
            worst = f"{judged['worst_relative']:.1e}" if judged["frames_ipopt_lower"] else "-"
            print(f"| {trial['name']} | {label} | {len(rec.records)} | {fallbacks} | {judged['frames_ipopt_lower']} | "
                  f"{worst} | {judged['worst_frame'] if judged['frames_ipopt_lower'] else '-'} |", flush=True)
    return out


def leg_beyond_limits(n: int = 200, seed: int = 5) -> dict:
    from _models import beyond_limits, leg_model

    from casmocap.hierarchy import Hierarchy, Level
    from casmocap.ik.gauss_newton import HierarchicalGaussNewton
    from casmocap.ik.lexicographic import LexicographicSolver
    from casmocap.kinematics import Kinematics
    from casmocap.tasks import MarkerTask, frame_data_from_markers

    model = leg_model()
    kin = Kinematics(model)
    h = Hierarchy((Level((MarkerTask("markers", model.marker_names),)),))
    fast = HierarchicalGaussNewton(model, h, kinematics=kin)
    judge = LexicographicSolver(model, h, kinematics=kin)
    rng = np.random.default_rng(seed)
    worse, worst, fallbacks, iterations = 0, 0.0, 0, 0
    for _ in range(n):
        q_true, start = beyond_limits(model, rng)
        pos = kin.markers(q_true) + rng.normal(0, 2e-3, (len(model.markers), 3))
        frame = frame_data_from_markers(model.marker_names, pos)
        a = fast.solve(frame, start)
        fallbacks += "fallback" in a.flags
        iterations += a.iterations
        judge.reset_warm_start()
        b = judge.solve(frame, a.q)
        rel = (a.objectives[0] - b.objectives[0]) / max(b.objectives[0], 1e-12)
        if rel > EXCESS:
            worse += 1
            worst = max(worst, rel)
    print("\n### A leg beyond its limits (200 frames, each solved alone)\n")
    print("| frames | fast-path fallbacks | iterations (fallbacks' included) | frames IPOPT lower (> 1e-6 rel.) | worst |")
    print("|---|---|---|---|---|")
    print(f"| {n} | {fallbacks} | {iterations} | {worse} | {f'{worst:.1e}' if worse else '-'} |")
    return {"frames": n, "fallbacks": fallbacks, "iterations": iterations, "frames_ipopt_lower": worse, "worst_relative": worst}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=None, help="the shared data folder (default: CASMOCAP_DATA or ../shared/data)")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    from problems._data import data_root

    data = args.data or data_root()
    out = {"leg": leg_beyond_limits(), "real": real_trials(data)}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
