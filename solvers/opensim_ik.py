"""OpenSim 4.6's InverseKinematicsTool as an entrant, through :mod:`solvers.opensim_peer`.

It runs on problems built from files (``ProblemData.files``: an .osim model and a .trc file, and
the IK setup when the problem has one); OpenSim reads them itself, in a subprocess of its own
virtual environment. Without a setup every marker of the file that the model has is tracked at
weight 1 (the problem's single-level objective); with the setup, its weights and coordinate tasks.

OpenSim solves a whole trial in one call and reports no per-frame times or iterations: the time
per frame is ``run_s / frames`` (the time inside ``InverseKinematicsTool.run()`` divided by the
frames solved), the iterations are unknown, and the setup time is the rest of the subprocess
(interpreter start, ``import opensim``, model loading).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass

import numpy as np

from casmocap.benchmark import EntrantResult, ProblemData
from casmocap.fk import q_from_motion

from . import opensim_peer


@dataclass(frozen=True)
class OpenSimIKEntrant:
    """OpenSim's IK tool at a given accuracy (None: the setup's, else OpenSim's default 1e-5)."""

    name: str
    accuracy: float | None = None
    timeout_s: float = 600.0

    def supports(self, problem: ProblemData) -> bool | str:
        if problem.files is None:
            return "OpenSim's IK tool reads an .osim model and a .trc file: data problems only"
        try:
            python = opensim_peer.find_opensim_python()
        except opensim_peer.OpenSimPeerError as exc:
            return str(exc)
        if python is None:
            return ("no OpenSim environment: `casmocap compare` creates it unless --no-install "
                    f"(pip install {opensim_peer.OPENSIM_REQUIREMENT} in a venv of its own), or give --opensim-python")  # fmt: skip
        return True

    def prepare(self, progress) -> None:
        """Find OpenSim's environment, or create it (``casmocap compare`` calls this once)."""
        if opensim_peer.find_opensim_python() is not None:
            return
        venv = opensim_peer.default_opensim_venv()
        progress(f"{self.name}: no OpenSim environment yet: creating {venv} with "
                 f"pip install {opensim_peer.OPENSIM_REQUIREMENT} (once; a few minutes)")
        python = opensim_peer.ensure_opensim_env(venv)
        progress(f"{self.name}: OpenSim {opensim_peer.opensim_version(python)} ready in {venv}")

    def run(self, problem: ProblemData) -> EntrantResult:
        files = problem.files
        if files is None:
            raise ValueError(f"problem '{problem.name}' has no files for OpenSim")
        time_range = files.time_range or (float(problem.times[0]), float(problem.times[-1]))
        with tempfile.TemporaryDirectory(prefix="casmocap-opensim-") as tmp:
            result = opensim_peer.run_opensim_ik(
                files.model, files.markers, output_dir=tmp, setup=files.setup,
                time_range=time_range, accuracy=self.accuracy, report_errors=False,
                timeout_s=self.timeout_s,
            )  # fmt: skip
        solved = q_from_motion(problem.model, result.motion)
        n = problem.n_frames
        q = np.full((n, problem.model.n_q), np.nan)
        found = np.zeros(n, dtype=bool)
        half_sample = 0.5 * float(np.min(np.diff(problem.times))) if n > 1 else 1e-6
        for i, t in enumerate(problem.times):
            k = int(np.argmin(np.abs(result.motion.times - t)))
            if abs(result.motion.times[k] - t) <= half_sample:
                q[i], found[i] = solved[k], True
        per_frame_ms = result.timings.per_frame_s * 1e3
        return EntrantResult(
            q, np.where(found, per_frame_ms, np.nan), np.full(n, np.nan), found,
            setup_s=result.timings.wall_s - result.timings.run_s,
            notes=(f"OpenSim {result.opensim_version.split('-')[0]}, accuracy {result.accuracy:g}; "
                   "time per frame = run() time / frames",),
        )  # fmt: skip


ENTRANTS = (
    OpenSimIKEntrant("opensim-ik"),
    OpenSimIKEntrant("opensim-ik-1e-6", accuracy=1e-6),
)
