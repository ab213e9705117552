"""The five shipped procedural scenes run headless with tiny sizes and produce the
drawables they promise."""

from __future__ import annotations

import numpy as np
import pytest

from sim.procedural import Emitter


def _emitter(shot, name):
    return next(v for v in shot.visuals if isinstance(v, Emitter) and v.name == name)


def test_fireworks_scene_bursts_into_sparks(run_scene):
    shot = run_scene("fireworks", frames=45, overrides=[
        "emitters[1].capacity=3000", "emitters[1].burst_count=40", "sim.substeps=1",
        "emitters[0].speed=8.0"])
    rockets, sparks = _emitter(shot, "rockets"), _emitter(shot, "sparks")
    st = shot.simulator.state
    assert rockets.counters(st)[0] > 0 and sparks.counters(st)[0] > 0
    assert sparks.counters(st)[0] % 40 == 0 and sparks.overflow(st) == 0
    f = shot.frame()
    names = {p.name for p in f.points}
    assert names == {"rockets", "sparks"}
    ps = [p for p in f.points if p.name == "sparks"][0]
    assert ps.ids is not None and ps.opacity is not None and ps.count == 3000


def test_fountain_scene(run_scene):
    shot = run_scene("fountain", frames=3, overrides=["emitters[0].capacity=500",
                                                      "emitters[0].rate=3000"])
    em = _emitter(shot, "water")
    assert em.counters(shot.simulator.state) == (300, 0)


def test_flock_scene_draws_birds_along_their_velocity(run_scene):
    shot = run_scene("flock", frames=2, overrides=["flock.count=200"])
    f = shot.frame()
    birds = [m for m in f.meshes if m.name == "flock"]
    assert len(birds) == 1 and birds[0].instances.shape[0] == 200
    st = shot.simulator.state
    x, v = st.particle_x.numpy(), st.particle_v.numpy()
    assert np.linalg.norm(v, axis=1).max() < 5.5
    M = birds[0].instances.numpy().reshape(-1, 4, 4)
    np.testing.assert_allclose(M[:, :3, 3], x, atol=1e-6)  # each bird sits on its agent
    fwd = M[:, :3, 1] / np.linalg.norm(M[:, :3, 1], axis=1, keepdims=True)
    np.testing.assert_allclose(fwd, v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(M[:, :3, 1], axis=1), 0.3, rtol=1e-5)
    assert np.all(np.linalg.det(M[:, :3, :3]) > 0)  # right-handed: no mirrored birds


def test_flock_points_option(run_scene):
    shot = run_scene("flock", frames=1, overrides=["flock.count=50", "flock.draw=points"])
    assert shot.frame().points[0].size == 50


def test_forest_scene_instances_branches_over_the_terrain(run_scene):
    shot = run_scene("forest", frames=2, overrides=[
        "terrain.resolution=17", "lsystems[0].count=3", "lsystems[0].iterations=2",
        "lsystems[0].variants=2"])
    f = shot.frame()
    branch = [m for m in f.meshes if m.name == "tree_branch"]
    assert len(branch) == 1 and branch[0].instances.shape[0] > 10
    assert any(m.name == "terrain" for m in f.meshes)
    assert f.graph is not None and len(f.graph.names) == len(f.graph.parents)
    # trees stand on the terrain: every tree root is at the terrain height
    g, terr = shot.extras["procedural_graph"], shot.extras["procedural_terrain"]
    for i in g.roots:
        if g.names[i].startswith("tree"):
            x, y, z = g.translate[i]
            assert abs(y - terr.height(x, z)) < 1e-6
    # the camera node is animated: the eye moves between frames
    e0 = np.asarray(f.camera.eye)
    shot.simulator.step_frame()
    assert np.linalg.norm(np.asarray(shot.frame().camera.eye) - e0) > 1e-3


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text("version = 1\n" + text)
    return p


