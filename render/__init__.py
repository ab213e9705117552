"""Kinema frontend: every way results leave the engine.

The software rasterizer, the moderngl renderer, the PyVista preview, USD export,
image/video files and the ``kinema`` command line all draw the same :class:`Frame`.

Examples:
    >>> import render
    >>> shot = render.load("demo", overrides=["sim.frames=1"], device="cpu")
    >>> image = render.Rasterizer(64, 36).render(shot.frame())
    >>> image.shape
    (36, 64, 4)
"""

from . import usd  # the writer imports pxr only when one is created
from .camera import camera_matrices, look_at, orthographic, perspective, viewport
from .frame import (
    Camera,
    Frame,
    Light,
    LightKind,
    LineSetDrawable,
    Material,
    MeshDrawable,
    PointSetDrawable,
    Reflection,
    SceneGraphRef,
    Shading,
)
from .io import FrameWriter, VideoEncoder, read_image, write_png
from .raster import Framebuffer, Rasterizer
from .runner import RunOptions, RunSummary, run_shot
from .scene import SceneError, Shot, load, parse_scene, shipped_scenes

__all__ = [
    "Camera",
    "Frame",
    "FrameWriter",
    "Framebuffer",
    "Light",
    "LightKind",
    "LineSetDrawable",
    "Material",
    "MeshDrawable",
    "PointSetDrawable",
    "Rasterizer",
    "Reflection",
    "RunOptions",
    "RunSummary",
    "SceneError",
    "SceneGraphRef",
    "Shading",
    "Shot",
    "VideoEncoder",
    "usd",
    "camera_matrices",
    "load",
    "look_at",
    "orthographic",
    "parse_scene",
    "perspective",
    "read_image",
    "run_shot",
    "shipped_scenes",
    "viewport",
    "write_png",
]
