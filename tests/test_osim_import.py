"""OpenSim model import on small documents written here: functions, joints, frames, layouts, errors.

References are independent of the importer: closed-form spline properties, OpenSim's documented
joint definitions (a PinJoint is a CustomJoint rotating about z, ...), rigid-transform algebra
computed with :mod:`casmocap.spatial`, and the geometry of Seth et al.'s scapulothoracic joint.
The import of the shared OpenSim models and their kinematics are in ``test_osim_oracle.py``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from casmocap.errors import FileFormatError, ModelError, UnsupportedElementError
from casmocap.kinematics import Kinematics
from casmocap.model.elements import MotionType
from casmocap.model.functions import natural_cubic_spline
from casmocap.model.osim import load_osim
from casmocap.model.osim_functions import function_from_xml, simm_spline
from casmocap.model.osim_xml import XmlDocument
from casmocap.spatial import Transform, rotation_about_axis

RNG_SEED = 20261214
OFFSET_PARENT = ((0.1, 0.2, -0.3), (0.3, -0.2, 0.5))
OFFSET_CHILD = ((-0.05, 0.4, 0.02), (-0.1, 0.25, 0.7))
MARKER_OFFSETS = ((0.1, 0.0, 0.0), (0.0, -0.3, 0.05), (0.02, 0.1, 0.2))


# -- document builders ----------------------------------------------------------------------------
def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _coordinate(name: str, *, rng=(-2.0, 2.0), default=0.0, extra="") -> str:
    return (
        f'<Coordinate name="{name}"><default_value>{default}</default_value>'
        f"<range>{_vec(rng)}</range>{extra}</Coordinate>"
    )


def _axis(name: str, axis, coordinate: str | None = None, function: str | None = None) -> str:
    if function is None:
        function = (
            '<LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction>'
            if coordinate
            else '<Constant name="function"><value>0</value></Constant>'
        )
    return (
        f'<TransformAxis name="{name}"><coordinates>{coordinate or ""}</coordinates>'
        f"<axis>{_vec(axis)}</axis>{function}</TransformAxis>"
    )


def _spatial(rotations, translations) -> str:
    """rotations/translations: up to 3 (coordinate or None, axis) each, in order."""
    names_r, names_t = (
        ("rotation1", "rotation2", "rotation3"),
        ("translation1", "translation2", "translation3"),
    )
    parts = [_axis(n, a, c) for n, (c, a) in zip(names_r, rotations)]
    parts += [_axis(n, a, c) for n, (c, a) in zip(names_t, translations)]
    return f"<SpatialTransform>{''.join(parts)}</SpatialTransform>"


def _joint4(
    tag: str, coordinates: str, body: str = "b1", parent: str = "/ground", inner: str = ""
) -> str:
    (tp, op), (tc, oc) = OFFSET_PARENT, OFFSET_CHILD
    return (
        f'<{tag} name="j_{body}"><socket_parent_frame>p_offset</socket_parent_frame>'
        f"<socket_child_frame>c_offset</socket_child_frame><coordinates>{coordinates}</coordinates>"
        f'<frames><PhysicalOffsetFrame name="p_offset"><socket_parent>{parent}</socket_parent>'
        f"<translation>{_vec(tp)}</translation><orientation>{_vec(op)}</orientation>"
        f'</PhysicalOffsetFrame><PhysicalOffsetFrame name="c_offset">'
        f"<socket_parent>/bodyset/{body}</socket_parent><translation>{_vec(tc)}</translation>"
        f"<orientation>{_vec(oc)}</orientation></PhysicalOffsetFrame></frames>{inner}</{tag}>"
    )


def _model4(joints: str, bodies=("b1",), *, markers: str | None = None, extra: str = "") -> str:
    body_xml = "".join(
        f'<Body name="{b}"><mass>1</mass><mass_center>0 0 0</mass_center>'
        f"<inertia>1 1 1 0 0 0</inertia></Body>"
        for b in bodies
    )
    if markers is None:
        markers = "".join(
            f'<Marker name="m{i}"><socket_parent_frame>/bodyset/{bodies[-1]}</socket_parent_frame>'
            f"<location>{_vec(p)}</location></Marker>"
            for i, p in enumerate(MARKER_OFFSETS)
        )
    return (
        '<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">'
        '<Model name="test"><Ground name="ground"/><length_units>meters</length_units>'
        f"<BodySet><objects>{body_xml}</objects></BodySet>"
        f"<JointSet><objects>{joints}</objects></JointSet>"
        f"<MarkerSet><objects>{markers}</objects></MarkerSet>{extra}</Model></OpenSimDocument>"
    )


def _write(tmp_path: Path, text: str, name: str = "model.osim") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _random_q(model, rng, n=6) -> np.ndarray:
    lo, hi = np.array([model.coordinate(c).range for c in model.q_names]).T
    return rng.uniform(np.maximum(lo, -1.5), np.minimum(hi, 1.5), size=(n, model.n_q))


# -- functions ------------------------------------------------------------------------------------
def test_simm_spline_reproduces_a_cubic_exactly():
    """Forsythe-Malcolm-Moler end conditions match third derivatives: cubics are exact."""
    rng = np.random.default_rng(RNG_SEED)
    x = np.sort(rng.uniform(-2.0, 2.0, 9))
    cubic = np.polynomial.Polynomial((0.3, -1.2, 0.7, 0.45))
    spline = simm_spline(x, cubic(x))
    t = np.linspace(x[0], x[-1], 101)
    np.testing.assert_allclose(spline.evaluate(t), cubic(t), atol=1e-12)


def test_simm_spline_interpolates_is_c2_and_extrapolates_along_the_end_tangents():
    rng = np.random.default_rng(RNG_SEED)
    x = np.cumsum(rng.uniform(0.1, 0.5, 12))
    y = np.sin(3 * x)
    spline = simm_spline(x, y)
    np.testing.assert_allclose(spline.evaluate(x), y, atol=1e-13)
    h = 1e-6
    for knot in x[1:-1]:  # first and second derivatives continuous at interior knots
        left, right = spline.derivative(knot - h), spline.derivative(knot + h)
        assert abs(left - right) < 1e-4
        second_left = (spline.derivative(knot - h) - spline.derivative(knot - 2 * h)) / h
        second_right = (spline.derivative(knot + 2 * h) - spline.derivative(knot + h)) / h
        assert abs(second_left - second_right) < 1e-3
    for end, outside in ((x[0], x[0] - 0.7), (x[-1], x[-1] + 0.7)):
        slope = (spline(end + 1e-7) - spline(end - 1e-7)) / 2e-7
        assert spline(outside) == pytest.approx(spline(end) + slope * (outside - end), abs=1e-6)


def test_simm_spline_small_cases_are_the_line_and_the_parabola():
    x3, x2 = np.array([0.0, 0.4, 1.5]), np.array([0.0, 2.0])
    parabola = np.polynomial.Polynomial.fit(x3, [1.0, -0.5, 2.0], 2)
    t = np.linspace(0.0, 1.5, 31)
    np.testing.assert_allclose(simm_spline(x3, parabola(x3)).evaluate(t), parabola(t), atol=1e-12)
    np.testing.assert_allclose(
        simm_spline(x2, [1.0, 2.0]).evaluate([-1.0, 1.0, 3.0]), [0.5, 1.5, 2.5]
    )
    with pytest.raises(ValueError, match="strictly increasing"):
        simm_spline([0.0, 0.0, 1.0], [1.0, 2.0, 3.0])


def test_natural_cubic_spline_matches_scipy_on_every_interval():
    """Regression: the last interval used to be the linear extrapolation."""
    from scipy.interpolate import CubicSpline

    x, y = np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 0.0, 2.0])
    t = np.linspace(0.0, 3.0, 61)
    np.testing.assert_allclose(
        natural_cubic_spline(x, y).evaluate(t), CubicSpline(x, y, bc_type="natural")(t), atol=1e-12
    )


def _function(xml: str):
    element = ET.fromstring(xml)
    return function_from_xml(XmlDocument(Path("f.xml"), element, {}), element)


def test_function_elements_evaluate_as_opensim_defines_them():
    x = np.array([-0.5, 0.0, 0.3, 1.2])
    np.testing.assert_allclose(
        _function("<Constant><value>2.5</value></Constant>").evaluate(x), 2.5
    )
    linear = _function("<LinearFunction><coefficients>-2 0.5</coefficients></LinearFunction>")
    np.testing.assert_allclose(linear.evaluate(x), -2 * x + 0.5)
    poly = _function(
        "<PolynomialFunction><coefficients>3 0 -1 2</coefficients></PolynomialFunction>"
    )
    np.testing.assert_allclose(poly.evaluate(x), 3 * x**3 - x + 2)
    scaled = _function(
        "<MultiplierFunction><function><LinearFunction><coefficients>1 1</coefficients>"
        "</LinearFunction></function><scale>0.5</scale></MultiplierFunction>"
    )
    np.testing.assert_allclose(scaled.evaluate(x), 0.5 * (x + 1))
    pwl = _function("<PiecewiseLinearFunction><x>0 1 2</x><y>0 2 1</y></PiecewiseLinearFunction>")
    np.testing.assert_allclose(pwl.evaluate([-1.0, 0.5, 1.5, 3.0]), [-2.0, 1.0, 1.5, 0.0])
    points = "<x>0 0.3 0.9 1.4 2</x><y>0 0.2 -0.1 0.4 0.3</y>"
    simm = _function(f"<SimmSpline>{points}</SimmSpline>")
    natural = _function(f"<NaturalCubicSpline>{points}</NaturalCubicSpline>")  # OpenSim's alias
    np.testing.assert_allclose(natural.evaluate(x), simm.evaluate(x))
    np.testing.assert_allclose(
        simm.evaluate(x), simm_spline([0, 0.3, 0.9, 1.4, 2], [0, 0.2, -0.1, 0.4, 0.3]).evaluate(x)
    )


def test_unsupported_function_is_named():
    with pytest.raises(UnsupportedElementError, match="GCVSpline"):
        _function("<GCVSpline><x>0 1</x><coefficients>0 1</coefficients></GCVSpline>")


# -- joints and frames ----------------------------------------------------------------------------
EQUIVALENT_JOINTS = {
    "PinJoint": ([("q0", (0, 0, 1))], []),
    "SliderJoint": ([], [("q0", (1, 0, 0))]),
    "UniversalJoint": ([("q0", (1, 0, 0)), ("q1", (0, 1, 0))], []),
    "BallJoint": ([("q0", (1, 0, 0)), ("q1", (0, 1, 0)), ("q2", (0, 0, 1))], []),
    "GimbalJoint": ([("q0", (1, 0, 0)), ("q1", (0, 1, 0)), ("q2", (0, 0, 1))], []),
    "FreeJoint": (
        [("q0", (1, 0, 0)), ("q1", (0, 1, 0)), ("q2", (0, 0, 1))],
        [("q3", (1, 0, 0)), ("q4", (0, 1, 0)), ("q5", (0, 0, 1))],
    ),
    "PlanarJoint": ([("q0", (0, 0, 1))], [("q1", (1, 0, 0)), ("q2", (0, 1, 0))]),
}


@pytest.mark.parametrize("tag", sorted(EQUIVALENT_JOINTS))
def test_fixed_axis_joints_equal_their_custom_joint_definition(tmp_path, tag):
    rotations, translations = EQUIVALENT_JOINTS[tag]
    names = [c for c, _ in rotations + translations]
    coords = "".join(_coordinate(n) for n in names)
    typed = load_osim(_write(tmp_path, _model4(_joint4(tag, coords)), "typed.osim"))
    custom = load_osim(
        _write(
            tmp_path,
            _model4(_joint4("CustomJoint", coords, inner=_spatial(rotations, translations))),
            "c.osim",
        )
    )
    assert typed.q_names == custom.q_names == tuple(names)
    q = _random_q(typed, np.random.default_rng(RNG_SEED))
    np.testing.assert_allclose(
        Kinematics(typed).markers(q), Kinematics(custom).markers(q), atol=1e-13
    )
    kinds = {c.name: c.motion_type for c in typed.coordinates}
    assert kinds == {c: (MotionType.ROTATIONAL if (c, a) in rotations else MotionType.TRANSLATIONAL)
                     for c, a in rotations + translations}  # fmt: skip


def test_custom_joint_composes_rotations_body_fixed_and_translates_in_the_parent_frame(tmp_path):
    """Simbody's function-based mobilizer: R = R(a1, q1) R(a2, q2), p = q3 * a3 expressed in F."""
    coords = "".join(_coordinate(n) for n in ("a", "b", "t"))
    inner = _spatial([("a", (1, 0, 0)), ("b", (0, 1, 0))], [("t", (1, 0, 0))])
    model = load_osim(_write(tmp_path, _model4(_joint4("CustomJoint", coords, inner=inner))))
    kin = Kinematics(model)
    frame_parent, frame_child = (Transform.from_xyz(*o) for o in (OFFSET_PARENT, OFFSET_CHILD))
    for a, b, t in np.random.default_rng(RNG_SEED).uniform(-1.2, 1.2, (5, 3)):
        x_fm = Transform(
            rotation_about_axis((1, 0, 0), a) @ rotation_about_axis((0, 1, 0), b), (t, 0.0, 0.0)
        )
        body_in_world = frame_parent @ x_fm @ frame_child.inverse()
        expected = body_in_world.apply(np.array(MARKER_OFFSETS))
        np.testing.assert_allclose(
            kin.markers(model.q_from_dict({"a": a, "b": b, "t": t})), expected, atol=1e-13
        )


