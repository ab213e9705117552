"""Scene sections of the look and the output: [camera], [[lights]], [[materials]], [render],
[output]. Angles are in degrees here (field of view, spot cutoff); radians inside."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, PrivateAttr, field_validator, model_validator

from sim.schema import NAME_PATTERN as _NAME, Vec3
from sim.schema import BuildContext, BuildError, Section, register_section

from .frame import (Camera, Light, LightKind, Material, Reflection, RenderSettings, Shading,
                    ToneMap)

RGB = Annotated[tuple[float, float, float], Field(description="linear RGB")]


class CameraSection(Section):
    eye: Vec3 = (0.0, 1.5, 5.0)
    target: Vec3 = (0.0, 0.5, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    fov: float = Field(45.0, gt=1, lt=179, description="vertical field of view [degrees]")
    near: float = Field(0.05, gt=0, description="near clip distance [m]")
    far: float = Field(200.0, gt=0, description="far clip distance [m]")
    projection: Literal["perspective", "orthographic"] = "perspective"
    ortho_height: float = Field(4.0, gt=0, description="orthographic view height [m]")

    def to_camera(self) -> Camera:
        return Camera(self.eye, self.target, self.up, math.radians(self.fov), self.near,
                      self.far, self.projection, self.ortho_height)


class LightSection(Section):
    type: Literal["ambient", "point", "directional", "spot"] = "point"
    name: str | None = None
    position: Vec3 = (2.0, 4.0, 3.0)
    direction: Vec3 = Field((0.0, -1.0, 0.0), description="direction the light travels")
    color: RGB = Field((1.0, 1.0, 1.0), description="diffuse and specular color")
    intensity: float = Field(1.0, ge=0, description="scales color")
    ambient: RGB = (0.0, 0.0, 0.0)
    diffuse: RGB | None = Field(None, description="overrides color*intensity for diffuse")
    specular: RGB | None = Field(None, description="overrides color*intensity for specular")
    attenuation: Vec3 = Field((1.0, 0.0, 0.0), description="(a, b, c) of 1/(a + b d + c d^2)")
    cutoff: float = Field(30.0, gt=0, le=90, description="spot cone half-angle [degrees]")
    exponent: float = Field(8.0, ge=0, description="spot falloff cos^exponent")
    inner_cutoff: float | None = Field(
        None, ge=0, description="spot inner cone half-angle [degrees]: smoothstep from cutoff "
                                "to inner_cutoff instead of cos^exponent")
    shadows: bool | None = Field(None, description="cast shadows (default: [render] shadows)")
    shadow_bias: float = Field(1.0, ge=0, description="constant depth bias [shadow texels]")
    shadow_slope_bias: float = Field(
        1.5, ge=0, description="slope-scaled depth bias [PCF reach x tan(angle to light)]")
    shadow_resolution: int | None = Field(
        None, ge=16, le=8192, description="texels per side of this light's shadow map(s)")

    @model_validator(mode="after")
    def _cones(self):
        if self.inner_cutoff is not None and self.inner_cutoff >= self.cutoff:
            raise ValueError(f"inner_cutoff ({self.inner_cutoff}) must be smaller than cutoff "
                             f"({self.cutoff})")
        return self

    def to_light(self, index: int) -> Light:
        col = tuple(c * self.intensity for c in self.color)
        kind = {"ambient": LightKind.AMBIENT, "point": LightKind.POINT,
                "directional": LightKind.DIRECTIONAL, "spot": LightKind.SPOT}[self.type]
        amb = self.ambient
        if kind == LightKind.AMBIENT and amb == (0.0, 0.0, 0.0):
            amb = col
        return Light(kind, self.position, self.direction, amb, self.diffuse or col,
                     self.specular or col, self.attenuation, math.radians(self.cutoff),
                     self.exponent, self.name or f"light_{index}",
                     spot_inner=None if self.inner_cutoff is None
                     else math.radians(self.inner_cutoff),
                     shadows=self.shadows, shadow_bias=self.shadow_bias,
                     shadow_slope_bias=self.shadow_slope_bias,
                     shadow_resolution=self.shadow_resolution)


_BLEND_FACTORS = ("ZERO", "ONE", "SRC_COLOR", "ONE_MINUS_SRC_COLOR", "DST_COLOR",
                  "ONE_MINUS_DST_COLOR", "SRC_ALPHA", "ONE_MINUS_SRC_ALPHA", "DST_ALPHA",
                  "ONE_MINUS_DST_ALPHA", "CONSTANT_COLOR", "ONE_MINUS_CONSTANT_COLOR",
                  "CONSTANT_ALPHA", "ONE_MINUS_CONSTANT_ALPHA", "SRC_ALPHA_SATURATE")
# blend presets: (rgb src, rgb dst, alpha src, alpha dst); "alpha" is straight-alpha over
# with the alpha channel composited correctly, "premultiplied" expects (a rgb, a) fragments
BLEND_PRESETS = {
    "alpha": ("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA", "ONE", "ONE_MINUS_SRC_ALPHA"),
    "premultiplied": ("ONE", "ONE_MINUS_SRC_ALPHA", "ONE", "ONE_MINUS_SRC_ALPHA"),
    "additive": ("SRC_ALPHA", "ONE", "ZERO", "ONE"),
    "multiply": ("DST_COLOR", "ZERO", "ZERO", "ONE"),
    "screen": ("ONE", "ONE_MINUS_SRC_COLOR", "ZERO", "ONE"),
}
Wrap = Literal["repeat", "mirrored_repeat", "clamp_to_edge", "clamp_to_border"]
RGBA = tuple[float, float, float, float]


def _factor(v: str) -> str:
    f = str(v).upper().removeprefix("GL_")
    if f not in _BLEND_FACTORS:
        raise ValueError(f"unknown blend factor {v!r}; expected one of {list(_BLEND_FACTORS)}")
    return f


class ProceduralTexture(Section):
    """A texture generated at load time (``texture = {procedural = "checker", ...}``)."""

    procedural: Literal["checker", "noise", "bricks"]
    size: int = Field(64, ge=1, le=8192, description="width = height [texels]")
    squares: int = Field(8, ge=1, description="checker: squares per side")
    color0: RGB = (0.9, 0.9, 0.9)
    color1: RGB = (0.1, 0.1, 0.1)
    octaves: int = Field(4, ge=1, le=12, description="noise: octaves")
    cells: int = Field(4, ge=1, le=1024, description="noise: lattice cells of octave 0")
    seed: int = 0
    rows: int = Field(8, ge=1, description="bricks: rows")
    cols: int = Field(4, ge=1, description="bricks: bricks per row")


class SkyGradient(Section):
    """A cube map generated from a sky gradient (``environment = {sky = {...}}``)."""

    size: int = Field(32, ge=1, le=4096, description="face edge [texels]")
    zenith: RGB = (0.15, 0.35, 0.85)
    horizon: RGB = (0.75, 0.85, 0.95)
    ground: RGB = (0.25, 0.22, 0.2)
    sun_direction: Vec3 = (0.4, 0.6, -0.7)
    sun_color: RGB = (6.0, 5.5, 4.5)


class EnvironmentSpec(Section):
    sky: SkyGradient | None = None
    faces: list[str] | None = Field(
        None, description="six images +X, -X, +Y, -Y, +Z, -Z (OpenGL order), scene-relative")

    @model_validator(mode="after")
    def _one(self):
        if (self.sky is None) == (self.faces is None):
            raise ValueError("give exactly one of 'sky' (a gradient) or 'faces' (six images)")
        if self.faces is not None and len(self.faces) != 6:
            raise ValueError(f"faces needs 6 images (+X, -X, +Y, -Y, +Z, -Z), got "
                             f"{len(self.faces)}")
        return self


def _sub_table(model, v):
    """Validate an inline table as ``model`` with its own messages (a str | table union
    would report only the str branch's complaint)."""
    if not isinstance(v, dict):
        return v
    from pydantic import ValidationError

    try:
        return model.model_validate(v)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(str(x) for x in e["loc"])
        raise ValueError(f"{loc}: {e['msg']}" if loc else e["msg"]) from None


class MaterialSection(Section):
    name: str
    color: RGB | None = Field(None, description="shorthand: kd = color, ka = 0.1 color")
    ka: RGB | None = None
    kd: RGB = (0.8, 0.8, 0.8)
    ks: RGB = (0.3, 0.3, 0.3)
    shininess: float = Field(32.0, ge=0, description="specular exponent beta")
    emission: RGB = (0.0, 0.0, 0.0)
    alpha: float = Field(1.0, ge=0, le=1, description="opacity")
    shading: Literal["flat", "gouraud", "phong", "unlit"] = "phong"
    reflection: Literal["phong", "blinn_phong"] = "blinn_phong"
    cull_backfaces: bool = True
    blend: tuple[str, str] | Literal["alpha", "premultiplied", "additive", "multiply",
                                     "screen"] | None = Field(
        None, description="(src, dst) factors, e.g. ['SRC_ALPHA', 'ONE_MINUS_SRC_ALPHA'], or "
                          "a preset: alpha, premultiplied, additive, multiply, screen")
    blend_equation: Literal["add", "subtract", "reverse_subtract", "min", "max"] = "add"
    blend_alpha: tuple[str, str] | None = Field(
        None, description="(src, dst) factors of the alpha channel (default: as blend)")
    blend_equation_alpha: Literal["add", "subtract", "reverse_subtract", "min",
                                  "max"] | None = None
    blend_color: RGBA = Field((0.0, 0.0, 0.0, 0.0), description="CONSTANT_COLOR / _ALPHA")
    premultiplied: bool = Field(False, description="emit (alpha rgb, alpha) fragments")
    depth_write: bool | None = Field(None, description="blended surfaces write depth")
    texture: str | ProceduralTexture | None = Field(
        None, description="color texture: an image file (scene-relative) or a procedural one")
    texture_colorspace: Literal["srgb", "linear"] = "srgb"
    wrap: Wrap | tuple[Wrap, Wrap] = Field("repeat", description="wrap mode, or (s, t)")
    filter: Literal["nearest", "bilinear", "trilinear"] = "trilinear"
    border_color: RGBA = (0.0, 0.0, 0.0, 0.0)
    uv_scale: tuple[float, float] = (1.0, 1.0)
    uv_offset: tuple[float, float] = (0.0, 0.0)
    mapping: Literal["uv", "planar", "cylindrical", "spherical", "box"] = Field(
        "uv", description="uv: the mesh's texture coordinates; else a two-part mapping")
    mapping_center: Vec3 = Field((0.0, 0.0, 0.0), description="model-space centre [m]")
    mapping_scale: float = Field(1.0, gt=0, description="planar/box/cylinder: uv per metre")
    environment: str | EnvironmentSpec | None = Field(
        None, description="cube map: 'sky' (default gradient), a directory or pattern of "
                          "px/nx/py/ny/pz/nz images, or {sky = {...}} / {faces = [...]}")
    reflectivity: float = Field(0.0, ge=0, le=1, description="mix of the reflected color")
    bump: str | ProceduralTexture | None = Field(
        None, description="height map (linear data) perturbing the normal")
    bump_scale: float = Field(1.0, description="height amplitude (tilt = atan(k dh/du))")
    normal_map: str | None = Field(None, description="tangent-space normal map (linear)")
    anisotropy: float = Field(1.0, ge=1, le=16, description="anisotropic texture filtering: "
                                                           "most probes per sample (1 = off)")

    _material: object = PrivateAttr(default=None)

    @field_validator("blend")
    @classmethod
    def _blend(cls, v):
        if isinstance(v, tuple):
            return (_factor(v[0]), _factor(v[1]))
        return v

    @field_validator("texture", "bump", mode="before")
    @classmethod
    def _procedural(cls, v):
        return _sub_table(ProceduralTexture, v)

    @field_validator("environment", mode="before")
    @classmethod
    def _environment(cls, v):
        return _sub_table(EnvironmentSpec, v)

    @field_validator("blend_alpha")
    @classmethod
    def _blend_alpha(cls, v):
        return None if v is None else (_factor(v[0]), _factor(v[1]))

    @model_validator(mode="after")
    def _consistent(self):
        if self.bump is not None and self.normal_map is not None:
            raise ValueError("give 'bump' (a height map) or 'normal_map', not both")
        if self.reflectivity > 0 and self.environment is None:
            raise ValueError("'reflectivity' needs an 'environment' cube map")
        return self

    @field_validator("name")
    @classmethod
    def _ascii(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError("must be an ASCII identifier (letters, digits, _)")
        return v

    def to_material(self) -> Material:
        """The Material (textures are attached by the section's build, which knows the
        scene directory to resolve their files against)."""
        kd = self.color if self.color is not None else self.kd
        ka = self.ka if self.ka is not None else tuple(0.1 * c for c in kd)
        blend, params = self.blend, {}
        if isinstance(blend, str):
            s, d, sa, da = BLEND_PRESETS[blend]
            blend, params["blend_alpha"] = (s, d), (sa, da)
            params["premultiplied"] = self.blend == "premultiplied"
        if self.blend_alpha is not None:
            params["blend_alpha"] = self.blend_alpha
        if self.blend_equation_alpha is not None:
            params["blend_equation_alpha"] = self.blend_equation_alpha
        if self.premultiplied:
            params["premultiplied"] = True
        if self.depth_write is not None:
            params["depth_write"] = self.depth_write
        params.update(blend_color=self.blend_color, uv_scale=self.uv_scale,
                      uv_offset=self.uv_offset, mapping=self.mapping,
                      mapping_center=self.mapping_center, mapping_scale=self.mapping_scale,
                      reflectivity=self.reflectivity, bump_scale=self.bump_scale,
                      anisotropy=self.anisotropy)
        mat = Material(self.name, ka, kd, self.ks, self.shininess, self.emission, self.alpha,
                       Shading[self.shading.upper()], Reflection[self.reflection.upper()],
                       self.cull_backfaces, blend, self.blend_equation, params=params)
        self._material = mat
        return mat

    def attach_textures(self, ctx: BuildContext, key: str, cache: dict) -> None:
        """Load / generate this material's textures into its Material (paths relative to
        the scene file); errors name the key."""
        from . import textures as T

        mat = self._material if self._material is not None else self.to_material()
        wrap = (self.wrap, self.wrap) if isinstance(self.wrap, str) else self.wrap
        params = dict(wrap_s=wrap[0], wrap_t=wrap[1], filter=self.filter,
                      border=self.border_color)

        def image(field: str, spec, colorspace: str):
            if isinstance(spec, ProceduralTexture):
                ck = (field, spec.model_dump_json(), colorspace, tuple(params.items()))
                if ck not in cache:
                    cache[ck] = _procedural(spec, colorspace, params)
                return cache[ck]
            path = ctx.resolve_asset(f"{key}.{field}", spec)
            ck = (str(path), colorspace, tuple(params.items()))
            if ck not in cache:
                try:
                    cache[ck] = T.load_texture(path, colorspace=colorspace, **params)
                except ValueError as exc:
                    raise BuildError(f"{key}.{field}", str(exc), spec) from None
            return cache[ck]

        if self.texture is not None:
            mat.textures["diffuse"] = image("texture", self.texture, self.texture_colorspace)
        if self.bump is not None:
            mat.textures["height"] = image("bump", self.bump, "linear")
        if self.normal_map is not None:
            mat.textures["normal"] = image("normal_map", self.normal_map, "linear")
        env = self.environment
        if env is not None:
            k = f"{key}.environment"
            try:
                if env == "sky":
                    mat.textures["environment"] = cache.setdefault(("sky",), T.sky_cube_map())
                elif isinstance(env, EnvironmentSpec) and env.sky is not None:
                    sk = env.sky
                    mat.textures["environment"] = T.sky_cube_map(
                        sk.size, zenith=sk.zenith, horizon=sk.horizon, ground=sk.ground,
                        sun_direction=sk.sun_direction, sun_color=sk.sun_color)
                elif isinstance(env, EnvironmentSpec):
                    paths = [ctx.resolve_asset(f"{k}.faces[{i}]", f)
                             for i, f in enumerate(env.faces)]
                    mat.textures["environment"] = T.load_cube_map(paths)
                else:
                    rest = str(env).replace("{}", "", 1)
                    if "{}" in str(env) and ("{" in rest or "}" in rest):
                        raise ValueError("a face pattern has one '{}' (the face name goes "
                                         "there) and no other braces")
                    where = str(env) if "{}" in str(env) else str(
                        ctx.resolve_asset(k, str(env), folder=True))
                    if "{}" in where and not Path(where).is_absolute():
                        where = str(ctx.scene_dir / where)
                    mat.textures["environment"] = T.load_cube_map(where)
            except ValueError as exc:
                raise BuildError(k, str(exc), str(env)) from None


def _procedural(spec: ProceduralTexture, colorspace: str, params: dict):
    from . import textures as T

    if spec.procedural == "checker":
        return T.checker(spec.size, squares=spec.squares, color0=spec.color0,
                         color1=spec.color1, colorspace=colorspace, **params)
    if spec.procedural == "noise":
        return T.noise(spec.size, octaves=spec.octaves, cells=spec.cells, seed=spec.seed,
                       color0=spec.color0, color1=spec.color1, colorspace=colorspace, **params)
    tex = T.bricks(spec.size, rows=spec.rows, cols=spec.cols)
    tex.wrap_s, tex.wrap_t, tex.filter = params["wrap_s"], params["wrap_t"], params["filter"]
    return tex


def _build_materials(items: list[MaterialSection], ctx: BuildContext) -> None:
    """Attach the materials' textures (files resolved against the scene directory)."""
    cache: dict = {}
    for i, it in enumerate(items):
        it.attach_textures(ctx, f"materials[{i}]", cache)


class RenderSection(Section):
    resolution: tuple[int, int] = Field((640, 360), description="output size [px] (W, H)")
    samples: int = Field(1, ge=1, le=8, description="supersampling factor per axis")
    background: RGB = (0.02, 0.02, 0.03)
    renderer: Literal["software", "gl", "none"] = "software"
    hidden_surface: Literal["zbuffer", "painter"] = Field(
        "zbuffer", description="software rasterizer: z-buffer or painter's algorithm (depth sort)")
    antialias: Literal["none", "msaa"] = Field(
        "none", description="msaa: 2x2 coverage samples per pixel on opaque meshes, shaded "
                            "once per pixel and triangle (GL: 4x MSAA), and additive particles "
                            "weighted by their 4-sample coverage; with any 'samples'")
    shadows: bool = Field(False, description="lights cast shadows (shadow maps, cube maps for "
                                             "point lights); a light's 'shadows' overrides")
    shadow_resolution: int = Field(1024, ge=16, le=8192,
                                   description="texels per side of each shadow map")
    shadow_pcf: int = Field(1, ge=0, le=4, description="percentage-closer filter radius "
                                                       "[texels]: (2r+1)^2 bilinear taps")
    exposure: float = Field(0.0, ge=-20, le=20, description="[EV] colors x 2^exposure before "
                                                           "tone mapping (also on USD lights)")
    tone_map: Literal["none", "reinhard", "filmic"] = Field(
        "none", description="tone curve: none (clamp), reinhard c/(1+c), filmic (ACES fit)")
    motion_blur: bool = Field(False, description="opaque particles with velocities drawn as "
                                                 "the capsule they sweep while the shutter is "
                                                 "open, blended and additive ones spread "
                                                 "over it; moving opaque meshes (cloth, "
                                                 "animated scene-graph instances, birds) "
                                                 "drawn at motion_samples sub-frame times "
                                                 "and averaged")
    shutter: float = Field(0.5, gt=0, le=1, description="shutter open time / frame interval")
    motion_samples: int = Field(4, ge=2, le=32, description="sub-frame times of moving meshes "
                                                            "with motion blur (stratified over "
                                                            "the open shutter, centred on the "
                                                            "frame time)")
    oit: bool = Field(False, description="weighted blended order-independent transparency "
                                         "for alpha-blended particles (instead of sorting)")

    def to_settings(self, fps: float = 30.0) -> RenderSettings:
        """The Frame's :class:`render.frame.RenderSettings` of this section."""
        return RenderSettings(
            antialias=self.antialias, shadows=self.shadows, shadow_resolution=self.shadow_resolution,
            shadow_pcf=self.shadow_pcf, exposure=self.exposure,
            tone_map=ToneMap[self.tone_map.upper()], motion_blur=self.motion_blur,
            shutter=self.shutter, motion_samples=self.motion_samples, oit=self.oit,
            fps=float(fps))

    @field_validator("resolution")
    @classmethod
    def _res(cls, v):
        if not (1 <= v[0] <= 16384 and 1 <= v[1] <= 16384):
            raise ValueError("width and height must be in 1..16384")
        return v


class OutputSection(Section):
    png: bool = Field(True, description="write frames/frame_NNNN.png")
    video: Literal["mp4", "gif", "none"] = "mp4"
    usd: bool = True
    usd_format: Literal["usdc", "usda"] = "usdc"
    usd_particles: Literal["auto", "points", "instancer"] = Field(
        "auto", description="USD form of particle sets: auto (UsdGeom.Points, whose "
        "per-particle colours every importer keeps, Blender's included; PointInstancer "
        "for point sets with orientations), points (Points for all), instancer "
        "(PointInstancer for all: Blender drops its per-instance colours)")
    stats_csv: bool = False
    usd_forces: bool = Field(False, description="USD: each point set's per-particle force "
                             "[N] (coupled forces + gravity + drag at the frame's state) as "
                             "primvars:force")


def _build_look(_value, ctx: BuildContext) -> None:
    """Nothing to add to the engine; the loader turns these sections into the look."""


register_section("camera", CameraSection, build=_build_look, order=90, doc="the shot's camera")
register_section("lights", LightSection, many=True, build=_build_look, order=90,
                 doc="light sources: ambient, point, directional, spot")
register_section("materials", MaterialSection, many=True, build=_build_materials, order=90,
                 doc="materials: ka, kd, ks, shininess, emission, alpha, shading, blending, "
                     "textures, mapping, environment, bump / normal maps")
register_section("render", RenderSection, build=_build_look, order=90,
                 doc="resolution, supersampling, background, renderer, shadows, exposure and "
                     "tone mapping, motion blur, order-independent transparency")
register_section("output", OutputSection, build=_build_look, order=90,
                 doc="which files a run writes")

DEFAULT_LIGHTS = [
    LightSection(type="ambient", color=(0.15, 0.15, 0.18)),
    LightSection(type="directional", direction=(-0.4, -1.0, -0.5), intensity=0.9),
    LightSection(type="point", position=(3.0, 4.0, 4.0), intensity=0.5),
]
