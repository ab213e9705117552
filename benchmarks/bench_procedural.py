"""Procedural animation: emission + retirement through a 10^6 pool, boids steps, and the
scene graph's world-matrix update (Warp kernel vs the Python stack traversal).

Each row carries its same-run comparison: a NumPy implementation of the same emitter
frame (prefix-sum slots, aging), an all-pairs NumPy boids step where that is affordable,
and the textbook preorder traversal in Python for the scene graph.
"""

from __future__ import annotations

import numpy as np

import sim
from sim.procedural import Boids, BoidsConfig, Emitter, EmitterConfig, random_tree

from .runner import Bench, benchmark


# -- emitters ------------------------------------------------------------------------------
def _numpy_emitter_frame(alive, age, life, x, v, rng, n_new, dt):
    """The same frame in NumPy: births into free slots by prefix sum, then aging."""
    free = alive == 0
    rank = np.cumsum(free) - free
    take = free & (rank < n_new)
    k = int(take.sum())
    d = rng.normal(size=(k, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x[take] = 0.0
    v[take] = d * 3.0
    age[take] = 0.0
    life[take] = 0.1
    alive[take] = 1
    on = alive == 1
    age[on] += dt
    dead = on & (age > life)
    alive[dead] = 0
    return k + int(dead.sum())


@benchmark("procedural")
def bench_emitters(b: Bench) -> None:
    fps = 30.0
    dt = 1.0 / fps
    lifetime = 0.1  # 3 frames: about a third of the pool is born and retired every frame
    for cap in b.sizes([10**6] if b.device.is_cuda else [10**5, 10**6], smoke=[2000]):
        builder = sim.ModelBuilder()
        rate = 0.3 * cap * fps
        em = Emitter(builder, EmitterConfig(shape="sphere", radius=1.0, rate=rate, capacity=cap,
                                            lifetime=lifetime, speed=3.0, spread=180.0, seed=1))
        model = builder.finalize(b.device)
        state = model.state()
        clock = [0.0]

        def frame():
            em.pre_frame(model, state, clock[0], dt)
            em.post_frame(model, state, clock[0] + dt)
            clock[0] += dt

        for _ in range(6):  # reach the steady state
            frame()
        t = b.time(frame, inner=5)
        per_frame = 2 * int(rate * dt)  # born + retired in steady state
        alive = np.zeros(cap, np.int32)
        age = np.zeros(cap, np.float32)
        life = np.zeros(cap, np.float32)
        x = np.zeros((cap, 3), np.float32)
        v = np.zeros((cap, 3), np.float32)
        rng = np.random.default_rng(0)
        ref = b.time_host(lambda: _numpy_emitter_frame(alive, age, life, x, v, rng,
                                                       int(rate * dt), dt),
                          repeat=3 if cap >= 10**6 else None)
        b.add("emit + retire (frame)", n=cap, timing=t, work=per_frame / 1e6,
              unit="M particles/s", baseline="numpy", baseline_timing=ref,
              overflow=float(em.overflow(state)))


# -- boids ---------------------------------------------------------------------------------
def _numpy_boids_accel(x, v, cfg: BoidsConfig):
    """All-pairs NumPy reference of the three rules (chunked rows), O(n^2)."""
    n = len(x)
    acc = np.zeros_like(x)
    for s in range(0, n, 1024):
        d = x[s:s + 1024, None, :] - x[None, :, :]
        dist = np.linalg.norm(d, axis=2)
        np.fill_diagonal(dist[:, s:s + 1024], np.inf)
        near = dist < cfg.radius
        cnt = np.maximum(near.sum(1, keepdims=True), 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            sep_w = np.where(dist < cfg.separation_radius,
                             (cfg.separation_radius - dist) / (dist * cfg.separation_radius), 0.0)
        sep = (d * sep_w[..., None]).sum(1)
        ali = (near[..., None] * v[None]).sum(1) / cnt - v[s:s + 1024]
        coh = (near[..., None] * x[None]).sum(1) / cnt - x[s:s + 1024]
        acc[s:s + 1024] = cfg.separation * sep + cfg.alignment * ali + cfg.cohesion * coh
    return acc


@benchmark("procedural")
def bench_boids(b: Bench) -> None:
    sizes = b.sizes([10**4, 10**5, 10**6] if b.device.is_cuda else [10**4, 10**5], smoke=[500])
    for n in sizes:
        rng = np.random.default_rng(0)
        side = (n / 2.0) ** (1.0 / 3.0)  # ~2 agents per unit volume: ~8 neighbours in r = 1
        x = rng.random((n, 3)) * side
        v = rng.normal(size=(n, 3))
        cfg = BoidsConfig(radius=1.0, separation_radius=0.5)
        builder = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        Boids(builder, x, v, cfg)
        model = builder.finalize(b.device)
        solver = sim.SolverParticles(model)
        pair = [model.state(), None]
        pair[1] = model.state(share_with=pair[0])

        def step():
            solver.step(pair[0], pair[1], 1.0 / 60.0)
            pair.reverse()

        t = b.time(step, inner=5)
        ref = None
        if n <= 10**4:
            xf, vf = x.astype(np.float64), v.astype(np.float64)
            ref = b.time_host(lambda: _numpy_boids_accel(xf, vf, cfg), repeat=2, warmup=0)
        b.add("boids step (grid)", n=n, timing=t, work=n / 1e6, unit="M agents/s",
              baseline="numpy all-pairs" if ref else None, baseline_timing=ref,
              steps_per_s=1.0 / t.median)


# -- scene graph ---------------------------------------------------------------------------
@benchmark("procedural")
def bench_world_matrices(b: Bench) -> None:
    for n in b.sizes([10**4, 10**5, 10**6], smoke=[1000]):
        g = random_tree(n, seed=0)
        g.finalize(device=b.device)
        t = b.time(lambda: g.update(upload=False), inner=3)
        big = n >= 10**5
        ref = b.time_host(g.world_reference, repeat=1 if big else 3, warmup=0 if big else 1)
        b.add("world matrices (levels kernel)", n=n, timing=t, work=n / 1e6,
              unit="M nodes/s", baseline="python preorder traversal", baseline_timing=ref,
              levels=float(len(g.level_start) - 1))
