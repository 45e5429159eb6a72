"""Fault injectors: noise, dropouts, gaps, swaps, ghosts, unit and axis mistakes in markers.

The fault injectors are pure functions: each returns new trajectories and a :class:`Fault`, the
record of what it changed, which is the ground truth a detector or a robust solver is scored
against.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import MarkerError
from casmocap.motion import MarkerTrajectories

#: Name prefix of unlabelled ghost markers (as Vicon writes unlabelled trajectories: ``*12``).
GHOST_PREFIX = "*"


class FaultKind(Enum):
    """The kinds of injected faults."""

    NOISE = "noise"
    RANDOM_DROPOUT = "random_dropout"
    BURST_DROPOUT = "burst_dropout"
    GAP = "gap"
    SWAP = "swap"
    GHOST = "ghost"
    LABELLED_GHOST = "labelled_ghost"
    UNITS = "units"
    AXES = "axes"


@dataclass(frozen=True)
class Fault:
    """What one injector changed: the ground truth of the fault.

    Attributes:
        kind: the fault.
        affected: (n_frames, n_markers) samples of the returned trajectories that it changed.
        markers: the markers concerned, in the returned trajectories.
        frames: [start, end) frame range of a gap or swap.
        displacement: (n_frames, n_markers, 3) noise added [m].
        factor: the unit mistake's scale factor.
        axes: output axis k is ``signs[k] * input axis axes[k]``; ``signs`` below.
        signs: see ``axes``.
    """

    kind: FaultKind
    affected: NDArray[np.bool_]
    markers: tuple[str, ...] = ()
    frames: tuple[int, int] | None = None
    displacement: NDArray[np.float64] | None = None
    factor: float | None = None
    axes: tuple[int, int, int] | None = None
    signs: tuple[float, float, float] | None = None


def _with(
    traj: MarkerTrajectories, positions: NDArray, names: tuple[str, ...] | None = None
) -> MarkerTrajectories:
    return MarkerTrajectories(names or traj.names, traj.times, positions, traj.source, traj.rate)


def _frame_range(traj: MarkerTrajectories, start: int, end: int, what: str) -> None:
    if not 0 <= start < end <= traj.n_frames:
        raise ValueError(
            f"{what}: frames [{start}, {end}) are not inside the {traj.n_frames} frames of "
            f"{traj.source or 'the trajectories'}: give 0 <= start < end <= {traj.n_frames}"
        )


def add_noise(
    traj: MarkerTrajectories, sigma_m: float, rng: np.random.Generator
) -> tuple[MarkerTrajectories, Fault]:
    """Isotropic Gaussian noise, ``sigma_m`` [m] per axis, on the visible samples."""
    noise = rng.normal(0.0, sigma_m, traj.positions.shape)
    noise[~traj.visibility] = 0.0
    fault = Fault(FaultKind.NOISE, traj.visibility.copy(), traj.names, displacement=noise)
    return _with(traj, traj.positions + noise), fault


def _markers(traj: MarkerTrajectories, markers: tuple[str, ...] | None) -> list[int]:
    return list(range(traj.n_markers)) if markers is None else [traj.index(m) for m in markers]


def drop_random(
    traj: MarkerTrajectories,
    fraction: float,
    rng: np.random.Generator,
    markers: tuple[str, ...] | None = None,
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``round(fraction * visible)`` visible samples of ``markers`` (all), chosen at random."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"dropout fraction must be in [0, 1], got {fraction}")
    cols = _markers(traj, markers)
    candidates = np.zeros_like(traj.visibility)
    candidates[:, cols] = traj.visibility[:, cols]
    flat = np.flatnonzero(candidates)
    chosen = rng.choice(flat, size=round(fraction * len(flat)), replace=False)
    dropped = np.zeros(traj.visibility.shape, dtype=bool)
    dropped.flat[chosen] = True
    positions = traj.positions.copy()
    positions[dropped] = np.nan
    names = tuple(traj.names[c] for c in cols)
    return _with(traj, positions), Fault(FaultKind.RANDOM_DROPOUT, dropped, names)


def drop_bursts(
    traj: MarkerTrajectories,
    n_bursts: int,
    length: int,
    rng: np.random.Generator,
    markers: tuple[str, ...] | None = None,
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``n_bursts`` runs of ``length`` frames, each on a random marker of ``markers`` (all)."""
    _frame_range(traj, 0, length, "drop_bursts")
    cols = _markers(traj, markers)
    dropped = np.zeros_like(traj.visibility)
    for _ in range(n_bursts):
        start = int(rng.integers(0, traj.n_frames - length + 1))
        dropped[start : start + length, cols[int(rng.integers(len(cols)))]] = True
    dropped &= traj.visibility
    positions = traj.positions.copy()
    positions[dropped] = np.nan
    names = tuple(traj.names[c] for c in sorted(set(np.flatnonzero(dropped.any(axis=0)))))
    return _with(traj, positions), Fault(FaultKind.BURST_DROPOUT, dropped, names)


