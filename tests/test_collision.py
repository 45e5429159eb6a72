"""Non-penetration: exact clearances, scene and proxies files, and the constraint held in the IK.

The IK results are judged by an independent check: forward kinematics of the returned postures,
proxy cores placed from the body frames, and trimesh's own signed distance sampled densely along
each core (trimesh is positive inside: negated here).
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
import trimesh

from casmocap.collision import (
    Box,
    CapsuleObstacle,
    Contacts,
    Environment,
    HalfSpace,
    MeshObstacle,
    Proxy,
    Scene,
    Sphere,
    default_proxies,
    load_proxies,
    load_scene,
    pair_names,
    with_environment,
    write_proxies,
)
from casmocap.collision.constraints import _BLOCK, _OFFSET, PAIR_PARAMS
from casmocap.errors import FileFormatError, MeshError, ModelError, UnitsError
from casmocap.hierarchy import default_marker_hierarchy
from casmocap.ik.gauss_newton import GaussNewtonSettings
from casmocap.kinematics import Kinematics
from casmocap.model.human import human
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import TrialReconstructor
from casmocap.synthetic import markers_from_motion, walking

RNG = np.random.default_rng(0)


def _brute_clearance(obstacle, a, b, radius, n=20001):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(obstacle.signed_distance(a + t * (b - a)).min()) - radius


def _box_mesh(center, size, rotation=None):
    mesh = trimesh.creation.box(size)
    rotation = np.eye(3) if rotation is None else rotation
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, center
    mesh.apply_transform(transform)
    return mesh


# -- exact distances --------------------------------------------------------------------------
def test_analytic_clearances_are_exact_and_signed_positive_outside():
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
            a, b = RNG.normal(0, 0.6, 3), RNG.normal(0, 0.6, 3)
            assert float(f(a, b)) == pytest.approx(_brute_clearance(obstacle, a, b, 0.05), abs=1e-6)


def test_mesh_sign_convention_on_a_sphere():
    """One convention: positive outside. trimesh's signed_distance is positive inside."""
    sphere = trimesh.creation.icosphere(4, radius=0.3)
    obstacle = MeshObstacle("ball", sphere)
    pts = RNG.normal(0, 0.3, (200, 3))
    ours = obstacle.signed_distance(pts)
    theirs = -trimesh.proximity.signed_distance(sphere, pts)
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    inside = np.linalg.norm(pts, axis=1) < 0.29
    outside = np.linalg.norm(pts, axis=1) > 0.31
    assert np.all(ours[inside] < 0) and np.all(ours[outside] > 0)


def test_segment_distances_of_linearised_obstacles_are_exact_where_clear():
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 0])[:3, :3]
    box = Box("box", np.array([0.1, 0.2, 0.0]), np.array([0.4, 0.3, 0.2]), rot)
    capsule = CapsuleObstacle("rail", np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.1, 0.0]), 0.1)
    mesh = MeshObstacle("mbox", _box_mesh(box.center, box.size, rot))
    a = RNG.normal(0.1, 0.4, (80, 3))
    b = a + RNG.normal(0, 0.25, (80, 3))
    for obstacle in (box, capsule, mesh):
        # (a mesh looks for triangles within ``search`` of a segment; farther ones get that bound)
        sd, _, normal = obstacle.segment_closest(a, b, 2.0) if obstacle is mesh else obstacle.segment_closest(a, b)
        for i in range(len(a)):
            brute = _brute_clearance(obstacle, a[i], b[i], 0.0, 4001)
            length = float(np.linalg.norm(b[i] - a[i]))
            if obstacle is mesh and brute < 0:
                # inside a mesh the depth is sampled at 33 points (1-Lipschitz: within half a spacing)
                assert brute - 1e-9 <= sd[i] <= brute + length / 64 + 1e-9
                assert sd[i] < 0
                continue
            assert sd[i] <= brute + 1e-9  # never above a sampled value
            if obstacle is not mesh:  # closed form, inside too: within the sampling's spacing
                assert sd[i] >= brute - length / 4000 - 1e-9
            if sd[i] > 0:  # clear: exact (the sampled minimum is within its spacing)
                assert sd[i] == pytest.approx(brute, abs=2e-4 * length)
                # the separating plane through the closest point bounds the obstacle: its
                # distance is reached at p
                assert np.linalg.norm(normal[i]) == pytest.approx(1.0)
    # the mesh box and the analytic box agree everywhere (exact both)
    sd_mesh, sd_box = mesh.segment_closest(a, b, 2.0)[0], box.segment_closest(a, b)[0]
    np.testing.assert_allclose(sd_mesh[sd_mesh > 0], sd_box[sd_mesh > 0], atol=1e-9)
    np.testing.assert_allclose(mesh.signed_distance(a), box.signed_distance(a), atol=1e-12)


def test_a_segment_over_a_face_is_nearest_there_and_the_others_are_bounded_by_their_planes():
    """Segments against the triangles of a sphere mesh and of a slab: where ``segment_over_face``
    says a segment lies over a triangle, its distance and closest points are those of the full
    segment-triangle computation; its lower bound is never above the full distance of any pair.
    The mesh's closest features, which skip the full computation where those decide, equal a
    brute-force minimum over every triangle."""
    from casmocap.collision.geometry import closest_segment_triangle, segment_over_face

    rng = np.random.default_rng(7)
    slab = trimesh.creation.box([2.0, 0.1, 2.0])
    slab.apply_translation([0.0, -0.05, 0.0])
    for mesh in (trimesh.creation.icosphere(2, 0.5), slab):
        tri = np.asarray(mesh.triangles)
        normals = np.asarray(mesh.face_normals)
        a = rng.normal(0.0, 0.5, (40, 3))
        a[:20, 1] = np.abs(a[:20, 1]) + 0.02  # above the slab's top, half of them
        b = a + rng.normal(0.0, 0.1, (40, 3))
        i, j = np.meshgrid(np.arange(len(a)), np.arange(len(tri)), indexing="ij")
        i, j = i.ravel(), j.ravel()
        over, dist, end, lower = segment_over_face(a[i], b[i], tri[j], normals[j], 1e-9)
        full_d, full_p, full_y = closest_segment_triangle(a[i], b[i], tri[j])
        assert over.sum() >= 5
        np.testing.assert_allclose(dist[over], full_d[over], atol=1e-12)
        np.testing.assert_allclose(end[over], full_p[over], atol=1e-12)
        np.testing.assert_allclose((end - dist[:, None] * normals[j])[over], full_y[over], atol=1e-12)
        assert np.all(lower <= full_d + 1e-12)
        obstacle = MeshObstacle("m", mesh)
        f = obstacle.segment_features(a, b, 5.0)
        brute = full_d.reshape(len(a), len(tri)).min(axis=1)
        outside = ~obstacle.inside(a) & ~obstacle.inside(b) & (brute > 1e-9)
        assert outside.sum() > 10
        np.testing.assert_allclose(f.sd[outside], brute[outside], atol=1e-12)


def test_the_coarse_broad_phase_says_far_only_where_every_exact_clearance_is_beyond_reach():
    """``Contacts.far``/``penetrates`` first ask one box around all the proxies' cores; where it
    answers, the answer must be the exact clearances' (every obstacle kind, near and far)."""
    from casmocap.collision.constraints import SEARCH_M

    model = human()
    kin = Kinematics(model)
    rot = trimesh.transformations.rotation_matrix(0.5, [0, 1, 1])[:3, :3]
    answered = 0
    centre = np.array([0.0, 0.9, 0.0])  # of the standing body

    def away(distance):  # a point ``distance`` from the body's centre in a random direction
        u = RNG.normal(size=3)
        return centre + distance * u / np.linalg.norm(u)

    for trial in range(60):
        d = RNG.uniform(0.0, 1.8)  # from through the body to well beyond every reach
        n = RNG.normal(size=3)
        n /= np.linalg.norm(n)
        rail = away(0.8 * d)
        scene = Scene((
            HalfSpace("plane", centre - d * n, n),
            Sphere("ball", away(0.8 * d), 0.2),
            Box("box", away(0.8 * d), np.array([0.3, 0.2, 0.4]), rot),
            CapsuleObstacle("rail", rail, rail + np.array([0.3, 0.1, 0.0]), 0.05),
            MeshObstacle("mesh", _box_mesh(away(0.8 * d), [0.3, 0.3, 0.3])),
        ), margin=0.01 * (trial % 3))
        contacts = Contacts(model, Environment(scene), kin)
        q = model.default_q() + RNG.normal(0.0, 0.3, model.n_q) * (model.q_bounds()[1] > model.q_bounds()[0])
        # every pair's exact clearance, from the obstacles' own distances (no broad phase)
        a, b = contacts.proxy_ends(q)
        exact = np.column_stack([
            (o.segment_closest(a, b, 10.0)[0] if isinstance(o, MeshObstacle) else o.segment_distance(a, b))
            - contacts.radii for o in scene.obstacles
        ]).ravel()  # pair_names order: proxy-major
        beyond = contacts.margin + SEARCH_M
        reported = contacts.clearances(q)  # exact within reach, a lower bound >= ``beyond`` past it
        near = exact < beyond
        np.testing.assert_allclose(reported[near], exact[near], atol=1e-9)
        assert np.all(reported[~near] >= beyond - 1e-9) and np.all(reported[~near] <= exact[~near] + 1e-9)
        if contacts._beyond_reach(q):
            answered += 1
            assert exact.min() >= beyond
        assert contacts.far(q) == bool(exact.min() >= beyond - 1e-9)
        assert contacts.penetrates(q, tol=0.0) == bool(exact.min() < contacts.margin)
        # the scene's inside test with its bounding-box filter equals each obstacle's own
        pts = RNG.normal(0.0, 0.8, (300, 3)) + centre
        alone = np.zeros(len(pts), dtype=bool)
        for o in scene.obstacles:
            alone |= o.inside(pts) if isinstance(o, MeshObstacle) else o.signed_distance(pts) < 0
        np.testing.assert_array_equal(scene.contains(pts), alone)
    assert 0 < answered < 60  # both answers were met


