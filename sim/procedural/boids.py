"""Flocking (Reynolds' boids) as a core Force over the engine's neighbour grid.

Every substep the agents (the flock's slice of the particle array, not the model's other
particles) are bucketed into :class:`sim.pairs.neighbors.NeighborGrid` (launch-only,
graph-capturable) and one kernel of ``count`` threads sums, per agent, over the agents within
the neighbourhood radius: separation (away from agents closer than the separation
radius, growing as they approach), alignment (towards the neighbours' mean velocity) and
cohesion (towards their centroid). A speed band [min_speed, max_speed], avoidance of the
core's colliders (ground, spheres, boxes, by a look-ahead margin) and a soft home sphere
keep the flock in the shot. The result is an acceleration times the agent's mass added to
the coupled forces, so any core integrator moves the flock; the cost is O(n k) for k
neighbours per agent, which scales to 10^5-10^6 agents on a GPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import _kernels as K


@dataclass
class BoidsConfig:
    """Steering gains and limits (accelerations [m/s^2] per unit of each rule's input).

    Attributes:
        radius: Neighbourhood radius for alignment and cohesion [m].
        separation_radius: Agents closer than this repel [m].
        separation, alignment, cohesion: Rule gains (0 switches a rule off).
        min_speed, max_speed: Speed band [m/s]; speed_gain: [1/s].
        avoid_distance: Look-ahead margin around colliders [m]; avoid: gain.
        bounds_center, bounds_radius, bounds: Soft home sphere (radius 0: none).
        max_accel: Clamp of the summed steering [m/s^2] (0: none).
    """

    radius: float = 1.0
    separation_radius: float = 0.4
    separation: float = 20.0
    alignment: float = 2.0
    cohesion: float = 1.0
    min_speed: float = 1.0
    max_speed: float = 4.0
    speed_gain: float = 4.0
    avoid_distance: float = 1.0
    avoid: float = 30.0
    bounds_center: tuple[float, float, float] = (0.0, 2.0, 0.0)
    bounds_radius: float = 0.0
    bounds: float = 1.0
    max_accel: float = 0.0


class Boids:
    """A flock: ``count`` agents added to the builder plus their steering Force.

    Args:
        builder: The model builder.
        positions, velocities: (N, 3) initial agents [m], [m/s].
        config: :class:`BoidsConfig`.
        mass, radius, color: Per-agent mass [kg], drawing radius [m], RGB.

    Examples:
        >>> import numpy as np, sim
        >>> from sim.procedural import Boids, BoidsConfig
        >>> b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        >>> rng = np.random.default_rng(0)
        >>> flock = Boids(b, rng.random((50, 3)), rng.normal(size=(50, 3)), BoidsConfig())
        >>> s = sim.Simulator(b.finalize("cpu"), fps=30, substeps=2)
        >>> s.run(2)
    """

    velocity_dependent = True

    def __init__(self, builder, positions, velocities=None, config: BoidsConfig | None = None,
                 *, mass: float = 1.0, radius: float = 0.05, color=(0.2, 0.2, 0.25),
                 name: str = "flock") -> None:
        self.config = config or BoidsConfig()
        c = self.config
        if c.radius <= 0 or c.separation_radius < 0 or c.max_speed <= 0:
            raise ValueError("boids need radius > 0, separation_radius >= 0, max_speed > 0")
        if c.min_speed > c.max_speed:
            raise ValueError("boids min_speed must not exceed max_speed")
        if mass <= 0:
            raise ValueError("boids need mass > 0")
        x = np.asarray(positions, np.float32).reshape(-1, 3)
        self.name = name
        self.range = builder.add_particles(x, velocities=velocities, masses=mass, radii=radius,
                                           colors=color)
        self.start, self.count = self.range.start, len(self.range)
        builder.add_force(self)

    def finalize(self, model) -> None:
        from sim.pairs.neighbors import NeighborGrid

        c = self.config
        p = K.BoidParams()
        p.start, p.count = self.start, self.count
        p.radius, p.separation_radius = float(c.radius), float(c.separation_radius)
        p.w_separation, p.w_alignment, p.w_cohesion = (float(c.separation), float(c.alignment),
                                                       float(c.cohesion))
        p.min_speed, p.max_speed = float(c.min_speed), float(c.max_speed)
        p.w_speed = float(c.speed_gain)
        p.avoid_distance, p.w_avoid = float(c.avoid_distance), float(c.avoid)
        p.bounds_center, p.bounds_radius = wp.vec3(*c.bounds_center), float(c.bounds_radius)
        p.w_bounds, p.max_accel = float(c.bounds), float(c.max_accel)
        self.params = p
        self.cell = max(c.radius, c.separation_radius)
        n = self.count  # the grid holds the flock only, not the model's other particles
        dims = 128 if n > 200_000 else (64 if n > 20_000 else 32)
        self.grid = NeighborGrid(model.device, dims=(dims, dims, dims))
        self.grid.reserve(n)

    def apply(self, model, state, forces) -> None:
        if self.count == 0:
            return
        x = state.particle_x[self.start:self.start + self.count]  # a view, no copy
        self.grid.build(x, self.cell)  # grid point ids are flock-local
        wp.launch(K.boids_steer, dim=self.count,
                  inputs=[self.grid.id, self.params, model.collider_params, model.particle_mass,
                          state.particle_x, state.particle_v, state.particle_alive],
                  outputs=[forces], device=model.device)


@dataclass
class BirdsVisual:
    """Draw a flock as instances of a cone turned along each agent's velocity.

    Attributes:
        flock: The :class:`Boids`.
        size: Body length [m] (width 0.5 size, height 0.2 size).
        material: Material name.
    """

    name: str
    flock: Boids
    size: float = 0.25
    material: str | None = None

    def matrices(self, model, state, out: wp.array) -> wp.array:
        """Fill ``out`` (``wp.array(mat44)``, one per agent) on the device (launch only)."""
        from . import _graph_kernels as GK

        s = self.size
        wp.launch(GK.heading_matrices, dim=self.flock.count,
                  inputs=[self.flock.start, state.particle_x, state.particle_v,
                          state.particle_alive, s, 0.5 * s, 0.2 * s],
                  outputs=[out], device=model.device)
        return out


def order_parameter(v: np.ndarray) -> float:
    """|mean(v / |v|)|: 1 for a perfectly aligned flock, ~1/sqrt(N) for random headings."""
    v = np.asarray(v, np.float64)
    u = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return float(np.linalg.norm(u.mean(axis=0)))
