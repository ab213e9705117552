"""Engine-side descriptions of spring-mass surfaces and lines (what frontends draw)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SpringMesh:
    """A triangle surface whose vertices are a contiguous block of particles.

    Attributes:
        name: ASCII name (drawable / USD prim name).
        start, count: The particle block (vertex v is particle ``start + v``).
        indices: (T, 3) int32 triangle indices into the block, counter-clockwise seen from
            the front.
        uvs: (count, 2) float32 texture coordinates or None.
        material: Material name or None (default).
        double_sided: Draw both faces (cloth): frontends should not cull back faces.
        grid_shape: (rows, cols) for grid surfaces (cloth, waves), else None.
    """

    name: str
    start: int
    count: int
    indices: np.ndarray
    uvs: np.ndarray | None = None
    material: str | None = None
    double_sided: bool = True
    grid_shape: tuple[int, int] | None = None


@dataclass
class SpringLines:
    """Segments between particles of a block (ropes, chains, lattice edges).

    Attributes:
        name: ASCII name.
        start, count: The particle block.
        segments: (S, 2) int32 index pairs into the block.
        material: Material name of the particles drawn with the lines, or None.
        color: Line RGB.
        draw_particles: Also draw the particles as spheres (chain links / beads).
        width: Drawn line width [px]; wider than 1 px is drawn as antialiased capsules.
    """

    name: str
    start: int
    count: int
    segments: np.ndarray
    material: str | None = None
    color: tuple[float, float, float] = (0.9, 0.9, 0.9)
    draw_particles: bool = True
    width: float = 2.0
    extra: dict = field(default_factory=dict)