# -- files ------------------------------------------------------------------------------------
def test_scene_file_with_every_kind_and_placements(tmp_path):
    _box_mesh(np.zeros(3), [400, 30, 800]).export(tmp_path / "table.stl")
    path = tmp_path / "scene.toml"
    path.write_text(
        'units = "mm"\nmargin = 5\n'
        '[[obstacle]]\nname = "floor"\nplane = { point = [0, 10, 0], normal = [0, 2, 0] }\n'
        '[[obstacle]]\nname = "ball"\nsphere = { center = [100, 200, 300], radius = 50 }\n'
        '[[obstacle]]\nname = "stool"\nbox = { center = [400, 250, 300], size = [400, 500, 400] }\n'
        '[[obstacle]]\nname = "rail"\ncapsule = { a = [0, 1000, -1000], b = [0, 1000, 1000], radius = 30 }\n'
        '[[obstacle]]\nname = "table"\nmesh = "table.stl"\ntranslation = [600, 750, 0]\n'
        'rotation_xyz_deg = [0, 90, 0]\n'
    )
    scene = load_scene(path)
    assert scene.margin == pytest.approx(0.005)
    floor, ball, stool, rail, table = scene.obstacles
    np.testing.assert_allclose(floor.point, [0, 0.01, 0])
    np.testing.assert_allclose(floor.normal, [0, 1, 0])
    np.testing.assert_allclose(ball.center, [0.1, 0.2, 0.3])
    assert ball.radius == pytest.approx(0.05)
    assert stool.signed_distance([[0.4, 0.25, 0.3]])[0] == pytest.approx(-0.2)
    assert rail.signed_distance([[0, 1.0, 0.5]])[0] == pytest.approx(-0.03)
    # the table (0.4 x 0.03 x 0.8 m) turned 90 deg about y: 0.8 m along x, centred at x = 0.6
    np.testing.assert_allclose(table.bounds, [[0.2, 0.735, -0.2], [1.0, 0.765, 0.2]], atol=1e-9)
    assert table.signed_distance([[0.6, 0.8, 0.0]])[0] == pytest.approx(0.035)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_scene_file_errors_name_the_file_and_obstacle(tmp_path):
    bad = {
        "no units": ('[[obstacle]]\nname = "f"\nplane = { normal = [0, 1, 0] }\n', FileFormatError, "units"),
        "zero normal": ('units = "m"\n[[obstacle]]\nname = "w"\nplane = { normal = [0, 0, 0] }\n', FileFormatError, "normal is zero"),
        "radius": ('units = "m"\n[[obstacle]]\nname = "s"\nsphere = { center = [0, 0, 0], radius = -1 }\n', FileFormatError, "'s'.*radius"),
        "box size": ('units = "m"\n[[obstacle]]\nname = "b"\nbox = { center = [0, 0, 0], size = [1, 0, 1] }\n', FileFormatError, "'b'.*size"),
        "no mesh file": ('units = "m"\n[[obstacle]]\nname = "table"\nmesh = "table.stl"\n', FileFormatError, "table.stl"),
        "no obstacles": ('units = "m"\n', FileFormatError, "no \\[\\[obstacle\\]\\]"),
        "two kinds": ('units = "m"\n[[obstacle]]\nname = "x"\nplane = { normal = [0, 1, 0] }\nsphere = { center = [0, 0, 0], radius = 1 }\n', FileFormatError, "exactly one"),
        "not a rotation": ('units = "m"\n[[obstacle]]\nname = "r"\nmatrix = [[1, 0, 0], [0, 2, 0], [0, 0, 1]]\nsphere = { center = [0, 0, 0], radius = 1 }\n', FileFormatError, "not a rotation"),
    }
    for label, (text, error, match) in bad.items():
        p = _write(tmp_path, f"{label.replace(' ', '_')}.toml", text)
        with pytest.raises(error, match=match) as info:
            load_scene(p)
        assert p.name in str(info.value), label


def test_meshes_are_validated_repaired_or_refused(tmp_path):
    box = _box_mesh(np.zeros(3), [0.5, 0.5, 0.5])
    scene_text = 'units = "m"\n[[obstacle]]\nname = "crate"\nmesh = "{}"\n'
    # open: a face missing that fill_holes cannot close (two adjacent faces removed: a square hole
    # is filled; remove a whole side and a neighbour's triangle)
    open_mesh = trimesh.Trimesh(box.vertices, box.faces[3:], process=False)
    open_mesh.export(tmp_path / "open.stl")
    with pytest.raises(MeshError, match="not watertight") as info:
        load_scene(_write(tmp_path, "open.toml", scene_text.format("open.stl")))
    assert "open.stl" in str(info.value) and info.value.defect == "not watertight"
    # flipped normals: repaired (inverted) and said so; the sign is right afterwards
    flipped = box.copy()
    flipped.invert()
    flipped.export(tmp_path / "flipped.obj")
    scene = load_scene(_write(tmp_path, "flipped.toml", scene_text.format("flipped.obj")))
    assert any("inverted" in n for n in scene.notes)
    assert scene.obstacles[0].signed_distance([[0, 0, 0]])[0] == pytest.approx(-0.25)
    # a degenerate (zero-area) face is removed and said so
    degenerate = trimesh.Trimesh(box.vertices, np.vstack([box.faces, [[0, 0, 1]]]), process=False)
    degenerate.export(tmp_path / "degenerate.ply")
    scene = load_scene(_write(tmp_path, "degenerate.toml", scene_text.format("degenerate.ply")))
    assert any("degenerate" in n for n in scene.notes)
    assert scene.obstacles[0].signed_distance([[0, 1, 0]])[0] == pytest.approx(0.75)


def test_an_obstacle_in_mm_declared_as_m_is_caught_from_its_size(tmp_path):
    _box_mesh(np.zeros(3), [1200, 40, 800]).export(tmp_path / "table_mm.stl")  # a table, in mm
    scene = load_scene(_write(tmp_path, "t.toml", 'units = "m"\n[[obstacle]]\nname = "table"\nmesh = "table_mm.stl"\n'))
    with pytest.raises(UnitsError, match=r"table.*mm") as info:
        Contacts(human(), Environment(scene))
    assert "t.toml" in str(info.value)


