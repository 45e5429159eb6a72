"""The comparison: every problem solved by every entrant, one outcome per combination.

A combination an entrant cannot solve is kept as an outcome marked unsupported with the reason; a
problem whose data are absent is kept as outcomes marked unavailable; an entrant that raises is
kept as an outcome marked error. :func:`compare` returns the outcomes with their per-frame
figures; each outcome gives its row of ``summary.csv`` (columns :data:`SUMMARY_COLUMNS`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from casmocap.benchmark.scoring import FrameMetrics, Scorer
from casmocap.benchmark.types import (
    Entrant,
    EntrantResult,
    Problem,
    ProblemData,
    ProblemUnavailable,
)
from casmocap.errors import UnsupportedProblem
from casmocap.ik.lexicographic import IpoptSettings

SUMMARY_COLUMNS = (
    "problem", "solver", "supported", "frames", "success_rate", "rms_error_mm", "max_error_mm",
    "joint_rms_deg", "priority_violation", "limit_violation", "time_median_ms", "time_p90_ms",
    "iterations_median", "setup_s", "max_penetration_mm", "discrepancy_mm", "frames_in_contact", "note",
)  # fmt: skip


@dataclass(frozen=True)
class Outcome:
    """One problem x entrant combination.

    Attributes:
        status: ``ok``, ``unsupported``, ``unavailable`` (the problem's data are absent) or
            ``error`` (the entrant raised; the message is in ``note``).
        result, metrics: present when ``status`` is ``ok``.
    """

    problem: str
    solver: str
    status: str
    note: str = ""
    result: EntrantResult | None = None
    metrics: FrameMetrics | None = None
    times: NDArray[np.float64] | None = None

    def summary(self) -> dict[str, object]:
        """The row of ``summary.csv`` (NaN and absent figures are None)."""
        row: dict[str, object] = dict.fromkeys(SUMMARY_COLUMNS)
        row.update(problem=self.problem, solver=self.solver, supported=self.status == "ok",
                   note=self.note if self.status == "ok" else f"{self.status}: {self.note}")  # fmt: skip
        r, m = self.result, self.metrics
        if r is None or m is None:
            return row
        finite = np.all(np.isfinite(r.q), axis=1)
        errs = m.error_rms_mm[np.isfinite(m.error_rms_mm)]
        row.update(
            frames=len(r.q), success_rate=float(np.mean(r.success & finite)) if len(r.q) else None,
            rms_error_mm=float(np.sqrt(np.mean(errs**2))) if errs.size else None,
            max_error_mm=_nanmax(m.error_max_mm),
            joint_rms_deg=(float(np.sqrt(np.nanmean(m.joint_rms_deg**2)))
                           if np.isfinite(m.joint_rms_deg).any() else None),
            priority_violation=_nanmax(m.priority_excess), limit_violation=_nanmax(m.limit_violation),
            time_median_ms=_nanpercentile(r.times_ms, 50), time_p90_ms=_nanpercentile(r.times_ms, 90),
            iterations_median=_nanpercentile(r.iterations, 50),
            setup_s=None if not math.isfinite(r.setup_s) else r.setup_s,
            max_penetration_mm=_nanmax(m.penetration_mm), discrepancy_mm=_nanmax(m.discrepancy_mm),
            frames_in_contact=(int(np.sum(np.isfinite(m.discrepancy_mm)))
                               if m.penetration_mm is not None and m.discrepancy_mm is not None
                               and np.isfinite(m.penetration_mm).any() else None),
        )  # fmt: skip
        return row


def _nanmax(a: NDArray | None) -> float | None:
    return float(np.nanmax(a)) if a is not None and np.isfinite(a).any() else None


def _nanpercentile(a: NDArray, p: float) -> float | None:
    return float(np.nanpercentile(a, p)) if np.isfinite(a).any() else None


@dataclass(frozen=True)
class Comparison:
    """Every outcome, problem-major, and remarks on the run."""

    outcomes: tuple[Outcome, ...]
    descriptions: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def rows(self) -> list[dict[str, object]]:
        return [o.summary() for o in self.outcomes]


def _supported(entrant: Entrant, problem: ProblemData) -> tuple[str, str] | None:
    """None when supported, else (status, reason): ``unsupported``, or ``error`` when the check
    itself raised something else than ImportError / UnsupportedProblem. A problem with an
    environment (obstacles) needs an entrant that says it keeps the body out of them
    (``handles_environment``)."""
    if problem.environment is not None and not getattr(entrant, "handles_environment", False):
        return "unsupported", "cannot keep the body out of the scene's obstacles (no non-penetration constraint)"
    try:
        answer = entrant.supports(problem)
    except (ImportError, UnsupportedProblem) as exc:
        return "unsupported", f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # a broken entrant is reported, the comparison goes on
        return "error", f"supports() raised {type(exc).__name__}: {exc}"[:300]
    if answer is True:
        return None
    return "unsupported", answer if isinstance(answer, str) and answer else "not supported"


def compare(
    problems: Sequence[Problem],
    entrants: Sequence[Entrant],
    *,
    max_frames: int | None = None,
    reference_settings: IpoptSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> Comparison:
    """Run every entrant on every problem and score the postures uniformly.

    Args:
        max_frames: solve only the first frames of each problem.
        reference_settings: IPOPT settings of the top-level reference (priority violation).
        progress: called with a line of text before each combination.
    """
    outcomes: list[Outcome] = []
    descriptions: dict[str, str] = {}
    for problem in problems:
        descriptions[problem.name] = problem.description
        try:
            data = problem.load(max_frames)
        except ProblemUnavailable as exc:
            outcomes += [Outcome(problem.name, e.name, "unavailable", str(exc)) for e in entrants]
            continue
        descriptions[problem.name] = data.description or problem.description
        scorer = Scorer(data)
        scorer.set_reference(reference_settings)
        for entrant in entrants:
            if progress is not None:
                progress(f"{problem.name} x {entrant.name}")
            refusal = _supported(entrant, data)
            if refusal is not None:
                outcomes.append(Outcome(problem.name, entrant.name, *refusal))
                continue
            try:
                result = entrant.run(data)
                result.check(data, entrant.name)
            except (ImportError, UnsupportedProblem) as exc:
                outcomes.append(Outcome(problem.name, entrant.name, "unsupported", str(exc)))
                continue
            except Exception as exc:  # one entrant's failure must not end the comparison
                outcomes.append(Outcome(problem.name, entrant.name, "error",
                                        f"{type(exc).__name__}: {exc}"[:300]))  # fmt: skip
                continue
            note = "; ".join(result.notes)
            outcomes.append(Outcome(problem.name, entrant.name, "ok", note, result,
                                    scorer.score(result.q), data.times))  # fmt: skip
    return Comparison(tuple(outcomes), descriptions)