def test_mesh_emitter_on_the_terrain_surface(tmp_path):
    import render

    p = _write(tmp_path, """
[sim]
gravity = [0.0, 0.0, 0.0]
[terrain]
method = "diamond_square"
resolution = 17
size = 8.0
amplitude = 1.0
collide = false
[[emitters]]
name = "mist"
shape = "mesh"
mesh = "terrain"
rate = 300.0
capacity = 50
speed = 0.0
subframe = false
""")
    shot = render.load(p, device="cpu")
    em = _emitter(shot, "mist")
    terr = shot.extras["procedural_terrain"]
    shot.simulator.step_frame()
    x = shot.simulator.state.particle_x.numpy()[em.start:em.start + em.capacity]
    assert shot.simulator.state.particle_alive.numpy()[em.start:em.start + 10].all()
    # points on a triangle lie on the bilinear patch's diagonal split, within its sag
    np.testing.assert_allclose(x[:10, 1], terr.height(x[:10, 0], x[:10, 2]), atol=0.15)
    assert np.all(np.abs(x[:10, [0, 2]]) <= 4.0 + 1e-5)


def test_light_and_camera_nodes_follow_their_channels(tmp_path):
    import render

    p = _write(tmp_path, """
[sim]
fps = 10
[[lights]]
type = "point"
name = "lamp"
[[nodes]]
name = "lamp_node"
light = "lamp"
translate = [0.0, 2.0, 0.0]
[[nodes]]
name = "eye"
translate = [0.0, 1.0, 6.0]
look_at = [0.0, 1.0, 0.0]
[graph]
camera = "eye"
camera_fov = 30
[[channels]]
node = "lamp_node"
property = "translate.x"
times = [0.0, 1.0]
values = [0.0, 5.0]
""")
    shot = render.load(p, device="cpu")
    look_lamp = next(li for li in shot.look.lights if li.name == "lamp")
    look_pos = tuple(look_lamp.position)
    shot.simulator.run(2)
    f2 = shot.frame()
    shot.simulator.run(2)
    f = shot.frame()
    lamp = next(li for li in f.lights if li.name == "lamp")
    np.testing.assert_allclose(lamp.position, [2.0, 2.0, 0.0], atol=1e-9)
    # each Frame keeps its own pose (x = 5 t) and the shot's look is never mutated
    lamp2 = next(li for li in f2.lights if li.name == "lamp")
    np.testing.assert_allclose(lamp2.position, [1.0, 2.0, 0.0], atol=1e-9)
    assert f.lights is not f2.lights and f.lights is not shot.look.lights
    assert shot.look.lights[0] is look_lamp and tuple(look_lamp.position) == look_pos
    assert len(f.lights) == len(shot.look.lights) == 1
    np.testing.assert_allclose(f.camera.eye, [0.0, 1.0, 6.0], atol=1e-9)
    np.testing.assert_allclose(f.camera.target, [0.0, 1.0, 5.0], atol=1e-9)
    assert f.camera.fov_y == pytest.approx(np.radians(30.0))


@pytest.mark.parametrize("text,key", [
    ('[[nodes]]\nname = "a"\nparent = "nobody"\n', r"nodes\[0\]\.parent"),
    ('[[nodes]]\nname = "a"\nprototype = "ghost"\n', r"nodes\[0\]\.prototype"),
    ('[[nodes]]\nname = "a"\n[[channels]]\nnode = "a"\nproperty = "translate"\n'
     'times = [0.0, 1.0]\nvalues = [[0.0, 0.0, 0.0]]\n', r"channels\[0\]\.values"),
    ('[[nodes]]\nname = "a"\n[[channels]]\nnode = "a"\nproperty = "spin"\n'
     'times = [0.0]\nvalues = [1.0]\n', r"channels\[0\]"),
    ('[[lsystems]]\naxiom = "X"\nrules = { X = "+X" }\n', r"lsystems\[0\]\.axiom"),
    ('[graph]\ncamera = "nope"\n', r"graph\.camera"),
    ('[flock]\nmin_speed = 5.0\nmax_speed = 2.0\n', r"flock\.min_speed"),
    ('[car]\npath = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]\n', r"car\.path"),
])
def test_bad_procedural_sections_name_the_key(tmp_path, text, key):
    import render
    from render.scene import SceneError

    with pytest.raises(SceneError, match=key):
        render.load(_write(tmp_path, text), device="cpu")