def test_proxies_file_and_defaults(tmp_path):
    from _models import leg_model

    model = leg_model()
    defaults = default_proxies(model)
    assert {p.body for p in defaults} == {"pelvis", "thigh", "shank", "foot"}
    for p in defaults:
        assert 0.015 <= p.radius <= 0.09 and np.linalg.norm(p.b - p.a) > 0.02
    thigh = next(p for p in defaults if p.body == "thigh")
    np.testing.assert_allclose(thigh.b, [0, -0.42, 0])  # hip to knee
    write_proxies(tmp_path / "p.toml", defaults)
    back = load_proxies(tmp_path / "p.toml", model)
    assert [p.name for p in back] == [p.name for p in defaults]
    for p, q in zip(back, defaults):
        np.testing.assert_allclose(p.a, q.a, atol=1e-6)
        assert p.radius == pytest.approx(q.radius, abs=1e-6)
    hand = _write(tmp_path, "hand.toml", 'units = "mm"\n[[sphere]]\nbody = "foot"\ncenter = [100, -30, 0]\nradius = 40\n')
    (sphere,) = load_proxies(hand, model)
    assert sphere.is_sphere and sphere.radius == pytest.approx(0.04)
    np.testing.assert_allclose(sphere.a, [0.1, -0.03, 0])
    with pytest.raises(FileFormatError, match="radius") as info:
        load_proxies(_write(tmp_path, "r0.toml", 'units = "m"\n[[sphere]]\nbody = "foot"\ncenter = [0, 0, 0]\nradius = 0\n'), model)
    assert "r0.toml" in str(info.value)
    with pytest.raises(FileFormatError, match="radius"):
        load_proxies(_write(tmp_path, "rn.toml", 'units = "m"\n[[capsule]]\nbody = "foot"\na = [0, 0, 0]\nb = [0.1, 0, 0]\nradius = -0.01\n'), model)
    with pytest.raises(ModelError, match="hand_r"):
        load_proxies(_write(tmp_path, "nb.toml", 'units = "m"\n[[sphere]]\nbody = "hand_r"\ncenter = [0, 0, 0]\nradius = 0.05\n'), model)
    with pytest.raises(ValueError, match="radius"):
        Proxy("p", "foot", np.zeros(3), np.zeros(3), 0.0)


# -- in the IK --------------------------------------------------------------------------------
def _independent_min_clearance(model, proxies, obstacle, q, n=801):
    """Smallest clearance of any proxy at posture q: body frames from FK, trimesh's signed
    distance (negated) sampled along each core for meshes, the analytic one otherwise."""
    kin = Kinematics(model)
    t = np.linspace(0.0, 1.0, n)[:, None]
    worst = np.inf
    for p in proxies:
        rotation, origin = (np.asarray(v) for v in kin.frame_function(p.body)(q))
        a, b = origin.ravel() + rotation @ p.a, origin.ravel() + rotation @ p.b
        pts = a + t * (b - a)
        lo, hi = np.minimum(a, b) - p.radius - 0.05, np.maximum(a, b) + p.radius + 0.05
        if isinstance(obstacle, MeshObstacle):
            blo, bhi = obstacle.bounds
            if np.any(hi < blo) or np.any(lo > bhi):
                continue
            sd = -trimesh.proximity.signed_distance(obstacle.mesh, pts)
        else:
            sd = obstacle.signed_distance(pts)
        worst = min(worst, float(sd.min()) - p.radius)
    return worst


@pytest.fixture(scope="module")
def sunk():
    """A walk whose markers are 3 cm too low: the fit would push the feet through the floor."""
    model = human()
    motion = walking(model, 12, 100.0, 1.3, np.random.default_rng(1))
    markers = markers_from_motion(model, motion)
    lowered = MarkerTrajectories(markers.names, markers.times, markers.positions - [0.0, 0.03, 0.0], None, markers.rate)
    free = TrialReconstructor(model).run(lowered)
    return model, lowered, free


def test_the_body_stays_out_of_the_floor_where_the_markers_do_not(sunk):
    model, lowered, free = sunk
    floor = HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0]))
    contacts = Contacts(model, Environment(Scene((floor,))))
    assert min(contacts.clearances(q).min() for q in free.q) < -0.01  # without the scene: through the floor
    held = TrialReconstructor(model, environment=Environment(Scene((floor,)))).run(lowered)
    clear = np.array([contacts.clearances(q) for q in held.q])
    assert clear.min() >= -1e-8
    assert (clear.min(axis=1) < 1e-6).all()  # in contact on every frame
    assert all(r.success and "fallback" not in r.flags and "contact" in r.flags for r in held.records)
    for r, c in zip(held.records, clear):
        assert r.contact.min_clearance_mm == pytest.approx(c.min() * 1e3, abs=1e-9)
        assert r.discrepancy_mm == r.marker_max_mm
    # the same constrained problem through IPOPT: no better marker fit than the fast path's, up to
    # what IPOPT's constraint tolerance buys it (it stops up to 1e-8 m inside the floor)
    h = with_environment(default_marker_hierarchy(model), model, Scene((floor,)))
    slow = TrialReconstructor(model, h, method="ipopt").run(lowered)
    f1_fast = np.array([r.objectives[0] for r in held.records])
    f1_slow = np.array([r.objectives[0] for r in slow.records])
    assert min(contacts.clearances(q).min() for q in slow.q) >= -2e-8
    assert np.all(f1_fast <= f1_slow * (1 + 1e-5))


def test_rows_a_step_reaches_join_its_working_set_on_the_same_linearisation(sunk):
    """The feet's contact rows, still clear of the floor at a frame's start, are reached by its
    first steps one after the other. Each one reached joins the step's working set and the step
    is computed again on the same linearisation, instead of the step stopping on it and the
    row being held from the next iteration on: the same postures in fewer iterations. (Without
    the warm working set, which starts a frame's first step with the rows the frame before
    ended on and so reaches fewer of them one after the other.)"""
    model, lowered, _ = sunk
    env = Environment(Scene((HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),)))
    joined = TrialReconstructor(model, environment=env, gauss_newton=GaussNewtonSettings(warm_working_set=False)).run(lowered)
    stopped = TrialReconstructor(model, environment=env, gauss_newton=GaussNewtonSettings(
        blocking_joins=False, warm_working_set=False)).run(lowered)
    for result in (joined, stopped):
        assert all(r.success and "fallback" not in r.flags for r in result.records)
    np.testing.assert_allclose(np.degrees(joined.q), np.degrees(stopped.q), atol=1e-5)
    f_joined = np.array([r.objectives[0] for r in joined.records])
    f_stopped = np.array([r.objectives[0] for r in stopped.records])
    np.testing.assert_allclose(f_joined, f_stopped, rtol=1e-6)
    iterations = [sum(r.iterations for r in result.records) for result in (joined, stopped)]
    assert iterations[0] < 0.7 * iterations[1], iterations


def test_no_contact_frame_of_the_chair_squat_stops_short_of_ipopts_level_one():
    """Each frame of the chair squat's second squat solved again by IPOPT per level from the fast
    path's solution with the same rows: IPOPT must find no lower marker objective (the trunk
    pressed against its spinal limits there: before bounds the levels pull back inside were
    released, the fast path held one and stopped up to 10 % above the optimum)."""
    from dataclasses import replace as replace_dc

    from casmocap.tasks import FrameData, MarkerPositions
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-squat-chair").load(100)
    reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    result = reconstructor.run(problem.trajectories)
    solver = reconstructor.solver
    ipopt = solver._ipopt_solver()
    positions = problem.trajectories.select(problem.model.marker_names).positions
    index = {m: k for k, m in enumerate(problem.model.marker_names)}
    excess = []
    for i in range(60, 90):
        q = result.q[i]
        frame = FrameData(MarkerPositions(index, positions[i]), {}, result.q[i - 1])
        frame = replace_dc(frame, constraint_parameters={c.name: c.relinearise(q, None)[0] for c in reconstructor._relinearised})
        ipopt.reset_warm_start()
        judged = ipopt.solve(frame, q)
        assert reconstructor.contacts.clearances(judged.q).min() >= -1e-7
        f_fast, f_ipopt = solver.objectives(q, frame)[0], solver.objectives(judged.q, frame)[0]
        excess.append((f_fast - f_ipopt) / f_ipopt)
    assert max(excess) <= 1e-6, max(excess)


def test_steps_corrected_back_onto_the_seat_count_in_the_convergence_estimate():
    """The chair squat's first squat: the first steps of a frame landing on the seat are corrected
    back onto the held rows (the Maratos effect) and then contract like Newton's. What the
    corrected steps moved the posture by counts in the estimate of the distance to the limit, so
    that each frame stops once the steps contract below the tolerance: at most 5 iterations per
    frame in contact (where they did not count, frame 16 took 10: its last steps, below the
    objectives' resolution, were rejected one after the other until the damping shrank them)."""
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-squat-chair").load(25)
    reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    result = reconstructor.run(problem.trajectories)
    in_contact = [r for r in result.records if r.contact.contacts]
    assert len(in_contact) >= 8
    assert max(r.iterations for r in in_contact) <= 5, [(r.frame, r.iterations) for r in in_contact]
    assert all(r.success and "fallback" not in r.flags for r in result.records)
    assert min(reconstructor.contacts.clearances(q).min() for q in result.q) >= -1e-8


