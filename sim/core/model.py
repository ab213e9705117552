"""ModelBuilder (host-side lists) and Model (read-only device arrays)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import warp as wp

from . import _kernels as K
from .state import State


@runtime_checkable
class Force(Protocol):
    """A coupled force: it reads the whole state and accumulates into ``forces``.

    ``finalize(model)`` is called once by :meth:`ModelBuilder.finalize` (allocate device
    arrays there); ``apply`` is called every substep and must only launch kernels (no host
    synchronization), so that a frame's substeps can be captured as one CUDA graph.
    Optional methods the core uses when present:

    * ``stable_dt(model) -> float | None``: the explicit stability bound of this force [s],
      quoted by the divergence guard;
    * ``energy(model, state) -> float``: potential energy [J] for diagnostics;
    * ``init_state(model, state)``: add arrays to ``state.extra``.
    """

    def finalize(self, model: Model) -> None: ...

    def apply(self, model: Model, state: State, forces: wp.array) -> None: ...


@runtime_checkable
class Controller(Protocol):
    """Anything that changes the state once per frame outside the solver (emitters,
    kinematic animation, scene-graph drivers). ``pre_frame`` runs before a frame's substeps,
    with the frame's start time and length [s]; it may launch kernels but should not sync.
    Optional: ``finalize(model)``, ``init_state(model, state)``, ``post_frame(model, state,
    time)``, ``state_dict()`` / ``load_state_dict(d)`` for checkpoints (host-side data)."""

    def pre_frame(self, model: Model, state: State, time: float, frame_dt: float) -> None: ...


@dataclass
class SphereCollider:
    center: tuple[float, float, float]
    radius: float
    restitution: float = 0.5
    friction: float = 0.0


@dataclass
class BoxCollider:
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    restitution: float = 0.5
    friction: float = 0.0


@dataclass
class GroundCollider:
    height: float = 0.0
    restitution: float = 0.5
    friction: float = 0.0


class Model:
    """Read-only description of a simulation on one device.

    Attributes:
        device: The Warp device every array lives on.
        particle_count: Number of particle slots (live or free).
        particle_mass: Mass [kg], shape (particle_count,), float32; 0 = kinematic.
        particle_inv_mass: 1/mass [1/kg], 0 for kinematic particles.
        particle_radius: Radius [m] used by colliders and drawing.
        particle_color: Initial linear RGB color, ``wp.vec3``.
        particle_x0, particle_v0: Initial positions [m] and velocities [m/s].
        particle_alive0: Initial alive flags (int32).
        gravity: Uniform gravitational acceleration [m/s^2] (host tuple).
        forces: Coupled force objects, applied every substep in order.
        controllers: Per-frame controllers (emitters, animation).
        colliders: ``ground`` (GroundCollider | None), ``spheres``, ``boxes`` (host lists).
        force_params, collider_params: The structs the fused kernels read.
        max_speed: The divergence guard's speed limit [m/s].
        attributes: Named per-particle model arrays that components add (charge, ...).
    """

    def __init__(self, device: wp.context.Device) -> None:
        self.device = device
        self.particle_count = 0
        self.forces: list[Any] = []
        self.controllers: list[Any] = []
        self.attributes: dict[str, wp.array] = {}
        self.max_speed = 1.0e4

    def state(self, *, share_with: State | None = None) -> State:
        """A new state holding the initial conditions.

        Args:
            share_with: Another state whose single-buffered arrays (alive flags, ages,
                colors and ``extra``) this one aliases. The integrators never write those,
                so a double-buffered pair shares them and a step moves only x and v.
        """
        n = self.particle_count
        s = State()
        with wp.ScopedDevice(self.device):
            s.particle_x = wp.clone(self.particle_x0)
            s.particle_v = wp.clone(self.particle_v0)
            s.particle_f = wp.zeros(n, dtype=wp.vec3)
            s.time = wp.zeros(1, dtype=wp.float64)
            if share_with is not None:
                s.particle_alive = share_with.particle_alive
                s.particle_age = share_with.particle_age
                s.particle_color = share_with.particle_color
                s.extra = dict(share_with.extra)
                return s
            s.particle_alive = wp.clone(self.particle_alive0)
            s.particle_age = wp.zeros(n, dtype=wp.float32)
            s.particle_color = wp.clone(self.particle_color)
        for obj in (*self.forces, *self.controllers):
            init = getattr(obj, "init_state", None)
            if init is not None:
                init(self, s)
        return s

    @property
    def colliders_active(self) -> bool:
        c = self.colliders
        return c["ground"] is not None or bool(c["spheres"]) or bool(c["boxes"])

    @property
    def velocity_dependent_forces(self) -> bool:
        """True unless every coupled force declares ``velocity_dependent = False``."""
        return any(getattr(f, "velocity_dependent", True) for f in self.forces)

    @property
    def has_coupled_forces(self) -> bool:
        return bool(self.forces)

    def stable_dt(self) -> float | None:
        """The smallest explicit stability bound any force reports [s], or None."""
        bounds = []
        for f in self.forces:
            fn = getattr(f, "stable_dt", None)
            if fn is not None:
                b = fn(self)
                if b is not None:
                    bounds.append(float(b))
        return min(bounds) if bounds else None


class ModelBuilder:
    """Collects particles, forces and colliders on the host, then :meth:`finalize` builds a
    :class:`Model` on a device.

    Examples:
        >>> import sim
        >>> b = sim.ModelBuilder(gravity=(0.0, -9.81, 0.0))
        >>> i = b.add_particle((0.0, 1.0, 0.0), vel=(1.0, 0.0, 0.0), mass=0.1)
        >>> b.add_ground(restitution=0.8)
        >>> model = b.finalize("cpu")
        >>> model.particle_count
        1
    """

    def __init__(self, *, gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)) -> None:
        self.gravity = tuple(float(g) for g in gravity)
        self.drag_linear = 0.0
        self.drag_quadratic = 0.0
        self.wind = (0.0, 0.0, 0.0)
        self.max_speed = 1.0e4
        self._x: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self._m: list[np.ndarray] = []
        self._r: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._alive: list[np.ndarray] = []
        self._count = 0
        self.ground: GroundCollider | None = None
        self.spheres: list[SphereCollider] = []
        self.boxes: list[BoxCollider] = []
        self.forces: list[Any] = []
        self.controllers: list[Any] = []
        self.attributes: dict[str, np.ndarray] = {}

    # -- particles ---------------------------------------------------------------------
    @property
    def particle_count(self) -> int:
        return self._count

    def add_particle(
        self,
        pos,
        *,
        vel=(0.0, 0.0, 0.0),
        mass: float = 1.0,
        radius: float = 0.05,
        color=(0.8, 0.8, 0.8),
        alive: bool = True,
    ) -> int:
        """Add one particle; returns its index. ``mass = 0`` makes it kinematic (pinned)."""
        return self.add_particles(
            [pos], velocities=[vel], masses=mass, radii=radius, colors=[color], alive=alive
        ).start

    def add_particles(
        self,
        positions,
        *,
        velocities=None,
        masses=1.0,
        radii=0.05,
        colors=(0.8, 0.8, 0.8),
        alive=True,
    ) -> range:
        """Add many particles from arrays; scalars broadcast. Returns their index range.

        Args:
            positions: (N, 3) positions [m].
            velocities: (N, 3) velocities [m/s], default zero.
            masses: scalar or (N,) masses [kg]; 0 = kinematic.
            radii: scalar or (N,) radii [m].
            colors: (3,) or (N, 3) linear RGB.
            alive: bool or (N,) initial alive flags (free pool slots start dead).
        """
        x = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        n = x.shape[0]
        v = np.zeros((n, 3), np.float32) if velocities is None else velocities
        v = np.broadcast_to(np.asarray(v, np.float32), (n, 3))
        m = np.broadcast_to(np.asarray(masses, np.float32), (n,))
        r = np.broadcast_to(np.asarray(radii, np.float32), (n,))
        c = np.broadcast_to(np.asarray(colors, np.float32), (n, 3))
        a = np.broadcast_to(np.asarray(alive, np.int32), (n,))
        if np.any(m < 0) or not np.all(np.isfinite(m)):
            raise ValueError("particle masses must be finite and >= 0 (0 = kinematic)")
        if np.any(r < 0):
            raise ValueError("particle radii must be >= 0")
        for lst, arr in zip(
            (self._x, self._v, self._m, self._r, self._c, self._alive), (x, v, m, r, c, a)
        ):
            lst.append(np.array(arr))
        start = self._count
        self._count += n
        return range(start, self._count)

    def set_attribute(self, name: str, values) -> None:
        """A named per-particle model array (e.g. ``charge``), length particle_count."""
        self.attributes[name] = np.asarray(values, dtype=np.float32)

    # -- independent forces ------------------------------------------------------------
    def set_gravity(self, g) -> None:
        self.gravity = tuple(float(x) for x in g)

    def add_drag(self, *, linear: float = 0.0, quadratic: float = 0.0) -> None:
        """Drag relative to the wind: f = -k v_rel - c |v_rel| v_rel (summed over calls)."""
        self.drag_linear += float(linear)
        self.drag_quadratic += float(quadratic)

    def set_wind(self, velocity) -> None:
        """Air velocity [m/s] that drag acts relative to (wind needs a drag coefficient)."""
        self.wind = tuple(float(x) for x in velocity)

    # -- colliders ---------------------------------------------------------------------
    def add_ground(
        self, *, height: float = 0.0, restitution: float = 0.5, friction: float = 0.0
    ) -> None:
        self.ground = GroundCollider(height, restitution, friction)

    def add_sphere_collider(
        self, center, radius: float, *, restitution: float = 0.5, friction: float = 0.0
    ) -> None:
        self.spheres.append(SphereCollider(tuple(center), float(radius), restitution, friction))

    def add_box_collider(
        self, lower, upper, *, restitution: float = 0.5, friction: float = 0.0
    ) -> None:
        self.boxes.append(BoxCollider(tuple(lower), tuple(upper), restitution, friction))

    # -- components --------------------------------------------------------------------
    def add_force(self, force: Any) -> Any:
        """Register a coupled force object (see :class:`Force`)."""
        if not hasattr(force, "apply"):
            raise TypeError(f"{type(force).__name__} has no apply(model, state, forces)")
        self.forces.append(force)
        return force

    def add_controller(self, controller: Any) -> Any:
        """Register a per-frame controller (see :class:`Controller`)."""
        if not hasattr(controller, "pre_frame"):
            raise TypeError(f"{type(controller).__name__} has no pre_frame(...)")
        self.controllers.append(controller)
        return controller

    # -- finalize ----------------------------------------------------------------------
    def _cat(self, parts, shape, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

    def finalize(self, device=None) -> Model:
        """Copy everything to ``device`` and return the read-only :class:`Model`."""
        device = wp.get_device(device)
        model = Model(device)
        n = self._count
        model.particle_count = n
        x = self._cat(self._x, (0, 3), np.float32)
        v = self._cat(self._v, (0, 3), np.float32)
        m = self._cat(self._m, (0,), np.float32)
        r = self._cat(self._r, (0,), np.float32)
        c = self._cat(self._c, (0, 3), np.float32)
        a = self._cat(self._alive, (0,), np.int32)
        inv_m = np.where(m > 0.0, 1.0 / np.where(m > 0.0, m, 1.0), 0.0).astype(np.float32)
        with wp.ScopedDevice(device):
            model.particle_x0 = wp.array(x, dtype=wp.vec3)
            model.particle_v0 = wp.array(v, dtype=wp.vec3)
            model.particle_mass = wp.array(m, dtype=wp.float32)
            model.particle_inv_mass = wp.array(inv_m, dtype=wp.float32)
            model.particle_radius = wp.array(r, dtype=wp.float32)
            model.particle_color = wp.array(c, dtype=wp.vec3)
            model.particle_alive0 = wp.array(a, dtype=wp.int32)
            for name, vals in self.attributes.items():
                if vals.shape[0] != n:
                    raise ValueError(f"attribute '{name}' has {vals.shape[0]} values for {n} particles")
                model.attributes[name] = wp.array(vals, dtype=wp.float32)
        model.gravity = self.gravity
        model.drag_linear = self.drag_linear
        model.drag_quadratic = self.drag_quadratic
        model.wind = self.wind
        model.max_speed = self.max_speed
        model.colliders = {"ground": self.ground, "spheres": list(self.spheres), "boxes": list(self.boxes)}
        model.forces = list(self.forces)
        model.controllers = list(self.controllers)
        model.force_params = _force_params(model)
        model.collider_params = _collider_params(model)
        for obj in (*model.forces, *model.controllers):
            fin = getattr(obj, "finalize", None)
            if fin is not None:
                fin(model)
        return model


def _force_params(model: Model) -> K.ForceParams:
    p = K.ForceParams()
    p.gravity = wp.vec3(*model.gravity)
    p.drag_linear = float(model.drag_linear)
    p.drag_quadratic = float(model.drag_quadratic)
    p.wind = wp.vec3(*model.wind)
    p.has_coupled = 1 if model.forces else 0
    return p


def _collider_params(model: Model) -> K.ColliderParams:
    cp = K.ColliderParams()
    g = model.colliders["ground"]
    cp.ground = 0 if g is None else 1
    cp.ground_height = 0.0 if g is None else float(g.height)
    cp.ground_restitution = 0.0 if g is None else float(g.restitution)
    cp.ground_friction = 0.0 if g is None else float(g.friction)
    spheres, boxes = model.colliders["spheres"], model.colliders["boxes"]
    d = model.device

    def arr(vals, dtype, shape):
        return wp.array(np.asarray(vals, np.float32).reshape(shape), dtype=dtype, device=d)

    cp.sphere_count = len(spheres)
    cp.sphere_center = arr([s.center for s in spheres], wp.vec3, (-1, 3))
    cp.sphere_radius = arr([s.radius for s in spheres], wp.float32, (-1,))
    cp.sphere_restitution = arr([s.restitution for s in spheres], wp.float32, (-1,))
    cp.sphere_friction = arr([s.friction for s in spheres], wp.float32, (-1,))
    cp.box_count = len(boxes)
    cp.box_lower = arr([b.lower for b in boxes], wp.vec3, (-1, 3))
    cp.box_upper = arr([b.upper for b in boxes], wp.vec3, (-1, 3))
    cp.box_restitution = arr([b.restitution for b in boxes], wp.float32, (-1,))
    cp.box_friction = arr([b.friction for b in boxes], wp.float32, (-1,))
    return cp