def add_gap(
    traj: MarkerTrajectories, marker: str, start: int, end: int
) -> tuple[MarkerTrajectories, Fault]:
    """Hide ``marker`` over frames [start, end)."""
    k = traj.index(marker)
    _frame_range(traj, start, end, f"add_gap on '{marker}'")
    positions = traj.positions.copy()
    positions[start:end, k] = np.nan
    affected = np.zeros_like(traj.visibility)
    affected[start:end, k] = traj.visibility[start:end, k]
    return _with(traj, positions), Fault(FaultKind.GAP, affected, (marker,), (start, end))


def swap_markers(
    traj: MarkerTrajectories, a: str, b: str, start: int, end: int
) -> tuple[MarkerTrajectories, Fault]:
    """Exchange the labels of markers ``a`` and ``b`` over frames [start, end)."""
    ia, ib = traj.index(a), traj.index(b)
    if ia == ib:
        raise MarkerError(
            f"swap_markers needs two different markers, got '{a}' twice", markers=(a,)
        )
    _frame_range(traj, start, end, f"swap_markers '{a}'/'{b}'")
    positions = traj.positions.copy()
    positions[start:end, [ia, ib]] = traj.positions[start:end, [ib, ia]]
    affected = np.zeros_like(traj.visibility)
    affected[start:end, [ia, ib]] = True
    return _with(traj, positions), Fault(FaultKind.SWAP, affected, (a, b), (start, end))


def add_ghosts(
    traj: MarkerTrajectories,
    n: int,
    rng: np.random.Generator,
    *,
    labelled: bool = False,
    distance_m: float = 0.05,
    length: int = 10,
) -> tuple[MarkerTrajectories, Fault]:
    """Spurious points ``distance_m`` [m] from a random real marker, following it for ``length``
    frames (a reflection, a marker seen twice).

    Unlabelled ghosts (default) are new columns named ``*1``, ``*2``, ... (NaN outside their run);
    labelled ghosts replace the samples of the real marker they follow, as a mislabelling would.
    """
    _frame_range(traj, 0, length, "add_ghosts")
    positions = traj.positions.copy()
    extra = np.full((traj.n_frames, 0 if labelled else n, 3), np.nan)
    affected = np.zeros((traj.n_frames, traj.n_markers + extra.shape[1]), dtype=bool)
    concerned: list[str] = []
    for g in range(n):
        source = int(rng.integers(traj.n_markers))
        start = int(rng.integers(0, traj.n_frames - length + 1))
        offset = rng.normal(size=3)
        offset *= distance_m / np.linalg.norm(offset)
        ghost = traj.positions[start : start + length, source] + offset
        if labelled:
            positions[start : start + length, source] = ghost
            affected[start : start + length, source] = np.isfinite(ghost[:, 0])
            concerned.append(traj.names[source])
        else:
            extra[start : start + length, g] = ghost
            affected[start : start + length, traj.n_markers + g] = np.isfinite(ghost[:, 0])
            concerned.append(f"{GHOST_PREFIX}{g + 1}")
    names = traj.names + tuple(f"{GHOST_PREFIX}{g + 1}" for g in range(extra.shape[1]))
    kind = FaultKind.LABELLED_GHOST if labelled else FaultKind.GHOST
    out = _with(traj, np.concatenate([positions, extra], axis=1), names)
    return out, Fault(kind, affected, tuple(dict.fromkeys(concerned)))


def scale_units(traj: MarkerTrajectories, factor: float) -> tuple[MarkerTrajectories, Fault]:
    """A unit mistake: every position times ``factor`` (1000: millimetres read as metres)."""
    fault = Fault(FaultKind.UNITS, traj.visibility.copy(), traj.names, factor=float(factor))
    return _with(traj, traj.positions * factor), fault


def permute_axes(
    traj: MarkerTrajectories,
    axes: tuple[int, int, int] = (0, 2, 1),
    signs: tuple[float, float, float] = (1.0, 1.0, -1.0),
) -> tuple[MarkerTrajectories, Fault]:
    """An axis mistake: output axis k is ``signs[k]`` times input axis ``axes[k]``.

    The default, (x, z, -y), is Z-up data read as Y-up.
    """
    if sorted(axes) != [0, 1, 2] or any(abs(s) != 1.0 for s in signs):
        raise ValueError(f"axes must permute (0, 1, 2) and signs be +-1, got {axes} and {signs}")
    positions = traj.positions[:, :, list(axes)] * np.asarray(signs, dtype=float)
    a0, a1, a2 = (int(a) for a in axes)
    s0, s1, s2 = (float(s) for s in signs)
    fault = Fault(FaultKind.AXES, traj.visibility.copy(), traj.names, axes=(a0, a1, a2),
                  signs=(s0, s1, s2))  # fmt: skip
    return _with(traj, positions), fault