def test_a_frame_held_by_a_separating_plane_at_an_edge_is_solved_again_without_it(data_dir, monkeypatch):
    """The Gait2392 walk against a box: where the shank's capsule went into the face beside the
    edge it was held off, the frame settles on the separating plane there, which excludes the
    free space round the edge. Solved again from there with the exact rows, re-taken until they
    settle, the shank slides round the edge: on the frames solved again, level 1 lower on some
    (by over 1 % on at least one), higher on none, every frame clear of the box and settled."""
    from casmocap import reconstruct
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-gait2392-box").load(22)
    retried: list[tuple[float, float]] = []
    original = reconstruct.TrialReconstructor._without_separating_planes

    def watched(self, result, frame, params, deadline):  # type: ignore[no-untyped-def]
        out = original(self, result, frame, params, deadline)
        if out[2]:  # solved again
            retried.append((result.objectives[0], out[0].objectives[0]))
        return out

    monkeypatch.setattr(reconstruct.TrialReconstructor, "_without_separating_planes", watched)
    driver = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    result = driver.run(problem.trajectories)
    assert all(r.success and "contact_unsettled" not in r.flags for r in result.records)
    assert min(driver.contacts.clearances(q).min() for q in result.q) >= -1e-8
    assert retried
    change = np.array([(after - before) / before for before, after in retried])
    assert change.max() <= 0.0, change.max()
    assert change.min() < -0.01, change.min()


def test_rows_held_with_a_positive_multiplier_start_the_next_steps_working_set(sunk, step_counter):
    """The feet held on the floor by one step start the next step's working set (their
    multipliers say the markers push them into it): the same postures with fewer hierarchical
    steps than where each step first tries without them."""
    model, lowered, _ = sunk
    env = Environment(Scene((HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),)))
    calls = step_counter
    results, counts = [], []
    for warm in (True, False):
        reconstructor = TrialReconstructor(model, environment=env, gauss_newton=GaussNewtonSettings(warm_working_set=warm))
        calls[0] = 0
        results.append(reconstructor.run(lowered))
        counts.append(calls[0])
    assert all(r.success and "fallback" not in r.flags for result in results for r in result.records)
    np.testing.assert_allclose(np.degrees(results[0].q), np.degrees(results[1].q), atol=1e-6)
    assert counts[0] < counts[1], counts


def test_a_steps_working_set_starts_with_the_rows_the_step_before_ended_on_near_their_boundary(
        sunk, monkeypatch, step_counter):
    """A frame starts from a predicted posture, off the floor by up to a frame's motion, and a
    step along the curved contact lifts the rows it held off by a little: the rows that held the
    feet at the step before start the working set where they are within ``WARM_BOUNDARY_M`` of
    the floor (the step brings them onto it). Against the same rows only where they are within
    0.1 mm: the same postures with fewer step computations."""
    from casmocap.ik import gauss_newton

    model, lowered, _ = sunk
    env = Environment(Scene((HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),)))
    calls = step_counter
    results, counts = [], []
    for boundary in (gauss_newton.WARM_BOUNDARY_M, 1e-4):
        monkeypatch.setattr(gauss_newton, "WARM_BOUNDARY_M", boundary)
        calls[0] = 0
        results.append(TrialReconstructor(model, environment=env).run(lowered))
        counts.append(calls[0])
    assert all(r.success and "fallback" not in r.flags for result in results for r in result.records)
    np.testing.assert_allclose(np.degrees(results[0].q), np.degrees(results[1].q), atol=1e-6)
    assert counts[0] < counts[1], counts


def test_a_warm_step_takes_the_contact_curvature_from_the_last_steps_multipliers(step_counter):
    """A step whose working set is the rows the last step held (the feet on a floor mesh) takes
    the constraints' curvature in its Newton model from the last step's multipliers (SQP's
    Hessian of the Lagrangian at the multiplier estimate of the last QP): one step computation,
    where computing the multipliers first (a step without the curvature) and the step again with
    them takes two. The same postures and level-1 fit, with fewer step computations."""
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-floor-mesh").load(40)
    calls = step_counter
    results, counts = [], []
    for lagged in (True, False):
        settings = GaussNewtonSettings(lagged_multipliers=lagged)
        reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment,
                                           gauss_newton=settings)
        calls[0] = 0
        results.append(reconstructor.run(problem.trajectories))
        counts.append(calls[0])
    assert all(r.success and "fallback" not in r.flags and "contact" in r.flags for result in results for r in result.records)
    np.testing.assert_allclose(np.degrees(results[0].q), np.degrees(results[1].q), atol=1e-5)
    f1 = [np.array([r.objectives[0] for r in result.records]) for result in results]
    np.testing.assert_allclose(f1[0], f1[1], rtol=1e-7)
    assert min(reconstructor.contacts.clearances(q).min() for q in results[0].q) >= -1e-8
    assert counts[0] < 0.8 * counts[1], counts


def test_variables_held_on_their_bounds_start_the_next_steps_working_set(step_counter, cold_bounds):
    """The reach under a table: the arm against its joint limits while the forearm is held on
    the table top. The variables the last step held on their bounds, still there, start the next
    step held, instead of a first pass with them free finding that its step takes them out
    (a pass more on most steps): the same postures with fewer step computations, every frame on
    the fast path, clear of the table."""
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-reach-table").load(40)
    calls = step_counter
    results, counts = [], []
    for warm in (True, False):
        if not warm:
            cold_bounds("_rows_step")
        reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
        calls[0] = 0
        results.append(reconstructor.run(problem.trajectories))
        counts.append(calls[0])
    limited = [r for r in results[0].records if "limit_active" in r.flags and "contact" in r.flags]
    assert len(limited) >= 10
    assert all(r.success and "fallback" not in r.flags for result in results for r in result.records)
    np.testing.assert_allclose(np.degrees(results[0].q), np.degrees(results[1].q), atol=1e-6)
    assert min(reconstructor.contacts.clearances(q).min() for q in results[0].q) >= -1e-8
    assert counts[0] < 0.9 * counts[1], counts


@pytest.mark.parametrize("kind", ["box", "mesh"])
def test_a_floor_slab_holds_like_the_plane_and_the_independent_check_agrees(sunk, kind, tmp_path):
    """Linearised obstacles (separating planes re-taken until they settle) against the exact
    half-space: the same postures, no penetration by trimesh's own distance."""
    model, lowered, _ = sunk
    if kind == "box":
        slab = Box("slab", np.array([0.0, -0.25, 0.0]), np.array([8.0, 0.5, 8.0]), np.eye(3))
    else:
        _box_mesh(np.array([0.0, -0.25, 0.0]), [8.0, 0.5, 8.0]).export(tmp_path / "slab.stl")
        (tmp_path / "slab.toml").write_text('units = "m"\n[[obstacle]]\nname = "slab"\nmesh = "slab.stl"\n')
        (slab,) = load_scene(tmp_path / "slab.toml").obstacles
    plane = TrialReconstructor(model, environment=Environment(Scene((HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),)))).run(lowered)
    held = TrialReconstructor(model, environment=Environment(Scene((slab,)))).run(lowered)
    proxies = Contacts(model, Environment(Scene((slab,)))).proxies
    for r, q in zip(held.records, held.q):
        assert r.success and "contact" in r.flags and "contact_unsettled" not in r.flags
        check = _independent_min_clearance(model, proxies, slab, q)
        assert check >= -1e-4  # no penetration beyond 0.1 mm
        assert r.contact.min_clearance_mm == pytest.approx(check * 1e3, abs=0.05)
        assert r.contact.clearance_error_mm <= 0.01
    np.testing.assert_allclose(np.degrees(held.q), np.degrees(plane.q), atol=1e-4)


def test_a_hand_pushed_into_a_box_reports_markers_inside_and_the_discrepancy():
    model = human()
    kin = Kinematics(model)
    motion = walking(model, 12, 100.0, 1.3, np.random.default_rng(2))
    markers = markers_from_motion(model, motion)
    free = TrialReconstructor(model).run(markers)
    hand = [m for m in model.markers if m.body == "hand_r"]
    assert hand
    first = np.asarray(kin.markers(free.q[6]))[model.marker_names.index(hand[0].name)]
    # a box whose face is 2 cm inside the hand's marker at mid-trial, on its lateral side
    box = Box("wall", first + np.array([0.0, 0.0, 0.5 - 0.02]), np.array([2.0, 2.0, 1.0]), np.eye(3))
    held = TrialReconstructor(model, environment=Environment(Scene((box,)))).run(markers)
    contacts = Contacts(model, Environment(Scene((box,))))
    inside = [r for r in held.records if r.contact.markers_inside]
    assert inside, "the scenario must push markers into the box"
    for r, q in zip(held.records, held.q):
        assert r.contact.min_clearance_mm >= -1e-3
        assert _independent_min_clearance(model, contacts.proxies, box, q) >= -1e-4
        if r.contact.markers_inside:
            assert "contact" in r.flags and r.contact.contacts
            assert any(c.startswith("hand_r") for c in r.contact.contacts)
            assert r.discrepancy_mm > free.records[r.frame].marker_max_mm


