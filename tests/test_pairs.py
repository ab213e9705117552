"""Pair forces on the CPU: analytic two-body and dimer checks, conservation laws, and the
tiled / hash-grid / user-law kernels against the straightforward oracle and NumPy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

import sim
from sim.pairs import (
    Coulomb,
    CustomPairForce,
    Gravitation,
    HarmonicTrap,
    LennardJones,
    NeighborGrid,
    PairLaw,
    ScreenedCoulomb,
)
from sim.pairs import _kernels as K
from sim.pairs.neighbors import grid_sorted_index, neighbor_count


def _model(x, *, masses=1.0, forces=(), charge=None, alive=True, device="cpu"):
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles(np.asarray(x, np.float32), masses=masses, alive=alive)
    if charge is not None:
        b.set_attribute("charge", charge)
    for f in forces:
        b.add_force(f)
    return b.finalize(device)


def _eval(force, model, state=None):
    state = state or model.state()
    out = wp.zeros(model.particle_count, dtype=wp.vec3, device=model.device)
    force.apply(model, state, out)
    return out.numpy().astype(np.float64)


# -- NumPy oracles -----------------------------------------------------------------------
def np_inverse_square(x, s, c, eps):
    """F_i = c s_i s_j d / (r^2 + eps^2)^1.5, d = x_j - x_i (c = G, or -k for Coulomb)."""
    x = np.asarray(x, np.float64)
    d = x[None, :, :] - x[:, None, :]
    r2 = (d * d).sum(-1) + eps * eps
    np.fill_diagonal(r2, 1.0)
    w = c * np.outer(s, s) / r2**1.5
    np.fill_diagonal(w, 0.0)
    return (d * w[..., None]).sum(1)


def np_lj(x, eps, sigma, rc):
    d = x[None, :, :] - x[:, None, :]
    r2 = (d * d).sum(-1)
    np.fill_diagonal(r2, np.inf)
    s6 = (sigma * sigma / r2) ** 3
    w = np.where(r2 < rc * rc, -24.0 * eps * (2 * s6 * s6 - s6) / r2, 0.0)
    return (d * w[..., None]).sum(1)


def jittered_lattice(n_side, spacing, jitter, rng):
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (g * spacing + rng.uniform(-jitter, jitter, g.shape)).astype(np.float32)


# -- two-body Kepler orbit ---------------------------------------------------------------
def _kepler_sim(steps_per_frame, frame_dt, e=0.5, a=1.0):
    # total mass 1, G = 1, start at apoapsis r = a (1 + e) on x; orbit in the xz plane
    r = a * (1 + e)
    v = math.sqrt((1 - e) / (a * (1 + e)))
    x = [[-0.5 * r, 0.0, 0.0], [0.5 * r, 0.0, 0.0]]
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles(x, velocities=[[0, 0, 0.5 * v], [0, 0, -0.5 * v]], masses=0.5)
    b.add_force(Gravitation(G=1.0, softening=0.0, method="all_pairs"))
    model = b.finalize("cpu")
    solver = sim.SolverParticles(model, integrator="velocity_verlet")
    return sim.Simulator(model, solver, fps=1.0 / frame_dt, substeps=steps_per_frame)


def test_kepler_period_and_eccentricity():
    T = 2 * math.pi  # a = 1, G M = 1
    s = _kepler_sim(1, T / 400)
    rel = []
    for _ in range(820):
        s.step_frame()
        x = s.state.particle_x.numpy().astype(np.float64)
        rel.append(x[1] - x[0])
    rel = np.asarray(rel)
    t = (np.arange(len(rel)) + 1) * T / 400
    # crossings of the +x axis (rel_z changes sign while rel_x > 0)
    z = rel[:, 2]
    idx = np.where((z[:-1] > 0) & (z[1:] <= 0) & (rel[:-1, 0] > 0))[0]
    tc = t[idx] + (t[idx + 1] - t[idx]) * z[idx] / (z[idx] - z[idx + 1])
    assert len(tc) >= 2
    period = np.diff(tc).mean()
    assert abs(period - T) / T < 2e-3, period
    r = np.linalg.norm(rel, axis=1)
    ecc = (r.max() - r.min()) / (r.max() + r.min())
    assert abs(ecc - 0.5) < 2e-3, ecc


def test_kepler_energy_drift_100_orbits():
    T = 2 * math.pi
    s = _kepler_sim(400, T)  # one frame = one orbit, 400 leapfrog steps
    d0 = s.diagnostics()
    # diagnostics carry the pair potential: -G m1 m2 / r at apoapsis r = 1.5
    assert abs(d0["potential"] - (-0.25 / 1.5)) < 1e-6
    energies = []
    for _ in range(100):
        s.step_frame()
        energies.append(s.diagnostics()["energy"])
    drift = np.abs(np.asarray(energies) - d0["energy"]).max() / abs(d0["energy"])
    assert drift < 1e-3, drift
    # bounded, not growing: the last ten orbits are no worse than 3x the first ten
    err = np.abs(np.asarray(energies) - d0["energy"])
    assert err[-10:].max() < 3 * err[:10].max() + 1e-7


# -- Newton's third law ------------------------------------------------------------------
@pytest.mark.parametrize("method", ["all_pairs", "tiled"])
def test_newton_third_law_gravity_and_coulomb(method):
    rng = np.random.default_rng(4)
    n = 150
    x = rng.normal(size=(n, 3))
    m = rng.uniform(0.5, 2.0, n)
    q = rng.choice([-1.0, 1.0], n)
    g = Gravitation(G=1.0, softening=0.05, method=method)
    c = Coulomb(k=1.0, softening=0.05, method=method)
    model = _model(x, masses=m, charge=q, forces=[g, c])
    for f in (g, c):
        F = _eval(f, model)
        assert np.abs(F.sum(0)).max() < 1e-5 * np.abs(F).sum()
    # momentum over 20 leapfrog steps stays at its initial value up to float rounding
    s = sim.Simulator(model, sim.SolverParticles(model, integrator="velocity_verlet"),
                      fps=100, substeps=2)
    p0 = np.array([s.diagnostics()[f"momentum_{a}"] for a in "xyz"])
    s.run(10)
    d = s.diagnostics()
    p1 = np.array([d[f"momentum_{a}"] for a in "xyz"])
    v = s.state.particle_v.numpy()
    scale = (m[:, None] * np.abs(v)).sum()
    assert np.abs(p1 - p0).max() < 1e-5 * scale


# -- Lennard-Jones dimer and F = -dU/dr --------------------------------------------------
def test_lj_dimer_rests_at_minimum():
    sigma = 0.8
    r0 = 2 ** (1 / 6) * sigma
    lj = LennardJones(epsilon=1.5, sigma=sigma, method="all_pairs")
    model = _model([[0, 0, 0], [r0, 0, 0]], forces=[lj])
    F = _eval(lj, model)
    assert np.abs(F).max() < 1e-4
    # at rest it stays at rest (leapfrog, 200 steps)
    s = sim.Simulator(model, sim.SolverParticles(model, integrator="velocity_verlet"),
                      fps=10, substeps=20)
    s.run(10)
    x = s.state.particle_x.numpy()
    assert abs(np.linalg.norm(x[1] - x[0]) - r0) < 1e-5
    # perturbed outwards it is pulled back, inwards pushed out
    for dr, sign in ((0.05, -1.0), (-0.05, 1.0)):
        model = _model([[0, 0, 0], [r0 + dr, 0, 0]], forces=[lj])
        assert np.sign(_eval(lj, model)[1, 0]) == sign


@pytest.mark.parametrize("make", [
    lambda: LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5, method="all_pairs"),
    lambda: ScreenedCoulomb(k=2.0, kappa=0.7, cutoff=4.0, method="all_pairs"),
    lambda: Gravitation(G=1.3, softening=0.1),
    lambda: Coulomb(k=0.9),
], ids=["lj", "yukawa", "gravity", "coulomb"])
def test_force_is_minus_gradient_of_energy(make):
    f = make()
    h = 1e-3
    for r in (0.97, 1.12, 1.5, 2.2):
        def energy(rr):
            model = _model([[0, 0, 0], [rr, 0, 0]], forces=[f], masses=[1.0, 2.0],
                           charge=[1.0, 1.5])
            return f.energy(model, model.state()), model
        (up, _), (um, _), (_, model) = energy(r + h), energy(r - h), energy(r)
        F = _eval(f, model)[1, 0]
        dudr = (up - um) / (2 * h)
        assert abs(F + dudr) < 2e-3 * max(1.0, abs(F)), (r, F, -dudr)


def test_lj_energy_shift_and_cutoff():
    lj = LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5, method="all_pairs")
    model = _model([[0, 0, 0], [2.4999, 0, 0]], forces=[lj])
    assert abs(lj.energy(model, model.state())) < 1e-5
    model = _model([[0, 0, 0], [2.6, 0, 0]], forces=[lj])
    assert lj.energy(model, model.state()) == 0.0 and np.abs(_eval(lj, model)).max() == 0.0


# -- fast methods against the oracle -----------------------------------------------------
@pytest.mark.parametrize("fast_math", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tiled_matches_oracle_and_numpy(seed, fast_math):
    rng = np.random.default_rng(seed)
    n = 300  # not a multiple of the tile: the padded tail must contribute nothing
    x = rng.normal(size=(n, 3)).astype(np.float32)
    m = rng.uniform(0.5, 1.5, n).astype(np.float32)
    alive = rng.random(n) > 0.1
    forces = [Gravitation(softening=0.05, method=meth, fast_math=fast_math, ilp=ilp)
              for meth, ilp in (("all_pairs", 2), ("tiled", 2), ("tiled", 1))]
    # the j-range split over blocks (what CUDA uses at moderate n), deterministic reduction
    split = [Gravitation(softening=0.05, method="tiled", fast_math=fast_math, ilp=ilp, split=sp)
             for ilp, sp in ((2, 3), (1, 2))]
    forces.append(Gravitation(softening=0.0, method="tiled", fast_math=fast_math))
    forces.append(Gravitation(softening=0.0, method="all_pairs", fast_math=fast_math))
    model = _model(x, masses=m, forces=forces + split, alive=alive)
    ref = np_inverse_square(x, m * alive, 1.0, 0.05)
    scale = np.abs(ref).max()
    oracle = _eval(forces[0], model)
    assert np.abs(oracle - ref).max() < 1e-5 * scale
    for f in forces[1:3] + split:
        assert np.abs(_eval(f, model) - oracle).max() < 1e-5 * scale
    ref0 = np_inverse_square(x, m * alive, 1.0, 0.0)
    p0 = _eval(forces[4], model)
    assert np.abs(p0 - ref0).max() < 1e-4 * np.abs(ref0).max()
    assert np.abs(_eval(forces[3], model) - p0).max() < 1e-5 * np.abs(ref0).max()


@pytest.mark.parametrize("fast_math", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_matches_oracle(seed, fast_math):
    rng = np.random.default_rng(10 + seed)
    x = jittered_lattice(7, 1.15, 0.2, rng)  # 343 atoms, nearest pairs near the LJ well
    lj = [LennardJones(sigma=1.0, cutoff=2.5, method=m, fast_math=fast_math)
          for m in ("all_pairs", "grid", "tiled")]
    q = rng.choice([-1.0, 1.0], x.shape[0])
    yk = [ScreenedCoulomb(kappa=1.2, cutoff=3.0, method=m, fast_math=fast_math)
          for m in ("all_pairs", "grid", "tiled")]
    model = _model(x, forces=lj + yk, charge=q)
    ref = np_lj(x.astype(np.float64), 1.0, 1.0, 2.5)
    scale = np.abs(ref).max()
    oracle = _eval(lj[0], model)
    assert np.abs(oracle - ref).max() < 1e-4 * scale
    for f in lj[1:]:
        assert np.abs(_eval(f, model) - oracle).max() < 1e-4 * scale
    assert np.array_equal(_eval(lj[1], model), _eval(lj[1], model))  # same bits twice
    yo = _eval(yk[0], model)
    for f in yk[1:]:
        assert np.abs(_eval(f, model) - yo).max() < 1e-4 * np.abs(yo).max()
    # the energies agree too (grid energy vs exact pair sum)
    st = model.state()
    e_grid = lj[1].energy(model, st)
    lj_exact = LennardJones(sigma=1.0, cutoff=2.5, method="all_pairs")
    lj_exact.cutoff = None  # energy by the O(n^2) kernel
    lj_exact.finalize(model)
    assert abs(e_grid - lj_exact.energy(model, st)) < 1e-5 * abs(e_grid)


@wp.func
def _spring_force(d: wp.vec3, si: float, sj: float, p: wp.vec4):
    r = wp.length(d)
    if r <= 0.0 or r >= p[2]:
        return wp.vec3(0.0)
    return d * (p[0] * (r - p[1]) / r * si * sj)


@wp.func
def _spring_energy(d: wp.vec3, si: float, sj: float, p: wp.vec4):
    r = wp.length(d)
    if r <= 0.0 or r >= p[2]:
        return 0.0
    return 0.5 * p[0] * ((r - p[1]) * (r - p[1]) - (p[2] - p[1]) * (p[2] - p[1])) * si * sj


SPRING = PairLaw("test_soft_spring", _spring_force, _spring_energy)


def test_custom_law_all_methods_match_numpy():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 2, (200, 3)).astype(np.float32)
    k, rest, rc = 5.0, 0.2, 0.45
    fs = [CustomPairForce(SPRING, (k, rest, rc), cutoff=rc, method=m)
          for m in ("all_pairs", "tiled", "grid")]
    fs.append(CustomPairForce(SPRING, (k, rest, rc), cutoff=rc, method="tiled", split=2))
    model = _model(x, forces=fs)
    d = x[None].astype(np.float64) - x[:, None]
    r = np.linalg.norm(d, axis=-1)
    np.fill_diagonal(r, 2 * rc)
    w = np.where(r < rc, k * (r - rest) / r, 0.0)
    ref = (d * w[..., None]).sum(1)
    for f in fs:
        assert np.abs(_eval(f, model) - ref).max() < 1e-4 * np.abs(ref).max()


def test_harmonic_trap_force_energy_and_period():
    trap = HarmonicTrap((1.0, 2.0, 0.5), center=(0.0, 1.0, 0.0))
    model = _model([[0.3, 1.2, -0.4]], masses=2.0, forces=[trap])
    F = _eval(trap, model)[0]
    assert np.allclose(F, [-2.0 * 0.3, -2.0 * 4.0 * 0.2, -2.0 * 0.25 * -0.4], atol=1e-6)
    assert abs(trap.energy(model, model.state()) - (0.09 + 4 * 0.04 + 0.25 * 0.16)) < 1e-6
    # one full x period (2 pi / 1) brings x back
    model = _model([[0.3, 1.0, 0.0]], masses=1.0, forces=[HarmonicTrap((1.0, 1.0, 1.0),
                                                                      center=(0, 1, 0))])
    s = sim.Simulator(model, sim.SolverParticles(model, integrator="velocity_verlet"),
                      fps=1 / (2 * math.pi), substeps=500)
    s.step_frame()
    assert abs(s.state.particle_x.numpy()[0, 0] - 0.3) < 1e-3


# -- energies: tiled pair energy and the deterministic parallel sum ----------------------
def _ordered_sum_oracle(v, scale=1.0):
    """NumPy replay of DeterministicSum's addition order (strided passes, then serial)."""
    v = np.asarray(v, np.float64)
    for threads in (K.SUM_THREADS_1, K.SUM_THREADS_2):
        t = min(v.size, threads)
        acc = np.zeros(t)
        for r in range(0, v.size, t):  # acc[t] += v[t + r]: index order per thread
            chunk = v[r:r + t]
            acc[:chunk.size] += chunk
        v = acc
    total = 0.0
    for x in v:
        total += float(x)
    return total * scale


