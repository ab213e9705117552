"""Scene sections of the spring-mass domain: [[cloth]], [[rope]], [[lattice]],
[[spring_mesh]], [waves] and [spring_solver].

Pick the solver in [sim]: ``solver = "springs"`` (semi-implicit Euler, fused; needs
substeps below the explicit bound, or ``[spring_solver] auto_substeps = true``) or
``solver = "springs_implicit"`` (Baraff-Witkin implicit Euler, stable at large steps).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from ..core.schema import SimSection
from ..core.visuals import ParticleGroup
from ..expression import evaluate
from ..schema import Color, NAME_PATTERN as _NAME, Vec3
from ..schema import BuildContext, BuildError, Name, Section, register_section
from .aero import add_cloth_air
from .builders import (
    LinearMotion,
    Oscillation,
    add_cloth_grid,
    add_kinematic_driver,
    add_mesh_springs,
    add_rope,
    add_soft_lattice,
)
from .repulsion import add_self_repulsion
from .shapes import catenary_points, resample_polyline
from .springs import springs_of
from .visuals import SpringLines
from .waves import add_wave_surface

_DEFAULT_INTEGRATOR = SimSection.model_fields["integrator"].default


class MotionSection(Section):
    """Animation of a body's pinned (kinematic) particles: offset(t) added to their rest
    positions."""

    type: Literal["oscillate", "linear"] = "oscillate"
    amplitude: Vec3 = Field((0.0, 0.0, 0.0), description="oscillation amplitude [m]")
    frequency: float = Field(0.5, ge=0, description="oscillation frequency [Hz]")
    phase: float = Field(0.0, description="oscillation phase [degrees]")
    velocity: Vec3 = Field((0.0, 0.0, 0.0), description="linear motion velocity [m/s]")

    def to_motion(self):
        if self.type == "linear":
            return LinearMotion(self.velocity)
        return Oscillation(self.amplitude, self.frequency, float(np.deg2rad(self.phase)))


class AirSection(Section):
    """Air pushing on the cloth's faces (pressure drag along the normals): what makes a
    flag flap. Independent of the particle drag of [forces]."""

    wind: Vec3 = Field((0.0, 0.0, 0.0), description="mean air velocity [m/s]")
    gust: Vec3 = Field((0.0, 0.0, 0.0), description="gust amplitude [m/s]")
    gust_frequency: float = Field(0.5, ge=0, description="[Hz]")
    density: float = Field(1.2, ge=0, description="air density [kg/m^3]")
    coefficient: float = Field(1.0, ge=0, description="pressure coefficient C")


class _Body(Section):
    name: str = "body"
    mass: float = Field(1.0, gt=0, description=(
        "total mass [kg] of the free particles, spread evenly (pinned ones: 0, not counted)"))
    stiffness: float = Field(1.0e3, ge=0, description="spring stiffness k [N/m]")
    damping: float = Field(0.5, ge=0, description="dashpot c [N s/m] on relative velocity")
    radius: float = Field(0.01, gt=0, description="particle radius for colliders [m]")
    color: Color = (0.8, 0.8, 0.8)
    velocity: Vec3 = Field((0.0, 0.0, 0.0), description="initial velocity [m/s]")
    material: str | None = None
    motion: MotionSection | None = Field(None, description="animate the pinned particles")

    @field_validator("name")
    @classmethod
    def _ascii(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError("must be an ASCII identifier (letters, digits, _)")
        return v


class ClothSection(_Body):
    """A rectangular cloth grid with structural, shear and bend springs."""

    name: str = "cloth"
    corner: Vec3 = Field((-0.5, 1.0, -0.5), description="corner of the rectangle [m]")
    edge_u: Vec3 = Field((1.0, 0.0, 0.0), description="first edge vector [m]")
    edge_v: Vec3 = Field((0.0, 0.0, 1.0), description="second edge vector [m]")
    resolution: tuple[int, int] = Field((16, 16), description="particles along edge_u, edge_v")
    mass: float = Field(0.5, gt=0, description="total mass [kg] of the free particles")
    shear_stiffness: float | None = Field(None, ge=0, description="diagonals (default: stiffness)")
    bend_stiffness: float = Field(50.0, ge=0, description="skip-one springs [N/m]")
    pinned: list[tuple[int, int]] = Field(default_factory=list,
                                          description="(iu, iv) grid points to pin")
    pin_edge: Literal["u_min", "u_max", "v_min", "v_max"] | None = None
    color: Color = (0.8, 0.3, 0.3)
    air: AirSection | None = Field(None, description="wind pressure on the faces")

    @field_validator("resolution")
    @classmethod
    def _res(cls, v):
        if min(v) < 2 or v[0] * v[1] > 50_000_000:
            raise ValueError("each side needs >= 2 particles")
        return v


class RopeSection(_Body):
    """A rope or chain from start to end."""

    name: str = "rope"
    start: Vec3 = (0.0, 2.0, 0.0)
    end: Vec3 = (1.0, 2.0, 0.0)
    segments: int = Field(20, ge=1, le=10_000_000)
    bend_stiffness: float = Field(0.0, ge=0, description="skip-one springs [N/m]")
    pin: list[int] = Field(default_factory=lambda: [0],
                           description="particle indices to pin (0 = start, -1 = end)")
    radius: float = Field(0.02, gt=0)
    line_color: Color = (0.9, 0.85, 0.7)
    line_width: float = Field(2.0, ge=1.0, le=64.0, description=(
        "drawn line width [px]; wider than 1 px: antialiased capsules"))
    color: Color = (0.8, 0.7, 0.5)
    shape: Literal["line", "polyline", "catenary"] = Field(
        "line", description="initial shape: the line start -> end, the polyline through "
        "points, or the catenary of length hung from start to end along gravity; particles "
        "sit at equal arc length")
    points: list[Vec3] | None = Field(None, description="shape 'polyline': its vertices [m]")
    length: float | None = Field(
        None, gt=0, description="natural length of the whole rope [m], shared by the "
        "segments in proportion to their initial lengths (default: the initial length; "
        "longer: slack, shorter: pre-stretched); shape 'catenary' needs it")


class SpringsSection(Section):
    """Springs between chosen particles of a [[particles]] group: a spring between two
    unequal masses, a pre-stretched spring, any hand-made network."""

    name: Name = "springs"
    particles: str = Field(description="name of the [[particles]] group the indices refer to")
    pairs: list[tuple[int, int]] = Field(
        min_length=1, description="(i, j) particle indices within the group (negative: from "
        "the end)")
    stiffness: float | list[float] = Field(description="k [N/m], one value or one per pair")
    damping: float = Field(0.0, ge=0, description="dashpot c [N s/m] on relative velocity")
    rest_length: float | list[float] | None = Field(
        None, description="rest length L [m], one value or one per pair (default: the "
        "initial distances)")
    line_color: Color = (0.9, 0.9, 0.9)
    visible: bool = Field(True, description="draw the springs as lines")


class LatticeSection(_Body):
    """A soft 3-D block (jelly) with edge and diagonal springs."""

    name: str = "jelly"
    lower: Vec3 = (-0.25, 0.5, -0.25)
    size: Vec3 = (0.5, 0.5, 0.5)
    resolution: tuple[int, int, int] = (5, 5, 5)
    diagonal_stiffness: float | None = Field(None, ge=0, description="default: stiffness")
    pinned: list[int] = Field(default_factory=list, description="lattice particle indices")
    color: Color = (0.3, 0.8, 0.4)

    @field_validator("resolution")
    @classmethod
    def _res(cls, v):
        if min(v) < 2:
            raise ValueError("each axis needs >= 2 particles")
        return v


class SpringMeshSection(_Body):
    """Springs along the edges of a triangle mesh given inline (files are read by frontends
    and handed over as arrays: ``sim.add_mesh_springs``)."""

    name: str = "mesh"
    points: list[Vec3]
    triangles: list[tuple[int, int, int]]
    bend_stiffness: float = Field(0.0, ge=0)
    pinned: list[int] = Field(default_factory=list)
    translate: Vec3 = (0.0, 0.0, 0.0)


class WaveDropSection(Section):
    """One scheduled drop on the wave surface."""

    time: float = Field(ge=0, description="[s]; lands in the frame that holds this time")
    position: tuple[float, float] = Field(description="(x, z) [m] in world coordinates")
    strength: float | None = Field(None, ge=0, description="[m/s] (default: drop_strength)")


class WavesSection(Section):
    """A height-field water surface (damped wave equation) with drops and a moving source."""

    name: str = "waves"
    center: Vec3 = Field((0.0, 0.0, 0.0), description="centre of the still surface [m]")
    size: tuple[float, float] = Field((2.0, 2.0), description="extent in x and z [m]")
    resolution: int = Field(64, ge=3, le=8192, description="vertices along the longer side")
    speed: float = Field(1.0, gt=0, description="wave speed c [m/s]")
    damping: float = Field(0.2, ge=0, description="gamma [1/s]")
    drop_rate: float = Field(1.0, ge=0, description="mean drops per second")
    drop_strength: float = Field(0.5, ge=0, description="downward kick of a drop [m/s]")
    drop_radius: float = Field(0.05, gt=0, description="drop radius [m]")
    source_amplitude: float = Field(0.0, description="moving source forcing [m/s^2] (0: off)")
    source_frequency: float = Field(1.0, ge=0, description="[Hz]")
    source_radius: float = Field(0.05, gt=0, description="[m]")
    source_path_radius: float = Field(0.3, ge=0, description="circle the source moves on [m]")
    source_path_speed: float = Field(1.0, description="angular speed on that circle [rad/s]")
    color: Color = (0.2, 0.4, 0.8)
    material: str | None = None
    initial_height: str | None = Field(
        None, description="height h [m] at t = 0 as an expression of x and z [m], measured "
        "from the surface's min corner (also size_x, size_z, pi; sin, cos, exp, sqrt, ...), "
        "e.g. a mode shape \"0.01 * cos(pi * x / size_x)\"; the surface starts at rest")
    initial_height_image: str | None = Field(
        None, description="height at t = 0 from a grayscale image (.png, .jpg, ...) or a "
        ".npy array, relative to the scene file, stretched over the surface bilinearly "
        "(image row 0 at min z, column 0 at min x); value v in [0, 1] gives "
        "initial_height_scale * v")
    initial_height_scale: float = Field(0.1, description="[m] height of image value 1")
    drops: list[WaveDropSection] = Field(
        default_factory=list, description="scheduled drops (besides drop_rate's random ones)")


class SelfRepulsionSection(Section):
    """Particle-particle repulsion among all spring bodies of the scene (cloth, ropes,
    lattices, meshes) through the engine's neighbour grid."""

    thickness: float = Field(gt=0, description="contact distance [m] (below the rest spacing)")
    stiffness: float = Field(500.0, ge=0, description="penalty stiffness [N/m]")
    damping: float = Field(0.0, ge=0, description="damping of the approach speed [N s/m]")


