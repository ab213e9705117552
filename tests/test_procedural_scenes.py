"""The five shipped procedural scenes run headless with tiny sizes and produce the
drawables they promise."""

from __future__ import annotations

import numpy as np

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


def test_flock_scene(run_scene):
    shot = run_scene("flock", frames=2, overrides=["flock.count=200"])
    f = shot.frame()
    assert f.points[0].size == 200
    v = np.linalg.norm(shot.simulator.state.particle_v.numpy(), axis=1)
    assert v.max() < 5.5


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
