"""Every example runs (on a few frames)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script: str, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_every_example_is_tested():
    tested = {
        "reconstruct_synthetic.py", "custom_hierarchy.py", "opensim_setup.py", "compare_methods.py",
        "stream_tracker.py",
    }
    present = {p.name for p in EXAMPLES.glob("*.py")}
    assert present <= tested, f"untested examples: {sorted(present - tested)}"


def test_reconstruct_synthetic():
    out = _run("reconstruct_synthetic.py", "6")
    assert "100% of 6 frames solved" in out


def test_stream_tracker():
    out = _run("stream_tracker.py", "12")
    assert "12 frames streamed" in out and "latency median" in out


def test_custom_hierarchy():
    out = _run("custom_hierarchy.py")
    assert "unreachable:reach" in out


def test_opensim_setup(data_dir):
    out = _run("opensim_setup.py", str(data_dir), "0.6")
    assert "solved (100.0 %)" in out


@pytest.mark.skipif(not (EXAMPLES / "compare_methods.py").exists(), reason="no compare example yet")
def test_compare_methods(tmp_path):
    _run("compare_methods.py", str(tmp_path))


def test_example_hierarchy_toml_loads_and_solves():
    """examples/hierarchy.toml reads on the built-in human and solves a synthetic frame."""
    from pathlib import Path

    import numpy as np

    from casmocap.hierarchy import load_hierarchy
    from casmocap.model.human import human
    from casmocap.reconstruct import TrialReconstructor
    from casmocap.synthetic import markers_from_motion, walking

    model = human()
    hierarchy = load_hierarchy(Path(__file__).resolve().parents[1] / "examples" / "hierarchy.toml", model)
    assert [lv.name for lv in hierarchy.levels] == ["pelvis_feet", "others", "hold"]
    traj = markers_from_motion(model, walking(model, 5, 100.0, 1.3, np.random.default_rng(0)))
    rec = TrialReconstructor(model, hierarchy).run(traj)
    assert all(r.success for r in rec.records)