def test_a_far_scene_changes_nothing(sunk, tmp_path):
    model, lowered, free = sunk
    _box_mesh(np.array([40.0, 0.0, 0.0]), [1.0, 1.0, 1.0]).export(tmp_path / "far.stl")
    (tmp_path / "far.toml").write_text(
        'units = "m"\n'
        '[[obstacle]]\nname = "deep"\nplane = { point = [0, -50, 0], normal = [0, 1, 0] }\n'
        '[[obstacle]]\nname = "moon"\nsphere = { center = [0, 80, 0], radius = 1 }\n'
        '[[obstacle]]\nname = "crate"\nbox = { center = [0, 0, 30], size = [1, 1, 1] }\n'
        '[[obstacle]]\nname = "shed"\nmesh = "far.stl"\n'
    )
    scene = load_scene(tmp_path / "far.toml")
    far = TrialReconstructor(model, environment=Environment(scene)).run(lowered)
    np.testing.assert_allclose(np.degrees(far.q), np.degrees(free.q), atol=1e-6)
    assert [r.iterations for r in far.records] == [r.iterations for r in free.records]
    assert not any("contact" in r.flags for r in far.records)
    assert len(pair_names(model, scene)) == 4 * len(Contacts(model, Environment(scene)).proxies)


def test_an_obstacle_overlapping_the_first_posture_pushes_the_body_out(sunk):
    model, lowered, free = sunk
    kin = Kinematics(model)
    knee = np.asarray(kin.point_function("tibia_r", np.zeros(3))(free.q[0])).ravel()
    ball = Sphere("ball", knee + np.array([0.05, 0.0, 0.0]), 0.06)  # the right knee starts inside
    contacts = Contacts(model, Environment(Scene((ball,))))
    assert contacts.clearances(free.q[0]).min() < -0.02
    held = TrialReconstructor(model, environment=Environment(Scene((ball,)))).run(lowered)
    assert all(r.success for r in held.records)
    assert min(contacts.clearances(q).min() for q in held.q) >= -1e-8


def test_infeasible_contacts_are_flagged_and_the_trial_goes_on(sunk):
    """A floor and a ceiling 2 cm apart: no proxy fits; every frame is flagged, none is lost."""
    model, lowered, _ = sunk
    squeeze = Scene((
        HalfSpace("floor", np.zeros(3), np.array([0.0, 1.0, 0.0])),
        HalfSpace("ceiling", np.array([0.0, 0.02, 0.0]), np.array([0.0, -1.0, 0.0])),
    ))
    rec = TrialReconstructor(model, environment=Environment(squeeze)).run(lowered)
    assert len(rec.records) == lowered.n_frames
    for r in rec.records:
        assert any(f.startswith("infeasible_contact:") for f in r.flags)
        assert r.contact.infeasible


def test_casmocap_ik_environment_and_proxies(tmp_path, sunk):
    from casmocap.cli import main
    from casmocap.fk import q_from_motion
    from casmocap.io import read_motion, write_markers
    from casmocap.io.records import read_rows_csv

    model, lowered, _ = sunk
    write_markers(tmp_path / "walk.trc", lowered)
    _box_mesh(np.array([0.0, -0.25, 0.0]), [8.0, 0.5, 8.0]).export(tmp_path / "slab.stl")
    (tmp_path / "floor.toml").write_text('units = "m"\n[[obstacle]]\nname = "slab"\nmesh = "slab.stl"\n')
    (tmp_path / "extra.toml").write_text('units = "m"\n[[sphere]]\nname = "heel_r"\nbody = "foot_r"\ncenter = [0, -0.02, 0]\nradius = 0.03\n')
    out = tmp_path / "walk.mot"
    args = ["ik", str(tmp_path / "walk.trc"), "--model", "human", "-o", str(out), "--quiet"]
    assert main([*args, "--environment", str(tmp_path / "floor.toml"), "--proxies", str(tmp_path / "extra.toml")]) == 0
    rows = read_rows_csv(tmp_path / "walk.frames.csv")
    for col in ("min_clearance_mm", "penetration_mm", "contacts", "markers_inside", "discrepancy_mm", "clearance_error_mm"):
        assert col in rows[0]
    assert all(float(r["penetration_mm"]) <= 1e-3 for r in rows)
    assert all("@slab" in r["contacts"] for r in rows)
    scene = load_scene(tmp_path / "floor.toml")
    env = Environment(scene, load_proxies(tmp_path / "extra.toml", model))
    contacts = Contacts(model, env)
    assert "heel_r" in [p.name for p in contacts.proxies]
    q = q_from_motion(model, read_motion(out, rotational=model))
    assert min(contacts.clearances(row).min() for row in q) >= -1e-5  # .mot keeps 6 decimals of degrees
    # what there is to look at: the report plots the clearance, the viewer draws the scene and proxies
    assert main(["report", str(out), "--model", "human", "--environment", str(tmp_path / "floor.toml"),
                 "-o", str(tmp_path / "walk.html"), "--quiet"]) == 0
    page = (tmp_path / "walk.html").read_text()
    assert "Clearance from the scene" in page and "Objective of each level per frame" in page
    from casmocap.viewer import viewer_page

    trial = viewer_page(out, "human", environment_path=tmp_path / "floor.toml", proxies_path=tmp_path / "extra.toml")
    data = json.loads(trial.split('id="trial">', 1)[1].split("</script>", 1)[0])
    (slab,) = data["obstacles"]
    assert slab["kind"] == "mesh" and len(slab["vertices"]) == 3 * len(scene.obstacles[0].mesh.vertices)
    assert "heel_r" in [p["name"] for p in data["proxies"]]
    assert data["flags"] is not None and len(data["flags"]) == len(rows)
    # where the proxies are along the motion
    assert main(["fk", "--model", "human", "--motion", str(out), "-o", str(tmp_path / "fk.trc"),
                 "--proxies-out", str(tmp_path / "proxies.csv"), "--quiet"]) == 0
    prox = read_rows_csv(tmp_path / "proxies.csv")
    assert len(prox) == len(q) * len(Contacts(model, Environment(scene)).proxies)
    first = [r for r in prox if r["time"] == prox[0]["time"]]
    a, _ = Contacts(model, Environment(scene)).proxy_ends(q[0])
    np.testing.assert_allclose([[float(r["ax"]), float(r["ay"]), float(r["az"])] for r in first], a, atol=1e-5)
    # the proxies command writes an editable file that loads back
    assert main(["proxies", "human", "-o", str(tmp_path / "human_proxies.toml"), "--quiet"]) == 0
    assert len(load_proxies(tmp_path / "human_proxies.toml", model)) == len(contacts.proxies) - 1
    # bad scene: a typed error, exit status 2, nothing written
    (tmp_path / "bad.toml").write_text('units = "m"\n[[obstacle]]\nname = "t"\nmesh = "missing.stl"\n')
    bad_out = tmp_path / "bad.mot"
    assert main(["ik", str(tmp_path / "walk.trc"), "--model", "human", "-o", str(bad_out), "--quiet",
                 "--environment", str(tmp_path / "bad.toml")]) == 2
    assert not bad_out.exists()


def test_self_collision_keeps_a_hand_out_of_the_thigh(tmp_path):
    """The right hand's markers pulled into the thigh: with self-collision the hand's proxy stays
    out of the femur's; the pairs that overlap by construction (the wrist) are not kept apart."""
    model = human()
    kin = Kinematics(model)
    motion = walking(model, 12, 100.0, 1.3, np.random.default_rng(1))
    markers = markers_from_motion(model, motion)
    free0 = TrialReconstructor(model).run(markers)
    pos = markers.positions.copy()
    hand = [i for i, n in enumerate(markers.names) if model.markers[model.marker_names.index(n)].body == "hand_r"]
    for k in range(len(pos)):
        thigh = np.asarray(kin.point_function("femur_r", [0, -0.2, 0])(free0.q[k])).ravel()
        pos[k, hand] += 0.8 * (thigh - pos[k, hand])
    pulled = MarkerTrajectories(markers.names, markers.times, pos, None, markers.rate)
    env = Environment(Scene(()), self_collision=True)
    contacts = Contacts(model, env)
    names = set(contacts.self_pair_names)
    assert "hand_r#0@femur_r#0" in names
    assert "ulna_r#0@hand_r#0" not in names and "radius_r#0@hand_r#0" not in names  # overlap / joined
    free = TrialReconstructor(model).run(pulled)
    assert min(contacts._self_closest(q)[0].min() for q in free.q) < -1e-3  # it would go through
    held = TrialReconstructor(model, environment=env).run(pulled)
    assert min(contacts._self_closest(q)[0].min() for q in held.q) >= -1e-6
    touching = [r for r in held.records if "hand_r#0@femur_r#0" in r.contact.contacts]
    assert touching and all(r.contact.clearance_error_mm <= 0.01 for r in held.records)
    # named pairs; an unknown proxy is refused with its name
    only = Contacts(model, Environment(Scene(()), self_collision=(("hand_r#0", "femur_r#0"),)))
    assert only.self_pair_names == ("hand_r#0@femur_r#0",)
    with pytest.raises(ModelError, match="hand_x"):
        Contacts(model, Environment(Scene(()), self_collision=(("hand_x", "femur_r#0"),)))
    # the command line
    from casmocap.cli import main
    from casmocap.io import write_markers

    write_markers(tmp_path / "pulled.trc", pulled)
    assert main(["ik", str(tmp_path / "pulled.trc"), "--model", "human", "-o", str(tmp_path / "p.mot"),
                 "--quiet", "--self-collision"]) == 0


