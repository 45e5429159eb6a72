"""Shared fixtures: the repository root and the folder of shared real data sets.

The data sets are read-only and live outside the repository. Their location is the environment
variable ``CASMOCAP_DATA``, by default ``../shared/data`` relative to the repository root; tests that
need them are skipped, with the reason, when the folder is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (the folder holding ``pyproject.toml``)."""
    return Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def data_dir(repo_root: Path) -> Path:
    """The shared data folder (``$CASMOCAP_DATA`` or ``<repo>/../shared/data``)."""
    configured = os.environ.get("CASMOCAP_DATA")
    folder = Path(configured) if configured else repo_root.parent / "shared" / "data"
    if not folder.is_dir():
        pytest.skip(
            f"shared data folder {folder} not found: set CASMOCAP_DATA to the folder that holds "
            "the data sets (README.md and one PROVENANCE.md per set)"
        )
    return folder


@pytest.fixture(autouse=True, scope="session")
def _private_function_cache(tmp_path_factory: pytest.TempPathFactory):
    """The suite's built CasADi Functions go to a folder of its own, not the user's cache."""
    folder = tmp_path_factory.mktemp("casmocap-cache")
    previous = os.environ.get("CASMOCAP_CACHE")
    os.environ["CASMOCAP_CACHE"] = str(folder)
    yield folder
    if previous is None:
        os.environ.pop("CASMOCAP_CACHE", None)
    else:
        os.environ["CASMOCAP_CACHE"] = previous


@pytest.fixture
def step_counter(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A counter of the fast path's hierarchical step computations (``counter[0]``), for tests
    that a change saves step computations: ``casmocap.ik.gauss_newton.hierarchical_step``
    monkeypatched to count its calls."""
    from casmocap.ik import gauss_newton

    calls = [0]
    step = gauss_newton.hierarchical_step

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls[0] += 1
        return step(*args, **kwargs)

    monkeypatch.setattr(gauss_newton, "hierarchical_step", counted)
    return calls


@pytest.fixture
def cold_bounds(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """``cold_bounds(name)``: the fast path's step method ``name`` (``"_bounded_step"`` or
    ``"_rows_step"``) monkeypatched to forget the bounds the last step held before each step, for
    tests that the held bounds' warm start saves step computations."""
    from casmocap.ik.gauss_newton import HierarchicalGaussNewton

    def patch(name: str) -> None:
        step = getattr(HierarchicalGaussNewton, name)

        def cold(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            self._bounds_held = np.zeros(0, dtype=bool)
            return step(self, *args, **kwargs)

        monkeypatch.setattr(HierarchicalGaussNewton, name, cold)

    return patch
