"""Shipped spring scenes run headless with no NaN; the schema rejects bad input with the key
path; the adapter gives meshes whose points alias the state and whose normals are fresh."""

import numpy as np
import pytest

import render

SCENES = {
    "cloth_drape": ["cloth[0].resolution=[6, 6]"],
    "flag": ["cloth[0].resolution=[6, 4]"],
    "pendulum_chain": ["rope[0].segments=4", "rope[1].segments=4", "rope[2].segments=4",
                       "rope[3].segments=4"],
    "jelly": ["lattice[0].resolution=[3, 3, 3]", "lattice[1].resolution=[2, 2, 2]"],
    "pond_waves": ["waves.resolution=12"],
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_runs(run_scene, name):
    shot = run_scene(f"scenes/{name}.toml", frames=3, overrides=SCENES[name])
    x = shot.simulator.state.particle_x.numpy()
    x0 = shot.model.particle_x0.numpy()
    assert not np.allclose(x, x0), "nothing moved"
    frame = shot.frame()
    assert frame.meshes or frame.lines


def test_cloth_mesh_aliases_state_and_normals_follow(run_scene):
    shot = run_scene("scenes/cloth_drape.toml", frames=1, overrides=SCENES["cloth_drape"])
    f = shot.frame()
    (mesh,) = [m for m in f.meshes if m.name == "cloth"]
    st = shot.simulator.state
    assert mesh.points.ptr == st.particle_x.ptr and mesh.deforming
    assert mesh.indices.shape[0] == 3 * 2 * 5 * 5 and mesh.uvs.shape[0] == 36
    n = mesh.normals.numpy()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(n[:, 1] > 0.99)  # still flat, front face up
    shot.simulator.run(20)  # draped: normals tilt, recomputed by the next frame()
    n2 = shot.frame().meshes[0].normals.numpy()
    assert n2[:, 1].min() < 0.9


def test_rope_lines_and_particles(run_scene):
    shot = run_scene("scenes/pendulum_chain.toml", frames=1, overrides=SCENES["pendulum_chain"])
    f = shot.frame()
    assert len(f.lines) == 4 and all(li.indices.shape[0] == 8 for li in f.lines)
    assert {p.count for p in f.points} == {5}


@pytest.mark.parametrize("override, key", [
    ("cloth[0].resolution=[1, 5]", "cloth"),
    ("cloth[0].pin_edge=top", "cloth"),
    ("cloth[0].bogus=1", "cloth"),
    ("cloth[0].material=nope", "cloth[0].material"),
    ("cloth[0].edge_v=[2.0, 0.0, 0.0]", "cloth[0].edge_v"),
])
def test_schema_errors_name_the_key(override, key):
    with pytest.raises(render.SceneError) as exc:
        render.load("scenes/cloth_drape.toml", overrides=[override], device="cpu")
    assert key in str(exc.value)


def test_spring_solver_needs_a_spring_solver():
    with pytest.raises(render.SceneError, match="spring_solver"):
        render.load("scenes/cloth_drape.toml", overrides=["sim.solver=particles"], device="cpu")


def test_flag_auto_substeps_keep_it_stable(run_scene):
    shot = run_scene("scenes/flag.toml", frames=2, overrides=SCENES["flag"])
    solver = shot.simulator.solver
    assert solver.inner_steps(shot.simulator.dt) > 1
    assert solver.max_dt < solver.springs.stable_dt(shot.model)