@pytest.mark.parametrize("n", [1, 300, 70001])
def test_deterministic_sum_order_bits_and_accuracy(n):
    rng = np.random.default_rng(n)
    v = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, n)
    red = K.DeterministicSum("cpu", n)
    got = red(wp.array(v, dtype=wp.float64, device="cpu"))
    assert got == _ordered_sum_oracle(v)  # the documented order, bit for bit
    assert red(wp.array(v, dtype=wp.float64, device="cpu")) == got  # same bits again
    bound = n * 2.0 ** -53 * np.abs(v).sum()
    assert abs(got - math.fsum(v)) <= bound
    v32 = v.astype(np.float32)  # float32 input, scaled (the tree's 1/2 sum U_i)
    half = red(wp.array(v32, dtype=wp.float32, device="cpu"), scale=0.5)
    assert half == _ordered_sum_oracle(v32, 0.5)
    if n > 1:
        assert red(wp.array(v, dtype=wp.float64, device="cpu"), n - 1) == _ordered_sum_oracle(
            v[:-1])
    with pytest.raises(ValueError, match="sized for"):
        red.launch(wp.zeros(n + 1, dtype=wp.float64, device="cpu"), n + 1)
    assert K.DeterministicSum("cpu", 0)(wp.zeros(1, dtype=wp.float64, device="cpu")) == 0.0


