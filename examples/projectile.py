"""Projectile: build a model in code, step it, read the arrays, compare with the parabola.

    python examples/projectile.py --device cpu --frames 30
"""

from __future__ import annotations

import argparse

import numpy as np

import sim


def main(argv=None) -> float:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", default=None, help="unused: this example writes no files")
    args = ap.parse_args(argv)
    sim.init()
    device = None if args.device == "auto" else args.device

    g = np.array([0.0, -9.81, 0.0])
    x0, v0 = np.array([0.0, 1.0, 0.0]), np.array([3.0, 8.0, 0.0])
    builder = sim.ModelBuilder(gravity=tuple(g))
    builder.add_particle(tuple(x0), vel=tuple(v0), mass=0.2, radius=0.05)
    model = builder.finalize(device)
    solver = sim.SolverParticles(model, integrator="velocity_verlet")
    simulator = sim.Simulator(model, solver, fps=30, substeps=4)

    simulator.run(args.frames)
    t = simulator.time
    x = simulator.state.particle_x.numpy()[0]
    exact = x0 + v0 * t + 0.5 * g * t * t
    err = float(np.linalg.norm(x - exact))
    print(f"t = {t:.3f} s  position {x}  exact {exact}  error {err:.2e} m")
    return err


if __name__ == "__main__":
    main()