def _model3(tmp_path: Path) -> Path:
    (tp, op), (tc, oc) = OFFSET_PARENT, OFFSET_CHILD
    coords = "".join(_coordinate(n) for n in ("a", "b"))
    markers = "".join(
        f'<Marker name="m{i}"><body>b1</body><location>{_vec(p)}</location></Marker>'
        for i, p in enumerate(MARKER_OFFSETS)
    )
    joint = (
        f'<UniversalJoint name="j_b1"><parent_body>ground</parent_body>'
        f"<location_in_parent>{_vec(tp)}</location_in_parent>"
        f"<orientation_in_parent>{_vec(op)}</orientation_in_parent><location>{_vec(tc)}</location>"
        f"<orientation>{_vec(oc)}</orientation><CoordinateSet><objects>{coords}</objects>"
        f"</CoordinateSet><reverse>false</reverse></UniversalJoint>"
    )
    text = (
        '<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="30000"><Model name="old">'
        '<BodySet><objects><Body name="ground"><mass>0</mass><Joint/></Body>'
        f'<Body name="b1"><mass>1</mass><mass_center>0 0 0</mass_center><Joint>{joint}</Joint></Body>'
        f"</objects></BodySet><MarkerSet><objects>{markers}</objects></MarkerSet></Model></OpenSimDocument>"
    )
    return _write(tmp_path, text, "old.osim")