class SpringSolverSection(Section):
    """Options of the spring solvers."""

    cg_iterations: int = Field(40, ge=1, le=1000,
                               description="springs_implicit: CG iterations per step")
    newton_iterations: int | None = Field(
        None, ge=1, le=100,
        description="springs_implicit: Newton iterations per step (default: 1, or 6 with "
                    "colliders)")
    auto_substeps: bool = Field(
        False, description="springs: split each step below 0.9x the explicit bound")
    adaptive: bool | None = Field(
        None, description="springs_implicit: check each step's total energy and split a "
                          "step whose energy rose in two halves, down to max_halvings "
                          "(default: on for passive scenes with colliders)")
    max_halvings: int = Field(4, ge=0, le=10,
                              description="springs_implicit: the most times an energy-checked "
                                          "step is halved (4: down to 1/16 of it)")


def _unique_name(names, i, name):
    return name if names.count(name) == 1 else f"{name}_{i}"


def _animate(body, section, key: str, ctx: BuildContext) -> None:
    if section.motion is None:
        return
    if body.pinned.size == 0:
        raise BuildError(f"{key}.motion", "motion needs pinned particles to animate",
                         section.motion.model_dump())
    add_kinematic_driver(ctx.builder, body.pinned, section.motion.to_motion())


def _register(body, ctx: BuildContext) -> None:
    ctx.visuals.append(body.visual)
    ctx.extras.setdefault("spring_bodies", []).append(body)


