"""Self-repulsion of spring bodies through the engine's neighbour grid
(:class:`sim.pairs.neighbors.NeighborGrid`): a penalty force keeps particles at least
``thickness`` apart, so cloth folding onto itself or two bodies touching do not pass
through each other at the particles (edges and faces can still cross: it is a
particle-level model)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from sim.pairs.neighbors import NeighborGrid

from . import _kernels as K


class SelfRepulsion:
    """A coupled force between member particles closer than ``thickness``.

    ``f = [k (thickness - d) - c min(0, v_rel . n)] n`` along the separation n. Pick
    ``thickness`` below the bodies' rest spacing (0.5-0.9 of the grid step), so neighbours
    joined by springs do not touch at rest.

    Args:
        particles: Ranges or index arrays of the member particles.
        thickness: Contact distance [m]. stiffness: k [N/m]. damping: c [N s/m].
    """

    velocity_dependent = True

    def __init__(self, particles, *, thickness: float, stiffness: float = 500.0,
                 damping: float = 0.0) -> None:
        if not thickness > 0 or stiffness < 0 or damping < 0:
            raise ValueError("self-repulsion needs thickness > 0, stiffness >= 0, damping >= 0")
        self.members = (np.unique(np.concatenate([np.asarray(list(p), np.int64).reshape(-1)
                                                  for p in particles]))
                        if particles else np.zeros(0, np.int64))
        self.thickness, self.stiffness = float(thickness), float(stiffness)
        self.damping = float(damping)

    def finalize(self, model) -> None:
        n = model.particle_count
        m = np.zeros(n, np.int32)
        m[self.members] = 1
        self.member = wp.array(m, dtype=wp.int32, device=model.device)
        # a hash table of ~8 cells per member (128^3 for >= 260k members): the build clears
        # the whole table, so a small body must not pay for 2M cells
        cells = 2.0 * max(1, self.members.size) ** (1 / 3)  # per side
        side = int(min(128, max(8, 2 ** math.ceil(math.log2(cells)))))
        self.grid = NeighborGrid(model.device, dims=(side, side, side))
        self.grid.reserve(n)
        w = model.particle_inv_mass.numpy()[self.members]
        self._w_max = float(w.max()) if w.size else 0.0

    def apply(self, model, state, forces: wp.array) -> None:
        if self.members.size == 0:
            return
        self.grid.build(state.particle_x, self.thickness)
        wp.launch(K.self_repulsion, dim=model.particle_count,
                  inputs=[self.grid.id, self.member, self.thickness, self.stiffness,
                          self.damping, state.particle_x, state.particle_v,
                          state.particle_alive],
                  outputs=[forces], device=model.device)

    def stable_dt(self, model) -> float | None:
        """2/omega with omega^2 = 12 k w_max (up to six contacts, both ends moving)."""
        if self.stiffness == 0 or self._w_max == 0:
            return None
        return 2.0 / math.sqrt(12.0 * self.stiffness * self._w_max)


def add_self_repulsion(builder, bodies, *, thickness: float, stiffness: float = 500.0,
                       damping: float = 0.0) -> SelfRepulsion:
    """Register a :class:`SelfRepulsion` over the particles of ``bodies`` (SpringBody list)."""
    return builder.add_force(SelfRepulsion([b.particles for b in bodies], thickness=thickness,
                                           stiffness=stiffness, damping=damping))
