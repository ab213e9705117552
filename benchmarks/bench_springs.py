"""Spring-mass cloth: our solvers vs a NumPy implementation of the same step and vs Warp's
own cloth benchmark (``warp/examples/benchmarks/benchmark_cloth.py``, loaded from the
installed package).

The cloth is Warp's benchmark cloth: a horizontal n x n grid, 0.1 m spacing, 0.1 kg per
particle, two corners pinned, structural + shear + bend springs (k = 1000 N/m, c = 10 N s/m),
gravity, 16 substeps per 1/60 s frame.

Rows (per size):
  * ``semi-implicit substep``: one fused kernel (springs + gravity + integrate + guard);
    rate in springs/s, ``particles_per_s``; baseline: the same step in NumPy. On CUDA also
    GB/s of the kernel's compulsory traffic (``BYTES_PER_PARTICLE`` + 8 B per spring end)
    vs the measured copy bandwidth, and ``x_floor`` = time / (those bytes / copy bandwidth).
  * ``implicit step``: Baraff-Witkin with 20 CG iterations; rate in springs/s.
  * ``frame vs warp benchmark_cloth``: a whole 16-substep frame through ``Simulator``
    (one CUDA graph on CUDA) vs the peer's ``WpIntegrator.simulate(dt, 16)`` on the same
    device. The peer returns the positions to the host every frame (its own benchmark's
    protocol); our frame ends with the divergence guard's 12-byte read, also a sync.
    Both are timed in 3 alternating rounds, best median each (shared machines drift).
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import numpy as np
import warp as wp

import sim

from .peaks import measure_peaks
from .runner import Bench, benchmark

# x, v read + write (48 B), mass, 1/mass, radius, alive (16 B), CSR row offset (4 B)
BYTES_PER_PARTICLE = 68
BYTES_PER_SPRING_END = 8  # packed (other, group) code + rest length
K_SPRING, C_SPRING, PARTICLE_MASS, SPACING = 1000.0, 10.0, 0.1, 0.1
FPS, SUBSTEPS = 60.0, 16


def build_cloth(dim: int, device):
    """Warp's benchmark cloth through our builder."""
    b = sim.ModelBuilder(gravity=(0.0, -9.81, 0.0))
    b.max_speed = 1.0e6
    n = dim * dim
    body = sim.add_cloth_grid(
        b, corner=(0.0, 0.0, 0.0), edge_u=(SPACING * (dim - 1), 0, 0),
        edge_v=(0, 0, SPACING * (dim - 1)), resolution=(dim, dim), mass=PARTICLE_MASS * n,
        stiffness=K_SPRING, bend_stiffness=K_SPRING, damping=C_SPRING,
        pinned=[(0, 0), (dim - 1, 0)], radius=0.01)
    return b.finalize(device), body


class NumpyCloth:
    """The same semi-implicit step in vectorized NumPy (spring list, bincount scatter)."""

    def __init__(self, model) -> None:
        s = sim.find_springs(model)
        self.i = s.spring_indices[:, 0].astype(np.int64)
        self.j = s.spring_indices[:, 1].astype(np.int64)
        self.rest, self.k, self.c = s.rest_length, s.stiffness, s.damping
        self.x = model.particle_x0.numpy().copy()
        self.v = model.particle_v0.numpy().copy()
        self.w = model.particle_inv_mass.numpy()
        self.g = np.asarray(model.gravity, np.float32)
        self.n = len(self.x)

    def step(self, dt: float) -> None:
        d = self.x[self.j] - self.x[self.i]
        l = np.linalg.norm(d, axis=1)
        u = d / l[:, None]
        mag = self.k * (l - self.rest) + self.c * np.sum((self.v[self.j] - self.v[self.i]) * u, 1)
        fs = u * mag[:, None]
        f = np.stack([np.bincount(self.i, fs[:, a], self.n) - np.bincount(self.j, fs[:, a], self.n)
                      for a in range(3)], 1)
        free = self.w > 0
        self.v[free] += (f[free] * self.w[free, None] + self.g) * dt
        self.x += self.v * dt


def load_peer():
    """(Cloth, WpIntegrator) from Warp's installed cloth benchmark, without running it.

    ``benchmark_cloth.py`` runs its benchmark at import, so only its ``Cloth`` class is
    compiled from the installed file; ``benchmark_cloth_warp.py`` clears the kernel cache at
    import, which is suppressed (other processes share the cache)."""
    folder = Path(wp.__file__).parent / "examples" / "benchmarks"
    src = (folder / "benchmark_cloth.py").read_text()
    tree = ast.parse(src)
    cls = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Cloth"]
    mod = ast.Module(body=cls, type_ignores=[])
    ns = {"np": np}
    exec(compile(mod, str(folder / "benchmark_cloth.py"), "exec"), ns)
    spec = importlib.util.spec_from_file_location("kinema_peer_cloth_warp",
                                                  folder / "benchmark_cloth_warp.py")
    peer = importlib.util.module_from_spec(spec)
    clear = wp.clear_kernel_cache
    wp.clear_kernel_cache = lambda *a, **k: None
    try:
        spec.loader.exec_module(peer)
    finally:
        wp.clear_kernel_cache = clear
    return ns["Cloth"], peer.WpIntegrator