def _build_cloth(items: list[ClothSection], ctx: BuildContext) -> None:
    names = [c.name for c in items]
    for i, c in enumerate(items):
        key = f"cloth[{i}]"
        ctx.check_material(f"{key}.material", c.material)
        if np.linalg.norm(np.cross(c.edge_u, c.edge_v)) == 0:
            raise BuildError(f"{key}.edge_v", "edge_u and edge_v must not be parallel", c.edge_v)
        try:
            body = add_cloth_grid(
                ctx.builder, corner=c.corner, edge_u=c.edge_u, edge_v=c.edge_v,
                resolution=c.resolution, mass=c.mass, stiffness=c.stiffness,
                shear_stiffness=c.shear_stiffness, bend_stiffness=c.bend_stiffness,
                damping=c.damping, pinned=c.pinned, pin_edge=c.pin_edge, radius=c.radius,
                color=c.color, velocity=c.velocity, name=_unique_name(names, i, c.name),
                material=c.material)
        except ValueError as exc:
            raise BuildError(key, str(exc)) from None
        _animate(body, c, key, ctx)
        if c.air is not None:
            a = c.air
            add_cloth_air(ctx.builder, body, density=a.density, coefficient=a.coefficient,
                          wind=a.wind, gust=a.gust, gust_frequency=a.gust_frequency)
        _register(body, ctx)


