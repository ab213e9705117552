"""Scene sections of the look and the output: [camera], [[lights]], [[materials]], [render],
[output]. Angles are in degrees here (field of view, spot cutoff); radians inside."""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal

from pydantic import Field, field_validator

from sim.schema import BuildContext, Section, register_section

from .frame import Camera, Light, LightKind, Material, Reflection, Shading

Vec3 = tuple[float, float, float]
RGB = Annotated[tuple[float, float, float], Field(description="linear RGB")]
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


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

    def to_light(self, index: int) -> Light:
        col = tuple(c * self.intensity for c in self.color)
        kind = {"ambient": LightKind.AMBIENT, "point": LightKind.POINT,
                "directional": LightKind.DIRECTIONAL, "spot": LightKind.SPOT}[self.type]
        amb = self.ambient
        if kind == LightKind.AMBIENT and amb == (0.0, 0.0, 0.0):
            amb = col
        return Light(kind, self.position, self.direction, amb, self.diffuse or col,
                     self.specular or col, self.attenuation, math.radians(self.cutoff),
                     self.exponent, self.name or f"light_{index}")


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
    blend: tuple[str, str] | None = Field(
        None, description="(src, dst) factors, e.g. ['SRC_ALPHA', 'ONE_MINUS_SRC_ALPHA']")
    blend_equation: Literal["add", "subtract", "reverse_subtract", "min", "max"] = "add"

    @field_validator("name")
    @classmethod
    def _ascii(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError("must be an ASCII identifier (letters, digits, _)")
        return v

    def to_material(self) -> Material:
        kd = self.color if self.color is not None else self.kd
        ka = self.ka if self.ka is not None else tuple(0.1 * c for c in kd)
        return Material(self.name, ka, kd, self.ks, self.shininess, self.emission, self.alpha,
                        Shading[self.shading.upper()], Reflection[self.reflection.upper()],
                        self.cull_backfaces, self.blend, self.blend_equation)


class RenderSection(Section):
    resolution: tuple[int, int] = Field((640, 360), description="output size [px] (W, H)")
    samples: int = Field(1, ge=1, le=8, description="supersampling factor per axis")
    background: RGB = (0.02, 0.02, 0.03)
    renderer: Literal["software", "gl", "none"] = "software"
    hidden_surface: Literal["zbuffer", "painter"] = Field(
        "zbuffer", description="software rasterizer: z-buffer or painter's algorithm (depth sort)")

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
    stats_csv: bool = False


def _build_look(_value, ctx: BuildContext) -> None:
    """Nothing to add to the engine; the loader turns these sections into the look."""


register_section("camera", CameraSection, build=_build_look, order=90, doc="the shot's camera")
register_section("lights", LightSection, many=True, build=_build_look, order=90,
                 doc="light sources: ambient, point, directional, spot")
register_section("materials", MaterialSection, many=True, build=_build_look, order=90,
                 doc="materials: ka, kd, ks, shininess, emission, alpha, shading, blending")
register_section("render", RenderSection, build=_build_look, order=90,
                 doc="resolution, supersampling, background, renderer")
register_section("output", OutputSection, build=_build_look, order=90,
                 doc="which files a run writes")

DEFAULT_LIGHTS = [
    LightSection(type="ambient", color=(0.15, 0.15, 0.18)),
    LightSection(type="directional", direction=(-0.4, -1.0, -0.5), intensity=0.9),
    LightSection(type="point", position=(3.0, 4.0, 4.0), intensity=0.5),
]