def test_version3_nested_layout_equals_the_version4_layout(tmp_path):
    old = load_osim(_model3(tmp_path))
    coords = "".join(_coordinate(n) for n in ("a", "b"))
    new = load_osim(_write(tmp_path, _model4(_joint4("UniversalJoint", coords))))
    q = _random_q(old, np.random.default_rng(RNG_SEED))
    np.testing.assert_allclose(Kinematics(old).markers(q), Kinematics(new).markers(q), atol=1e-13)
    assert old.source == str(tmp_path / "old.osim") and old.up_axis == "y"


def test_markers_on_offset_frames_and_coordinate_properties(tmp_path):
    coords = _coordinate(
        "a", rng=(-1.0, 1.5), default=0.25, extra="<clamped>true</clamped><locked>true</locked>"
    )
    frames = (
        '<components><PhysicalOffsetFrame name="tip"><socket_parent>..</socket_parent>'
        "<translation>0 0.5 0</translation><orientation>0 0 1.5707963267948966</orientation>"
        "</PhysicalOffsetFrame></components>"
    )
    text = _model4(
        _joint4("PinJoint", coords),
        markers=(
            '<Marker name="m"><socket_parent_frame>/bodyset/b1/tip</socket_parent_frame>'
            "<location>0.1 0 0</location><fixed>true</fixed></Marker>"
        ),
    ).replace("<inertia>1 1 1 0 0 0</inertia>", f"<inertia>1 1 1 0 0 0</inertia>{frames}")
    model = load_osim(_write(tmp_path, text))
    marker = model.marker("m")
    np.testing.assert_allclose(marker.offset, [0.0, 0.6, 0.0], atol=1e-15)  # x of tip is body y
    assert marker.body == "b1" and marker.fixed
    a = model.coordinate("a")
    assert (a.range, a.default, a.locked, a.clamped) == ((-1.0, 1.5), 0.25, True, True)
    assert model.q_bounds()[0][0] == model.q_bounds()[1][0] == 0.25


