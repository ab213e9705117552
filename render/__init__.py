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

# Names load on first use (PEP 562), so `import render` and the `kinema` command start
# without Warp, pydantic or pxr: Ctrl-C in the CLI's start-up lands in its handler, and
# `kinema --help` is instant. `from render import X` works as for eager imports.
_EXPORTS = {
    "camera": ("camera_matrices", "look_at", "orthographic", "perspective", "viewport"),
    "frame": ("Camera", "Frame", "Light", "LightKind", "LineSetDrawable", "Material",
              "MeshDrawable", "MeshMotion", "PointSetDrawable", "Reflection", "SceneGraphRef", "Shading"),
    "io": ("FrameWriter", "VideoEncoder", "read_image", "write_png"),
    "raster": ("Framebuffer", "Rasterizer"),
    "runner": ("RunOptions", "RunSummary", "run_shot"),
    "scene": ("SceneError", "Shot", "load", "parse_scene", "shipped_scenes"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}


def __getattr__(name: str):
    import importlib.util

    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    elif name == "usd" or importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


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
    "MeshMotion",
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