def test_a_forearm_pulled_across_a_table_edge_stays_on_the_fast_path():
    """The reach under a table: the forearm's capsule is held on the table top while its markers
    pull it across. Each full step along the linearised contact lifts the held rows off the top
    (the contact's curvature: the Maratos effect of SQP) and used to be rejected until the frame
    went to IPOPT (3 of these 40 frames); the second-order correction puts the rows back, and
    every frame converges on the fast path, clear of the table."""
    from problems import contact

    spec = next(p for p in contact.PROBLEMS if p.name == "contact-reach-table")
    problem = spec.load(40)
    reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    result = reconstructor.run(problem.trajectories)
    in_contact = [r for r in result.records if "contact" in r.flags]
    assert len(in_contact) >= 10
    assert not [r.frame for r in result.records if "fallback" in r.flags]
    assert all(r.success for r in result.records)
    worst = min(reconstructor.contacts.clearances(q).min() for q in result.q)
    assert worst >= -1e-8  # m: no penetration (the margin is 0)


def test_closest_features_of_a_box_and_its_mesh_agree_face_edge_vertex():
    """Segments beside a face, across an edge and off a corner of a box: the analytic box and
    the same box as a 12-triangle mesh (whose face diagonals are no features) find the same kind
    of feature, the same feature point and direction, and the feature's distance is the exact
    clearance."""
    from casmocap.collision.scene import LINE, PLANE, POINT

    rot = trimesh.transformations.rotation_matrix(0.4, [0, 1, 1])[:3, :3]
    box = Box("box", np.array([0.2, 0.1, -0.1]), np.array([0.4, 0.3, 0.2]), rot)
    mesh = MeshObstacle("mbox", _box_mesh(box.center, box.size, rot))
    h = box.size / 2
    local = [  # (a, b) in the box's frame
        ([0.05, 0.3, -0.02], [-0.05, 0.3, 0.04]),  # above the +y face
        ([0.1, 0.25, -0.3], [0.1, 0.35, 0.3]),  # over the +y face, rising along z: nearest the (+y, -z) edge
        ([-0.1, 0.3, 0.2], [0.05, 0.3, 0.2]),  # along x above and beyond the (+y, +z) edge
        ([0.3, 0.25, 0.2], [0.5, 0.4, 0.3]),  # off the (+x, +y, +z) corner
    ]
    a = np.array([p for p, _ in local]) @ rot.T + box.center
    b = np.array([q for _, q in local]) @ rot.T + box.center
    fb, fm = box.segment_features(a, b), mesh.segment_features(a, b, 2.0)
    np.testing.assert_allclose(fm.sd, fb.sd, atol=1e-12)
    np.testing.assert_array_equal(fm.kind, fb.kind)
    np.testing.assert_array_equal(fb.kind, [PLANE, LINE, LINE, POINT])
    for i in range(len(a)):
        if fb.kind[i] == PLANE:
            continue
        np.testing.assert_allclose(fm.y[i], fb.y[i], atol=1e-12)
        if fb.kind[i] == LINE:
            assert abs(abs(fm.u[i] @ fb.u[i]) - 1.0) < 1e-12  # the same edge, either way along it
            # the edge is one of the box's: its direction is a box axis, its point on two faces
            assert np.max(np.abs(rot.T @ fb.u[i])) == pytest.approx(1.0)
            on = np.abs(np.abs(rot.T @ (fb.y[i] - box.center)) - h) < 1e-12
            assert on.sum() == 2
        else:
            on = np.abs(np.abs(rot.T @ (fb.y[i] - box.center)) - h) < 1e-12
            assert on.sum() == 3


def test_contact_rows_are_exact_where_taken_and_stay_exact_along_an_edge():
    """A box ridge beside the right forearm: the pair's rows, taken at a posture, give the exact
    clearance there (NumPy's copy and the CasADi rows alike), and the edge contact's row (the
    distance between the core's line and the edge's line) stays exact as the arm moves round the
    edge, not only to first order as a separating plane of fixed normal would."""
    from casmocap.collision.scene import LINE

    model = human()
    q0 = model.default_q()
    kin = Kinematics(model)
    probe = Contacts(model, Environment(Scene((Sphere("far", np.array([0.0, 50.0, 0.0]), 1.0),))), kin)
    a, b = probe.proxy_ends(q0)
    k = int(np.argmax(a[:, 2] + b[:, 2]))  # the proxy farthest to the right (+z)
    mid = (a[k] + b[k]) / 2
    edge = mid + (probe.radii[k] + 0.03) * np.array([0.0, 0.0, 1.0])
    n1, n2 = np.array([0.0, 1.0, -1.0]) / np.sqrt(2), np.array([0.0, -1.0, -1.0]) / np.sqrt(2)
    rotation = np.column_stack([[1.0, 0.0, 0.0], n2, n1])  # faces +n2, +n1 meet at the ridge
    size = np.array([0.6, 0.1, 0.1])
    box = Box("ridge", edge - n2 * size[1] / 2 - n1 * size[2] / 2, size, rotation)
    contacts = Contacts(model, Environment(Scene((box,))), kin)
    (lin,) = [c for c in contacts.inequalities() if c.n_params]
    params, _ = lin.relinearise(q0, None)
    _, features = contacts._features(*contacts.proxy_ends(q0), box)
    assert features.kind[k] == LINE
    exact = contacts.clearances(q0)
    assert exact[k] == pytest.approx(0.03, abs=2e-3)
    seen = contacts._seen(*contacts.proxy_ends(q0), params)
    near = np.isfinite(features.sd) & (features.sd < 1.0)
    np.testing.assert_allclose(seen[near], exact[near], atol=1e-12)
    qs, ps = ca.SX.sym("q", model.n_q), ca.SX.sym("p", params.size)
    rows = np.asarray(ca.Function("rows", [qs, ps], [lin.build(kin, qs, ps)])(q0, params)).ravel()
    per_pair = np.split(rows, contacts._pair_starts[1:])
    np.testing.assert_allclose([g.min() for g in per_pair], seen, atol=1e-12)
    rng = np.random.default_rng(3)
    tried = 0
    for _ in range(8):
        q = q0 + rng.normal(0.0, 0.02, model.n_q)
        ends = contacts.proxy_ends(q)
        _, fq = contacts._features(*ends, box)
        if fq.kind[k] != LINE:
            continue
        tried += 1
        moved = contacts.clearances(q)[k]
        assert abs(moved - exact[k]) > 1e-4  # the arm did move relative to the edge
        assert contacts._seen(*ends, params)[k] == pytest.approx(moved, abs=1e-12)
    assert tried >= 4


