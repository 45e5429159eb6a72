"""Model validation, joint constructors and coupling functions."""

from __future__ import annotations

import numpy as np
import pytest
from _models import leg_model
from scipy.interpolate import CubicSpline

from casmocap.errors import CoordinateError, MarkerError, ModelError
from casmocap.kinematics import Kinematics
from casmocap.model import Body, Coordinate, CoordinateCoupler, Marker, Model, joints
from casmocap.model.functions import (
    Constant,
    Linear,
    Polynomial,
    Scaled,
    natural_cubic_spline,
    piecewise_linear,
)
from casmocap.spatial import Transform, rotation_about_axis


def _two_bodies(**overrides):
    j0, c0 = joints.free("root", "ground", "a", ["rz", "rx", "ry", "tx", "ty", "tz"])
    j1, c1 = joints.hinge("hinge", "a", "b", "theta", range=(-1.0, 1.0))
    parts = dict(
        name="m", bodies=(Body("a"), Body("b")), joints=(j0, j1), coordinates=c0 + c1,
        markers=(Marker("p", "b", (0.1, 0.0, 0.0)),),
    )
    parts.update(overrides)
    return Model(**parts)


def test_a_valid_model_and_its_lookups():
    m = _two_bodies()
    assert m.q_names == ("rz", "rx", "ry", "tx", "ty", "tz", "theta")
    assert m.coordinate("theta").range == (-1.0, 1.0)
    with pytest.raises(CoordinateError, match="nope"):
        m.coordinate("nope")
    with pytest.raises(MarkerError, match="nope"):
        m.marker("nope")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("duplicate_body", "duplicate body"),
        ("unknown_parent", "unknown parent"),
        ("cycle", "cycle|two joints"),
        ("orphan", "no joint"),
        ("marker_body", "unknown body"),
        ("unknown_coordinate", "unknown coordinate"),
    ],
)
def test_inconsistent_models_are_refused_naming_the_element(change, message):
    j0, c0 = joints.free("root", "ground", "a", ["rz", "rx", "ry", "tx", "ty", "tz"])
    j1, c1 = joints.hinge("hinge", "a", "b", "theta")
    bodies = (Body("a"), Body("b"))
    js = [j0, j1]
    coords = c0 + c1
    markers: tuple[Marker, ...] = ()
    if change == "duplicate_body":
        bodies = (Body("a"), Body("a"))
    elif change == "unknown_parent":
        js[1], _ = joints.hinge("hinge", "ghost", "b", "theta")
    elif change == "cycle":
        extra, _ = joints.weld("loop", "b", "a")
        js = [j1, extra]
        coords = c1
    elif change == "orphan":
        bodies = (Body("a"), Body("b"), Body("c"))
    elif change == "marker_body":
        markers = (Marker("p", "nowhere", (0, 0, 0)),)
    elif change == "unknown_coordinate":
        coords = c0
    with pytest.raises(ModelError, match=message):
        Model("m", bodies, tuple(js), coords, markers)


def test_coordinate_ranges_are_checked():
    with pytest.raises(ModelError, match="swap"):
        Coordinate("knee", (1.0, -1.0))
    with pytest.raises(ModelError, match="outside its range"):
        Coordinate("knee", (-1.0, 1.0), default=2.0)
    # a range wider than a turn is kept (OpenSim loads it) and only noted as looking like degrees
    assert Coordinate("knee", (-120.0, 10.0)).range_looks_like_degrees
    assert not Coordinate("knee", (-2.0, 0.1)).range_looks_like_degrees
    # a "no range" sentinel is not taken for degrees
    assert not Coordinate("free_angle", (-99999.9, 99999.9), clamped=False).range_looks_like_degrees


def test_osim_with_ten_radian_ranges_loads_with_a_note(data_dir, tmp_path):
    """OpenSim's own example models carry +-10 rad ranges on some arm coordinates; OpenSim loads
    them, so casmocap does, saying what it noticed."""
    import re

    from casmocap.model.osim import load_osim

    text = (data_dir / "nimble-arnold2013-synthetic" / "unscaled_generic.osim").read_text()
    pattern = re.compile(r'(<Coordinate name="arm_rot_r">.*?<range>)([^<]*)(</range>)', re.S)
    assert pattern.search(text)
    (tmp_path / "m.osim").write_text(pattern.sub(r"\g<1>-10 10\g<3>", text, count=1))
    model = load_osim(tmp_path / "m.osim")
    assert model.coordinate("arm_rot_r").range == (-10.0, 10.0)
    assert any("arm_rot_r" in n and "wider than a turn" in n for n in model.notes)


