"""Comparison harness: every problem solved by every entrant, scored from forward kinematics.

A *problem* (folder ``problems/``) is a frozen scenario that builds, when asked, a
:class:`ProblemData`: the model, the frames to solve (marker targets or effector targets), the
task hierarchy, and the ground-truth posture where it is known. An *entrant* (folder ``solvers/``)
is one method in one configuration: an object with a ``name``, ``supports(problem)`` and
``run(problem) -> EntrantResult``. The harness scores the postures q an entrant returns with the
same code for every method, from the model's own forward kinematics; it never reads a solver's
own residual (tracking, joint, priority and joint-limit errors, time per frame and iterations: see
:mod:`casmocap.benchmark.scoring`).

A combination an entrant cannot solve is kept as a row marked unsupported with the reason; a problem
whose data are absent is kept as rows marked unavailable. :func:`compare` returns the rows and
per-frame figures; :func:`write_results` writes ``summary.csv``, ``summary.md``, ``frames.csv``
and one PNG per problem (when matplotlib is installed); :func:`compare_main` is ``casmocap
compare``.

The modules, in the order they import one another:

- :mod:`~casmocap.benchmark.types`: problems, their data, entrants and their results;
- :mod:`~casmocap.benchmark.runner`: the registries of problems and entrants, and running solvers
  over the frames of a problem;
- :mod:`~casmocap.benchmark.scoring`: the per-frame scores, from forward kinematics;
- :mod:`~casmocap.benchmark.comparison`: problems x entrants, one outcome per combination;
- :mod:`~casmocap.benchmark.report`: the tables and plots written to a folder;
- :mod:`~casmocap.benchmark.cli`: ``casmocap compare``.
"""

from __future__ import annotations

from casmocap.benchmark.cli import compare_main
from casmocap.benchmark.comparison import SUMMARY_COLUMNS, Comparison, Outcome, compare
from casmocap.benchmark.report import frame_rows, summary_markdown, write_plots, write_results
from casmocap.benchmark.runner import (
    load_entrants,
    load_problems,
    run_casmocap,
    select,
    solve_frames,
)
from casmocap.benchmark.scoring import FrameMetrics, Scorer
from casmocap.benchmark.types import (
    Entrant,
    EntrantResult,
    OpenSimFiles,
    Problem,
    ProblemData,
    ProblemUnavailable,
)

__all__ = [
    "SUMMARY_COLUMNS",
    "Comparison",
    "Entrant",
    "EntrantResult",
    "FrameMetrics",
    "OpenSimFiles",
    "Outcome",
    "Problem",
    "ProblemData",
    "ProblemUnavailable",
    "Scorer",
    "compare",
    "compare_main",
    "frame_rows",
    "load_entrants",
    "load_problems",
    "run_casmocap",
    "select",
    "solve_frames",
    "summary_markdown",
    "write_plots",
    "write_results",
]