def test_couplers_are_substituted_and_chains_composed(tmp_path):
    coords = "".join(_coordinate(n) for n in ("a", "b", "c"))
    inner = _spatial([("a", (0, 0, 1)), ("b", (1, 0, 0)), ("c", (0, 1, 0))], [])
    couplers = (
        '<ConstraintSet><objects><CoordinateCouplerConstraint name="b_of_a"><isEnforced>true</isEnforced>'
        "<coupled_coordinates_function><LinearFunction><coefficients>0.5 0.1</coefficients>"
        "</LinearFunction></coupled_coordinates_function><independent_coordinate_names>a"
        "</independent_coordinate_names><dependent_coordinate_name>b</dependent_coordinate_name>"
        "<scale_factor>2</scale_factor></CoordinateCouplerConstraint>"
        '<CoordinateCouplerConstraint name="c_of_b"><coupled_coordinates_function><PolynomialFunction>'
        "<coefficients>1 0 0</coefficients></PolynomialFunction></coupled_coordinates_function>"
        "<independent_coordinate_names>b</independent_coordinate_names>"
        "<dependent_coordinate_name>c</dependent_coordinate_name></CoordinateCouplerConstraint>"
        '<CoordinateCouplerConstraint name="off"><isEnforced>false</isEnforced>'
        "<coupled_coordinates_function><Constant><value>9</value></Constant>"
        "</coupled_coordinates_function><independent_coordinate_names>c</independent_coordinate_names>"
        "<dependent_coordinate_name>a</dependent_coordinate_name></CoordinateCouplerConstraint>"
        "</objects></ConstraintSet>"
    )
    coupled = load_osim(
        _write(tmp_path, _model4(_joint4("CustomJoint", coords, inner=inner), extra=couplers))
    )
    assert coupled.q_names == ("a",)
    free = load_osim(
        _write(tmp_path, _model4(_joint4("CustomJoint", coords, inner=inner)), "free.osim")
    )
    kin_coupled, kin_free = Kinematics(coupled), Kinematics(free)
    for a in (-0.8, 0.1, 0.9):
        b = 2.0 * (0.5 * a + 0.1)  # OpenSim: dependent = scale_factor * f(independent)
        expected = kin_free.markers(free.q_from_dict({"a": a, "b": b, "c": b**2}))
        np.testing.assert_allclose(kin_coupled.markers(np.array([a])), expected, atol=1e-14)


