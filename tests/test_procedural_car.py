"""Car: rolling without slipping, checked from the outside by finite differences of each
wheel's world matrix along a curved path; the shipped car scene's Frame."""

from __future__ import annotations

import numpy as np
import pytest

from sim.procedural import CarRig, CurvePath, SceneGraph
from sim.procedural.scenegraph import Prototype, quat_from_axis_angle


def _car(points, closed=True, speed=4.0, radius=0.35):
    g = SceneGraph()
    g.add_prototype(Prototype("wheel", "cylinder"))
    g.add_prototype(Prototype("chassis", "cube"))
    rig = CarRig(g, CurvePath(points, closed=closed), speed=speed, wheel_radius=radius)
    g.add_driver(rig)
    return g, rig


def _contact_velocity(g, rig, node, t, h=1e-4):
    """Velocity of the material point of the wheel that touches the ground at time t."""
    W = g.world_at(t)[node]
    contact = W[:3, 3] - np.array([0.0, rig.radius, 0.0])  # lowest point of the hub circle
    local = np.linalg.solve(W, np.r_[contact, 1.0])
    return ((g.world_at(t + h)[node] @ local) - (g.world_at(t - h)[node] @ local))[:3] / (2 * h)


def test_contact_points_are_at_rest_along_a_curved_path():
    a = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    pts = np.stack([9 * np.cos(a), 0 * a, 5 * np.sin(a) + np.sin(3 * a)], 1)  # wiggly loop
    g, rig = _car(pts, speed=4.0)
    worst = 0.0
    hub_speeds = []
    for frame in range(0, 240, 3):  # 8 s at 30 fps: more than one lap (L ~ 46 m)
        t = frame / 30.0
        for node in rig.geom_nodes:
            worst = max(worst, np.linalg.norm(_contact_velocity(g, rig, node, t)))
            W0, W1 = g.world_at(t - 1e-4)[node], g.world_at(t + 1e-4)[node]
            hub_speeds.append(np.linalg.norm(W1[:3, 3] - W0[:3, 3]) / 2e-4)
    assert min(hub_speeds) > 1.0 and max(hub_speeds) < 12.0  # the hubs really move
    assert max(hub_speeds) - min(hub_speeds) > 0.3  # inner and outer wheels differ
    assert worst < 0.01 * 4.0, f"contact point slips at {worst:.4f} m/s"


def test_spin_equals_distance_over_radius_on_a_straight_road():
    g, rig = _car([[0, 0, 0], [50, 0, 0]], closed=False, speed=2.0, radius=0.5)
    g.pose(3.0)  # 6 m travelled: spin = -12 rad about the axle
    q = g.orient[rig.spin_nodes[0]]
    want = quat_from_axis_angle((0, 0, 1), -12.0)
    assert min(np.abs(q - want).max(), np.abs(q + want).max()) < 1e-6
    for st in rig.steer_nodes:
        np.testing.assert_allclose(g.orient[st], [0, 0, 0, 1], atol=1e-9)  # no steering


def test_kernel_world_matrices_match_the_traversal_for_the_car(device):
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    g, rig = _car(np.stack([6 * np.cos(a), 0 * a, 4 * np.sin(a)], 1))
    g.finalize(device=device)
    for t in (0.0, 1.3, 4.7):
        g.pose(t)
        g.update()
        np.testing.assert_allclose(g.world_numpy(), g.world_reference(), atol=2e-5)
    assert g.instance_matrices("wheel").shape[0] == 4  # one symbol, four instances


def test_car_scene_frame_has_hierarchy_and_instanced_wheels(run_scene):
    shot = run_scene("car", frames=2)
    f = shot.frame()
    assert f.graph is not None and "car_wheel_fl_geom" in f.graph.names
    wheels = [m for m in f.meshes if m.name == "wheel"]
    assert len(wheels) == 1 and wheels[0].instances.shape[0] == 4
    g = shot.extras["procedural_graph"]
    rig = shot.extras["procedural_car"]
    t = shot.simulator.time
    for node in rig.geom_nodes:
        assert np.linalg.norm(_contact_velocity(g, rig, node, t)) < 0.04
    cam = f.camera
    assert np.linalg.norm(np.subtract(cam.target, cam.eye)) > 0  # the camera node is used


def test_follow_camera_rides_behind_the_chassis(tmp_path):
    import render

    p = tmp_path / "c.toml"
    p.write_text("version = 1\n[car]\nfollow_camera = true\ncamera_offset = [-6.0, 2.0, 0.0]\n"
                 "draw_path = false\n")
    shot = render.load(p, device="cpu")
    shot.simulator.run(3)
    g, rig = shot.extras["procedural_graph"], shot.extras["procedural_car"]
    W = g.world_of(rig.chassis)
    cam = shot.frame().camera
    np.testing.assert_allclose(cam.eye, (W @ [-6.0, 2.0, 0.0, 1.0])[:3], atol=1e-9)
    d = np.subtract(cam.target, cam.eye)
    to_car = W[:3, 3] - np.asarray(cam.eye)
    np.testing.assert_allclose(d, to_car / np.linalg.norm(to_car), atol=1e-9)


def test_accelerating_car_still_rolls_without_slipping():
    a = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    g = SceneGraph()
    path = CurvePath(np.stack([8 * np.cos(a), 0 * a, 5 * np.sin(a)], 1))
    rig = CarRig(g, path, wheel_radius=0.35, speed_profile=([0.0, 2.0, 4.0], [0.0, 6.0, 2.0]),
                 wheel_prototype=None, body_prototype=None)
    g.add_driver(rig)
    # distance = exact integral of the piecewise-linear speed: 6 m by t = 2, 14 m by t = 4
    assert rig.arc_length(1.0) == pytest.approx(1.5)
    assert rig.arc_length(2.0) == pytest.approx(6.0)
    assert rig.arc_length(4.0) == pytest.approx(14.0)
    assert rig.arc_length(5.0) == pytest.approx(16.0)
    for t in np.linspace(0.2, 5.0, 17):
        speed = np.interp(t, [0.0, 2.0, 4.0], [0.0, 6.0, 2.0])
        for node in rig.geom_nodes:
            assert np.linalg.norm(_contact_velocity(g, rig, node, t)) < 0.01 * max(speed, 1.0)


def test_forward_motion_from_the_wheel_spin_rate():
    g = SceneGraph()
    rig = CarRig(g, CurvePath([[0, 0, 0], [100, 0, 0]], closed=False), wheel_radius=0.5,
                 wheel_spin_rate=8.0, wheel_prototype=None, body_prototype=None)  # 4 m/s
    g.add_driver(rig)
    x0 = g.world_at(1.0)[rig.chassis][:3, 3]
    x1 = g.world_at(2.0)[rig.chassis][:3, 3]
    np.testing.assert_allclose(x1 - x0, [4.0, 0.0, 0.0], atol=1e-9)