def test_the_rows_of_pairs_held_by_a_face_are_those_of_each_pair_alone():
    """The rows of the pairs whose closest feature is a face (written for all of them at once:
    a floor under the feet holds several) equal what the pair's own parameters are
    (``_pair_params``) and a face's rows: the face's plane at both ends of a capsule's core, one
    row for a sphere, exact at the posture where they were taken; the pairs not near the
    obstacle stay parked."""
    from casmocap.collision.constraints import _pair_params
    from casmocap.collision.scene import PLANE

    model = human()
    kin = Kinematics(model)
    q0 = model.default_q()
    slab = trimesh.creation.box([4.0, 0.1, 4.0])
    slab.apply_translation([0.0, -0.05 + 0.02, 0.0])  # 2 cm above the soles: the feet go into it
    floor = MeshObstacle("floor", slab)
    ankles = tuple(Proxy(f"ankle_{side}", f"foot_{side}", np.zeros(3), np.zeros(3), 0.03) for side in "rl")
    contacts = Contacts(model, Environment(Scene((floor,)), proxies=ankles), kin)
    (lin,) = [c for c in contacts.inequalities() if c.n_params]
    table = lin.relinearise(q0, None)[0].reshape(-1, PAIR_PARAMS)
    a, b = contacts.proxy_ends(q0)
    near, f = contacts._features(a, b, floor)
    faces = np.flatnonzero(near & np.isfinite(f.sd) & (f.kind == PLANE))
    assert faces.size >= 4 and any(contacts.proxies[i].is_sphere for i in faces)
    assert any(not contacts.proxies[i].is_sphere for i in faces)
    for i in faces:
        t = float(np.clip((f.p[i] - a[i]) @ (b[i] - a[i]) / max(float((b[i] - a[i]) @ (b[i] - a[i])), 1e-300), 0.0, 1.0))
        own = _pair_params(f, int(i), t, b[i] - a[i], bool(contacts.proxies[i].is_sphere))
        np.testing.assert_array_equal(table[i], own)
        # each row: an end of the core (s = 0, then 1) on the face's plane (weight 1 on u . v)
        for block, s_end in ((table[i, :_BLOCK], 0.0), (table[i, _BLOCK: 2 * _BLOCK], 1.0)):
            if s_end == 1.0 and contacts.proxies[i].is_sphere:
                assert block[_OFFSET] == -1e3  # one row for a sphere: the second parked
                continue
            np.testing.assert_array_equal(block[:7], [s_end, *f.y[i], *f.normal[i]])
            np.testing.assert_array_equal(block[7:], [1.0, 0.0, 0.0, 0.0, 0.0])
    # at the posture where they were taken, the face rows give the exact clearance
    np.testing.assert_allclose(contacts._seen(a, b, table.ravel())[faces], f.sd[faces] - contacts.radii[faces], atol=1e-12)
    far = np.flatnonzero(~near)
    assert far.size and np.all(table[far, _OFFSET] == -1e3) and np.all(table[far, _BLOCK + _OFFSET] == -1e3)


