"""Reproduce an OpenSim IK run from its setup file, in Python.

    python examples/opensim_setup.py [DATA_DIR] [END_TIME]

DATA_DIR defaults to $CASMOCAP_DATA or ../shared/data (the Gait2392 example of OpenSim).
"""

import os
import sys
import tempfile
from pathlib import Path

from casmocap.session import IKRun, run_ik

data = Path(sys.argv[1] if len(sys.argv) > 1 else os.environ.get("CASMOCAP_DATA", "../shared/data"))
end = float(sys.argv[2]) if len(sys.argv) > 2 else None
setup = data / "osim-gait2392-walk" / "subject01_Setup_IK.xml"
with tempfile.TemporaryDirectory() as out:
    summary = run_ik(IKRun(setup=setup, end=end, output=Path(out) / "walk_ik.mot"), progress=False)
    for line in summary.lines():
        print(line)
