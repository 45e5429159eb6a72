"""Task residuals, the TOML hierarchy format, and the fast path (hierarchical Newton)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _models import leg_model, random_q

from casmocap.errors import FileFormatError, HierarchyError, MarkerError
from casmocap.hierarchy import (
    Hierarchy,
    Level,
    default_marker_hierarchy,
    load_hierarchy,
    pelvis_feet_hierarchy,
    single_level,
    symbolic_levels,
    task_parameters,
)
from casmocap.ik.gauss_newton import HierarchicalGaussNewton
from casmocap.ik.lexicographic import LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.tasks import (
    CenterOfMassTask,
    CustomTask,
    FrameData,
    FramePoseTask,
    GazeTask,
    MarkerTask,
    PointTask,
    PostureTask,
    frame_data_from_markers,
)


@pytest.fixture(scope="module")
def model():
    return leg_model()


@pytest.fixture(scope="module")
def kin(model):
    return Kinematics(model)


def _objective(kin, hierarchy, q, frame):
    sym = symbolic_levels(kin, hierarchy)
    f = ca.Function("f", [sym.q, sym.p], [ca.vertcat(*[sum(ca.dot(t.weights, t.residual**2) for t in tt) for tt in sym.terms])])
    return np.asarray(f(q, task_parameters(kin.model, hierarchy, frame))).reshape(-1)


def test_task_gradients_match_finite_differences(model, kin):
    """The symbolic gradient of every task objective agrees with central differences."""
    rng = np.random.default_rng(7)
    q0 = random_q(model, rng)
    q_target = random_q(model, rng)
    pos = kin.markers(q_target)
    tasks = (
        MarkerTask("m", model.marker_names, 1.0, {"TOE": 3.0}),
        FramePoseTask("foot_frame", "foot", ("HEE", "TOE", "MT5"), 2.0),
        PointTask("pt", "shank", (0.0, -0.3, 0.0), (0.3, -0.5, 0.1)),
        CenterOfMassTask("com", (0.05, 0.0, 0.02)),
        GazeTask("gaze", "pelvis", (1.0, 0.0, 0.0), (0.0, 0.1, 0.0), (2.0, 0.5, 0.3)),
        PostureTask("rest"),
        CustomTask("custom", lambda k, q: ca.sin(q[6]) * q[7]),
    )
    h = Hierarchy(tuple(Level((t,), t.name) for t in tasks))
    frame = frame_data_from_markers(model.marker_names, pos)
    sym = symbolic_levels(kin, h)
    grads = ca.Function("g", [sym.q, sym.p], [ca.jacobian(ca.vertcat(*[sum(ca.dot(t.weights, t.residual**2) for t in tt) for tt in sym.terms]), sym.q)])
    p = task_parameters(model, h, frame)
    g = np.asarray(grads(q0, p))
    eps = 1e-6
    fd = np.zeros_like(g)
    for i in range(model.n_q):
        dq = np.zeros(model.n_q)
        dq[i] = eps
        fd[:, i] = (_objective(kin, h, q0 + dq, frame) - _objective(kin, h, q0 - dq, frame)) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_frame_pose_task_is_zero_at_the_cluster_pose(model, kin):
    rng = np.random.default_rng(8)
    q = random_q(model, rng)
    frame = frame_data_from_markers(model.marker_names, kin.markers(q))
    h = Hierarchy((Level((FramePoseTask("thigh", "thigh", ("THI1", "THI2", "KNE")),)),))
    assert _objective(kin, h, q, frame)[0] < 1e-20
    # fewer than 3 visible cluster markers: weight 0, not a guess
    pos = kin.markers(q)
    pos[model.marker_names.index("KNE")] = np.nan
    params = task_parameters(model, h, frame_data_from_markers(model.marker_names, pos))
    assert np.all(params[-2:] == 0.0)


def test_marker_task_rejects_unknown_markers(model):
    with pytest.raises(MarkerError, match="NOPE"):
        single_level(model, ["RASI", "NOPE"]).validate(model)
    with pytest.raises(HierarchyError):
        MarkerTask("m", ())
    with pytest.raises(HierarchyError, match="unique"):
        Hierarchy((Level((PostureTask("a"),)), Level((PostureTask("a"),))))


def test_toml_hierarchy_round_trip(model, tmp_path):
    path = tmp_path / "h.toml"
    path.write_text(
        """
