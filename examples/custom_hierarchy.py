"""A hand-written priority hierarchy: feet first, then balance, then a hand reach, then posture.

The reach target is out of range: the hand gets as close as the feet and the balance allow, the
frame is flagged ``unreachable``, and the two higher levels keep their optimum.

    python examples/custom_hierarchy.py
"""

import numpy as np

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
from casmocap.model.human import human

model = human()
kin = Kinematics(model)
q0 = model.default_q()
standing = dict(zip(model.marker_names, kin.markers(q0)))
feet = ("LHEE", "LTOE", "LMT5", "RHEE", "RTOE", "RMT5")
support_centre = np.mean([standing[m] for m in feet], axis=0)

hierarchy = Hierarchy(
    (
        Level((MarkerTask("feet", feet),), "feet"),
        Level((CenterOfMassTask("balance", tuple(support_centre)),), "balance"),
        Level((PointTask("reach", "hand_r", (0.0, -0.08, 0.0), (1.5, 1.4, 0.5)),), "reach"),
        Level((PostureTask("rest", weight=1e-3),), "rest"),
    )
)
solver = LexicographicSolver(model, hierarchy, kinematics=kin)
result = solver.solve(FrameData({m: standing[m] for m in feet}), q0)
for level, stats in zip(hierarchy.levels, result.levels):
    print(f"level {level.name:<8} objective {stats.objective:.3e}  ({stats.status}, {stats.iterations} it)")
print("flags:", ", ".join(result.flags))