def test_ellipsoid_joint_keeps_the_scapula_on_the_thorax_ellipsoid(tmp_path):
    """Seth et al. 2016: with no winging, the scapula frame origin lies on the thorax ellipsoid."""
    radii, origin, direction = np.array([0.08, 0.17, 0.065]), (0.07, -0.045), 0.29
    names = ("abd", "elev", "urot", "wing")
    inner = (
        f"<thoracic_ellipsoid_radii_x_y_z>{_vec(radii)}</thoracic_ellipsoid_radii_x_y_z>"
        f"<scapula_winging_axis_origin>{_vec(origin)}</scapula_winging_axis_origin>"
        f"<scapula_winging_axis_direction>{direction}</scapula_winging_axis_direction>"
    )
    axis_point = (origin[0], origin[1], 0.0)
    on_axis = np.add(axis_point, 0.3 * np.array([-np.sin(direction), np.cos(direction), 0.0]))
    markers = "".join(
        f'<Marker name="{n}"><socket_parent_frame>c_offset_ref</socket_parent_frame>'
        f"<location>{_vec(p)}</location></Marker>"
        for n, p in (("origin", (0, 0, 0)), ("axis", on_axis), ("off_axis", (0.05, 0.02, 0.03)))
    )
    joint = _joint4("ScapulothoracicJoint", "".join(_coordinate(n) for n in names), inner=inner)
    joint = joint.replace(_vec(OFFSET_PARENT[0]), "0 0 0").replace(_vec(OFFSET_PARENT[1]), "0 0 0")
    text = _model4(joint, markers=markers.replace("c_offset_ref", "/jointset/j_b1/c_offset"))
    model = load_osim(_write(tmp_path, text))
    kin = Kinematics(model)
    marker = {n: i for i, n in enumerate(model.marker_names)}
    assert kin.markers(np.zeros(4))[marker["origin"]] == pytest.approx(
        [0.0, 0.0, radii[2]], abs=1e-15
    )
    rng = np.random.default_rng(RNG_SEED)
    for abd, elev, urot in rng.uniform(-0.7, 0.7, (8, 3)):
        origin_in_world = kin.markers(np.array([abd, elev, urot, 0.0]))[marker["origin"]]
        assert np.sum((origin_in_world / radii) ** 2) == pytest.approx(1.0, abs=1e-12)
        winged = [kin.markers(np.array([abd, elev, urot, w])) for w in (-0.5, 0.4)]
        np.testing.assert_allclose(winged[0][marker["axis"]], winged[1][marker["axis"]], atol=1e-14)
        assert np.linalg.norm(winged[0][marker["off_axis"]] - winged[1][marker["off_axis"]]) > 1e-3


