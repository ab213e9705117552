"""Air on cloth: pressure drag normal to each face, with a gusting wind.

Per-particle drag (the core's ``[forces]``) pulls every particle toward the wind velocity
and makes a flag stream out stiffly; pushing on the *faces* along their normals is what
makes real flags flap (a face turned into the wind catches more of it)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from . import _kernels as K
from .normals import vertex_triangle_csr


class ClothAir:
    """A coupled force on one triangle mesh of particles (a :class:`SpringMesh` block).

    Args:
        start, count: The mesh's particle block. indices: (T, 3) triangles into the block.
        density: Air density rho [kg/m^3]. coefficient: Pressure coefficient C (~1 for a
            flat plate facing the flow).
        wind: Mean air velocity [m/s]. gust: Gust amplitude [m/s] (a swirl of two sines).
        gust_frequency: [Hz].
    """

    velocity_dependent = True

    def __init__(self, start: int, count: int, indices, *, density: float = 1.2,
                 coefficient: float = 1.0, wind=(0.0, 0.0, 0.0), gust=(0.0, 0.0, 0.0),
                 gust_frequency: float = 0.5) -> None:
        if density < 0 or coefficient < 0 or gust_frequency < 0:
            raise ValueError("air density, coefficient and gust frequency must be >= 0")
        self.start, self.count = int(start), int(count)
        self.indices = np.asarray(indices, np.int64).reshape(-1, 3)
        self.half_rho_c = 0.5 * float(density) * float(coefficient)
        self.wind, self.gust = tuple(map(float, wind)), tuple(map(float, gust))
        self.gust_omega = 2.0 * math.pi * float(gust_frequency)

    def finalize(self, model) -> None:
        offsets, corners = vertex_triangle_csr(self.indices, self.count)
        d = model.device
        self.offsets = wp.array(offsets, dtype=wp.int32, device=d)
        self.corners = wp.array(corners.reshape(-1, 2), dtype=wp.vec2i, device=d)

    def apply(self, model, state, forces: wp.array) -> None:
        wp.launch(K.cloth_air, dim=self.count,
                  inputs=[self.offsets, self.corners, self.start, self.half_rho_c,
                          wp.vec3(*self.wind), wp.vec3(*self.gust), self.gust_omega,
                          state.time, state.particle_x, state.particle_v],
                  outputs=[forces], device=model.device)


def add_cloth_air(builder, body, **kw) -> ClothAir:
    """Register a :class:`ClothAir` on the mesh of ``body`` (a SpringBody with a SpringMesh)."""
    vis = body.visual
    return builder.add_force(ClothAir(vis.start, vis.count, vis.indices, **kw))