def test_coupled_coordinate_is_substituted():
    j0, c0 = joints.hinge("h", "ground", "a", "theta", range=(-1.0, 1.0))
    j1, c1 = joints.hinge("h2", "a", "b", "beta", range=(-2.0, 2.0))
    m = Model(
        "coupled", (Body("a"), Body("b")), (j0, j1), c0 + c1,
        (Marker("p", "b", (0.1, 0.0, 0.0)),),
        couplers=(CoordinateCoupler("c", "beta", ("theta",), Linear(2.0, 0.0)),),
    )
    assert m.q_names == ("theta",)
    kin = Kinematics(m)
    np.testing.assert_allclose(kin.all_coordinates(np.array([0.3])), [0.3, 0.6])
    # the child turns by theta + 2 theta about z
    expected = rotation_about_axis((0, 0, 1), 0.9) @ np.array([0.1, 0.0, 0.0])
    np.testing.assert_allclose(kin.markers(np.array([0.3]))[0], expected, atol=1e-15)


def test_joint_constructors_move_as_documented():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-1, 1, 3)
    j, c = joints.ball("b", "ground", "a", ["x1", "x2", "x3"], sequence="zxy")
    m = Model("ball", (Body("a"),), (j,), c, (Marker("p", "a", (0.2, 0.1, -0.3)),))
    expected = (
        rotation_about_axis((0, 0, 1), angles[0])
        @ rotation_about_axis((1, 0, 0), angles[1])
        @ rotation_about_axis((0, 1, 0), angles[2])
        @ np.array([0.2, 0.1, -0.3])
    )
    np.testing.assert_allclose(Kinematics(m).markers(angles)[0], expected, atol=1e-14)
    j, c = joints.slider("s", "ground", "a", "d", axis="y", frame_in_parent=Transform.from_xyz((1, 0, 0)))
    m = Model("slider", (Body("a"),), (j,), c, (Marker("p", "a", (0, 0, 0)),))
    np.testing.assert_allclose(Kinematics(m).markers(np.array([0.25]))[0], [1.0, 0.25, 0.0])
    j, c = joints.planar("p", "ground", "a", ["rz", "tx", "ty"])
    m = Model("planar", (Body("a"),), (j,), c, (Marker("p", "a", (1, 0, 0)),))
    np.testing.assert_allclose(Kinematics(m).markers(np.array([np.pi / 2, 0.5, 0.0]))[0], [0.5, 1.0, 0.0], atol=1e-14)


def test_coupling_functions_values_and_derivatives():
    x = np.linspace(-1.5, 2.5, 41)
    assert Constant(2.5)(0.3) == 2.5
    assert Linear(2.0, -1.0)(0.25) == pytest.approx(-0.5)
    poly = Polynomial((1.0, -2.0, 0.5))  # x^2 - 2x + 0.5
    np.testing.assert_allclose(poly.evaluate(x), x**2 - 2 * x + 0.5)
    assert poly.derivative(1.5) == pytest.approx(1.0)
    assert Scaled(poly, -3.0)(2.0) == pytest.approx(-3.0 * poly(2.0))
    xs, ys = np.array([0.0, 0.5, 1.0, 2.0]), np.array([0.0, 1.0, 0.5, 1.5])
    lin = piecewise_linear(xs, ys)
    np.testing.assert_allclose(lin.evaluate(xs), ys)
    assert lin(0.25) == pytest.approx(0.5)
    spline = natural_cubic_spline(xs, ys)
    inside = np.linspace(0.0, 2.0, 33)
    np.testing.assert_allclose(spline.evaluate(inside), CubicSpline(xs, ys, bc_type="natural")(inside), atol=1e-12)
    # linear extrapolation beyond the ends, continuous in value and slope
    assert spline(2.5) == pytest.approx(spline(2.0) + 0.5 * spline.derivative(2.0))
    h = 1e-6
    for x0 in (0.3, 0.75, 1.4):
        fd = (spline(x0 + h) - spline(x0 - h)) / (2 * h)
        assert spline.derivative(x0) == pytest.approx(fd, rel=1e-6, abs=1e-8)


def test_models_are_frozen():
    m = leg_model()
    with pytest.raises(AttributeError):
        m.name = "other"  # type: ignore[misc]
    assert m.default_q().shape == (m.n_q,)
    lo, hi = m.q_bounds()
    assert np.all(lo <= hi)