def _build_rope(items: list[RopeSection], ctx: BuildContext) -> None:
    names = [r.name for r in items]
    for i, r in enumerate(items):
        key = f"rope[{i}]"
        ctx.check_material(f"{key}.material", r.material)
        n = r.segments + 1
        bad = [p for p in r.pin if not -n <= p < n]
        if bad:
            raise BuildError(f"{key}.pin", f"pin indices must lie in [-{n}, {n})", bad)
        points, rest = _rope_shape(r, key, ctx)
        body = add_rope(ctx.builder, r.start, r.end, r.segments, mass=r.mass,
                        stiffness=r.stiffness, damping=r.damping,
                        bend_stiffness=r.bend_stiffness, pin=r.pin, radius=r.radius,
                        color=r.color, velocity=r.velocity,
                        name=_unique_name(names, i, r.name), material=r.material,
                        points=points, rest_length=rest)
        body.visual.color = r.line_color
        body.visual.width = r.line_width
        _animate(body, r, key, ctx)
        _register(body, ctx)


def _rope_shape(r: RopeSection, key: str, ctx: BuildContext):
    """(initial points or None, per-segment rest lengths or None) of a [[rope]] block."""
    n = r.segments + 1
    if r.shape != "polyline" and r.points is not None:
        raise BuildError(f"{key}.points", "points are the vertices of shape 'polyline' (set "
                         "shape = \"polyline\")", r.points)
    if r.shape == "line" and r.length is None:
        return None, None
    try:
        if r.shape == "catenary":
            if r.length is None:
                raise BuildError(f"{key}.length", "shape 'catenary' needs the rope's length [m]")
            x = catenary_points(r.start, r.end, r.length, n, down=ctx.builder.gravity)
        elif r.shape == "polyline":
            if not r.points or len(r.points) < 2:
                raise BuildError(f"{key}.points", "shape 'polyline' needs at least 2 points",
                                 r.points)
            x = resample_polyline(r.points, n)
        else:
            x = resample_polyline([r.start, r.end], n)
    except ValueError as exc:
        if isinstance(exc, BuildError):
            raise
        field_name = {"catenary": "length", "polyline": "points", "line": "end"}[r.shape]
        raise BuildError(f"{key}.{field_name}", str(exc), getattr(r, field_name)) from None
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    if r.length is None or r.shape == "catenary":
        return x, None  # the initial shape is at rest
    if not seg.sum() > 0:
        raise BuildError(f"{key}.length", "the rope's initial shape has zero length to scale")
    return x, seg * (r.length / seg.sum())


