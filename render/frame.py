"""Frame v1: the one hand-off from the engine to every frontend.

A :class:`Frame` holds the time, the camera, the lights, the materials and a list of
drawables as device arrays that alias the engine's State where they can, so building a
Frame copies nothing. The software rasterizer, the moderngl renderer, the PyVista preview
and the USD writer all draw the same Frame, so their results can be compared.

Conventions: right-handed, Y up, SI units, radians; colors are linear RGB floats.
Matrices are row-major 4x4 NumPy float32 arrays acting on column vectors (p' = M p).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import warp as wp


class LightKind(enum.IntEnum):
    AMBIENT = 0
    POINT = 1  # homogeneous w = 1
    DIRECTIONAL = 2  # homogeneous w = 0
    SPOT = 3


class Shading(enum.IntEnum):
    FLAT = 0  # one shade per polygon
    GOURAUD = 1  # lit per vertex, colors interpolated
    PHONG = 2  # normals interpolated, lit per fragment
    UNLIT = 3  # base color + emission only


class Reflection(enum.IntEnum):
    PHONG = 0  # (r . v)^beta
    BLINN_PHONG = 1  # (n . h)^beta


@dataclass
class Camera:
    """A pinhole or orthographic camera.

    Attributes:
        eye, target, up: Look-at frame [m].
        fov_y: Vertical field of view [rad] (perspective).
        near, far: Clip distances [m] (> 0).
        projection: "perspective" or "orthographic".
        ortho_height: Height of the view volume [m] (orthographic).
    """

    eye: tuple[float, float, float] = (0.0, 1.5, 5.0)
    target: tuple[float, float, float] = (0.0, 0.5, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y: float = np.deg2rad(45.0)
    near: float = 0.05
    far: float = 200.0
    projection: str = "perspective"
    ortho_height: float = 4.0


class ToneMap(enum.IntEnum):
    NONE = 0  # clamp to [0, 1] (the classic pipeline)
    REINHARD = 1  # c / (1 + c)
    FILMIC = 2  # the ACES filmic curve fitted by Narkowicz (2015)


@dataclass
class RenderSettings:
    """Frame-wide render options every renderer reads (the scene's ``[render]`` section).

    Attributes:
        antialias: "none" or "msaa": multisample antialiasing of the opaque meshes (2 x 2
            coverage samples per pixel, shaded once per pixel and triangle; GL: 4x MSAA).
            Independent of the renderers' supersampling factor (``samples``).
        shadows: Lights cast shadows (each light's ``shadows`` overrides this).
        shadow_resolution: Texels per side of a shadow map (of each cube-map face).
        shadow_pcf: Percentage-closer filter radius [texels]: (2 r + 1)^2 bilinear taps.
        exposure: [EV] linear colors are scaled by 2^exposure before tone mapping.
        tone_map: :class:`ToneMap` applied per sample before the SSAA resolve.
        motion_blur: Blur moving opaque particles that carry velocities: each is drawn as
            the capsule it sweeps while the shutter is open (a velocity-stretched
            impostor); blended and additive ones weight their alpha / light by the
            fraction of the shutter they cover each pixel. Meshes with motion
            (:class:`MeshMotion`) are drawn at ``motion_samples`` sub-frame times over the
            open shutter and averaged (:meth:`motion_times`).
        shutter: Open time of the shutter as a fraction of the frame interval.
        motion_samples: Sub-frame samples of moving meshes with motion blur.
        oit: Weighted blended order-independent transparency for alpha-blended point sets
            (instead of sorting them back to front).
        fps: Frames per second of the shot (the shutter's time base).
    """

    antialias: str = "none"
    shadows: bool = False
    shadow_resolution: int = 1024
    shadow_pcf: int = 1
    exposure: float = 0.0
    tone_map: ToneMap = ToneMap.NONE
    motion_blur: bool = False
    shutter: float = 0.5
    motion_samples: int = 4
    oit: bool = False
    fps: float = 30.0

    @property
    def half_shutter(self) -> float:
        """[s] Half the shutter's open time with motion blur on, else 0: a particle is drawn
        as its sweep from c - v half_shutter to c + v half_shutter."""
        return 0.5 * self.shutter / self.fps if self.motion_blur and self.fps > 0 else 0.0

    def motion_times(self) -> list[float]:
        """[s] The sub-frame times of moving meshes relative to the frame time: stratified
        over the open shutter and centred on the frame, tau_k = ((k + 1/2) / S - 1/2) *
        shutter / fps for k < S = ``motion_samples`` (one sample per equal slice of the
        shutter, at its centre). Every renderer draws the same times; [0.0] without blur."""
        if not self.motion_blur or self.fps <= 0 or self.shutter <= 0:
            return [0.0]
        s = max(int(self.motion_samples), 1)
        return [((k + 0.5) / s - 0.5) * self.shutter / self.fps for k in range(s)]


@dataclass
class Light:
    """One light source (the lecture notes' model).

    Attributes:
        kind: :class:`LightKind`.
        position: Point / spot position [m].
        direction: Direction the light travels (directional, spot), unit vector.
        ambient, diffuse, specular: Per-light RGB intensities (La, Ld, Ls).
        attenuation: (a, b, c) of 1 / (a + b d + c d^2); point and spot lights.
        spot_cutoff: Half-angle of the spot cone [rad] (the outer cone).
        spot_exponent: alpha of the cos^alpha falloff inside the cone.
        spot_inner: Inner cone half-angle [rad] or None. When set, the spot falls off by
            smoothstep(cos(spot_cutoff), cos(spot_inner), cos(angle)) (full inside the inner
            cone, none outside the outer one) instead of cos^alpha.
        shadows: Cast shadows (shadow map; a cube map for point lights); None follows
            ``RenderSettings.shadows``. Ambient lights never cast.
        shadow_bias: Constant depth bias [shadow-map texels].
        shadow_slope_bias: Slope-scaled bias in units of ``reach tan(theta)`` texels, theta
            the angle between the surface normal and the light, reach = (PCF radius + 1)
            sqrt 2 the farthest filter tap (1: the receiver's tangent plane at that tap).
        shadow_resolution: Texels per side of this light's map (each cube face), or None
            for ``RenderSettings.shadow_resolution``.
    """

    kind: LightKind = LightKind.POINT
    position: tuple[float, float, float] = (2.0, 4.0, 3.0)
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    ambient: tuple[float, float, float] = (0.0, 0.0, 0.0)
    diffuse: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular: tuple[float, float, float] = (1.0, 1.0, 1.0)
    attenuation: tuple[float, float, float] = (1.0, 0.0, 0.0)
    spot_cutoff: float = np.deg2rad(30.0)
    spot_exponent: float = 8.0
    name: str = "light"
    spot_inner: float | None = None
    shadows: bool | None = None
    shadow_bias: float = 1.0
    shadow_slope_bias: float = 1.5
    shadow_resolution: int | None = None

    def casts_shadows(self, settings: RenderSettings) -> bool:
        """Whether this light casts shadows under ``settings`` (never an ambient light)."""
        if self.kind == LightKind.AMBIENT:
            return False
        return settings.shadows if self.shadows is None else bool(self.shadows)


@dataclass
class Material:
    """Surface description shared by every frontend.

    Attributes:
        ka, kd, ks: Ambient, diffuse and specular reflectance (RGB).
        shininess: Specular exponent beta.
        emission: Emitted RGB (added unlit).
        alpha: Opacity in [0, 1] (1 = opaque).
        shading: :class:`Shading`; reflection: :class:`Reflection`.
        cull_backfaces: Drop triangles facing away from the camera.
        blend: None (opaque) or a (src_factor, dst_factor) pair of factor names
            ("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA", "ONE", ...); blend_equation "add", ...
        textures: Map slot name ("diffuse", "height", "normal", "environment") to a
            texture description owned by the texture module (issue: mapping).
        params: Further per-material parameters of later features (reflectivity, wrap...).
    """

    name: str = "default"
    ka: tuple[float, float, float] = (0.1, 0.1, 0.1)
    kd: tuple[float, float, float] = (0.8, 0.8, 0.8)
    ks: tuple[float, float, float] = (0.3, 0.3, 0.3)
    shininess: float = 32.0
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alpha: float = 1.0
    shading: Shading = Shading.PHONG
    reflection: Reflection = Reflection.BLINN_PHONG
    cull_backfaces: bool = True
    blend: tuple[str, str] | None = None
    blend_equation: str = "add"
    textures: dict[str, object] = field(default_factory=dict)
    params: dict[str, object] = field(default_factory=dict)


@dataclass
class MeshMotion:
    """How a mesh moves around the frame time, for motion blur (first order in time).

    A renderer draws the mesh at a sub-frame time ``tau`` [s] (relative to the frame) as
    follows, each in its own code:

    * vertices: ``p(tau) = p + tau * velocities`` (model space, before ``world`` and the
      instance matrix): deforming meshes (cloth) give the engine's per-vertex velocities;
    * instances: with ``f = tau / dt``, every column ``c`` of the upper 3x3 block of the
      instance matrix turns from the previous frame's ``c_prev`` by spherical linear
      interpolation of its direction (the angle between the two, linear in ``f``: f = -1
      gives c_prev, f = 0 gives c) and takes the linearly interpolated length ``|c| + f
      (|c| - |c_prev|)``; the translation column is interpolated linearly, ``t + f (t -
      t_prev)``; the bottom row is left as it is. For a rotation about a fixed axis at a
      constant rate (a wheel on its axle) the columns perpendicular to the axis turn
      exactly and the one along it stays; for a general rotation the columns stay close to
      orthogonal. ``f`` < 0 lies between the two frames, ``f`` > 0 extrapolates past the
      current one (the shutter is centred on the frame time).

    Attributes:
        velocities: [m/s] per-vertex ``wp.array(vec3)`` in model space, or None.
        instances_prev: ``wp.array(mat44)`` of the instance matrices ``dt`` seconds before
            the frame (same length as ``MeshDrawable.instances``), or None.
        dt: [s] time between ``instances_prev`` and the frame's instances (> 0).
    """

    velocities: wp.array | None = None
    instances_prev: wp.array | None = None
    dt: float = 0.0

    @property
    def moving(self) -> bool:
        return self.velocities is not None or (self.instances_prev is not None and self.dt > 0)


@dataclass
class MeshDrawable:
    """A triangle mesh.

    Attributes:
        points: Vertex positions [m] in model space, ``wp.array(vec3)``.
        indices: Triangle vertex indices, ``wp.array(int32)`` of length 3 * triangles.
        normals: Vertex normals (``wp.array(vec3)``) or None (the rasterizer computes them
            with the engine's normals module).
        uvs: Texture coordinates ``wp.array(vec2)`` or None.
        tangents: Tangents ``wp.array(vec3)`` or None (bump mapping).
        colors: Per-vertex RGB ``wp.array(vec3)`` or None (material color only).
        world: 4x4 model-to-world matrix (NumPy float32).
        instances: ``wp.array(mat44)`` of per-instance world matrices or None for a single
            instance; every frontend composes ``p_world = instances[i] @ world @ p`` (``world``
            is the prototype's model transform, applied first).
        material: Material name.
        node: Name of the scene-graph node this mesh belongs to (USD hierarchy), or None.
        deforming: True when points change every frame (cloth); USD time-samples them.
        motion: :class:`MeshMotion` (velocities, previous instance matrices) for motion
            blur, or None: a static mesh, drawn once per frame.
    """

    name: str
    points: wp.array
    indices: wp.array
    normals: wp.array | None = None
    uvs: wp.array | None = None
    tangents: wp.array | None = None
    colors: wp.array | None = None
    world: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float32))
    instances: wp.array | None = None
    material: str = "default"
    node: str | None = None
    deforming: bool = False
    motion: MeshMotion | None = None


@dataclass
class PointSetDrawable:
    """Particles drawn as lit sphere impostors or sprites.

    Attributes:
        positions: [m] ``wp.array(vec3)`` (aliases State.particle_x).
        radii: [m] ``wp.array(float32)``.
        colors: Linear RGB ``wp.array(vec3)``.
        opacity: ``wp.array(float32)`` in [0, 1] or None (opaque).
        alive: ``wp.array(int32)`` mask or None (all live).
        ids: Stable particle ids ``wp.array(int32)`` or None (slot index is the id).
        velocities: [m/s] ``wp.array(vec3)`` or None.
        attributes: Extra per-point arrays by name (``age``, ``charge``...).
        material: Material name.
        start, count: The slice of the arrays this set covers.
    """

    name: str
    positions: wp.array
    radii: wp.array
    colors: wp.array
    opacity: wp.array | None = None
    alive: wp.array | None = None
    ids: wp.array | None = None
    velocities: wp.array | None = None
    attributes: dict[str, wp.array] = field(default_factory=dict)
    material: str = "particles"
    start: int = 0
    count: int | None = None

    @property
    def size(self) -> int:
        return self.positions.shape[0] if self.count is None else self.count


@dataclass
class LineSetDrawable:
    """Line segments: ``indices`` pairs into ``points`` (``wp.array(int32)``, 2 per line)."""

    name: str
    points: wp.array
    indices: wp.array
    colors: wp.array | None = None
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    width: float = 1.0  # pixels
    world: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float32))


@dataclass
class SceneGraphRef:
    """The scene graph of the shot, so exporters keep hierarchy and instancing.

    Attributes:
        names: ASCII node names (unique among siblings).
        parents: Parent index per node (-1 for roots), parents before children.
        translate: (N, 3) local translations [m].
        orient: (N, 4) local rotations as unit quaternions (x, y, z, w).
        scale: (N, 3) local scales.
        prototype: Prototype index per node (-1: no geometry) into ``prototypes``.
        prototypes: Prototype meshes in their local space (symbol table).
        world: (N, 4, 4) world matrices, or None if the frontend must compute them.
        animated: Per-node flag: local T.R.S changes over time.
    """

    names: list[str]
    parents: np.ndarray
    translate: np.ndarray
    orient: np.ndarray
    scale: np.ndarray
    prototype: np.ndarray
    prototypes: list[MeshDrawable] = field(default_factory=list)
    world: np.ndarray | None = None
    animated: np.ndarray | None = None


@dataclass
class Frame:
    """Everything a frontend needs to draw one frame.

    Attributes:
        index: Frame index (0 = initial state; USD time code = index).
        time: Simulated time [s].
        camera, lights, materials: The look of the shot.
        meshes, points, lines: Drawables.
        graph: Scene graph reference or None.
        background: Linear RGB clear color.
        device: The Warp device the arrays live on.
        hidden_surface: "zbuffer" or "painter" (software rasterizer).
        settings: :class:`RenderSettings` (shadows, exposure and tone mapping, motion
            blur, order-independent transparency).
    """

    index: int
    time: float
    camera: Camera
    lights: list[Light]
    materials: dict[str, Material]
    meshes: list[MeshDrawable] = field(default_factory=list)
    points: list[PointSetDrawable] = field(default_factory=list)
    lines: list[LineSetDrawable] = field(default_factory=list)
    graph: SceneGraphRef | None = None
    background: tuple[float, float, float] = (0.02, 0.02, 0.03)
    device: object = None
    hidden_surface: str = "zbuffer"  # "zbuffer" or "painter" ([render] hidden_surface)
    settings: RenderSettings = field(default_factory=RenderSettings)

    def material(self, name: str | None) -> Material:
        if name is not None and name in self.materials:
            return self.materials[name]
        return self.materials.get("default", Material())
