"""The shipped pair-force scenes run headless at tiny sizes; scene-file errors are clear."""

from __future__ import annotations

import numpy as np
import pytest

import render
from render.scene import SceneError
from sim.pairs import Coulomb, Gravitation, HarmonicTrap, LennardJones


def test_galaxy_collision_scene(run_scene):
    shot = run_scene("galaxy_collision", frames=2,
                     overrides=["plummer[0].count=200", "plummer[1].count=150"])
    m = shot.model
    assert m.particle_count == 350
    (g,) = [f for f in m.forces if isinstance(f, Gravitation)]
    assert g.method == "tree" and g.theta == 0.5
    d = shot.simulator.diagnostics()
    assert d["potential"] < 0 and d["kinetic"] > 0
    # two galaxies approach each other: total momentum ~ 0 (equal masses, opposite v)
    assert abs(d["momentum_x"]) < 1e-3
    names = {dr.name for dr in shot.frame().points}
    assert {"galaxy_a", "galaxy_b"} <= names


def test_lennard_jones_crystal_scene(run_scene):
    shot = run_scene("lennard_jones_crystal", frames=2,
                     overrides=["particles[0].size=[3.36, 3.36, 3.36]"])
    assert shot.model.particle_count == 64
    (lj,) = [f for f in shot.model.forces if isinstance(f, LennardJones)]
    assert lj.method == "grid"
    assert shot.simulator.diagnostics()["potential"] < 0  # bound liquid


def test_coulomb_crystal_scene(run_scene):
    shot = run_scene("coulomb_crystal", frames=2, overrides=["particles[0].count=40"])
    kinds = {type(f) for f in shot.model.forces}
    assert {Coulomb, HarmonicTrap} <= kinds
    q = shot.model.attributes["charge"].numpy()
    assert np.all(q == 1.0)
    (ps,) = [dr for dr in shot.frame().points if dr.name == "ions"]
    assert "charge" in ps.attributes
    assert shot.simulator.diagnostics()["potential"] > 0


@pytest.mark.parametrize("override, key", [
    (["pairs[0].epsilon=1.0"], "pairs"),
    (["pairs[0].method=grid"], "pairs"),
    (["pairs[0].type=plasma"], "pairs"),
])
def test_bad_pairs_keys_name_the_key(override, key):
    with pytest.raises(SceneError) as exc:
        render.load("galaxy_collision", overrides=override, device="cpu", frames=1)
    assert key in str(exc.value)


def test_coulomb_without_charges_is_an_error(tmp_path):
    text = render.scene.resolve_scene_path("coulomb_crystal").read_text()
    text = text.replace('[[charges]]\ngroup = "ions"\ncharge = 1.0\n', "")
    p = tmp_path / "nocharge.toml"
    p.write_text(text)
    with pytest.raises(SceneError, match="charges"):
        render.load(p, overrides=["particles[0].count=10"], device="cpu", frames=1)
    p.write_text(text.replace("[[pairs]]", '[[charges]]\ngroup = "electrons"\ncharge = -1.0\n\n[[pairs]]'))
    with pytest.raises(SceneError, match="electrons"):
        render.load(p, overrides=["particles[0].count=10"], device="cpu", frames=1)
