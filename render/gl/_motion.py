"""Motion blur of meshes in GL by accumulation: the twin of ``render/raster/_motion.py``.

The static meshes are already in the target when this pass runs. Their colour and depth
are copied aside (``copy_framebuffer``, a blit; the multisample target keeps its samples);
then per sub-frame time of :meth:`render.frame.RenderSettings.motion_times` the copy is
blitted back, the moving meshes are drawn over it posed by the mesh vertex shader
(``posed_instance``, ``motion_tau``: ``render.frame.MeshMotion``), and the image (under MSAA
its per-pixel resolve) is added into a float accumulation target with weight 1 / S. The
depth left for lines, particles and blended surfaces is the nearest over the static pass
and every sub-frame (the moving meshes drawn once more at every time, depth only), and
the average is written over the colour (every sample of a multisample target).
"""

from __future__ import annotations

from ._shaders import FULLSCREEN_VS, HEADER

COPY_FS = HEADER + """
uniform sampler2D src;
uniform float weight;
out vec4 f_color;
void main() {
    f_color = texelFetch(src, ivec2(gl_FragCoord.xy), 0) * weight;
}
"""

_BLEND, _DEPTH_TEST = 1, 2  # moderngl's enable flags
_ONE, _FUNC_ADD = 0x0001, 0x8006


def moving_meshes(frame) -> list:
    """The opaque meshes drawn at sub-frame times (motion blur on, S > 1, with motion)."""
    if len(frame.settings.motion_times()) < 2:
        return []
    from .renderer import gl_blend

    return [m for m in frame.meshes if m.motion is not None and m.motion.moving
            and gl_blend(frame.material(m.material)) is None and m.indices.shape[0] >= 3
            and m.points.shape[0] > 0]


class GLMotionBlur:
    """Targets and programs of the sub-frame pass for one :class:`render.gl.GLRenderer`."""

    def __init__(self, renderer):
        self.r = renderer
        ctx = renderer.ctx
        self.prog = ctx.program(vertex_shader=FULLSCREEN_VS, fragment_shader=COPY_FS)
        self.vao = ctx.vertex_array(self.prog, [])
        self._key = None
        self._objs: tuple = ()

    def _targets(self, fbo) -> None:
        ctx, size = self.r.ctx, (self.r.sample_width, self.r.sample_height)
        ms = fbo.samples
        if self._key == (size, ms):
            return
        for obj in self._objs:
            obj.release()
        self.saved_color = ctx.texture(size, 4, dtype="f4", samples=ms)
        self.saved_depth = ctx.depth_texture(size, samples=ms)
        self.saved = ctx.framebuffer(color_attachments=[self.saved_color],
                                     depth_attachment=self.saved_depth)
        self.acc = ctx.texture(size, 4, dtype="f4")
        self.acc_fbo = ctx.framebuffer(color_attachments=[self.acc])
        objs = [self.saved, self.saved_color, self.saved_depth, self.acc_fbo, self.acc]
        self.single = None
        if ms:  # the per-pixel resolve of each sub-frame (a blit)
            self.single = ctx.texture(size, 4, dtype="f4")
            self.single_fbo = ctx.framebuffer(color_attachments=[self.single])
            objs += [self.single_fbo, self.single]
        self._objs = tuple(objs)
        self._key = (size, ms)

    def _fullscreen(self, src, weight: float) -> None:
        src.use(location=0)
        self.prog["src"].value = 0
        self.prog["weight"].value = float(weight)
        self.vao.render(mode=0x0004, vertices=3)

    def run(self, frame, moving: list, view, proj) -> None:
        r = self.r
        ctx, fbo = r.ctx, r.fbo
        self._targets(fbo)
        ctx.copy_framebuffer(self.saved, fbo)
        items = r._mesh_items(frame, view, proj, blended=False, only=moving)
        runs = [(k, None, 0, it[4]) for k, it in enumerate(items)]
        times = frame.settings.motion_times()
        self.acc_fbo.clear(0.0, 0.0, 0.0, 0.0)
        for tau in times:
            ctx.copy_framebuffer(fbo, self.saved)
            fbo.use()
            ctx.enable(_DEPTH_TEST)
            r._render_meshes(items, runs, tau)
            src = r.color
            if self.single is not None:
                ctx.copy_framebuffer(self.single_fbo, fbo)  # averages the samples
                src = self.single
            self.acc_fbo.use()
            ctx.disable(_DEPTH_TEST)
            ctx.enable(_BLEND)
            ctx.blend_func = (_ONE, _ONE)
            ctx.blend_equation = _FUNC_ADD
            self._fullscreen(src, 1.0 / len(times))
            ctx.disable(_BLEND)
        # depth: the nearest over the static pass and every sub-frame
        ctx.copy_framebuffer(fbo, self.saved)
        fbo.color_mask = (False, False, False, False)
        fbo.use()
        ctx.enable(_DEPTH_TEST)
        for tau in times:
            r._render_meshes(items, runs, tau)
        fbo.color_mask = (True, True, True, True)
        # colour: the average, into every sample
        fbo.use()
        ctx.disable(_DEPTH_TEST)
        fbo.depth_mask = False
        self._fullscreen(self.acc, 1.0)
        fbo.depth_mask = True
        ctx.enable(_DEPTH_TEST)

    def release(self) -> None:
        for obj in (*self._objs, self.vao, self.prog):
            obj.release()
        self._objs, self._key = (), None
