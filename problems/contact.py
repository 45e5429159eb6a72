"""Scenarios with obstacles in the way: the markers go through them, the body must not.

Each places an obstacle from the motion itself, so that the tracked markers (or the body's
proxies) pass a few centimetres into it; the ground-truth motion is the one that penetrates, so
the joint error against it is what keeping the body out costs. On the built-in human
(:func:`casmocap.model.human`, its own capsule proxies), noise-free synthetic markers:

- ``contact-reach-table``: two right-arm reaches up under a table top (a trimesh box mesh) whose
  underside is 3 cm below the finger marker's highest point: the hand pushes into it from below;
- ``contact-wall-push``: the same reaches towards a wall (a half-space) 3 cm short of the
  farthest finger position: the hand is pushed into the wall;
- ``contact-squat-chair``: two squats onto a chair seat (a box) 3 cm higher than the pelvis'
  proxy goes at the deepest squat;
- ``contact-floor-mesh``: a walk whose markers are 2 cm too low over a floor given as a mesh slab;

and on real data (read in place from the shared data):

- ``contact-gait2392-box``: OpenSim's Gait2392 subject01 walk (0.5-2.5 s) with a box placed so
  that the right shank's default proxy passes 2 cm into it at frame 10;
- ``contact-gait2392-mesh-box``: the same box as a 12-triangle mesh (what a scene's STL gives).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import trimesh

from casmocap.benchmark import Problem, ProblemData
from casmocap.collision import Box, Contacts, Environment, HalfSpace, MeshObstacle, Scene
from casmocap.kinematics import Kinematics
from casmocap.model import human
from casmocap.motion import MarkerTrajectories
from casmocap.synthetic import reaching, squatting, walking
from casmocap.tasks import frame_data_from_markers
from problems.human import N_FRAMES, RATE_HZ, _marker_problem
from problems.shared_data import build_gait2392

#: how far the markers or proxies go into each obstacle [m]
DEPTH_M = 0.03
#: the Gait2392 box is placed where the shank is at this frame (early: short runs see it too)
CONTACT_FRAME = 10


def _marker_track(problem: ProblemData, name: str) -> np.ndarray:
    assert problem.trajectories is not None
    return problem.trajectories.positions[:, problem.trajectories.names.index(name)]


def _with_scene(problem: ProblemData, name: str, scene: Scene, description: str) -> ProblemData:
    return replace(problem, name=name, environment=Environment(scene), description=description)


def build_reach_table() -> ProblemData:
    model = human()
    base = _marker_problem("contact-reach-table", reaching(model, N_FRAMES, RATE_HZ, rng=np.random.default_rng(2), n_reaches=2), "")
    finger = _marker_track(base, "RFIN")
    underside = float(finger[:, 1].max()) - DEPTH_M
    raised = finger[:, 1] > underside - 0.1
    front = float(finger[raised, 0].min()) - 0.1  # the table reaches back over the raised hand
    size = np.array([1.0, 0.04, 1.2])
    mesh = trimesh.creation.box(size)
    mesh.apply_translation([front + size[0] / 2, underside + size[1] / 2, 0.0])
    scene = Scene((MeshObstacle("table", mesh),))
    return _with_scene(base, "contact-reach-table", scene,
                       f"built-in human, 2 right-arm reaches up under a table top (mesh) {DEPTH_M * 100:.0f} cm "
                       f"below the finger marker's highest point, {N_FRAMES} frames")  # fmt: skip


def build_wall_push() -> ProblemData:
    model = human()
    base = _marker_problem("contact-wall-push", reaching(model, N_FRAMES, RATE_HZ, rng=np.random.default_rng(2), n_reaches=2), "")
    finger = _marker_track(base, "RFIN")
    x = float(finger[:, 0].max()) - DEPTH_M
    scene = Scene((HalfSpace("wall", np.array([x, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])),))
    return _with_scene(base, "contact-wall-push", scene,
                       f"built-in human, 2 right-arm reaches into a wall {DEPTH_M * 100:.0f} cm short of the "
                       f"farthest finger position, {N_FRAMES} frames")  # fmt: skip


def build_squat_chair() -> ProblemData:
    model = human()
    motion = squatting(model, N_FRAMES, RATE_HZ, rng=np.random.default_rng(3), n_squats=2)
    base = _marker_problem("contact-squat-chair", motion, "")
    assert base.q_truth is not None
    kin = Kinematics(model)
    contacts = Contacts(model, Environment(Scene(())), kin)
    pelvis = [i for i, p in enumerate(contacts.proxies) if p.body == "pelvis"]
    lowest = np.inf
    at = np.zeros(3)
    for q in base.q_truth:
        a, b = contacts.proxy_ends(q)
        for i in pelvis:
            for end in (a[i], b[i]):
                if end[1] - contacts.radii[i] < lowest:
                    lowest, at = float(end[1] - contacts.radii[i]), end
    seat_top = lowest + DEPTH_M
    size = np.array([0.4, seat_top, 0.45])
    # the seat reaches 5 cm in front of where the pelvis comes down and extends behind it (the
    # subject faces +x): clear of the legs while standing
    seat = Box("chair", np.array([at[0] + 0.05 - size[0] / 2, seat_top / 2, 0.0]), size, np.eye(3))
    return _with_scene(base, "contact-squat-chair", Scene((seat,)),
                       f"built-in human, 2 squats onto a chair seat (box) {DEPTH_M * 100:.0f} cm above the "
                       f"pelvis proxy's lowest point, {N_FRAMES} frames")  # fmt: skip


def build_floor_mesh() -> ProblemData:
    model = human()
    base = _marker_problem("contact-floor-mesh", walking(model, N_FRAMES, RATE_HZ, rng=np.random.default_rng(1)), "")
    assert base.trajectories is not None
    traj = base.trajectories
    low = MarkerTrajectories(traj.names, traj.times, traj.positions - [0.0, 0.02, 0.0], traj.source, traj.rate)
    frames = tuple(frame_data_from_markers(low.names, p) for p in low.positions)
    slab = trimesh.creation.box([8.0, 0.1, 8.0])
    slab.apply_translation([0.0, -0.05, 0.0])
    problem = replace(base, trajectories=low, frames=frames)
    return _with_scene(problem, "contact-floor-mesh", Scene((MeshObstacle("floor", slab),)),
                       f"built-in human walk, markers 2 cm too low, floor as a mesh slab, {N_FRAMES} frames")


def build_gait2392_box() -> ProblemData:
    base = build_gait2392()
    model = base.model
    kin = Kinematics(model)
    contacts = Contacts(model, Environment(Scene(())), kin)
    shank = next(i for i, p in enumerate(contacts.proxies) if p.body == "tibia_r")
    # where the shank passes at mid-trial, from a first solve (the data have no ground truth)
    from casmocap.reconstruct import TrialReconstructor

    mid = min(base.n_frames // 2, CONTACT_FRAME)
    assert base.trajectories is not None
    t_mid = float(base.times[mid])
    rec = TrialReconstructor(model, base.hierarchy).run(base.trajectories, start=t_mid - 0.05, end=t_mid)
    a, b = contacts.proxy_ends(rec.q[-1])
    centre = (a[shank] + b[shank]) / 2
    lateral = np.array([0.0, 0.0, 1.0])  # +z is the subject's right in OpenSim's frames
    side = 0.12
    box = Box("box", centre + lateral * (contacts.radii[shank] + side / 2 - 0.02), np.full(3, side), np.eye(3))
    return _with_scene(base, "contact-gait2392-box", Scene((box,)),
                       "OpenSim Gait2392 subject01 walk 0.5-2.5 s; a 12 cm box 2 cm into the right shank's "
                       "default proxy at frame 10")


def build_gait2392_mesh_box() -> ProblemData:
    problem = build_gait2392_box()
    assert isinstance(problem.environment, Environment)
    (box,) = problem.environment.scene.obstacles
    assert isinstance(box, Box)
    mesh = trimesh.creation.box(box.size)
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = box.rotation, box.center
    mesh.apply_transform(transform)
    return _with_scene(problem, "contact-gait2392-mesh-box", Scene((MeshObstacle("box", mesh),)),
                       "the Gait2392 box walk with the box as a 12-triangle mesh")


PROBLEMS = (
    Problem("contact-reach-table", "human reaches up under a table (mesh)", build_reach_table),
    Problem("contact-wall-push", "human hand pushed into a wall (half-space)", build_wall_push),
    Problem("contact-squat-chair", "human squats onto a chair seat (box)", build_squat_chair),
    Problem("contact-floor-mesh", "human walk 2 cm into a floor mesh", build_floor_mesh),
    Problem("contact-gait2392-box", "Gait2392 walk with a box at the right shank", build_gait2392_box),
    Problem("contact-gait2392-mesh-box", "the same box as a mesh", build_gait2392_mesh_box),
)