regularization = 1e-9
[[level]]
name = "pelvis"
absolute_tolerance = 1e-9
[[level.task]]
type = "markers"
name = "pelvis_markers"
markers = ["RASI", "LASI", "SACR"]
weights = { SACR = 2.0 }

[[level]]
name = "rest"
[[level.task]]
type = "markers"
markers = "all"
[[level.task]]
type = "posture"
weight = 1e-3
"""
    )
    h = load_hierarchy(path, model)
    assert [lv.name for lv in h.levels] == ["pelvis", "rest"]
    assert h.levels[0].absolute_tolerance == 1e-9
    assert h.regularization == 1e-9
    first = h.levels[0].tasks[0]
    assert isinstance(first, MarkerTask) and first.marker_weights == {"SACR": 2.0}
    assert h.levels[1].tasks[0].markers == model.marker_names
    bad = tmp_path / "bad.toml"
    bad.write_text("[[level]]\n[[level.task]]\ntype = 'teleport'\n")
    with pytest.raises(HierarchyError, match="teleport"):
        load_hierarchy(bad, model)
    broken = tmp_path / "broken.toml"
    broken.write_text("[[level]\n")
    with pytest.raises(FileFormatError, match=r"broken\.toml"):
        load_hierarchy(broken, model)


def test_default_hierarchy_levels(model):
    h = default_marker_hierarchy(model)
    assert h.levels[0].tasks[0].markers == model.marker_names
    assert isinstance(h.levels[1].tasks[0], PostureTask) and h.levels[1].tasks[0].reference == "previous"
    h = pelvis_feet_hierarchy(model)
    first = set(h.levels[0].tasks[0].markers)
    assert {"RASI", "LASI", "SACR", "HEE", "TOE", "MT5"} == first
    assert "KNE" in h.levels[1].tasks[0].markers


@pytest.mark.parametrize("hierarchy_kind", ["single", "default"])
def test_gauss_newton_recovers_posture_and_agrees_with_ipopt(model, kin, hierarchy_kind):
    rng = np.random.default_rng(9)
    h = single_level(model) if hierarchy_kind == "single" else default_marker_hierarchy(model)
    gn = HierarchicalGaussNewton(model, h, kinematics=kin)
    for _ in range(4):
        q_true = random_q(model, rng)
        frame = frame_data_from_markers(model.marker_names, kin.markers(q_true))
        result = gn.solve(frame, q_true + rng.normal(0, 0.05, model.n_q))
        assert result.success, result.status
        np.testing.assert_allclose(result.q, q_true, atol=1e-7)
    # on noisy data a single level is one and the same problem for both methods
    if hierarchy_kind == "single":
        ip = LexicographicSolver(model, h, kinematics=kin)
        q_true = random_q(model, rng)
        pos = kin.markers(q_true) + rng.normal(0, 0.002, (len(model.markers), 3))
        frame = frame_data_from_markers(model.marker_names, pos)
        a, b = gn.solve(frame, q_true), ip.solve(frame, q_true)
        assert a.objectives[0] == pytest.approx(b.objectives[0], rel=1e-6)
        np.testing.assert_allclose(a.q, b.q, atol=1e-5)


def test_gauss_newton_never_spoils_a_higher_level(model, kin):
    """Adding a conflicting lower level leaves the higher level's objective unchanged."""
    rng = np.random.default_rng(10)
    q_true = random_q(model, rng)
    pos = kin.markers(q_true) + rng.normal(0, 0.003, (len(model.markers), 3))
    frame = frame_data_from_markers(model.marker_names, pos)
    top = Level((MarkerTask("pelvis_toe", ("RASI", "LASI", "SACR", "TOE")),))  # leaves 3 leg DOF free
    low = Level((PostureTask("rest", rest={"hip_flex": 1.5, "knee_angle": -1.9}, weight=10.0),))
    alone = HierarchicalGaussNewton(model, Hierarchy((top,)), kinematics=kin).solve(frame, q_true)
    both = HierarchicalGaussNewton(model, Hierarchy((top, low)), kinematics=kin).solve(frame, q_true)
    assert alone.success and both.success
    assert both.objectives[0] <= alone.objectives[0] * (1 + 1e-6) + 1e-12
    assert not np.allclose(both.q, alone.q)  # the lower level did act, in the free directions


