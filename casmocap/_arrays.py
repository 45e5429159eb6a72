"""Small-array helpers for the per-frame paths and the start-up of a command.

NumPy's ``median`` and ``quantile`` import ``numpy.ma`` on their first call (about 10 ms of every
command's start-up) and cost about 10 us per call on the arrays of one frame (a few dozen
markers); the (partial) sort they are built on does neither.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def median(values: ArrayLike) -> float:
    """The median of the values (flattened), as ``numpy.median``: NaN where any is NaN or none given."""
    a = np.asarray(values, dtype=float).reshape(-1)
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


def quantile(values: ArrayLike, q: float) -> float:
    """The ``q`` quantile (0 <= q <= 1) of the values, as ``numpy.quantile``'s default (linear
    interpolation between the order statistics); NaN where any is NaN or none given."""
    a = np.sort(np.asarray(values, dtype=float).reshape(-1))
    if a.size == 0 or np.isnan(a[-1]):
        return float("nan")
    position = q * (a.size - 1)
    below = int(np.floor(position))
    above = min(below + 1, a.size - 1)
    return float(a[below] + (position - below) * (a[above] - a[below]))