def _build_springs(items: list[SpringsSection], ctx: BuildContext) -> None:
    groups = {v.name: v for v in ctx.visuals if isinstance(v, ParticleGroup)}
    names = [s.name for s in items]
    for i, s in enumerate(items):
        key = f"springs[{i}]"
        g = groups.get(s.particles)
        if g is None:
            known = ", ".join(sorted(groups)) or "none"
            raise BuildError(f"{key}.particles", f"no [[particles]] group named "
                             f"'{s.particles}' (groups: {known})", s.particles)
        pairs = np.asarray(s.pairs, np.int64).reshape(-1, 2)
        if pairs.min() < -g.count or pairs.max() >= g.count:
            raise BuildError(f"{key}.pairs", f"indices must lie in [-{g.count}, {g.count}) "
                             f"(group '{g.name}' has {g.count} particles)", s.pairs)
        pairs %= g.count
        if np.any(pairs[:, 0] == pairs[:, 1]):
            raise BuildError(f"{key}.pairs", "a spring needs two different particles", s.pairs)
        for field_name in ("stiffness", "rest_length"):
            val = getattr(s, field_name)
            if isinstance(val, list) and len(val) != len(pairs):
                raise BuildError(f"{key}.{field_name}", f"expected one value or {len(pairs)} "
                                 f"(one per pair), got {len(val)}", val)
            if val is not None and np.any(np.asarray(val, np.float64) < 0):
                raise BuildError(f"{key}.{field_name}", "must be >= 0", val)
        springs_of(ctx.builder).add(pairs[:, 0] + g.start, pairs[:, 1] + g.start,
                                    stiffness=s.stiffness, damping=s.damping,
                                    rest_length=s.rest_length)
        if s.visible:
            lines = SpringLines(_unique_name(names, i, s.name), g.start, g.count,
                                pairs.astype(np.int32), g.material, color=s.line_color,
                                draw_particles=False)
            ctx.visuals.append(lines)


def _build_lattice(items: list[LatticeSection], ctx: BuildContext) -> None:
    names = [x.name for x in items]
    for i, s in enumerate(items):
        key = f"lattice[{i}]"
        ctx.check_material(f"{key}.material", s.material)
        if min(s.size) <= 0:
            raise BuildError(f"{key}.size", "lattice size must be > 0 on every axis", s.size)
        try:
            body = add_soft_lattice(
                ctx.builder, lower=s.lower, size=s.size, resolution=s.resolution, mass=s.mass,
                stiffness=s.stiffness, diagonal_stiffness=s.diagonal_stiffness,
                damping=s.damping, radius=s.radius, color=s.color, velocity=s.velocity,
                pinned=s.pinned, name=_unique_name(names, i, s.name), material=s.material)
        except ValueError as exc:
            raise BuildError(f"{key}.pinned", str(exc), s.pinned) from None
        _animate(body, s, key, ctx)
        _register(body, ctx)


