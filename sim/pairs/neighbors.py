"""The engine's one neighbour-query module: a uniform hash grid over particle positions.

Everything in Kinema that needs "all particles within r of x" (cutoff pair forces here,
boids in ``sim.procedural``, cloth self-repulsion in ``sim.springs``) builds a
:class:`NeighborGrid` once per substep (or per frame) and queries it inside its own kernel.
The grid wraps :class:`warp.HashGrid`: cells are cubes of edge ``cell_size`` hashed into a
``dims`` table, so unbounded domains work and the build needs no bounding box and no host
synchronization (it is safe inside a captured CUDA graph).

Use in a kernel (the canonical pattern; the ``@wp.func`` helpers below keep it short)::

    from sim.pairs.neighbors import NeighborGrid, grid_sorted_index, within_radius

    @wp.kernel
    def count_neighbors(grid: wp.uint64, x: wp.array[wp.vec3], r: float,
                        out: wp.array[int]):
        tid = wp.tid()
        i = grid_sorted_index(grid, tid)   # visit particles in cell order (coherent memory)
        xi = x[i]
        c = int(0)
        for j in wp.hash_grid_query(grid, xi, r):
            if j != i and within_radius(xi, x[j], r):
                c += 1
        out[i] = c

    grid = NeighborGrid(device)
    grid.build(state.particle_x, cell_size=r)     # cell_size >= query radius
    wp.launch(count_neighbors, dim=n, inputs=[grid.id, state.particle_x, r, out])

Rules:

* The query visits every point in the 27 cells around ``x`` (a superset of the ball);
  always test the distance yourself (:func:`within_radius`).
* ``cell_size`` should equal the largest query radius; smaller cells miss neighbours.
* Determinism: points are bucketed by a stable sort of cell keys, so the visiting order
  is the same on every run and on CPU and CUDA; sums over neighbours are bit-reproducible
  on the CPU and deterministic on CUDA (no atomics involved).
* Dead particles are in the grid too; filter them with the alive flags in your kernel.
"""

from __future__ import annotations

import warp as wp

__all__ = [
    "NeighborGrid",
    "grid_sorted_index",
    "within_radius",
    "neighbor_count",
]


class NeighborGrid:
    """A hash grid over a point array, rebuilt on the device whenever points move.

    Args:
        device: The Warp device (name or object) the grid and its points live on.
        dims: Hash table size in cells per axis. 128^3 suits up to ~10^6 points; the
            table wraps, so a domain larger than ``dims * cell_size`` only costs more
            false candidates, never a wrong answer.

    Examples:
        >>> import numpy as np, warp as wp, sim
        >>> sim.init()
        >>> from sim.pairs.neighbors import NeighborGrid
        >>> x = wp.array(np.zeros((4, 3), np.float32), dtype=wp.vec3, device="cpu")
        >>> g = NeighborGrid("cpu", dims=(8, 8, 8))
        >>> g.build(x, 0.5)
        >>> g.cell_size
        0.5
    """

    def __init__(self, device=None, *, dims: tuple[int, int, int] = (128, 128, 128)) -> None:
        dims = tuple(int(d) for d in dims)
        if len(dims) != 3 or min(dims) <= 0:
            raise ValueError(f"NeighborGrid dims must be three positive ints, got {dims}")
        self.device = wp.get_device(device)
        self.dims = dims
        self.grid = wp.HashGrid(*dims, device=self.device)
        self.cell_size: float | None = None
        self.point_count = 0

    @property
    def id(self) -> wp.uint64:
        """The grid handle to pass to kernels (``grid: wp.uint64``)."""
        return self.grid.id

    def reserve(self, num_points: int) -> None:
        """Pre-allocate for ``num_points`` so a later build inside CUDA-graph capture
        does not allocate (optional; call before capture)."""
        self.grid.reserve(int(num_points))

    def build(self, positions: wp.array, cell_size: float) -> None:
        """Rebucket ``positions`` (``wp.array`` of ``wp.vec3`` on the grid's device) into
        cubes of edge ``cell_size`` [m]. Launches device work only (no host sync)."""
        cell_size = float(cell_size)
        if not cell_size > 0.0:
            raise ValueError(f"NeighborGrid cell_size must be > 0, got {cell_size}")
        self.grid.build(positions, cell_size)
        self.cell_size = cell_size
        self.point_count = positions.shape[0]


@wp.func
def grid_sorted_index(grid: wp.uint64, tid: int):
    """The particle that thread ``tid`` should handle so that neighbouring threads work on
    neighbouring particles (cell order). Falls back to ``tid`` for an unbuilt grid."""
    i = wp.hash_grid_point_id(grid, tid)
    if i < 0:
        return tid
    return i


@wp.func
def within_radius(xi: wp.vec3, xj: wp.vec3, radius: float):
    """True when |xj - xi| < radius (the exact test after a cell query)."""
    return wp.length_sq(xj - xi) < radius * radius


@wp.func
def neighbor_count(grid: wp.uint64, x: wp.array[wp.vec3], i: int, radius: float):
    """Number of other points within ``radius`` of point ``i`` (excludes ``i`` itself)."""
    xi = x[i]
    c = int(0)
    for j in wp.hash_grid_query(grid, xi, radius):
        if j != i and within_radius(xi, x[j], radius):
            c += 1
    return c
