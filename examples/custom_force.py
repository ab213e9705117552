"""A user-defined force: a harmonic well f = -k (x - c), written as a Warp kernel.

Any object with ``finalize(model)`` and ``apply(model, state, forces)`` is a coupled force;
``energy`` and ``stable_dt`` are optional and feed the diagnostics and the divergence guard.

    python examples/custom_force.py --device cpu --frames 100
"""

from __future__ import annotations

import argparse

import numpy as np
import warp as wp

import sim


@wp.kernel
def harmonic_well(
    # Model:
    center: wp.vec3,
    stiffness: float,
    # State in:
    x: wp.array[wp.vec3],
    # Out:
    forces: wp.array[wp.vec3],
):
    i = wp.tid()
    forces[i] = forces[i] - stiffness * (x[i] - center)


class HarmonicWell:
    """f = -k (x - c) on every particle; potential U = k |x - c|^2 / 2."""

    velocity_dependent = False

    def __init__(self, stiffness: float, center=(0.0, 0.0, 0.0)):
        self.stiffness = float(stiffness)
        self.center = tuple(float(c) for c in center)

    def finalize(self, model) -> None:
        self._min_mass = float(np.min(model.particle_mass.numpy(), initial=np.inf))

    def apply(self, model, state, forces) -> None:
        wp.launch(harmonic_well, dim=model.particle_count,
                  inputs=[wp.vec3(*self.center), self.stiffness, state.particle_x],
                  outputs=[forces], device=model.device)

    def energy(self, model, state) -> float:
        d = state.particle_x.numpy() - np.asarray(self.center)
        return 0.5 * self.stiffness * float(np.sum(d * d))

    def stable_dt(self, model) -> float:
        # explicit integrators of an oscillator are stable for dt < 2 / omega
        return 2.0 / np.sqrt(self.stiffness / self._min_mass)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--integrator", default="velocity_verlet")
    ap.add_argument("--out", default=None, help="unused: this example writes no files")
    args = ap.parse_args(argv)
    sim.init()
    device = None if args.device == "auto" else args.device

    builder = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    builder.add_particle((1.0, 0.0, 0.0), vel=(0.0, 0.5, 0.0), mass=1.0)
    builder.add_force(HarmonicWell(stiffness=4.0 * np.pi**2))  # period 1 s
    model = builder.finalize(device)
    simulator = sim.Simulator(model, sim.SolverParticles(model, integrator=args.integrator),
                              fps=1.0, substeps=32)
    e0 = simulator.diagnostics()["energy"]
    simulator.run(args.frames)
    d = simulator.diagnostics()
    print(f"{args.frames} periods with {args.integrator}: energy {e0:.6f} -> {d['energy']:.6f} J "
          f"(relative drift {(d['energy'] - e0) / e0:+.2e})")
    return d


if __name__ == "__main__":
    main()
