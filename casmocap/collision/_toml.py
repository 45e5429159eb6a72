"""Reading the collision package's TOML files: the document, its declared units, checked values."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import FileFormatError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: the units a scene or proxies file may declare, and their size in metres
UNITS = {"m": 1.0, "mm": 1e-3}


def read_toml(path: Path, what: str) -> tuple[dict[str, Any], float]:
    """(document, metres per unit of its ``units`` key), which must be explicit.

    Raises:
        FileFormatError: unreadable, not TOML, or units missing or unknown.
    """
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FileFormatError(path, f"cannot read {what} TOML: {exc}") from exc
    units = doc.get("units")
    if units not in UNITS:
        raise FileFormatError(path, f"units must be one of {sorted(UNITS)} (explicit, never guessed), got {units!r}")
    return doc, UNITS[units]


def vector3(path: Path, where: str, value: Any, scale: float) -> NDArray[np.float64]:
    """Three finite numbers, times ``scale``."""
    try:
        v = np.asarray(value, dtype=float).reshape(3) * scale
    except (TypeError, ValueError) as exc:
        raise FileFormatError(path, f"{where}: expected three numbers, got {value!r}") from exc
    if not np.all(np.isfinite(v)):
        raise FileFormatError(path, f"{where}: not finite: {value!r}")
    return v


def positive(path: Path, where: str, value: Any, scale: float) -> float:
    """A finite number > 0, times ``scale``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or not value > 0:
        raise FileFormatError(path, f"{where} must be a number > 0, got {value!r}")
    return float(value) * scale
