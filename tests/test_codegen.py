"""C code generation: compiled once, cached by a hash of the problem, same results as the SX VM."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from _models import leg_model, random_q

from casmocap.hierarchy import default_marker_hierarchy, single_level
from casmocap.ik.gauss_newton import GaussNewtonSettings, HierarchicalGaussNewton
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.tasks import frame_data_from_markers

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler")


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CASMOCAP_CACHE", str(tmp_path))
    return tmp_path / "codegen"


def test_compiled_gauss_newton_equals_the_vm_and_is_cached(cache):
    model = leg_model()
    kin = Kinematics(model)
    h = default_marker_hierarchy(model)
    rng = np.random.default_rng(0)
    q_true = random_q(model, rng)
    pos = kin.markers(q_true) + rng.normal(0, 1e-3, (len(model.markers), 3))
    frame = frame_data_from_markers(model.marker_names, pos)
    compiled = HierarchicalGaussNewton(model, h, GaussNewtonSettings(codegen=True), kinematics=kin)
    libraries = sorted(cache.glob("*.so"))
    # residuals with Jacobians, and the residual curvature of the marker level
    assert [lib.name.rsplit("_", 1)[0] for lib in libraries] == ["casmocap_gn_curvature", "casmocap_gn_levels"]
    plain = HierarchicalGaussNewton(model, h, kinematics=kin)
    a, b = compiled.solve(frame, q_true), plain.solve(frame, q_true)
    np.testing.assert_allclose(a.q, b.q, atol=1e-10)
    t0 = time.perf_counter()
    HierarchicalGaussNewton(model, h, GaussNewtonSettings(codegen=True), kinematics=kin)
    assert time.perf_counter() - t0 < 1.0  # the cached library is loaded, not rebuilt
    assert sorted(cache.glob("*.so")) == libraries


def test_compiled_ipopt_equals_the_vm(cache):
    model = leg_model()
    kin = Kinematics(model)
    h = single_level(model)
    rng = np.random.default_rng(1)
    q_true = random_q(model, rng)
    pos = kin.markers(q_true) + rng.normal(0, 1e-3, (len(model.markers), 3))
    frame = frame_data_from_markers(model.marker_names, pos)
    compiled = LexicographicSolver(model, h, IpoptSettings(codegen=True), kin)
    assert len(list(cache.glob("*.so"))) == 1
    plain = LexicographicSolver(model, h, kinematics=kin)
    a, b = compiled.solve(frame, q_true), plain.solve(frame, q_true)
    assert a.success and b.success
    np.testing.assert_allclose(a.q, b.q, atol=1e-8)


def test_a_library_built_with_other_compiler_options_is_not_reused(cache, monkeypatch):
    import casadi as ca

    from casmocap.ik import codegen

    x = ca.SX.sym("x", 2)
    f = ca.Function("casmocap_test_flags", [x], [ca.sin(x) * x[0]])
    first = codegen.compile_function(f)
    monkeypatch.setattr(codegen, "CFLAGS", ("-O0",))
    second = codegen.compile_function(f)
    libraries = sorted(lib.name for lib in cache.glob("casmocap_test_flags_*.so"))
    assert len(libraries) == 2  # one per set of options, the first left as it was
    np.testing.assert_allclose(np.asarray(first([0.3, -1.2])), np.asarray(second([0.3, -1.2])), atol=0)