def test_emitter_follows_its_scene_graph_node(tmp_path):
    import render

    p = _write(tmp_path, """
[sim]
fps = 10
gravity = [0.0, 0.0, 0.0]
[[nodes]]
name = "cart"
rotate = [0.0, 1.0, 0.0, 90.0]
[[channels]]
node = "cart"
property = "translate.x"
times = [0.0, 1.0]
values = [0.0, 10.0]
[[emitters]]
name = "puff"
node = "cart"
center = [1.0, 0.5, 0.0]
axis = [1.0, 0.0, 0.0]
spread = 0.0
rate = 10.0
capacity = 20
speed = 0.0
subframe = false
""")
    shot = render.load(p, device="cpu")
    em = _emitter(shot, "puff")
    shot.simulator.run(5)  # one birth per frame, at the node's pose at each frame start
    st = shot.simulator.state
    sl = slice(em.start, em.start + 5)
    order = np.argsort(st.extra["particle_id"].numpy()[sl])
    x = st.particle_x.numpy()[sl][order]
    # local (1, 0.5, 0) under a 90 deg yaw is (0, 0.5, -1); the node moves 1 m per frame
    want = np.array([[k * 1.0, 0.5, -1.0] for k in range(5)])
    np.testing.assert_allclose(x, want, atol=1e-5)
    v_axis = np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(em.params.axis, v_axis, atol=1e-9)


def test_forest_leaves_are_a_second_symbol(run_scene):
    shot = run_scene("forest", frames=1, overrides=[
        "terrain.resolution=17", "lsystems[0].count=2", "lsystems[0].iterations=2",
        "lsystems[0].variants=1", "lsystems[0].leaf_size=0.3"])
    f = shot.frame()
    leaves = [m for m in f.meshes if m.name == "tree_leaf"]
    g = shot.extras["procedural_graph"]
    assert len(leaves) == 1 and leaves[0].instances.shape[0] == len(g.instances[
        g.prototype_index("tree_leaf")]) > 0


def test_frame_graph_world_is_an_owned_lazy_snapshot(tmp_path):
    """SceneGraphRef.world is copied on the device per graph update and read to the host
    only on demand; a Frame keeps its own pose after later steps (on the CPU the graph's
    world array is a live view that the next update overwrites)."""
    import render

    p = _write(tmp_path, """
[sim]
fps = 10
[graph]
prototypes = [{name = "block", shape = "cube"}]
[[nodes]]
name = "base"
translate = [0.0, 1.0, 0.0]
[[nodes]]
name = "mover"
parent = "base"
prototype = "block"
[[channels]]
node = "mover"
property = "translate.x"
times = [0.0, 1.0]
values = [0.0, 5.0]
""")
    shot = render.load(p, device="cpu")
    g = shot.extras["procedural_graph"]
    shot.simulator.run(2)
    f = shot.frame()
    w = f.graph.world
    assert w._host is None  # nothing read to the host yet
    assert shot.frame().graph.world is w  # same graph version: no second copy
    W1 = g.world_reference()
    shot.simulator.run(2)
    f2 = shot.frame()
    assert f2.graph.world is not w
    np.testing.assert_allclose(np.asarray(w, np.float64), W1, atol=1e-6)
    np.testing.assert_allclose(np.asarray(w)[1][:3, 3], [1.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(f2.graph.world)[1][:3, 3], [2.0, 1.0, 0.0], atol=1e-6)
    assert np.asarray(w).shape == (2, 4, 4) and len(w) == 2
