"""Boids: each rule measured with the other rules off; collider avoidance; determinism."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.procedural import Boids, BoidsConfig, order_parameter


def _flock(x, v, cfg, *, frames, drag=0.0, colliders=(), device="cpu"):
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    if drag:
        b.add_drag(linear=drag)
    for c in colliders:
        c(b)
    Boids(b, x, v, cfg, mass=1.0)
    s = sim.Simulator(b.finalize(device), fps=30, substeps=2)
    s.run(frames)
    return s.state.particle_x.numpy(), s.state.particle_v.numpy()


def _min_dist(x):
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    return d[np.triu_indices(len(x), 1)].min()


def _off(**kw):
    base = dict(separation=0.0, alignment=0.0, cohesion=0.0, min_speed=0.0, max_speed=50.0,
                avoid=0.0)
    base.update(kw)
    return BoidsConfig(**base)


def test_separation_keeps_agents_apart_from_a_crowded_start(device):
    rng = np.random.default_rng(0)
    x = rng.random((150, 3)) * 0.8
    assert _min_dist(x) < 0.05
    cfg = _off(radius=0.3, separation_radius=0.3, separation=30.0, max_speed=3.0)
    xe, _ = _flock(x, np.zeros((150, 3)), cfg, frames=60, drag=1.0, device=device)
    assert _min_dist(xe) > 0.3 * 0.95


def test_alignment_raises_the_order_parameter(device):
    rng = np.random.default_rng(1)
    x = rng.random((200, 3)) * 2.0
    v = rng.normal(size=(200, 3))
    before = order_parameter(v)
    _, ve = _flock(x, v, _off(radius=1.5, alignment=2.0), frames=45, device=device)
    assert before < 0.2 and order_parameter(ve) > before + 0.4
    # with every rule off nothing changes the headings
    _, v0 = _flock(x, v, _off(radius=1.0), frames=30, device=device)
    assert abs(order_parameter(v0) - before) < 1e-5


def test_cohesion_shrinks_a_scattered_group(device):
    rng = np.random.default_rng(2)
    x = rng.random((200, 3)) * 4.0
    rg = lambda p: np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())  # noqa: E731
    xe, _ = _flock(x, np.zeros((200, 3)), _off(radius=3.0, cohesion=1.0), frames=30, drag=0.5,
                   device=device)
    assert rg(xe) < 0.8 * rg(x)
    np.testing.assert_allclose(xe.mean(0), x.mean(0), atol=0.05)  # internal: centroid stays


def test_speed_band_and_sphere_avoidance(device):
    rng = np.random.default_rng(3)
    n = 100
    x = np.stack([rng.uniform(-6, -4, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n)], 1)
    v = np.tile([3.0, 0.0, 0.0], (n, 1))  # heading straight at the sphere
    cfg = _off(radius=0.5, min_speed=2.0, max_speed=3.0, avoid=60.0, avoid_distance=1.5)
    vs = []
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_sphere_collider((0.0, 0.0, 0.0), 1.0)
    Boids(b, x, v, cfg)
    s = sim.Simulator(b.finalize(device), fps=30, substeps=4)
    closest = np.inf
    for _ in range(90):
        s.step_frame()
        p = s.state.particle_x.numpy()
        closest = min(closest, np.linalg.norm(p, axis=1).min())
        vs.append(np.linalg.norm(s.state.particle_v.numpy(), axis=1))
    assert closest > 1.1  # steered around: never touched (contact is at 1.05)
    sp = np.concatenate(vs[60:])  # after the sphere: back inside the speed band
    assert np.percentile(sp, 1) > 1.8 and np.percentile(sp, 99) < 3.2
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))  # control: avoidance off
    b.add_sphere_collider((0.0, 0.0, 0.0), 1.0)
    Boids(b, x, v, _off(radius=0.5, min_speed=2.0, max_speed=3.0))
    s = sim.Simulator(b.finalize(device), fps=30, substeps=4)
    hits = 0
    for _ in range(60):
        s.step_frame()
        hits += int((np.linalg.norm(s.state.particle_x.numpy(), axis=1) < 1.0 + 0.05 + 1e-3).sum())
    assert hits > 0  # without steering they reach the sphere's surface


def test_boids_are_deterministic_on_the_cpu(device):
    rng = np.random.default_rng(4)
    x, v = rng.random((300, 3)) * 3, rng.normal(size=(300, 3))
    cfg = BoidsConfig(radius=0.8, separation_radius=0.3)
    a = _flock(x, v, cfg, frames=5, device=device)
    b = _flock(x, v, cfg, frames=5, device=device)
    np.testing.assert_array_equal(a[0], b[0])


def test_other_particles_in_the_model_change_nothing(device):
    """The flock's grid holds its own slice only: particles before and after the flock
    (placed among the agents, at rest, dead and alive) neither steer it nor get forces,
    and the agents move exactly as a flock alone does (same flock-local grid order)."""
    rng = np.random.default_rng(6)
    x, v = rng.random((120, 3)) * 2.0, rng.normal(size=(120, 3))
    cfg = BoidsConfig(radius=0.6, separation_radius=0.3)
    alone = _flock(x, v, cfg, frames=6, device=device)
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    before = b.add_particles(rng.random((200, 3)) * 2.0)
    flock = Boids(b, x, v, cfg, mass=1.0)
    after = b.add_particles(rng.random((80, 3)) * 2.0, alive=False)
    b.add_particles(rng.random((50, 3)) * 2.0)
    assert flock.start == 200 and len(before) == 200 and len(after) == 80
    s = sim.Simulator(b.finalize(device), fps=30, substeps=2)
    x0 = s.state.particle_x.numpy().copy()
    s.run(6)
    xs, vs = s.state.particle_x.numpy(), s.state.particle_v.numpy()
    sl = slice(flock.start, flock.start + flock.count)
    np.testing.assert_array_equal(xs[sl], alone[0])
    np.testing.assert_array_equal(vs[sl], alone[1])
    others = np.r_[0:200, 320:450]
    np.testing.assert_array_equal(xs[others], x0[others])  # no force reached them
    assert np.all(vs[others] == 0.0)


@pytest.mark.gpu
def test_cuda_boids_match_the_cpu(cuda_device):
    """Same neighbour order on both devices (stable grid sort, no atomics): trajectories
    agree to float rounding over a short run (tolerance 1e-3 m after 10 frames)."""
    rng = np.random.default_rng(5)
    x, v = rng.random((2000, 3)) * 6, rng.normal(size=(2000, 3))
    cfg = BoidsConfig(radius=0.8, separation_radius=0.3)
    a = _flock(x, v, cfg, frames=10, device="cpu")
    b = _flock(x, v, cfg, frames=10, device=cuda_device)
    np.testing.assert_allclose(a[0], b[0], atol=1e-3)
