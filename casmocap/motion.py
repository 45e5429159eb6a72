"""Time series: labelled 3D marker trajectories and coordinate motions.

Inside casmocap, marker positions are in metres in the model's world frame, and a missing sample is
NaN in ``positions`` and False in ``visibility``; never zeros. Coordinates are in radians (rotational)
and metres (translational). Readers and writers in :mod:`casmocap.io` convert to and from files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import CoordinateError, MarkerError


def _frozen(a: ArrayLike, dtype: type = float) -> NDArray:
    arr: NDArray = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class MarkerTrajectories:
    """Labelled marker positions over time.

    Attributes:
        names: marker names (n_markers,).
        times: sample times [s] (n_frames,).
        positions: (n_frames, n_markers, 3) [m]; NaN where missing.
        source: file it was read from, if any.
        rate: sampling rate [Hz] as declared by the source (derived from times when absent).
    """

    names: tuple[str, ...]
    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    source: str | None = field(default=None, compare=False)
    rate: float | None = None

    def __post_init__(self) -> None:
        names = tuple(self.names)
        times = _frozen(self.times).reshape(-1)
        pos = np.array(self.positions, dtype=float)
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise ValueError(f"positions must be (n_frames, n_markers, 3), got {pos.shape}")
        if pos.shape[0] != len(times) or pos.shape[1] != len(names):
            raise ValueError(
                f"positions {pos.shape} do not match {len(times)} times and {len(names)} names"
            )
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise MarkerError(f"duplicate marker names {dup}", markers=tuple(dup))
        # a sample is either fully present or fully missing
        pos[np.isnan(pos).any(axis=2)] = np.nan
        pos.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", pos)
        if self.rate is None and len(times) > 1:
            object.__setattr__(self, "rate", float(1.0 / np.median(np.diff(times))))

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def n_markers(self) -> int:
        return len(self.names)

    @property
    def visibility(self) -> NDArray[np.bool_]:
        """(n_frames, n_markers) True where the marker was measured."""
        return ~np.isnan(self.positions[:, :, 0])

    def missing_fraction(self) -> NDArray[np.float64]:
        """Fraction of missing frames per marker (n_markers,)."""
        return 1.0 - self.visibility.mean(axis=0) if self.n_frames else np.zeros(self.n_markers)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise MarkerError(
                f"{self.source or 'trajectories'}: no marker '{name}'", markers=(name,)
            ) from None

    def marker(self, name: str) -> NDArray[np.float64]:
        """Trajectory of one marker (n_frames, 3) [m]."""
        return self.positions[:, self.index(name), :]

    def select(self, names: Sequence[str]) -> MarkerTrajectories:
        """The given markers in the given order; a name absent from the data gives NaN columns."""
        pos = np.full((self.n_frames, len(names), 3), np.nan)
        for k, n in enumerate(names):
            if n in self.names:
                pos[:, k] = self.positions[:, self.names.index(n)]
        return MarkerTrajectories(tuple(names), self.times, pos, self.source, self.rate)

    def slice_time(self, start: float | None = None, end: float | None = None) -> MarkerTrajectories:
        """Frames with ``start <= t <= end`` (a small tolerance absorbs float round-off)."""
        eps = 1e-9 * max(1.0, float(np.max(np.abs(self.times)))) if self.n_frames else 0.0
        keep = np.ones(self.n_frames, dtype=bool)
        if start is not None:
            keep &= self.times >= start - eps
        if end is not None:
            keep &= self.times <= end + eps
        return MarkerTrajectories(self.names, self.times[keep], self.positions[keep], self.source, self.rate)


@dataclass(frozen=True)
class Motion:
    """Coordinate values over time.

    Attributes:
        names: coordinate names (n_coordinates,).
        times: [s] (n_frames,).
        values: (n_frames, n_coordinates) in SI units (rad or m).
        source: file it was read from, if any.
    """

    names: tuple[str, ...]
    times: NDArray[np.float64]
    values: NDArray[np.float64]
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        names = tuple(self.names)
        times = _frozen(self.times).reshape(-1)
        values = _frozen(self.values)
        if values.ndim != 2 or values.shape != (len(times), len(names)):
            raise ValueError(
                f"values {values.shape} do not match {len(times)} times and {len(names)} names"
            )
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    def column(self, name: str) -> NDArray[np.float64]:
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise CoordinateError(
                f"{self.source or 'motion'}: no coordinate '{name}'", coordinate=name
            ) from None

    def as_dict(self, frame: int) -> dict[str, float]:
        """Coordinate values of one frame, by name."""
        return {n: float(v) for n, v in zip(self.names, self.values[frame])}


def nearest_samples(times: ArrayLike, sample_times: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Pair each of ``times`` with the sample of ``sample_times`` (increasing) nearest to it.

    Returns (index into ``sample_times``, matched): a time is matched when its nearest sample is
    within half the samples' median interval (another time range or rate leaves it unmatched).
    """
    t = np.asarray(times, dtype=float)
    st = np.asarray(sample_times, dtype=float)
    if st.size == 0:
        return np.zeros(t.size, dtype=np.intp), np.zeros(t.size, dtype=bool)
    if st.size == 1:
        return np.zeros(t.size, dtype=np.intp), np.isclose(t, st[0], rtol=0.0, atol=1e-9)
    k = np.clip(np.searchsorted(st, t), 1, st.size - 1)
    k = np.where(np.abs(st[k - 1] - t) <= np.abs(st[k] - t), k - 1, k).astype(np.intp)
    half = 0.5 * float(np.median(np.diff(st)))
    return k, np.abs(st[k] - t) <= half + 1e-9

