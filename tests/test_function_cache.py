"""The on-disk cache of built CasADi Functions: reused across constructions, invalidated by any
change of the structure, never used for structures that hold code."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from _models import leg_model, random_q

from casmocap.function_cache import structure_key
from casmocap.hierarchy import (
    HardConstraints,
    Hierarchy,
    Inequality,
    Level,
    default_marker_hierarchy,
)
from casmocap.ik.gauss_newton import HierarchicalGaussNewton
from casmocap.kinematics import Kinematics
from casmocap.tasks import MarkerTask, frame_data_from_markers


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CASMOCAP_CACHE", str(tmp_path))
    return tmp_path / "functions"


def _entries(cache, name):
    return sorted(cache.glob(f"{name}_*.casadi"))


def _frame(model, seed):
    kin = Kinematics(model, cache=False)
    rng = np.random.default_rng(seed)
    q = random_q(model, rng)
    return q, frame_data_from_markers(model.marker_names, kin.markers(q) + rng.normal(0, 2e-3, (len(model.markers), 3)))


def test_a_second_construction_loads_the_functions_and_solves_alike(cache, monkeypatch):
    model = leg_model()
    h = default_marker_hierarchy(model)
    q, frame = _frame(model, 0)
    built = HierarchicalGaussNewton(model, h, kinematics=Kinematics(model))
    # the tasks are built on the kinematics' Functions: both are cached
    assert len(_entries(cache, "gauss_newton")) == 1 and len(_entries(cache, "kinematics")) == 1

    def no_build(self):
        raise AssertionError("built again although cached")

    monkeypatch.setattr(HierarchicalGaussNewton, "_build_functions", no_build)
    kin = Kinematics(model)
    loaded = HierarchicalGaussNewton(model, h, kinematics=kin)
    assert "_graph" not in kin.__dict__  # nothing symbolic was built
    a, b = built.solve(frame, q), loaded.solve(frame, q)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(kin.markers(q), Kinematics(model, cache=False).markers(q))


def test_a_changed_model_gets_new_functions(cache):
    model = leg_model()
    q = random_q(model, np.random.default_rng(1))
    before = Kinematics(model).markers(q)
    toe = model.marker_names.index("TOE")
    markers = list(model.markers)
    markers[toe] = dataclasses.replace(markers[toe], offset=np.asarray(markers[toe].offset) + np.array([0.01, 0.0, 0.0]))
    moved = dataclasses.replace(model, markers=tuple(markers))
    after = Kinematics(moved).markers(q)
    assert len(_entries(cache, "kinematics")) == 2
    assert not np.allclose(before[toe], after[toe])
    np.testing.assert_allclose(after, Kinematics(moved, cache=False).markers(q), atol=1e-15)
    # and the hierarchy is part of the key too
    h1 = default_marker_hierarchy(model)
    h2 = default_marker_hierarchy(model, posture_weight=1e-3)
    assert structure_key("gauss_newton", model, h1, True) != structure_key("gauss_newton", model, h2, True)
    fresh = leg_model()  # equal, built anew: the same key
    assert structure_key("gauss_newton", model, h1, True) == structure_key(
        "gauss_newton", fresh, default_marker_hierarchy(fresh), True
    )


def _toe_height(kin, q):
    return kin.marker_positions(q)[kin.model.marker_names.index("TOE"), 1]


def test_structures_holding_code_are_not_cached(cache):
    model = leg_model()
    floor = Inequality("floor", _toe_height)
    h = Hierarchy((Level((MarkerTask("m", model.marker_names),)),), HardConstraints(inequalities=(floor,)))
    assert structure_key("gauss_newton", model, h, True) is None
    HierarchicalGaussNewton(model, h)
    assert _entries(cache, "gauss_newton") == []


def test_a_damaged_entry_is_rebuilt_and_the_cache_can_be_off(cache, monkeypatch):
    model = leg_model()
    q, _ = _frame(model, 2)
    reference = Kinematics(model, cache=False).markers(q)
    Kinematics(model).markers(q)
    (entry,) = _entries(cache, "kinematics")
    entry.write_text("not a serialised CasADi object")
    np.testing.assert_array_equal(Kinematics(model).markers(q), reference)
    assert isinstance(ca.StringDeserializer(entry.read_text()).unpack(), list)  # rewritten whole
    monkeypatch.setenv("CASMOCAP_CACHE", "off")
    entry.unlink()
    Kinematics(model).markers(q)
    assert _entries(cache, "kinematics") == []


def test_a_parsed_model_is_cached_by_its_bytes_and_path_and_read_again_when_edited(cache, data_dir, tmp_path, monkeypatch):
    import casmocap.model.osim as osim

    source = (data_dir / "osim-gait2392-walk" / "subject01_simbody.osim").read_text()
    path = tmp_path / "model.osim"
    path.write_text(source)
    parsed = osim.load_osim(path)
    assert len(sorted(cache.glob("osim_model_*.pickle"))) == 1
    real_read = osim._read_osim

    def no_read(p):
        raise AssertionError("read again although cached")

    monkeypatch.setattr(osim, "_read_osim", no_read)
    cached = osim.load_osim(path)
    assert cached.source == str(path)
    assert structure_key(cached) == structure_key(parsed)  # every joint, frame, function and marker
    # an edited file is read afresh
    monkeypatch.setattr(osim, "_read_osim", real_read)
    assert '<Model name="subject01">' in source
    path.write_text(source.replace('<Model name="subject01">', '<Model name="edited">', 1))
    assert osim.load_osim(path).name == "edited"
    assert len(sorted(cache.glob("osim_model_*.pickle"))) == 2
