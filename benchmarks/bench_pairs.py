"""All-pairs gravitation: straightforward vs tiled kernels vs Warp's own tile N-body example,
NumPy at small n, and the Barnes-Hut tree per step; the energy diagnostics (exact pair
energy, straightforward vs tiled; the deterministic parallel sum vs the one-thread sum it
replaced and vs ``wp.utils.array_sum``).

Interactions/s = n^2 / time (self pairs included, the convention of GPU Gems 3 and of
Warp's example); FLOP/s = 20 flops x interactions/s, quoted as % of the FP32 FMA peak
measured in the same run. The peer row runs ``integrate_bodies_tiled`` from the installed
``warp/examples/tile/example_tile_nbody.py`` (its kernel also integrates: a few extra
flops per body, negligible at these n). CPU figures are not GPU results.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import warp as wp

import sim
from sim.pairs import Gravitation, plummer_sphere
from sim.pairs._kernels import DeterministicSum

from .peaks import measure_peaks
from .runner import Bench, benchmark

FLOPS_PER_INTERACTION = 20
SOFTENING = 0.1  # the same softening as Warp's example


def _model(n, device, forces):
    x, v = plummer_sphere(n, np.random.default_rng(0))
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles(x * (n / 1024) ** 0.5, velocities=v, masses=1.0)
    for f in forces:
        b.add_force(f)
    return b.finalize(device)


def numpy_all_pairs(x, m, eps, block=512):
    """Softened gravitational accelerations by blocks of rows (the NumPy reference)."""
    out = np.empty_like(x)
    for s in range(0, x.shape[0], block):
        d = x[None, :, :] - x[s:s + block, None, :]
        r2 = (d * d).sum(-1) + eps * eps
        out[s:s + block] = (d * (m[None, :] / (r2 * np.sqrt(r2)))[..., None]).sum(1)
    return out


def _peer_module():
    path = Path(wp.__file__).parent / "examples" / "tile" / "example_tile_nbody.py"
    spec = importlib.util.spec_from_file_location("warp_example_tile_nbody", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(b, name, n, t, peaks, **kw):
    inter = float(n) * float(n)
    flops = FLOPS_PER_INTERACTION * inter / t.median
    return b.add(name, n=n, timing=t, work=inter / 1e12, unit="T interactions/s",
                 GFLOPs=flops / 1e9, pct_fp32_peak=100.0 * flops / peaks["fp32_flops_per_s"],
                 **kw)


@benchmark("pairs")
def bench_all_pairs(b: Bench) -> None:
    peaks = measure_peaks(b)
    dev = b.device
    cuda = dev.is_cuda
    sizes = b.sizes([1 << k for k in range(12, 21)] if cuda else [1 << 10, 1 << 12],
                    quick=[1 << 16, 1 << 18] if cuda else None,
                    smoke=[256])
    peer = _peer_module()
    for n in sizes:
        fs = {(meth, fm): Gravitation(softening=SOFTENING, method=meth, fast_math=fm)
              for meth in ("all_pairs", "tiled") for fm in (False, True)}
        model = _model(n, dev, fs.values())
        state = model.state()
        out = wp.zeros(n, dtype=wp.vec3, device=dev)
        # the peer: Warp's example kernel on the same positions
        pos0 = wp.clone(state.particle_x)
        pos1 = wp.empty_like(pos0)
        vel = wp.zeros_like(pos0)

        def run_peer():
            wp.launch(peer.integrate_bodies_tiled, dim=n, inputs=[pos0, vel, pos1, n],
                      block_dim=int(peer.TILE_SIZE), device=dev)

        t_np = None
        if n <= 4096:
            x = state.particle_x.numpy().astype(np.float64)
            m = np.ones(n)
            t_np = b.time_host(lambda: numpy_all_pairs(x, m, SOFTENING), repeat=3)
            _row(b, "numpy all-pairs (float64)", n, t_np, peaks, device="host")
        t_peer = b.time(run_peer)
        _row(b, "warp example_tile_nbody (peer)", n, t_peer, peaks)
        big = cuda and n > (1 << 18)
        for (meth, fm), f in fs.items():
            if meth == "all_pairs" and big:
                continue  # the straightforward kernel beyond 2^18 only costs time
            t = b.time(lambda f=f: f.apply(model, state, out), repeat=3 if big else None)
            extra = {} if t_np is None else {"x_numpy": t_np.median / t.median}
            _row(b, f"gravity {meth}{' fast_math' if fm else ''}", n, t, peaks,
                 baseline="warp example", baseline_timing=t_peer, **extra)


@benchmark("pairs")
def bench_tiled_shapes(b: Bench) -> None:
    """Tile shape sweep (threads per block x bodies per thread), fast_math on: CUDA only."""
    if not b.device.is_cuda:
        return
    peaks = measure_peaks(b)
    for n in b.sizes([1 << 16, 1 << 18], smoke=[1 << 12]):
        shapes = ((64, 1, None), (128, 1, None), (128, 2, None), (256, 1, None),
                  (256, 2, None), (128, 2, 1), (128, 1, 1))
        fs = [Gravitation(softening=SOFTENING, method="tiled", fast_math=True, tile=t, ilp=i,
                          split=sp) for t, i, sp in shapes]
        model = _model(n, b.device, fs)
        state = model.state()
        out = wp.zeros(n, dtype=wp.vec3, device=b.device)
        base = None
        for (tile, ilp, _), f in zip(shapes, fs):
            t = b.time(lambda f=f: f.apply(model, state, out))
            base = base or t
            _row(b, f"gravity tiled fast_math tile={tile} ilp={ilp} split={f._split}", n, t,
                 peaks, baseline="tile=64 ilp=1", baseline_timing=base)


@benchmark("pairs")
def bench_tree(b: Bench) -> None:
    dev = b.device
    sizes = b.sizes([1 << 14, 1 << 16, 1 << 18, 1 << 20] if dev.is_cuda else [1 << 12, 1 << 14],
                    smoke=[1 << 10])
    for n in sizes:
        tree = Gravitation(softening=SOFTENING, method="tree", theta=0.5)
        tiled = Gravitation(softening=SOFTENING, method="tiled", fast_math=True)
        model = _model(n, dev, [tree, tiled])
        state = model.state()
        out = wp.zeros(n, dtype=wp.vec3, device=dev)
        t_tiled = b.time(lambda: tiled.apply(model, state, out))
        t = b.time(lambda: tree.apply(model, state, out))
        ref = wp.zeros(n, dtype=wp.vec3, device=dev)
        tiled.apply(model, state, ref)
        out.zero_()
        tree.apply(model, state, out)
        F, Fr = out.numpy(), ref.numpy()
        err = np.linalg.norm(F - Fr, axis=1) / np.maximum(np.linalg.norm(Fr, axis=1), 1e-30)
        count = tree.tree.interaction_count()
        b.add("gravity tree theta=0.5 (build + walk)", n=n, timing=t, work=n / 1e6,
              unit="M bodies/s", baseline="tiled all-pairs", baseline_timing=t_tiled,
              interactions=count, interactions_per_body=count / n,
              rms_rel_err=float(np.sqrt((err**2).mean())))


@benchmark("pairs")
def bench_cutoff_grid(b: Bench) -> None:
    """Lennard-Jones (r_c = 2.5 sigma) through the hash grid vs the tiled all-pairs kernel of
    the same law (grid build included in the grid row)."""
    dev = b.device
    sides = b.sizes([16, 32, 64] if dev.is_cuda else [8, 16], smoke=[6])
    for side in sides:
        rng = np.random.default_rng(0)
        g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
        x = (g * 1.12 + rng.uniform(-0.1, 0.1, g.shape)).astype(np.float32)
        n = x.shape[0]
        grid = sim.LennardJones(method="grid")
        tiled = sim.LennardJones(method="tiled", fast_math=True)
        bld = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        bld.add_particles(x)
        bld.add_force(grid)
        bld.add_force(tiled)
        model = bld.finalize(dev)
        state = model.state()
        out = wp.zeros(n, dtype=wp.vec3, device=dev)
        t_tiled = b.time(lambda: tiled.apply(model, state, out), repeat=3)
        t = b.time(lambda: grid.apply(model, state, out))
        b.add("lennard-jones grid (build + query)", n=n, timing=t, work=n / 1e6,
              unit="M atoms/s", baseline="tiled all-pairs LJ", baseline_timing=t_tiled)


@wp.kernel
def _one_thread_sum(values: wp.array[wp.float64], count: int, out: wp.array[wp.float64]):
    # the energy sum before DeterministicSum (one thread walks every value)
    acc = wp.float64(0.0)
    for i in range(count):
        acc += values[i]
    out[0] = acc


@benchmark("pairs")
def bench_energy(b: Bench) -> None:
    """Energy diagnostics (run every frame with --stats-csv): the float64 sum of n
    per-particle energies, and the exact all-pairs energy, straightforward vs tiled."""
    peaks = measure_peaks(b)
    dev = b.device
    cuda = dev.is_cuda
    for n in b.sizes([1 << 16, 1 << 20, 1 << 24] if cuda else [1 << 16, 1 << 20],
                     smoke=[1 << 12]):
        v = np.random.default_rng(0).normal(size=n)
        vals = wp.array(v, dtype=wp.float64, device=dev)
        red = DeterministicSum(dev, n)
        one = wp.zeros(1, dtype=wp.float64, device=dev)
        peer = wp.zeros(1, dtype=wp.float64, device=dev)
        t_one = b.time(lambda vals=vals, n=n, one=one: wp.launch(
            _one_thread_sum, dim=1, inputs=[vals, n], outputs=[one], device=dev))
        t_peer = b.time(lambda vals=vals, peer=peer: wp.utils.array_sum(vals, out=peer))
        t = b.time(lambda red=red, vals=vals, n=n: red.launch(vals, n))
        got = float(red.out.numpy()[0])
        scale = float(np.abs(v).sum())
        gbs = 8.0 * n / 1e9
        b.add("energy sum: one thread (before)", n=n, timing=t_one, work=gbs, unit="GB/s")
        b.add("energy sum: wp.utils.array_sum (peer; CUB order on CUDA)", n=n, timing=t_peer,
              work=gbs, unit="GB/s")
        b.add("energy sum: DeterministicSum (3 passes)", n=n, timing=t, work=gbs, unit="GB/s",
              baseline="one thread", baseline_timing=t_one,
              x_array_sum=t_peer.median / t.median,
              pct_copy_bw=100.0 * 8.0 * n / t.median / peaks["copy_bytes_per_s"],
              rel_diff_array_sum=abs(got - float(peer.numpy()[0])) / scale,
              rel_diff_one_thread=abs(got - float(one.numpy()[0])) / scale)
    for n in b.sizes([1 << 14, 1 << 16, 1 << 18] if cuda else [1 << 10, 1 << 12],
                     smoke=[256]):
        f = Gravitation(softening=SOFTENING, method="tiled")
        model = _model(n, dev, [f])
        state = model.state()
        def energy(f=f, model=model, state=state):
            return f.energy(model, state)

        rep = 3 if n > (1 << 16) else None
        f.tiled_energy = False
        t_direct = b.time(energy, repeat=rep)
        e_direct = energy()
        f.tiled_energy = True
        t = b.time(energy, repeat=rep)
        e_tiled = energy()
        inter = float(n) * float(n)
        b.add("gravity energy: straightforward kernel + sum", n=n, timing=t_direct,
              work=inter / 1e12, unit="T pairs/s")
        b.add("gravity energy: tiled kernel + sum", n=n, timing=t, work=inter / 1e12,
              unit="T pairs/s", baseline="straightforward", baseline_timing=t_direct,
              rel_diff=abs(e_tiled - e_direct) / max(abs(e_direct), 1e-300))
