"""The interface every IK method shares.

A solver is built for one model and one hierarchy (or one set of effector tasks) and then solves
frames: ``solver.solve(frame, q_initial) -> IKResult``. A method that cannot express a problem
raises :class:`casmocap.errors.UnsupportedProblem` at construction rather than returning garbage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from casmocap.model.model import Model
from casmocap.tasks import FrameData


@dataclass(frozen=True)
class LevelStats:
    """Outcome of one priority level of one frame.

    Attributes:
        objective: the level's objective F_k at the returned posture (without regularisation).
        status: backend status string (IPOPT's ``return_status``).
        success: the backend reported success.
        iterations: iterations of the final attempt plus those of failed attempts.
        attempts: 1 when the first attempt succeeded; more when the retry ladder ran.
    """

    objective: float
    status: str
    success: bool
    iterations: int
    attempts: int = 1


@dataclass(frozen=True)
class IKResult:
    """A solved frame.

    Attributes:
        q: posture (n_q,) [rad, m], independent coordinates in ``model.q_names`` order.
        success: every level succeeded.
        status: the status of the worst level (the first failure, or the last level's).
        iterations: total iterations over levels and attempts.
        wall_ms: wall time of the solve [ms].
        levels: per-level statistics, highest priority first.
        flags: diagnostic flags, e.g. ``fallback``, ``limit_active``, ``unreachable``.
    """

    q: NDArray[np.float64]
    success: bool
    status: str
    iterations: int
    wall_ms: float
    levels: tuple[LevelStats, ...] = ()
    flags: tuple[str, ...] = field(default=())

    @property
    def objectives(self) -> tuple[float, ...]:
        return tuple(lv.objective for lv in self.levels)


@runtime_checkable
class Solver(Protocol):
    """What the benchmark harness and the trial driver need from an IK method."""

    name: str
    model: Model

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        """Solve one frame starting from ``q_initial`` (n_q,)."""
        ...
