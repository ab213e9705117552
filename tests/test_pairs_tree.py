"""Barnes-Hut tree against the all-pairs oracle; Plummer sphere equilibrium."""

from __future__ import annotations

import numpy as np
import warp as wp

import sim
from sim.pairs import Gravitation, plummer_sphere, virial_ratio


def _plummer_model(n, seed, forces, softening=0.01):
    x, v = plummer_sphere(n, np.random.default_rng(seed))
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles(x, velocities=v, masses=1.0 / n)
    for f in forces:
        b.add_force(f)
    return b.finalize("cpu"), x, v


def _eval(f, model, state):
    out = wp.zeros(model.particle_count, dtype=wp.vec3, device=model.device)
    f.apply(model, state, out)
    return out.numpy().astype(np.float64)


def test_tree_error_grows_with_theta_and_is_bounded():
    thetas = (0.0, 0.3, 0.5, 0.7)
    trees = [Gravitation(softening=0.01, method="tree", theta=t) for t in thetas]
    ref = Gravitation(softening=0.01, method="all_pairs")
    model, _, _ = _plummer_model(3000, 1, [ref, *trees])
    st = model.state()
    F = _eval(ref, model, st)
    norm = np.linalg.norm(F, axis=1)
    rms = []
    for t in trees:
        err = np.linalg.norm(_eval(t, model, st) - F, axis=1) / norm
        rms.append(float(np.sqrt((err**2).mean())))
    # theta = 0 opens every node: all-pairs up to float rounding
    print(f"tree rms relative force error at theta={thetas}: {rms}")
    assert rms[0] < 1e-5
    assert rms[1] < rms[2] < rms[3], rms
    assert rms[2] < 0.01, rms  # stated bound: RMS relative force error < 1 % at theta = 0.5
    assert rms[1] > 1e-5  # and the approximation is real


def test_tree_interactions_grow_like_n_log_n():
    counts = []
    sizes = (2000, 8000, 32000)
    for n in sizes:
        f = Gravitation(softening=0.01, method="tree", theta=0.5)
        model, _, _ = _plummer_model(n, 2, [f])
        _eval(f, model, model.state())
        counts.append(f.tree.interaction_count())
    counts = np.asarray(counts, np.float64)
    slope = np.polyfit(np.log(sizes), np.log(counts), 1)[0]
    # n log n over this range has slope ~1.1; all-pairs has 2
    print(f"tree interactions {counts.astype(int).tolist()} at n={sizes}, slope {slope:.3f}")
    assert slope < 1.4, (slope, counts)
    assert counts[-1] < 0.1 * sizes[-1] ** 2
    per = counts / (np.asarray(sizes) * np.log2(sizes))
    assert per.max() / per.min() < 2.0, per


def test_plummer_sphere_stays_in_virial_equilibrium():
    n = 1024
    g = Gravitation(softening=0.02, method="tiled")
    model, x, v = _plummer_model(n, 5, [g], softening=0.02)
    q0 = virial_ratio(x, v, 1.0 / n, softening=0.02)
    assert abs(q0 - 1.0) < 0.1, q0
    s = sim.Simulator(model, sim.SolverParticles(model, integrator="velocity_verlet"),
                      fps=10, substeps=10)
    e_start = s.diagnostics()["energy"]
    ratios = []
    for _ in range(10):  # one time unit ~ a crossing time
        s.step_frame()
        d = s.diagnostics()
        ratios.append(2 * d["kinetic"] / abs(d["potential"]))
    assert max(abs(r - 1.0) for r in ratios) < 0.15, ratios
    e_end = s.diagnostics()["energy"]
    assert abs(e_end - e_start) < 0.01 * abs(e_start), (e_start, e_end)


def test_tree_energy_close_to_exact_and_deterministic():
    tree = Gravitation(softening=0.01, method="tree", theta=0.5)
    exact = Gravitation(softening=0.01, method="all_pairs")
    model, _, _ = _plummer_model(2000, 7, [tree, exact])
    st = model.state()
    e_tree, e_exact = tree.energy(model, st), exact.energy(model, st)
    assert abs(e_tree - e_exact) < 2e-3 * abs(e_exact), (e_tree, e_exact)
    # same input, same bits (stable sort, order-free bounds, per-thread sums)
    a, b = _eval(tree, model, st), _eval(tree, model, st)
    assert np.array_equal(a, b)