@pytest.mark.parametrize("kind", ["box", "mesh"])
def test_a_core_alongside_a_box_face_is_held_off_both_its_edges(kind):
    """A capsule's core alongside a face of a box and spanning it (a shank beside a box): it is
    closest to one of the face's two edges or to the other as it tilts by a hair. The pair's rows
    hold it off both (the obstacle's second feature: the nearest other edge), so that the rows
    taken at one tilt still give the exact clearance at the opposite tilt; with the first
    feature's row alone, the clearance they give there is that of the wrong edge (and the core
    goes into the box at the other). The same for the box as a 12-triangle mesh."""
    from casmocap.collision.scene import LINE

    model = human()
    q0 = model.default_q()
    kin = Kinematics(model)
    probe = Contacts(model, Environment(Scene((Sphere("far", np.array([0.0, 50.0, 0.0]), 1.0),))), kin)
    a0, b0 = probe.proxy_ends(q0)
    length = np.linalg.norm(b0 - a0, axis=1)
    k = int(np.argmax(np.where(probe.radii > 0, length, 0.0)))  # the longest capsule
    axis = (b0[k] - a0[k]) / length[k]
    side = np.cross(axis, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    mid = (a0[k] + b0[k]) / 2
    # a box whose face (normal -side) lies 2 cm beyond the capsule's surface, spanning a third of
    # the core's length along it
    size = np.array([length[k] / 3, 0.1, 0.1])
    rotation = np.column_stack([axis, side, np.cross(axis, side)])
    box = Box("block", mid + side * (probe.radii[k] + 0.02 + size[1] / 2), size, rotation)
    if kind == "mesh":
        box = MeshObstacle("block", _box_mesh(box.center, size, rotation))  # type: ignore[assignment]
    contacts = Contacts(model, Environment(Scene((box,))), kin)
    (lin,) = [c for c in contacts.inequalities() if c.n_params]

    def tilted(angle):  # the core turned about its middle, toward the face at its end b
        a, b = contacts.proxy_ends(q0)
        turn = np.cos(angle) * axis + np.sin(angle) * side
        half = length[k] / 2
        a[k], b[k] = mid - half * turn, mid + half * turn
        return a, b

    first, other = tilted(0.004), tilted(-0.004)
    _, f = contacts._features(*first, box)
    assert f.kind[k] == LINE
    second = box.second_features(*first, f, 0.01)
    assert second.kind[k] == LINE and np.isfinite(second.sd[k])
    assert np.linalg.norm(second.y[k] - f.y[k]) > 0.05  # the face's other edge, 10 cm away
    # rows taken at the first tilt, the posture's ends replaced by the tilted cores'
    contacts._ends_memo = (np.asarray(q0, dtype=float).tobytes(), np.stack([*first], axis=1).reshape(-1, 3))
    params, _ = lin.relinearise(q0, None)
    for ends in (first, other):
        exact = box.segment_distance(ends[0][k:k + 1], ends[1][k:k + 1])[0] - contacts.radii[k]
        assert exact == pytest.approx(_brute_clearance(box, ends[0][k], ends[1][k], contacts.radii[k]), abs=1e-6)
        assert contacts._seen(*ends, params)[k] == pytest.approx(exact, abs=1e-12)
    alone = params.reshape(-1, PAIR_PARAMS).copy()
    alone[:, _BLOCK + _OFFSET] = -1e3  # the second row parked
    exact_other = box.segment_distance(other[0][k:k + 1], other[1][k:k + 1])[0] - contacts.radii[k]
    assert contacts._seen(*other, alone.ravel())[k] > exact_other + 1e-4


def test_a_core_inside_a_box_is_held_by_the_face_its_ends_are_farthest_out_of():
    """A segment through a box near a corner, deepest where two faces tie: the separating plane of
    its rows is the face whose plane both ends are farthest out of (the least move that frees
    both), not the face nearest the deepest point; the signed distance stays the exact one."""
    rot = trimesh.transformations.rotation_matrix(0.3, [1, 2, 0])[:3, :3]
    box = Box("box", np.array([0.1, -0.2, 0.3]), np.array([0.12, 0.12, 0.12]), rot)
    h = box.size / 2
    local = np.array([
        [[-0.07, 0.22, -0.06], [0.015, -0.19, -0.052]],  # a shank through the -z face's side
        [[0.005, -0.01, 0.3], [0.01, 0.02, -0.03]],  # down through the +z face, ending inside
        [[-0.2, 0.05, 0.0], [0.2, 0.03, 0.01]],  # through along x, nearest the +y face
    ])
    a, b = local[:, 0] @ rot.T + box.center, local[:, 1] @ rot.T + box.center
    f = box.segment_features(a, b)
    for i in range(len(a)):
        assert f.sd[i] < 0
        # (sampled at 20001 points: within a sample's spacing, the signed distance's slope <= 1)
        spacing = float(np.linalg.norm(b[i] - a[i])) / 20000
        assert f.sd[i] == pytest.approx(_brute_clearance(box, a[i], b[i], 0.0), abs=spacing)
        # by brute force: each face's plane, the worse of the two ends' signed distances from it
        worst = [min(s * local[i, 0, j] - h[j], s * local[i, 1, j] - h[j]) for s in (1.0, -1.0) for j in range(3)]
        best = int(np.argmax(worst))
        n_local = np.zeros(3)
        n_local[best % 3] = 1.0 if best < 3 else -1.0
        np.testing.assert_allclose(f.normal[i], rot @ n_local, atol=1e-12)
        # the plane is the face's own: y on it
        assert (rot.T @ (f.y[i] - box.center)) @ n_local == pytest.approx(h[best % 3], abs=1e-12)
    assert f.normal[0] @ (rot @ np.array([0.0, 0.0, -1.0])) == pytest.approx(1.0)


@pytest.mark.parametrize("kind", ["box", "mesh"])
def test_a_shank_alongside_a_box_settles_in_one_solve(data_dir, monkeypatch, kind):
    """The Gait2392 walk, frames where the right shank passes alongside the box's face spanning
    it: held off both of the face's edges, each frame settles on its first solve (re-taking the
    features at its solution confirms them), without a separating plane, clear of the box; the
    same with the box given as a mesh."""
    from dataclasses import replace as replace_dc

    from casmocap import reconstruct
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-gait2392-box").load(18)
    if kind == "mesh":
        (box,) = problem.environment.scene.obstacles
        mesh = MeshObstacle("box", _box_mesh(box.center, box.size, box.rotation))
        problem = replace_dc(problem, environment=Environment(Scene((mesh,))))
    solves: dict[int, int] = {}
    planes: dict[int, bool] = {}
    frame_of = {"i": -1}
    original_step, original_solve = reconstruct.TrialReconstructor.step, reconstruct.TrialReconstructor._solve

    def step(self, state, i, *args, **kwargs):  # type: ignore[no-untyped-def]
        frame_of["i"] = i
        return original_step(self, state, i, *args, **kwargs)

    def solve(self, frame, q, deadline, solver=None):  # type: ignore[no-untyped-def]
        i = frame_of["i"]
        solves[i] = solves.get(i, 0) + 1
        params = frame.constraint_parameters.get("non_penetration_linearised")
        planes[i] = params is not None and Contacts.held_by_planes(params)
        return original_solve(self, frame, q, deadline, solver)

    monkeypatch.setattr(reconstruct.TrialReconstructor, "step", step)
    monkeypatch.setattr(reconstruct.TrialReconstructor, "_solve", solve)
    driver = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    result = driver.run(problem.trajectories)
    alongside = [i for i in range(8, 18) if result.records[i].contact.contacts]
    assert len(alongside) >= 8
    for i in alongside:
        assert solves[i] == 1 and not planes[i], (i, solves[i], planes[i])
        assert driver.contacts.clearances(result.q[i]).min() >= -1e-8
        assert "contact_unsettled" not in result.records[i].flags


def test_frames_in_parallel_with_an_environment_equal_the_sequential_solve():
    """Chunks of a trial with obstacles, solved in two processes (each warm-started by an overlap),
    give the sequential postures and flags: the contact rows' features travel with the chunks."""
    from problems import contact

    spec = next(p for p in contact.PROBLEMS if p.name == "contact-wall-push")
    problem = spec.load(60)
    reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
    sequential = reconstructor.run(problem.trajectories)
    parallel = reconstructor.run(problem.trajectories, jobs=2)
    assert np.degrees(np.abs(parallel.q - sequential.q)).max() <= 1e-6
    assert [r.flags for r in parallel.records] == [r.flags for r in sequential.records]
    assert any("contact" in r.flags for r in parallel.records)


def _random_posture_and_proxy_ends():
    """The built-in human (its kinematics) at a random posture near the default, and its proxies'
    ends there: for scenes placed next to the body."""
    model = human()
    kin = Kinematics(model)
    rng = np.random.default_rng(3)
    q0 = model.default_q() + rng.normal(0.0, 0.1, model.n_q) * (model.q_bounds()[1] > model.q_bounds()[0])
    return model, kin, q0, Contacts(model, Environment(Scene(())), kin).proxy_ends(q0)


def test_the_contact_rows_jacobians_by_the_chain_rule_equal_casadis_and_finite_differences():
    """The non-penetration rows give their Jacobians by the chain rule through the proxies'
    ends (cheaper to evaluate than CasADi's differentiation of the rows as functions of q): at a
    random posture near every kind of obstacle, with the rows taken there, the same matrix as
    CasADi's ``jacobian`` of the rows to round-off, and as central differences of the rows (self
    collision included)."""
    model, kin, q0, (a, b) = _random_posture_and_proxy_ends()
    low, hand, knee = a.min(axis=0), b[np.argmax(b[:, 1])], a[len(a) // 2]
    scene = Scene((
        HalfSpace("floor", low - np.array([0.0, 0.02, 0.0]), np.array([0.0, 1.0, 0.0])),
        Sphere("ball", hand + np.array([0.0, 0.12, 0.0]), 0.05),
        Box("crate", knee + np.array([0.15, 0.0, 0.0]), np.array([0.2, 0.3, 0.2]), np.eye(3)),
        MeshObstacle("slab", _box_mesh(hand + np.array([0.0, 0.0, 0.2]), [0.3, 0.05, 0.2])),
    ))
    contacts = Contacts(model, Environment(scene, self_collision=True), kin)
    q = ca.SX.sym("q", model.n_q)
    checked = 0
    for c in contacts.inequalities():
        assert c.jacobian is not None
        p = ca.SX.sym("p", c.n_params)
        rows = c.build(kin, q, p)
        f = ca.Function("f", [q, p], [rows, ca.jacobian(rows, q), c.build_jacobian(kin, q, p, rows)])
        p0 = c.relinearise(q0, None)[0] if c.relinearise is not None else np.zeros(0)
        value, ad, chain = (np.asarray(x) for x in f(q0, p0))
        live = value[:, 0] < 1.0  # rows of pairs the broad phase found near (others are parked)
        assert live.any(), c.name
        np.testing.assert_allclose(chain, ad, rtol=1e-12, atol=1e-12)
        h = 1e-6
        fd = np.column_stack([(np.asarray(f(q0 + h * e, p0)[0]) - np.asarray(f(q0 - h * e, p0)[0]))[:, 0] / (2 * h)
                              for e in np.eye(model.n_q)])
        np.testing.assert_allclose(chain[live], fd[live], atol=1e-6)
        checked += int(live.sum())
    assert checked >= 6


def test_a_contact_rows_hessian_built_for_its_zero_parameters_equals_the_full_rows_and_costs_less():
    """The fast path's Hessian of a contact row is built with the row's parameters that are zero
    set to zero (the weights of the terms the row does not use, the zero components of a face's
    normal): the same matrix as the Hessian of the whole row expression and as central
    differences of its gradient, at the rows of every pair near a box and a mesh, each in fewer
    instructions than the whole expression's (under half of them together)."""
    from casmocap.hierarchy import constraint_parameters
    from casmocap.ik.gauss_newton import HierarchicalGaussNewton
    from casmocap.tasks import frame_data_from_markers

    model, kin, q0, (a, b) = _random_posture_and_proxy_ends()
    hand, knee = b[np.argmax(b[:, 1])], a[len(a) // 2]
    scene = Scene((
        Box("crate", knee + np.array([0.15, 0.0, 0.0]), np.array([0.2, 0.3, 0.2]), np.eye(3)),
        MeshObstacle("slab", _box_mesh(hand + np.array([0.0, 0.0, 0.2]), [0.3, 0.05, 0.2])),
    ))
    hierarchy = with_environment(default_marker_hierarchy(model), model, scene, kin=kin)
    solver = HierarchicalGaussNewton(model, hierarchy, kinematics=kin)
    frame = frame_data_from_markers(model.marker_names, kin.markers(q0))
    p = np.concatenate([solver._task_parameters(frame), constraint_parameters(hierarchy, frame, q0)])
    fn = solver._constraints_fn
    assert fn is not None
    qs, ps = ca.SX.sym("q", model.n_q), ca.SX.sym("p", p.size)
    rows = fn(qs, ps)
    values = np.asarray(fn(q0, p)).ravel()
    live = np.flatnonzero(values < 1.0)  # rows of pairs near an obstacle (the others are parked)
    assert live.size >= 4
    h = 1e-6
    instructions = []
    for i in live:
        full = ca.Function("full", [qs, ps], [ca.densify(ca.hessian(rows[i], qs)[0]), ca.gradient(rows[i], qs)])
        expected = np.asarray(full(q0, p)[0])
        got = solver._row_hessian_at(int(i), q0, p)
        assert got is not None
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
        fd = np.column_stack([(np.asarray(full(q0 + h * e, p)[1]) - np.asarray(full(q0 - h * e, p)[1]))[:, 0] / (2 * h)
                              for e in np.eye(model.n_q)])
        np.testing.assert_allclose(got, fd, atol=1e-5)
        (built,) = [f for f in solver._row_hessians[i][4].values() if f]
        instructions.append((built.function.n_instructions(), full.n_instructions()))
    assert all(own < whole for own, whole in instructions)
    assert sum(own for own, _ in instructions) < 0.5 * sum(whole for _, whole in instructions)


def test_a_rows_hessians_kept_for_few_patterns_give_the_same_solve(monkeypatch):
    """A row's Hessians are kept for at most ``ROW_HESSIAN_PATTERNS`` patterns of its zero
    parameters (the oldest dropped and built again when met again): kept for one pattern only,
    the floor-mesh walk, whose rows meet two, is solved the same, bit for bit."""
    from casmocap.ik import gauss_newton
    from problems import contact

    problem = next(p for p in contact.PROBLEMS if p.name == "contact-floor-mesh").load(40)
    results, most = [], []
    for kept in (gauss_newton.ROW_HESSIAN_PATTERNS, 1):
        monkeypatch.setattr(gauss_newton, "ROW_HESSIAN_PATTERNS", kept)
        reconstructor = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
        results.append(reconstructor.run(problem.trajectories))
        most.append(max(len(e[4]) for e in reconstructor.solver._row_hessians if e is not None))
    assert most[0] >= 2 and most[1] == 1, most
    np.testing.assert_array_equal(results[0].q, results[1].q)