def _peer_cloth(Cloth, dim):
    return Cloth(lower=(0.0, 0.0, 0.0), dx=dim, dy=dim, radius=SPACING,
                 stretch_stiffness=K_SPRING, bend_stiffness=K_SPRING, shear_stiffness=K_SPRING,
                 mass=PARTICLE_MASS, fix_corners=True)


@benchmark("springs")
def bench_springs(b: Bench) -> None:
    peaks = measure_peaks(b)
    cuda = b.device.is_cuda
    sizes = b.sizes([64, 128, 256, 512, 1024] if cuda else [64, 128, 256], smoke=[16])
    dt = 1.0 / (FPS * SUBSTEPS)
    for dim in sizes:
        model, _ = build_cloth(dim, b.device)
        springs = sim.find_springs(model)
        n, ns = model.particle_count, springs.spring_count
        solver = sim.make_solver("springs", model)
        pair = [model.state(), None]
        pair[1] = model.state(share_with=pair[0])

        def step(solver=solver, pair=pair):
            solver.step(pair[0], pair[1], dt)
            pair.reverse()

        t = b.time(step, inner=SUBSTEPS)
        ref = None
        if dim <= 256 or b.smoke:
            npc = NumpyCloth(model)
            ref = b.time_host(lambda npc=npc: npc.step(dt), repeat=3 if dim >= 256 else None)
        extra = {"particles_per_s": n / t.median, "springs": ns}
        if cuda:
            nbytes = BYTES_PER_PARTICLE * n + BYTES_PER_SPRING_END * 2 * ns
            extra["GBps"] = nbytes / t.median / 1e9
            extra["pct_copy"] = 100.0 * nbytes / t.median / peaks["copy_bytes_per_s"]
            extra["x_floor"] = t.median / (nbytes / peaks["copy_bytes_per_s"])
        b.add("semi-implicit substep (fused)", n=f"{dim}^2", timing=t, work=ns / 1e6,
              unit="M springs/s", baseline="numpy" if ref else None, baseline_timing=ref, **extra)

        # a whole frame through the Simulator (graph on CUDA), reference for the other rows
        simu = sim.Simulator(model, sim.make_solver("springs", model), fps=FPS, substeps=SUBSTEPS)
        t_frame = b.time(simu.step_frame)

        # implicit: one step per frame, 20 CG iterations
        imp = sim.make_solver("springs_implicit", model, cg_iterations=20)
        sim_i = sim.Simulator(model, imp, fps=FPS, substeps=1)
        t_imp = b.time(sim_i.step_frame, repeat=3 if (dim >= 256 and not cuda) else None)
        b.add("implicit frame (1 step, 20 CG it)", n=f"{dim}^2", timing=t_imp, work=ns / 1e6,
              unit="M springs/s", baseline="semi-implicit frame (16 substeps)",
              baseline_timing=t_frame, particles_per_s=n / t_imp.median)

        if 32 <= dim <= 128 or b.smoke:
            _peer_row(b, dim, simu, n)
    if not b.smoke:
        for dim in [32]:
            model, _ = build_cloth(dim, b.device)
            simu = sim.Simulator(model, sim.make_solver("springs", model), fps=FPS,
                                 substeps=SUBSTEPS)
            _peer_row(b, dim, simu, model.particle_count)


def _interleaved(b: Bench, fns, rounds: int):
    """Best median of each fn over ``rounds`` alternating rounds (a shared machine's load
    drifts; alternating keeps it from favouring whichever ran in the quieter moment)."""
    best = [None] * len(fns)
    for _ in range(rounds):
        for k, fn in enumerate(fns):
            t = b.time(fn)
            if best[k] is None or t.median < best[k].median:
                best[k] = t
    return best


def _peer_row(b: Bench, dim: int, simu, n: int) -> None:
    Cloth, WpIntegrator = load_peer()
    peer = WpIntegrator(_peer_cloth(Cloth, dim), str(b.device))
    t_frame, t_peer = _interleaved(
        b, [simu.step_frame, lambda: peer.simulate(1.0 / FPS, SUBSTEPS)], 1 if b.smoke else 3)
    b.add("frame (16 substeps) vs warp benchmark_cloth", n=f"{dim}^2", timing=t_frame,
          work=n * SUBSTEPS / 1e6, unit="M particle-steps/s",
          baseline="warp benchmark_cloth WpIntegrator", baseline_timing=t_peer)