def test_frame_data_missing_marker_is_nan():
    frame = FrameData({"A": np.array([1.0, 2.0, 3.0])})
    assert np.isnan(frame.marker("B")).all()


def test_hold_posture_follows_the_previous_frame(model):
    task = PostureTask("hold", coordinates=("knee_angle", "hip_flex"), reference="previous")
    q_prev = model.default_q()
    q_prev[model.q_index("knee_angle")] = -0.7
    values = task.values(model, FrameData(q_previous=q_prev))
    assert values[0] == pytest.approx(-0.7)
    assert values[1] == pytest.approx(model.coordinate("hip_flex").default)
    # no previous frame: the rest posture
    assert task.values(model, FrameData())[0] == pytest.approx(model.coordinate("knee_angle").default)
    with pytest.raises(HierarchyError):
        PostureTask("bad", reference="yesterday")


_GOOD_TOML = """[[level]]
name = "all"
[[level.task]]
type = "markers"
"""


@pytest.mark.parametrize("text, message", [
    ('[[level]]\nrelative_tolerance = "abc"\n[[level.task]]\ntype = "markers"\n', "relative_tolerance.*finite number"),
    ('[[level]]\ntolerance = 1e-3\n[[level.task]]\ntype = "markers"\n', r"unknown keys \['tolerance'\]"),
    ('[level]\nname = "x"\n', r"\[\[level\]\]"),
    ('level = 1.5\n', r"\[\[level\]\]"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\nweight = "2"\n', "'weight' must be a finite number > 0"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\nweight = -1.0\n', "'weight' must be a finite number > 0"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\nweight = nan\n', "'weight' must be a finite number > 0"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\nweights = { THI1 = 0.0 }\n', "weights.THI1"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\n[[level]]\n[[level.task]]\ntype = "markers"\n',
     "level 2 task 1: a task named 'markers' is already level 1 task 1"),
    ('[[level]]\n[[level.task]]\ntype = "markers"\nmarkers = "THI1"\n', "list of names"),
    ('regularization = -1.0\n', "regularization"),
    ('[constraints]\njoint_limits = "yes"\n', "constraints"),
])
def test_hierarchy_toml_values_are_typed(tmp_path, text, message):
    from casmocap.errors import CasmocapError
    from casmocap.hierarchy import load_hierarchy

    model = leg_model()
    path = tmp_path / "h.toml"
    path.write_text(_GOOD_TOML)
    load_hierarchy(path, model)
    path.write_text(text)
    with pytest.raises(CasmocapError, match=message) as info:
        load_hierarchy(path, model)
    assert str(path) in str(info.value)


def test_hierarchy_toml_in_latin1_is_refused_clearly(tmp_path):
    from casmocap.errors import FileFormatError
    from casmocap.hierarchy import load_hierarchy

    path = tmp_path / "h.toml"
    path.write_bytes('[[level]]\nname = "épaule"\n[[level.task]]\ntype = "markers"\n'.encode("latin-1"))
    with pytest.raises(FileFormatError, match="UTF-8"):
        load_hierarchy(path, leg_model())
