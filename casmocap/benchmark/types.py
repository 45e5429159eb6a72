"""The harness's vocabulary: problems, their built data, entrants and what an entrant returns.

A *problem* is a frozen scenario that builds, when asked, a :class:`ProblemData`: the model, the
frames to solve (marker targets or effector targets), the task hierarchy, and the ground-truth
posture where it is known. An *entrant* is one method in one configuration: an object with a
``name``, ``supports(problem)`` and ``run(problem) -> EntrantResult``. A problem whose data are
absent raises :class:`ProblemUnavailable` when it is built.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from casmocap.collision.constraints import Environment
from casmocap.errors import CasmocapError, SolverError
from casmocap.hierarchy import Hierarchy, Level
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.tasks import FrameData


class ProblemUnavailable(CasmocapError):
    """A problem cannot be built here (its data folder is absent); the message says what to set."""


@dataclass(frozen=True)
class OpenSimFiles:
    """The files of a data problem, for peers that read files (OpenSim's IK tool).

    Attributes:
        model: the .osim model; markers: the .trc file; setup: an IK setup XML or None.
        time_range: (start, end) [s] solved, or None for the whole file.
    """

    model: Path
    markers: Path
    setup: Path | None = None
    time_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class ProblemData:
    """A built problem.

    Attributes:
        name: the problem's name.
        model: the model.
        hierarchy: the prioritised tasks (the problem's definition).
        frames: one FrameData per frame: measured markers by name [m] and effector targets.
        times: (n_frames,) [s].
        single_level: the same objective in one level (what a non-prioritised solver minimises);
            None: every task of ``hierarchy`` in one level.
        q_truth: (n_frames, n_q) ground-truth postures [rad, m]; NaN rows where undefined; None
            when unknown.
        q_initial: (n_q,) the starting posture of the first frame (of every frame when
            ``sequence`` is False); None: the solver's own initialisation (root fit).
        trajectories: the marker trajectories when the frames are marker data.
        sequence: the frames are a trial (warm start from the previous frame) rather than
            independent poses (each from ``q_initial``).
        files: the source files, for file-based peers.
        reachable: (n_frames,) whether each target is reachable, when the problem knows.
        description: one line for the report.
        environment: obstacles the body must stay out of (:mod:`casmocap.collision`), or None.
    """

    name: str
    model: Model
    hierarchy: Hierarchy
    frames: tuple[FrameData, ...]
    times: NDArray[np.float64]
    single_level: Hierarchy | None = None
    q_truth: NDArray[np.float64] | None = None
    q_initial: NDArray[np.float64] | None = None
    trajectories: MarkerTrajectories | None = None
    sequence: bool = True
    files: OpenSimFiles | None = None
    reachable: NDArray[np.bool_] | None = None
    description: str = ""
    environment: Environment | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def flat_hierarchy(self) -> Hierarchy:
        """``single_level``, or every task of the hierarchy in one level."""
        if self.single_level is not None:
            return self.single_level
        h = self.hierarchy
        return replace(h, levels=(Level(h.tasks, "all_tasks"),))

    def head(self, n_frames: int | None) -> ProblemData:
        """The first ``n_frames`` frames only (all when None)."""
        if n_frames is None or n_frames >= self.n_frames:
            return self
        traj = self.trajectories
        if traj is not None:
            traj = MarkerTrajectories(traj.names, traj.times[:n_frames], traj.positions[:n_frames],
                                      traj.source, traj.rate)  # fmt: skip
        files = self.files
        if files is not None:
            files = replace(
                files, time_range=(float(self.times[0]), float(self.times[n_frames - 1]))
            )
        cut = lambda a: None if a is None else a[:n_frames]  # noqa: E731
        return replace(self, frames=self.frames[:n_frames], times=self.times[:n_frames],
                       q_truth=cut(self.q_truth), trajectories=traj, files=files,
                       reachable=cut(self.reachable))  # fmt: skip


@dataclass(frozen=True)
class Problem:
    """A registered scenario; ``build()`` makes its data (only when it is run)."""

    name: str
    description: str
    build: Callable[[], ProblemData]

    def load(self, max_frames: int | None = None) -> ProblemData:
        """Build the data, cut to ``max_frames``. Raises ProblemUnavailable without its data."""
        return self.build().head(max_frames)


@dataclass(frozen=True)
class EntrantResult:
    """What an entrant returns for one problem.

    Attributes:
        q: (n_frames, n_q) postures [rad, m] in ``model.q_names`` order.
        times_ms: (n_frames,) solve time per frame [ms].
        iterations: (n_frames,) iterations per frame; NaN when the method does not say.
        success: (n_frames,) the method's own success flag.
        level_objectives: (n_frames, n_levels) the objectives the method reports, or None.
        setup_s: time to build the solver [s] (graph construction, code generation); NaN unknown.
        notes: remarks carried into the report.
    """

    q: NDArray[np.float64]
    times_ms: NDArray[np.float64]
    iterations: NDArray[np.float64]
    success: NDArray[np.bool_]
    level_objectives: NDArray[np.float64] | None = None
    setup_s: float = math.nan
    notes: tuple[str, ...] = ()

    def check(self, problem: ProblemData, entrant: str) -> None:
        """Raise SolverError when the arrays do not fit the problem."""
        n, n_q = problem.n_frames, problem.model.n_q
        shapes = {"q": (np.shape(self.q), (n, n_q)), "times_ms": (np.shape(self.times_ms), (n,)),
                  "iterations": (np.shape(self.iterations), (n,)),
                  "success": (np.shape(self.success), (n,))}  # fmt: skip
        for what, (got, want) in shapes.items():
            if got != want:
                raise SolverError(f"entrant '{entrant}' on '{problem.name}': {what} has shape {got}, "
                                  f"expected {want}")  # fmt: skip


@runtime_checkable
class Entrant(Protocol):
    """One method in one configuration.

    An entrant that needs an environment of its own (OpenSim's IK tool: a venv with opensim) may
    also have ``prepare(progress)``: ``casmocap compare`` calls it once before solving, unless
    ``--no-install``, to find or create that environment (``progress`` takes a line to print).
    """

    name: str

    def supports(self, problem: ProblemData) -> bool | str:
        """True, or False / the reason why not."""
        ...

    def run(self, problem: ProblemData) -> EntrantResult:
        """Solve every frame of the problem."""
        ...