def _build_spring_mesh(items: list[SpringMeshSection], ctx: BuildContext) -> None:
    names = [x.name for x in items]
    for i, s in enumerate(items):
        key = f"spring_mesh[{i}]"
        ctx.check_material(f"{key}.material", s.material)
        pts = np.asarray(s.points, np.float64) + np.asarray(s.translate)
        tri = np.asarray(s.triangles, np.int64)
        if tri.size == 0 or tri.min() < 0 or tri.max() >= len(pts):
            raise BuildError(f"{key}.triangles",
                             f"triangle indices must lie in [0, {len(pts)})", None)
        try:
            body = add_mesh_springs(
                ctx.builder, pts, tri, mass=s.mass, stiffness=s.stiffness, damping=s.damping,
                bend_stiffness=s.bend_stiffness, pinned=s.pinned, radius=s.radius,
                color=s.color, velocity=s.velocity, name=_unique_name(names, i, s.name),
                material=s.material)
        except ValueError as exc:
            raise BuildError(key, str(exc)) from None
        _animate(body, s, key, ctx)
        _register(body, ctx)


def _build_waves(w: WavesSection | None, ctx: BuildContext) -> None:
    if w is None:
        return
    ctx.check_material("waves.material", w.material)
    if min(w.size) <= 0:
        raise BuildError("waves.size", "wave surface size must be > 0", w.size)
    h0 = _wave_initial_height(w, ctx)
    drops = [(d.time, d.position[0], d.position[1],
              w.drop_strength if d.strength is None else d.strength) for d in w.drops]
    body = add_wave_surface(
        ctx.builder, center=w.center, size=w.size, resolution=w.resolution, speed=w.speed,
        damping=w.damping, drop_rate=w.drop_rate, drop_strength=w.drop_strength,
        drop_radius=w.drop_radius, source_amplitude=w.source_amplitude,
        source_frequency=w.source_frequency, source_radius=w.source_radius,
        source_path_radius=w.source_path_radius, source_path_speed=w.source_path_speed,
        seed=ctx.seed, color=w.color, name=w.name, material=w.material, initial_height=h0,
        drops=drops)
    ctx.visuals.append(body.visual)


def _read_height_image(path) -> np.ndarray:
    """(H, W) values in [0, 1] of a grayscale image (RGB is averaged) or a .npy array."""
    if path.suffix == ".npy":
        a = np.asarray(np.load(path, allow_pickle=False), np.float64)
    else:
        import imageio.v3 as iio  # lazily: only scenes that use an image need it

        raw = iio.imread(path)
        a = raw.astype(np.float64)
        if np.issubdtype(raw.dtype, np.integer):
            a /= np.iinfo(raw.dtype).max
        if a.ndim == 3:
            a = a[..., :3].mean(axis=2)
    if a.ndim != 2 or min(a.shape) < 2:
        raise ValueError(f"expected a 2-D image of at least 2 x 2, got shape {a.shape}")
    return a