# -- refusals -------------------------------------------------------------------------------------
def _fails(tmp_path, text, error, *match):
    path = _write(tmp_path, text, "bad.osim")
    with pytest.raises(error) as info:
        load_osim(path)
    for m in (str(path), *match):
        assert m in str(info.value)


def test_unsupported_kinematic_elements_are_named_with_file_and_line(tmp_path):
    q0 = _coordinate("q0")
    _fails(
        tmp_path,
        _model4(_joint4("EllipsoidJoint", q0)),
        UnsupportedElementError,
        "EllipsoidJoint",
        "(line 2)",
        "j_b1",
    )
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0, inner="<reverse>true</reverse>")),
        UnsupportedElementError,
        "reverse",
    )
    prescribed = _coordinate(
        "q0",
        extra="<prescribed>true</prescribed><prescribed_function><Constant><value>1</value></Constant></prescribed_function>",
    )
    _fails(
        tmp_path, _model4(_joint4("PinJoint", prescribed)), UnsupportedElementError, "prescribed"
    )
    two = _spatial([("q0 q1", (0, 0, 1))], [])
    _fails(
        tmp_path,
        _model4(_joint4("CustomJoint", q0 + _coordinate("q1"), inner=two)),
        UnsupportedElementError,
        "several coordinates",
    )
    weld = '<ConstraintSet><objects><WeldConstraint name="w"/></objects></ConstraintSet>'
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0), extra=weld),
        UnsupportedElementError,
        "WeldConstraint",
    )
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0), extra="<PathSpringSet/>"),
        UnsupportedElementError,
        "PathSpringSet",
    )
    units = _model4(_joint4("PinJoint", q0)).replace("meters", "millimeters")
    _fails(tmp_path, units, UnsupportedElementError, "millimeters")


