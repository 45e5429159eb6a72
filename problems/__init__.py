"""Benchmark scenarios: a registry of frozen problems, each building its model, frames, tasks and
ground truth only when it is run.

Each public module of this folder exports ``PROBLEMS``, a tuple of
:class:`casmocap.benchmark.Problem`. :func:`all_problems` collects them, as ``casmocap compare``
does. Problems on shared data find it through ``$CASMOCAP_DATA`` (default ``../shared/data`` next
to the repository) and raise :class:`casmocap.benchmark.ProblemUnavailable` when it is absent.
"""

from __future__ import annotations

from pathlib import Path

from casmocap.benchmark import Problem, load_problems


def all_problems() -> tuple[Problem, ...]:
    """Every problem of this folder, in file order."""
    return load_problems(Path(__file__).resolve().parent)
