"""Non-penetration: exact clearances, the scene file, and the constraint held in the IK."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from casmocap.collision import (
    HalfSpace,
    Scene,
    Sphere,
    clearance_function,
    load_scene,
    pair_names,
    with_environment,
)
from casmocap.errors import FileFormatError, HierarchyError, UnsupportedElementError
from casmocap.hierarchy import default_marker_hierarchy
from casmocap.kinematics import Kinematics
from casmocap.model.human import human
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import markers_from_motion, walking


def _brute_clearance(obstacle, a, b, radius):
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    return float(obstacle.signed_distance(a + t * (b - a)).min()) - radius


def test_clearances_are_exact_and_signed_positive_outside():
    rng = np.random.default_rng(0)
    floor = HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0]))
    ball = Sphere("ball", np.array([0.1, 0.5, -0.2]), 0.3)
    assert floor.signed_distance([[0, 2, 0]])[0] == pytest.approx(2.0)
    assert floor.signed_distance([[0, -1, 0]])[0] == pytest.approx(-1.0)
    assert ball.signed_distance([ball.center])[0] == pytest.approx(-0.3)
    assert ball.signed_distance([ball.center + np.array([0.5, 0, 0])])[0] == pytest.approx(0.2)
    a_sym, b_sym = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    for obstacle in (floor, ball):
        f = ca.Function("c", [a_sym, b_sym], [ca.mmin(obstacle.segment_clearance(a_sym, b_sym, 0.05))])
        for _ in range(50):
            a, b = rng.normal(0, 0.6, 3), rng.normal(0, 0.6, 3)
            assert float(f(a, b)) == pytest.approx(_brute_clearance(obstacle, a, b, 0.05), abs=1e-6)


def test_scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(
        'units = "mm"\nmargin = 5\n'
        '[[obstacle]]\nname = "floor"\nplane = { point = [0, 10, 0], normal = [0, 2, 0] }\n'
        '[[obstacle]]\nname = "ball"\nsphere = { center = [100, 200, 300], radius = 50 }\n'
    )
    scene = load_scene(path)
    assert scene.margin == pytest.approx(0.005)
    floor, ball = scene.obstacles
    np.testing.assert_allclose(floor.point, [0, 0.01, 0])
    np.testing.assert_allclose(floor.normal, [0, 1, 0])
    np.testing.assert_allclose(ball.center, [0.1, 0.2, 0.3])
    assert ball.radius == pytest.approx(0.05)
    bad = {
        "no units": ("", FileFormatError, "units"),
        "zero normal": ('units = "m"\n[[obstacle]]\nname = "w"\nplane = { normal = [0, 0, 0] }\n', FileFormatError, "normal is zero"),
        "radius": ('units = "m"\n[[obstacle]]\nname = "s"\nsphere = { center = [0, 0, 0], radius = -1 }\n', FileFormatError, "radius"),
        "mesh": ('units = "m"\n[[obstacle]]\nname = "table"\nmesh = "table.stl"\n', UnsupportedElementError, "table"),
    }
    for label, (text, error, match) in bad.items():
        p = tmp_path / f"{label.replace(' ', '_')}.toml"
        p.write_text(text)
        with pytest.raises(error, match=match) as info:
            load_scene(p)
        assert p.name in str(info.value), label


@pytest.fixture(scope="module")
def sunk():
    """A walk whose markers are 3 cm too low: the fit would push the feet through the floor."""
    model = human()
    kin = Kinematics(model)
    motion = walking(model, 12, 100.0, 1.3, np.random.default_rng(1))
    markers = markers_from_motion(model, motion)
    scene = Scene((HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),))
    f = clearance_function(kin, scene)
    lowered = MarkerTrajectories(markers.names, markers.times, markers.positions - [0.0, 0.03, 0.0], None, markers.rate)
    return model, kin, scene, f, lowered


def test_the_body_stays_out_of_the_floor_where_the_markers_do_not(sunk):
    model, _, scene, f, lowered = sunk
    free = TrialReconstructor(model).run(lowered)
    worst_free = min(float(np.min(np.asarray(f(q)))) for q in free.q)
    assert worst_free < -0.01  # without the scene the feet go through the floor
    h = with_environment(default_marker_hierarchy(model), model, scene)
    held = TrialReconstructor(model, h).run(lowered)
    clear = np.array([np.asarray(f(q)).ravel() for q in held.q])
    assert clear.min() >= -1e-8
    assert (clear.min(axis=1) < 1e-6).all()  # in contact on every frame
    assert all(r.success and "fallback" not in r.flags for r in held.records)  # on the fast path
    # the same constrained problem through IPOPT: no better marker fit than the fast path's, up to
    # what IPOPT's constraint tolerance buys it (it stops up to 1e-8 m inside the floor, the fast
    # path at 1e-9 m: about 1e-6 of the objective here)
    slow = TrialReconstructor(model, h, method="ipopt").run(lowered)
    f1_fast = np.array([r.objectives[0] for r in held.records])
    f1_slow = np.array([r.objectives[0] for r in slow.records])
    assert min(float(np.min(np.asarray(f(q)))) for q in slow.q) >= -2e-8
    assert np.all(f1_fast <= f1_slow * (1 + 1e-5))


def test_a_far_scene_changes_nothing(sunk):
    model, _, _, _, lowered = sunk
    far = Scene((HalfSpace("deep", np.array([0.0, -50.0, 0.0]), np.array([0.0, 1.0, 0.0])), Sphere("moon", np.array([0, 80.0, 0]), 1.0)))
    none = TrialReconstructor(model).run(lowered)
    scene = TrialReconstructor(model, with_environment(default_marker_hierarchy(model), model, far)).run(lowered)
    np.testing.assert_allclose(np.degrees(scene.q), np.degrees(none.q), atol=1e-6)
    assert len(pair_names(model, far)) == 3 * sum(len(b.proxies) for b in model.bodies)


def test_a_model_without_proxies_is_refused():
    from _models import leg_model

    model = leg_model()
    with pytest.raises(HierarchyError, match="no collision proxies"):
        with_environment(default_marker_hierarchy(model), model, Scene((HalfSpace("f", np.zeros(3), np.array([0, 1.0, 0])),)))


def test_casmocap_ik_environment(tmp_path, sunk):
    from casmocap.cli import main
    from casmocap.io import read_motion, write_markers

    model, _, _, f, lowered = sunk
    write_markers(tmp_path / "walk.trc", lowered)
    (tmp_path / "floor.toml").write_text('units = "m"\n[[obstacle]]\nname = "floor"\nplane = { normal = [0, 1, 0] }\n')
    out = tmp_path / "walk.mot"
    args = ["ik", str(tmp_path / "walk.trc"), "--model", "human", "-o", str(out), "--quiet"]
    assert main([*args, "--environment", str(tmp_path / "floor.toml")]) == 0
    from casmocap.fk import q_from_motion

    q = q_from_motion(model, read_motion(out, rotational=model))
    assert min(float(np.min(np.asarray(f(row)))) for row in q) >= -1e-6  # .mot keeps 6 decimals of degrees
    bad = tmp_path / "bad.toml"
    bad.write_text('units = "m"\n[[obstacle]]\nname = "t"\nmesh = "t.stl"\n')
    assert main([*args, "--environment", str(bad)]) == 2
