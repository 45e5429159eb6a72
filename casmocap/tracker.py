"""Streaming reconstruction, one frame at a time, for interactive use (VR, live retargeting).

A :class:`Tracker` holds one solver and the state that carries from frame to frame (the last good
postures, the solver's warm data). Each :meth:`Tracker.update` takes the markers of one frame and
returns the posture at once. It runs exactly the step of the whole-trial driver
(:meth:`casmocap.reconstruct.TrialReconstructor.step`): a trial replayed through a tracker gives
the postures of the batch solve.

Example::

    tracker = Tracker(model)
    for positions in stream:                 # (len(tracker.marker_names), 3) [m], NaN = missing
        result = tracker.update(positions)
        send(result.q)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.collision import Environment
from casmocap.errors import MarkerError
from casmocap.hierarchy import Hierarchy
from casmocap.ik.gauss_newton import GaussNewtonSettings
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.model.model import Model
from casmocap.reconstruct import FrameRecord, FrameState, Method, TrialReconstructor
from casmocap.threads import single_threaded


@dataclass(frozen=True)
class TrackerResult:
    """The posture of one streamed frame.

    Attributes:
        q: (n_q,) independent coordinates [rad, m] in ``model.q_names`` order.
        success: the solve converged (a frame cut short by the time budget is not).
        wall_ms: time of :meth:`Tracker.update` [ms].
        flags: the frame's diagnostic flags (``time_budget``, ``fallback``, ``underdetermined``...).
        record: the full per-frame record (marker errors, missing markers, active limits).
    """

    q: NDArray[np.float64]
    success: bool
    wall_ms: float
    flags: tuple[str, ...]
    record: FrameRecord


class Tracker:
    """Warm-started frame-to-frame IK on a stream of marker frames.

    Args:
        model: the skeleton.
        hierarchy: priority levels (default: every marker, then hold the previous posture).
        budget_ms: optional time limit per frame [ms]: a frame that would take longer returns the
            best posture found so far, flagged ``time_budget`` (no IPOPT fallback then).
        method: ``gauss-newton`` (the fast path, default) or ``ipopt``.
        gauss_newton: settings of the fast path (e.g. ``codegen=True`` for compiled functions).
        rate_hz: frame rate, for the times in the records [Hz].
        environment: obstacles to keep the body out of (see :mod:`casmocap.collision`): the
            frame's clearance, contacts and flags are in ``result.record``.
    """

    def __init__(
        self,
        model: Model,
        hierarchy: Hierarchy | None = None,
        *,
        budget_ms: float | None = None,
        method: Method = "gauss-newton",
        gauss_newton: GaussNewtonSettings | None = None,
        settings: IpoptSettings | None = None,
        rate_hz: float = 100.0,
        environment: Environment | None = None,
    ):
        self._driver = TrialReconstructor(model, hierarchy, settings, method, gauss_newton, environment)
        self.model = model
        self.hierarchy = self._driver.hierarchy
        self.marker_names: tuple[str, ...] = self.hierarchy.marker_names()
        self._rows = np.array([model.marker_names.index(m) for m in self.marker_names], dtype=int)
        self.budget_ms = budget_ms
        self.rate_hz = rate_hz
        self.reset()

    def reset(self, q_initial: ArrayLike | None = None) -> None:
        """Forget the stream: the next frame starts with a root fit (or from ``q_initial``)."""
        self._state = FrameState(None if q_initial is None else np.asarray(q_initial, dtype=float))
        self._driver.reset()
        self._frame = 0

    def update(self, positions: ArrayLike, targets: dict[str, Any] | None = None) -> TrackerResult:
        """Solve one frame.

        Args:
            positions: (len(marker_names), 3) marker positions [m] in ``marker_names`` order,
                NaN where a marker is missing.
            targets: explicit task targets of this frame (points, values), by task name.

        Raises:
            MarkerError: ``positions`` has the wrong shape.
        """
        t0 = time.perf_counter()
        pos = np.asarray(positions, dtype=float)
        if pos.shape != (len(self.marker_names), 3):
            raise MarkerError(
                f"tracker: positions of shape {pos.shape}, expected ({len(self.marker_names)}, 3) "
                f"in the order of tracker.marker_names ({', '.join(self.marker_names[:4])}, ...)",
                markers=(),
            )
        row = np.full((len(self.model.marker_names), 3), np.nan)
        row[self._rows] = pos
        with single_threaded():
            result, record = self._driver.step(
                self._state, self._frame, self._frame / self.rate_hz, row, targets, self.budget_ms
            )
        self._frame += 1
        return TrackerResult(result.q, result.success, (time.perf_counter() - t0) * 1e3, record.flags, record)
