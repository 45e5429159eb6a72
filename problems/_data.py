"""Where the shared data sets are: ``$CASMOCAP_DATA``, default ``../shared/data`` next to the
repository root. Nothing is copied into the repository."""

from __future__ import annotations

import os
from pathlib import Path

from casmocap.benchmark import ProblemUnavailable

DATA_ENV = "CASMOCAP_DATA"


def data_root() -> Path:
    """The shared data folder (it may not exist)."""
    configured = os.environ.get(DATA_ENV)
    if configured:
        return Path(configured).expanduser()
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def data_file(*parts: str) -> Path:
    """A file of the shared data.

    Raises:
        ProblemUnavailable: the file is absent (the message names it and the variable to set).
    """
    path = data_root().joinpath(*parts)
    if not path.is_file():
        raise ProblemUnavailable(
            f"{path} not found: set ${DATA_ENV} to the shared data folder (the one holding "
            "README.md and a PROVENANCE.md per data set)"
        )
    return path