def _bilinear(img: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Resample (H, W) to (rows, cols) with corners on corners (separable linear)."""
    h, w = img.shape
    xs = np.linspace(0.0, w - 1, cols)
    zs = np.linspace(0.0, h - 1, rows)
    tmp = np.stack([np.interp(xs, np.arange(w), row) for row in img])  # (h, cols)
    return np.stack([np.interp(zs, np.arange(h), tmp[:, k]) for k in range(cols)], 1)


def _wave_initial_height(w: WavesSection, ctx: BuildContext):
    if w.initial_height is not None and w.initial_height_image is not None:
        raise BuildError("waves.initial_height_image", "give initial_height or "
                         "initial_height_image, not both", w.initial_height_image)
    if w.initial_height is not None:
        try:
            evaluate(w.initial_height, {"x": np.zeros(1), "z": np.zeros(1),
                                        "size_x": w.size[0], "size_z": w.size[1]})
        except ValueError as exc:
            raise BuildError("waves.initial_height", str(exc), w.initial_height) from None

        def height(x, z):
            try:
                return evaluate(w.initial_height, {"x": x, "z": z, "size_x": w.size[0],
                                                   "size_z": w.size[1]})
            except ValueError as exc:
                raise BuildError("waves.initial_height", str(exc), w.initial_height) from None

        return height
    if w.initial_height_image is not None:
        key = "waves.initial_height_image"
        path = ctx.resolve_asset(key, w.initial_height_image)
        try:
            img = _read_height_image(path)
        except (OSError, ValueError) as exc:
            raise BuildError(key, f"cannot read the height image: {exc}",
                             w.initial_height_image) from None
        dx = max(w.size) / (w.resolution - 1)  # the grid add_wave_surface makes
        cols, rows = int(round(w.size[0] / dx)) + 1, int(round(w.size[1] / dx)) + 1
        return w.initial_height_scale * _bilinear(img, rows, cols)
    return None


def _build_repulsion(r: SelfRepulsionSection | None, ctx: BuildContext) -> None:
    if r is None:
        return
    bodies = ctx.extras.get("spring_bodies", [])
    if not bodies:
        raise BuildError("self_repulsion", "needs spring bodies ([[cloth]], [[rope]], "
                         "[[lattice]] or [[spring_mesh]])")
    add_self_repulsion(ctx.builder, bodies, thickness=r.thickness, stiffness=r.stiffness,
                       damping=r.damping)


def _build_solver(s: SpringSolverSection | None, ctx: BuildContext) -> None:
    """Pass each spring solver only the options it takes (runs for every scene: also checks
    ``[sim] integrator`` against ``solver = "springs_implicit"``)."""
    sim_cfg = getattr(ctx.scene, "sim", None)
    solver = sim_cfg.solver if sim_cfg is not None else ""
    integrator = ctx.solver_options.get("integrator", _DEFAULT_INTEGRATOR)
    if solver == "springs_implicit":
        # the [sim] default is always passed; a chosen integrator would be ignored
        ctx.solver_options.pop("integrator", None)
        if integrator != _DEFAULT_INTEGRATOR:
            raise BuildError("sim.integrator", "solver \"springs_implicit\" is its own "
                             "integrator (backward Euler); the core integrators run with "
                             "solver \"springs\" or \"particles\"", integrator)
    if s is None:
        return
    if not solver.startswith("springs"):
        raise BuildError("spring_solver", "[spring_solver] needs [sim] solver = \"springs\" or "
                         "\"springs_implicit\"", solver)
    if solver == "springs_implicit":
        if s.auto_substeps:
            raise BuildError("spring_solver.auto_substeps", "auto_substeps applies to solver "
                             "\"springs\" (springs_implicit is stable at any step)", True)
        ctx.solver_options["cg_iterations"] = s.cg_iterations
        if s.newton_iterations is not None:
            ctx.solver_options["newton_iterations"] = s.newton_iterations
        if s.adaptive is not None:
            ctx.solver_options["adaptive"] = s.adaptive
        ctx.solver_options["max_halvings"] = s.max_halvings
        return
    for key in ("adaptive", "max_halvings"):
        value = getattr(s, key)
        if value != SpringSolverSection.model_fields[key].default:
            raise BuildError(f"spring_solver.{key}", f"{key} applies to solver "
                             "\"springs_implicit\" (solver \"springs\" takes explicit steps "
                             "below its stability bound)", value)
    if s.newton_iterations is not None:
        raise BuildError("spring_solver.newton_iterations", "newton_iterations applies to "
                         "solver \"springs_implicit\" (solver \"springs\" has no Newton "
                         "solve)", s.newton_iterations)
    if s.cg_iterations != SpringSolverSection.model_fields["cg_iterations"].default:
        raise BuildError("spring_solver.cg_iterations", "cg_iterations applies to solver "
                         "\"springs_implicit\" (solver \"springs\" has no linear solve)",
                         s.cg_iterations)
    if s.auto_substeps and integrator != _DEFAULT_INTEGRATOR:
        raise BuildError("spring_solver.auto_substeps", "auto_substeps splits the fused "
                         "semi-implicit Euler step only; with sim.integrator = "
                         f"\"{integrator}\" set [sim] substeps instead", True)
    ctx.solver_options["auto_substeps"] = s.auto_substeps


register_section("cloth", ClothSection, many=True, build=_build_cloth, order=50,
                 doc="cloth grids: structural / shear / bend springs, pins, animated rail")
register_section("rope", RopeSection, many=True, build=_build_rope, order=50,
                 doc="ropes and chains of particles")
register_section("springs", SpringsSection, many=True, build=_build_springs, order=50,
                 doc="springs between chosen particles of a [[particles]] group")
register_section("lattice", LatticeSection, many=True, build=_build_lattice, order=50,
                 doc="soft 3-D lattices (jelly) with diagonal springs")
register_section("spring_mesh", SpringMeshSection, many=True, build=_build_spring_mesh,
                 order=50, doc="springs along the edges of an inline triangle mesh")
register_section("waves", WavesSection, build=_build_waves, order=50,
                 doc="height-field water surface with drops and a moving source")
register_section("self_repulsion", SelfRepulsionSection, build=_build_repulsion, order=52,
                 doc="particle self-repulsion of the spring bodies (neighbour grid)")
register_section("spring_solver", SpringSolverSection, build=_build_solver, order=55,
                 doc="spring solver options: cg_iterations, newton_iterations, adaptive, "
                     "max_halvings, auto_substeps")


# -- memory estimates before allocation (sim/limits.py) -------------------------------------
# Peak bytes measured on the CPU device (Warp CPU) at two sizes each: a rope 471 per
# segment, a cloth 1,895 per grid point, a lattice 3,637 per particle (13 springs each);
# rounded up and split host (builder lists of springs and faces) / device (model, states).
ROPE_BYTES, CLOTH_BYTES, LATTICE_BYTES = (320, 200), (1300, 700), (2600, 1200)
WAVE_BYTES = (560, 320)  # per height-field vertex: 832 measured


def _estimate_bodies(kind: str, per: tuple[int, int], count) -> Callable:
    def estimate(items, ctx) -> None:
        for i, it in enumerate(items):
            n, key, value = count(it)
            ctx.add(f"{kind}[{i}].{key}", host=n * per[0], device=n * per[1], value=value)
    return estimate


def _estimate_waves(w: WavesSection, ctx) -> None:
    n = w.resolution * w.resolution  # the shorter side has at most as many vertices
    ctx.add("waves.resolution", host=n * WAVE_BYTES[0], device=n * WAVE_BYTES[1],
            value=w.resolution)
    if w.initial_height_image:
        key = "waves.initial_height_image"
        p = ctx.regular_file(key, w.initial_height_image)
        from ..limits import image_pixels

        px = image_pixels(p) if p is not None else None
        if px:  # decoded as float64 gray plus its resampling
            ctx.add(key, host=24 * px, value=w.initial_height_image)


def _register_estimates() -> None:
    from ..limits import register_estimate

    register_estimate("rope", _estimate_bodies(
        "rope", ROPE_BYTES, lambda r: (r.segments + 1, "segments", r.segments)))
    register_estimate("cloth", _estimate_bodies(
        "cloth", CLOTH_BYTES, lambda c: (c.resolution[0] * c.resolution[1], "resolution",
                                         c.resolution)))
    register_estimate("lattice", _estimate_bodies(
        "lattice", LATTICE_BYTES, lambda s: (s.resolution[0] * s.resolution[1]
                                             * s.resolution[2], "resolution", s.resolution)))
    register_estimate("waves", _estimate_waves)


_register_estimates()
