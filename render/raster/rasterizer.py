"""The software rasterizer: draws a :class:`render.Frame` into a :class:`Framebuffer`.

Stage order per frame: clear -> opaque meshes (``triangles.TrianglePipeline``: transform,
clip, cull, setup, bin, rasterize + z-buffer, shade; with motion blur the moving ones at
sub-frame times after the static ones, averaged: ``_motion``) -> lines (``lines``) -> points
(``points``, depth-tested against the meshes) -> blended meshes (blend stage, back to
front) -> translucent then additive point sets (``_blend``) -> resolve (SSAA box filter,
sRGB). Everything stays on the frame's device; the host sees
pixels only when :meth:`Rasterizer.render` copies the resolved image back.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..camera import camera_matrices
from ..frame import Frame
from ._blend import AdditivePoints, BlendedPoints, is_additive
from ._motion import MotionBlurMeshes, moving_meshes, without
from ._shading import make_lights, make_material
from .framebuffer import Framebuffer
from .points import draw_points
from .triangles import DepthFunc, HiddenSurface, TrianglePipeline


class Rasterizer:
    """Software renderer of Frames.

    Args:
        width, height: Output image size [px].
        samples: Supersampling factor per axis (SSAA; 1 = off).
        device: Warp device (default: the frame's).
        hidden_surface: "zbuffer" or "painter" (depth sort); None takes the frame's
            ``hidden_surface`` (the scene's ``[render] hidden_surface``), else z-buffer.
        depth_func: z-buffer test, a :class:`DepthFunc` or its name ("less", "lequal"...).
        line_clip: "liang_barsky" or "cohen_sutherland" (window clipping of lines).
        line_raster: "bresenham" or "dda".

    Examples:
        >>> import render
        >>> r = render.Rasterizer(64, 48)
        >>> # image = r.render(frame)   # (48, 64, 4) uint8, sRGB, row 0 on top
    """

    def __init__(self, width: int, height: int, *, samples: int = 1, device=None,
                 hidden_surface: str | None = None, depth_func: DepthFunc | str = "less",
                 line_clip: str = "liang_barsky", line_raster: str = "bresenham"):
        self.width, self.height, self.samples = int(width), int(height), int(samples)
        self._device = device
        self.fb: Framebuffer | None = None
        self.triangles: TrianglePipeline | None = None
        if hidden_surface is not None and hidden_surface not in ("zbuffer", "painter"):
            raise ValueError(f"hidden_surface {hidden_surface!r}: expected 'zbuffer' or "
                             "'painter'")
        self.hidden_surface = hidden_surface
        if isinstance(depth_func, str):
            try:
                depth_func = DepthFunc[depth_func.upper()]
            except KeyError:
                raise ValueError(f"depth_func {depth_func!r}: expected one of "
                                 f"{[d.name.lower() for d in DepthFunc]}") from None
        self.depth_func = DepthFunc(depth_func)
        from .lines import LineClip, LineRaster

        self.line_clip = LineClip.parse(line_clip)
        self.line_raster = LineRaster.parse(line_raster)

    def _framebuffer(self, device) -> Framebuffer:
        device = wp.get_device(self._device if self._device is not None else device)
        if self.fb is None or self.fb.device != device:
            self.fb = Framebuffer(self.width, self.height, samples=self.samples, device=device)
            self.triangles = TrianglePipeline(self.fb.sample_width, self.fb.sample_height,
                                              device)
        return self.fb

    def _lights(self, lights, device, shadow_layout=None):
        """The packed lights, re-uploaded only when a light changes (no per-frame copies)."""
        key = (str(device), repr(lights), repr(shadow_layout))
        if getattr(self, "_lights_key", None) != key:
            self._lights_key = key
            self._lights_struct = make_lights(lights, device, shadow_layout)
        return self._lights_struct

    def _shadow_layout(self, frame, device):
        """Render the frame's shadow maps (``_shadow.py``) when a light casts shadows."""
        if not any(li.casts_shadows(frame.settings) for li in frame.lights):
            return None
        if getattr(self, "_shadow_maps", None) is None:
            from ._shadow import ShadowMaps

            self._shadow_maps = ShadowMaps(device)
        return self._shadow_maps.update(frame) or None

    def draw(self, frame: Frame) -> Framebuffer:
        """Run the pipeline for ``frame``; the result stays in the framebuffer."""
        fb = self._framebuffer(frame.device)
        fb.clear(frame.background)
        view, proj = camera_matrices(frame.camera, fb.sample_width, fb.sample_height)
        layout = self._shadow_layout(frame, fb.device)
        lights = self._lights(frame.lights, fb.device, layout)
        if layout:
            self._shadow_maps.attach(lights)
        ortho = frame.camera.projection == "orthographic"
        hs = self.hidden_surface or getattr(frame, "hidden_surface", None) or "zbuffer"
        painter = HiddenSurface(hs) == HiddenSurface.PAINTER
        # motion blur: moving meshes drawn at sub-frame times after the static ones (_motion)
        moving = moving_meshes(frame) if frame.meshes else []
        still = without(frame, moving) if moving else frame
        msaa = frame.settings.antialias == "msaa"
        if msaa and frame.meshes:
            # opaque meshes multisampled (_aa.py); the blended ones binned as usual
            from ._aa import MultisampleMeshes, split_blended

            if getattr(self, "_msaa", None) is None:
                self._msaa = MultisampleMeshes()
            opaque, blended_meshes = split_blended(still)
            self._msaa.run(opaque, fb, view=view, proj=proj, lights=lights,
                           depth_func=self.depth_func, painter=painter)
            self.triangles.run(blended_meshes, fb, view=view, proj=proj, lights=lights,
                               depth_func=self.depth_func, painter=painter)
        else:
            self.triangles.run(still, fb, view=view, proj=proj, lights=lights,
                               depth_func=self.depth_func, painter=painter)
        if moving:
            if getattr(self, "_motion", None) is None:
                self._motion = MotionBlurMeshes()
            self._motion.run(frame, moving, fb, view=view, proj=proj, lights=lights,
                             depth_func=self.depth_func, painter=painter, msaa=msaa)
        if frame.lines:
            from .lines import draw_lines

            for ls in frame.lines:
                draw_lines(fb, ls, view=view, proj=proj, clip=self.line_clip,
                           raster=self.line_raster)
        additive, blended = [], []
        for pts in frame.points:
            mat = make_material(frame.material(pts.material))
            if is_additive(mat):  # emissive sparks: added after every other surface
                additive.append((pts, mat))
                continue
            if mat.blended:  # translucent particles: sorted, composited after the meshes
                blended.append((pts, mat))
                continue
            draw_points(fb, pts.positions, pts.radii, pts.colors, pts.alive, start=pts.start,
                        count=pts.size, view=view, proj=proj, eye=frame.camera.eye, ortho=ortho,
                        lights=lights, material=mat, velocities=pts.velocities,
                        half_shutter=frame.settings.half_shutter,
                        coverage=frame.settings.antialias == "msaa")
        self.triangles.blend(fb)
        if blended:
            if getattr(self, "_blended_points", None) is None:
                self._blended_points = BlendedPoints()
            for pts, mat in blended:
                self._blended_points.draw(fb, pts, mat, view=view, proj=proj,
                                          eye=frame.camera.eye, ortho=ortho, lights=lights,
                                          oit=frame.settings.oit,
                                          coverage=frame.settings.antialias == "msaa",
                                          half_shutter=frame.settings.half_shutter)
        if additive:
            if getattr(self, "_additive", None) is None:
                self._additive = AdditivePoints()
            for pts, mat in additive:
                self._additive.draw(fb, pts, mat, view=view, proj=proj, eye=frame.camera.eye,
                                    ortho=ortho, lights=lights, name=pts.material,
                                    coverage=frame.settings.antialias == "msaa",
                                    half_shutter=frame.settings.half_shutter)
        return fb

    def render_device(self, frame: Frame) -> wp.array:
        """Draw and resolve; the sRGB RGBA8 image stays on the device (H, W, 4).

        No host sync on CUDA: a frame whose clipped triangles or tile pairs outgrew the
        buffers (a sudden jump in geometry) comes out incomplete, and the buffers grow for
        the next frame; :meth:`render` checks and redraws such a frame. The CPU always
        draws every frame complete."""
        fb = self.draw(frame)
        from . import _tonemap

        if _tonemap.needs_tone_mapping(frame.settings):  # exposure, tone curve (_tonemap.py)
            return _tonemap.resolve(fb, frame.settings)
        return fb.resolve()

    def render(self, frame: Frame) -> np.ndarray:
        """Draw, resolve and copy back: (height, width, 4) uint8 sRGB, row 0 on top.

        Always a fresh array: on the CPU ``wp.array.numpy()`` is a view of the framebuffer,
        which the next frame overwrites while a writer thread may still hold this one."""
        image = self.render_device(frame).numpy().copy()
        # the copy synchronised: the needed buffer sizes of the triangle stages and the
        # blended points are on the host now (CUDA; the CPU checks inside each frame). A
        # frame that ran short is redrawn.
        for _ in range(4):
            short = self.triangles is not None and self.triangles.check_capacity(wait=True)
            for stage in (getattr(self, "_msaa", None), getattr(self, "_motion", None)):
                if stage is not None and stage.check_capacity(wait=True):
                    short = True
            blended = getattr(self, "_blended_points", None)
            if blended is not None and blended.check_capacity(wait=True):
                short = True
            if not short:
                break
            image = self.render_device(frame).numpy().copy()
        return image