def test_inconsistent_documents_raise_located_errors(tmp_path):
    q0 = _coordinate("q0")
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0, parent="/bodyset/nowhere")),
        ModelError,
        "nowhere",
        "socket_parent",
    )
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0 + _coordinate("q1"))),
        ModelError,
        "PinJoint has 1 coordinates",
    )
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", _coordinate("q0", rng=(1.0, -1.0)))),
        ModelError,
        "q0",
        "swap",
    )
    _fails(
        tmp_path,
        _model4(_joint4("PinJoint", q0)).replace("<range>", "<range>1,0 "),
        FileFormatError,
        "expected numbers",
    )
    nan_offset = _model4(_joint4("PinJoint", q0)).replace("<translation>0.1", "<translation>nan")
    _fails(tmp_path, nan_offset, FileFormatError, "finite numbers", "<translation>")
    _fails(tmp_path, "<OpenSimDocument><Model>", FileFormatError, "not well-formed")
    _fails(
        tmp_path,
        '<OpenSimDocument Version="10500"><Model/></OpenSimDocument>',
        UnsupportedElementError,
        "10500",
    )


def test_non_kinematic_elements_are_skipped(tmp_path):
    skipped = (
        '<ForceSet><objects><Thelen2003Muscle name="m"/></objects></ForceSet>'
        "<ControllerSet/><ContactGeometrySet/><ProbeSet/><credits>someone</credits>"
    )
    model = load_osim(
        _write(tmp_path, _model4(_joint4("PinJoint", _coordinate("q0")), extra=skipped))
    )
    assert model.q_names == ("q0",) and len(model.markers) == len(MARKER_OFFSETS)


def test_sockets_resolve_relative_absolute_legacy_and_bare_paths(tmp_path):
    """'../bodyset/b1' (early 4.0 files, from the model) and 'b1' (a unique bare name) also work."""
    markers = "".join(
        f'<Marker name="m{i}"><socket_parent_frame>{path}</socket_parent_frame>'
        "<location>0.1 0.2 0.3</location></Marker>"
        for i, path in enumerate(("/bodyset/b1", "../bodyset/b1", "b1"))
    )
    model = load_osim(
        _write(tmp_path, _model4(_joint4("PinJoint", _coordinate("q0")), markers=markers))
    )
    positions = Kinematics(model).markers(np.array([0.4]))
    np.testing.assert_allclose(positions - positions[0], 0.0, atol=1e-15)


@pytest.mark.parametrize("text, message", [
    ("1_0", "expected numbers"),
    ("1e999", "overflows"),
])
def test_osim_numbers_python_accepts_but_xml_does_not(tmp_path, text, message):
    from casmocap.errors import FileFormatError
    from casmocap.model.osim_xml import floats, read_xml

    path = tmp_path / "m.xml"
    path.write_text(f"<Root><value>{text}</value><ok>1e3 -inf 2.5</ok></Root>")
    doc = read_xml(path)
    assert list(floats(doc, doc.root, "ok", finite=False)) == [1000.0, float("-inf"), 2.5]
    with pytest.raises(FileFormatError, match=message):
        floats(doc, doc.root, "value", finite=False)


def test_osim_with_an_unknown_encoding_is_a_typed_error(tmp_path):
    from casmocap.errors import FileFormatError
    from casmocap.model.osim import load_osim

    path = tmp_path / "m.osim"
    path.write_text('<?xml version="1.0" encoding="klingon"?>\n<OpenSimDocument Version="40000"><Model name="x"/></OpenSimDocument>\n')
    with pytest.raises(FileFormatError, match="UTF-8"):
        load_osim(path)
