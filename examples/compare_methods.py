"""Compare IK methods on small problems: casmocap's IPOPT (one level, priority levels), its
Gauss-Newton path, the baselines and ikpy, scored uniformly from forward kinematics.

    python examples/compare_methods.py [OUTPUT_DIR]

writes OUTPUT_DIR/summary.csv, summary.md, frames.csv and one PNG per problem (default
``results/``), and prints the Markdown table. The same from the command line::

    casmocap compare -p sine-1d -p planar-2link -p arm-7dof-grid --max-frames 12 -o results
"""

import sys
from pathlib import Path

from casmocap.benchmark import compare, load_entrants, load_problems, select, write_results

ROOT = Path(__file__).resolve().parents[1]
output = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results")

problems = select(load_problems(ROOT / "problems"), ["sine-1d", "planar-2link", "arm-7dof-grid"])
entrants = select(
    load_entrants(ROOT / "solvers"),
    ["casmocap-ipopt-1level", "casmocap-ipopt-levels", "casmocap-gn-levels", "analytic-limb",
     "fabrik", "ccd", "dls-priorities", "ikpy"],
)  # fmt: skip
comparison = compare(problems, entrants, max_frames=12)
written = write_results(comparison, output)
print((output / "summary.md").read_text())
print("wrote", ", ".join(str(p) for p in written))