@pytest.mark.parametrize("tile", [64, 128])
def test_tiled_pair_energy_matches_straightforward_bits_and_numpy(tile):
    rng = np.random.default_rng(4)
    n = 300  # not a multiple of the tile: the last tile is padded
    x = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    q = rng.choice([-1.0, 1.0], n).astype(np.float32)
    alive = np.arange(n) % 7 != 3
    fs = [Gravitation(softening=0.05, method="tiled", tile=tile),
          Coulomb(k=1.0, softening=0.05, tile=tile)]
    model = _model(x, masses=rng.uniform(0.5, 2.0, n).astype(np.float32), forces=fs,
                   charge=q, alive=alive)
    st = model.state()
    m = model.particle_mass.numpy().astype(np.float64)
    for f, s, c in ((fs[0], m, -1.0), (fs[1], q.astype(np.float64), 1.0)):
        assert not f.tiled_energy  # CPU default: the straightforward kernel (faster here)
        e_direct = f.energy(model, st)
        pe_direct = f._pe.numpy()[:n].copy()
        f.tiled_energy = True
        e_tiled = f.energy(model, st)
        assert np.array_equal(f._pe.numpy()[:n], pe_direct) and e_tiled == e_direct
        s = np.where(alive, s, 0.0)
        d = x[None].astype(np.float64) - x[:, None]
        r = np.sqrt((d * d).sum(-1) + 0.05 ** 2)
        np.fill_diagonal(r, np.inf)
        ref = 0.5 * c * (np.outer(s, s) / r).sum()
        assert abs(e_tiled - ref) < 1e-5 * np.abs(0.5 * np.outer(s, s) / r).sum()


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="cutoff"):
        CustomPairForce(SPRING, (1.0, 0.1, 0.3), method="grid")
    with pytest.raises(ValueError, match="tree"):
        LennardJones(method="tree")
    with pytest.raises(ValueError, match="unknown pair method"):
        Gravitation(method="fmm")
    with pytest.raises(ValueError, match="attribute 'charge'"):
        _model([[0, 0, 0], [1, 0, 0]], forces=[Coulomb()])
    with pytest.raises(ValueError, match="unique name"):
        _model([[0, 0, 0]], forces=[CustomPairForce(
            PairLaw("test_soft_spring", _spring_energy, _spring_force))])


# -- the neighbour grid itself -----------------------------------------------------------
@wp.kernel
def _count_kernel(grid: wp.uint64, x: wp.array[wp.vec3], r: float, out: wp.array[int]):
    tid = wp.tid()
    i = grid_sorted_index(grid, tid)
    out[i] = neighbor_count(grid, x, i, r)


@pytest.mark.parametrize("dims", [(4, 4, 4), (32, 32, 32)])
def test_neighbor_grid_counts_match_bruteforce(dims):
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, (400, 3)).astype(np.float32)  # domain larger than the table
    xa = wp.array(x, dtype=wp.vec3, device="cpu")
    g = NeighborGrid("cpu", dims=dims)
    g.build(xa, 0.8)
    out = wp.zeros(400, dtype=int, device="cpu")
    wp.launch(_count_kernel, dim=400, inputs=[g.id, xa, 0.8, out], device="cpu")
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    assert np.array_equal(out.numpy(), (d < 0.8).sum(1) - 1)
    with pytest.raises(ValueError):
        g.build(xa, 0.0)
