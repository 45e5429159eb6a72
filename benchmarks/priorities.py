"""Priorities on the built-in human: feet, then balance, then an out-of-reach hand target.

Usage::

    python benchmarks/priorities.py

Level 1 keeps the feet on their standing markers, level 2 puts the ground projection of the centre
of mass at the centre of the feet, level 3 reaches with the right hand for a point 2 m away (out of
reach), level 4 holds the rest posture. The same problem is solved without the reach level. The
table gives each level's objective in both runs and the increase the reach causes to the higher
levels, against the tolerance each level grants (delta_j): it must be within it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from casmocap import (
    CenterOfMassTask,
    FrameData,
    Hierarchy,
    Kinematics,
    Level,
    LexicographicSolver,
    MarkerTask,
    PointTask,
    PostureTask,
)
from casmocap.ik.gauss_newton import HierarchicalGaussNewton
from casmocap.model.human import human


def main() -> int:
    model = human()
    kin = Kinematics(model)
    q0 = model.default_q()
    standing = dict(zip(model.marker_names, kin.markers(q0)))
    feet = ("LHEE", "LTOE", "LMT5", "RHEE", "RTOE", "RMT5")
    support = np.mean([standing[m] for m in feet], axis=0)
    target = (2.0, 1.2, 0.6)
    top = (
        Level((MarkerTask("feet", feet),), "feet"),
        Level((CenterOfMassTask("balance", tuple(support)),), "balance"),
    )
    reach = Level((PointTask("reach", "hand_r", (0.0, -0.08, 0.0), target),), "reach")
    rest = Level((PostureTask("rest", weight=1e-3),), "rest")
    frame = FrameData({m: standing[m] for m in feet})
    hand = kin.point_function("hand_r", (0.0, -0.08, 0.0))
    for label, cls in (("IPOPT", LexicographicSolver), ("Gauss-Newton", HierarchicalGaussNewton)):
        without = cls(model, Hierarchy((*top, rest)), kinematics=kin).solve(frame, q0)
        with_reach = cls(model, Hierarchy((*top, reach, rest)), kinematics=kin).solve(frame, q0)
        print(f"\n### {label}: status {with_reach.status}, flags {', '.join(with_reach.flags)}\n")
        print("| level | objective without reach | objective with reach | increase | tolerance delta |")
        print("|---|---|---|---|---|")
        for k, level in enumerate(top):
            a, b = without.objectives[k], with_reach.objectives[k]
            print(f"| {level.name} | {a:.3e} | {b:.3e} | {b - a:+.3e} | {level.delta(a):.1e} |")
        d0 = np.linalg.norm(np.asarray(hand(without.q)).ravel() - target)
        d1 = np.linalg.norm(np.asarray(hand(with_reach.q)).ravel() - target)
        print(f"| reach | (hand {d0:.3f} m from target) | {with_reach.objectives[2]:.3e} (hand {d1:.3f} m) | | |")
        print(f"| rest | {without.objectives[2]:.3e} | {with_reach.objectives[3]:.3e} | | |")
        print(f"time: {without.wall_ms:.1f} ms without, {with_reach.wall_ms:.1f} ms with the reach level")
    return 0


if __name__ == "__main__":
    sys.exit(main())
