"""The GL renderer: draws a :class:`render.Frame` with GLSL programs through moderngl.

Same pipeline and arithmetic as the software :class:`render.raster.Rasterizer`: render at
``samples`` x the output size into a linear RGBA32F target with a depth buffer (clear ->
opaque meshes, with motion blur the moving ones at sub-frame times, averaged (``_motion``)
-> lines -> points -> blended meshes), then one resolve pass box-filters each
samples x samples block and encodes sRGB with ``resolve_srgb``'s formula into an RGBA8UI
target. Readback flips GL's bottom-up rows so row 0 is on top.
"""

from __future__ import annotations

import contextlib
import gc
import threading
import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..camera import camera_matrices
from ..frame import Frame, Material, MeshDrawable, Reflection, RenderSettings, Shading
from . import _shaders as S
from . import _tonemap
from ._context import (
    GLContextLost,
    GLErrorWarning,
    GLUnavailable,
    create_context,
    egl_current_context,
    egl_handle,
)
from ._motion import GLMotionBlur, moving_meshes
from .interop import GeometryBuffer, interop_report

# Material.blend factor names -> GL constants (GL enum values; moderngl exposes the same).
# Note moderngl.PREMULTIPLIED_ALPHA is (SRC_ALPHA, ONE), i.e. additive with alpha, not
# premultiplied-over (ONE, ONE_MINUS_SRC_ALPHA); we never use its presets, only factors.
BLEND_FACTORS = {
    "ZERO": 0x0000, "ONE": 0x0001,
    "SRC_COLOR": 0x0300, "ONE_MINUS_SRC_COLOR": 0x0301,
    "SRC_ALPHA": 0x0302, "ONE_MINUS_SRC_ALPHA": 0x0303,
    "DST_ALPHA": 0x0304, "ONE_MINUS_DST_ALPHA": 0x0305,
    "DST_COLOR": 0x0306, "ONE_MINUS_DST_COLOR": 0x0307,
    "SRC_ALPHA_SATURATE": 0x0308,
    "CONSTANT_COLOR": 0x8001, "ONE_MINUS_CONSTANT_COLOR": 0x8002,
    "CONSTANT_ALPHA": 0x8003, "ONE_MINUS_CONSTANT_ALPHA": 0x8004,
}
BLEND_EQUATIONS = {
    "add": 0x8006, "subtract": 0x800A, "reverse_subtract": 0x800B, "min": 0x8007, "max": 0x8008,
}
# moderngl's enable flags (its own bits, not GL enums)
_BLEND, _DEPTH_TEST, _CULL_FACE = 1, 2, 4
SOFTWARE_ONLY_MODES = ("xor",)  # glLogicOp has no moderngl setter
_CONSTANT_FACTORS = {0x8001, 0x8002, 0x8003, 0x8004}


@dataclass(frozen=True)
class BlendState:
    """GL blend state of a material: glBlendFuncSeparate factors, glBlendEquationSeparate
    equations, glBlendColor and whether fragments leave premultiplied (alpha rgb, alpha)."""

    func: tuple[int, int, int, int]  # src_rgb, dst_rgb, src_alpha, dst_alpha
    equation: tuple[int, int]  # rgb, alpha
    color: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    premultiplied: bool = False

    @property
    def additive(self) -> bool:
        """Order-independent (dst factor ONE, equation add): how point sets may blend."""
        return self.func[1] == BLEND_FACTORS["ONE"] and self.equation[0] == BLEND_EQUATIONS["add"]


def _factor(name, material: Material, what: str) -> int:
    key = str(name).upper().removeprefix("GL_")
    if key not in BLEND_FACTORS:
        raise ValueError(f"material '{material.name}': unknown {what} blend factor '{name}'; "
                         f"expected one of {sorted(BLEND_FACTORS)}")
    return BLEND_FACTORS[key]


def _equation(name, material: Material, what: str) -> int:
    eq = str(name).lower().removeprefix("func_")
    if eq in SOFTWARE_ONLY_MODES:
        raise ValueError(f"material '{material.name}': {what} '{eq}' is software-only "
                         "(moderngl cannot set glLogicOp); use --renderer software")
    if eq not in BLEND_EQUATIONS:
        raise ValueError(f"material '{material.name}': unknown {what} '{name}'; expected "
                         f"one of {sorted(BLEND_EQUATIONS)}")
    return BLEND_EQUATIONS[eq]


def gl_blend(material: Material) -> BlendState | None:
    """The GL blend state of ``material`` (the software blend stage's fields:
    ``blend``, ``blend_equation`` and the params ``blend_alpha``, ``blend_equation_alpha``,
    ``blend_color``, ``premultiplied``), or None when it is opaque.

    Raises:
        ValueError: an unknown factor or equation, or a software-only mode (XOR).
    """
    eq = _equation(material.blend_equation, material, "blend_equation")
    if material.blend is None:
        return None
    p = material.params
    src, dst = material.blend
    sa, da = p.get("blend_alpha", None) or (src, dst)
    func = (_factor(src, material, "source"), _factor(dst, material, "destination"),
            _factor(sa, material, "source alpha"), _factor(da, material, "destination alpha"))
    eq_a = _equation(p.get("blend_equation_alpha", None) or material.blend_equation, material,
                     "blend_equation_alpha")
    color = tuple(float(c) for c in p.get("blend_color", (0.0, 0.0, 0.0, 0.0)))
    if len(color) != 4:
        raise ValueError(f"material '{material.name}': blend_color needs 4 components (RGBA)")
    return BlendState(func, (eq, eq_a), color, bool(p.get("premultiplied", False)))


def _additive_src_code(b: BlendState) -> int:
    """Source factor of additive points as the shader's code: 0 zero, 1 one, 2 alpha x
    opacity, 3 constant color, 4 constant alpha (the factors the software stage accepts)."""
    codes = {BLEND_FACTORS["ZERO"]: 0, BLEND_FACTORS["ONE"]: 1, BLEND_FACTORS["SRC_ALPHA"]: 2,
             BLEND_FACTORS["CONSTANT_COLOR"]: 3, BLEND_FACTORS["CONSTANT_ALPHA"]: 4}
    if b.func[0] not in codes:
        raise ValueError("additive points take a source factor of ONE, SRC_ALPHA, "
                         "CONSTANT_COLOR, CONSTANT_ALPHA or ZERO")
    return codes[b.func[0]]


_gl_lib = None


def _set_blend_color(rgba) -> None:
    """glBlendColor (moderngl has no setter) through the GLVND dispatch library."""
    global _gl_lib
    import ctypes

    if _gl_lib is None:
        for name in ("libOpenGL.so.0", "libGL.so.1", "libGL.so"):
            try:
                _gl_lib = ctypes.CDLL(name)
                break
            except OSError:
                continue
        else:
            raise GLUnavailable("blend_color needs glBlendColor from libOpenGL.so.0 or "
                                "libGL.so.1 (Debian/Ubuntu: apt-get install libopengl0)")
        _gl_lib.glBlendColor.argtypes = [ctypes.c_float] * 4
        _gl_lib.glBlendColor.restype = None
    _gl_lib.glBlendColor(*map(float, rgba))


def _f4(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _mat_bytes(m: np.ndarray) -> bytes:
    return _f4(m).T.tobytes()  # GLSL matrices are column-major


def vertex_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (used when a mesh brings none)."""
    fn = np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]])
    n = np.zeros_like(points)
    for k in range(3):
        np.add.at(n, tris[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(ln > 0, ln, 1.0)).astype(np.float32)


class _MeshSlot:
    """GL buffers of one mesh drawable, kept between frames."""

    def __init__(self, ctx, interop: str):
        self.pos = GeometryBuffer(ctx, wp.vec3, interop=interop)
        self.nrm = GeometryBuffer(ctx, wp.vec3, interop=interop)
        self.col = GeometryBuffer(ctx, wp.vec3, interop=interop)
        self.idx = GeometryBuffer(ctx, wp.int32, interop=interop)
        self.inst = GeometryBuffer(ctx, wp.mat44, interop=interop)
        self.inst_identity = False  # the instance buffer holds the one identity matrix
        self.uv = GeometryBuffer(ctx, wp.vec2, interop=interop)
        self.tan = GeometryBuffer(ctx, wp.vec3, interop=interop)
        # motion blur (MeshMotion): per-vertex velocities and the previous instance matrices;
        # written only for moving meshes (the shader reads them only when asked to)
        self.vel = GeometryBuffer(ctx, wp.vec3, interop=interop)
        self.inst_prev = GeometryBuffer(ctx, wp.mat44, interop=interop)
        self.key = None
        self.idx_src = None
        self.normals_cache = None

    def buffers(self):
        return (self.pos, self.nrm, self.col, self.idx, self.uv, self.tan)

    def motion_buffers(self):
        return (self.vel, self.inst_prev)


def _is_over(blend: BlendState) -> bool:
    """Porter-Duff "over" (SRC_ALPHA or, premultiplied, ONE; ONE_MINUS_SRC_ALPHA; add):
    the blend weighted blended OIT stands in for (the software ``is_over``)."""
    src = BLEND_FACTORS["ONE"] if blend.premultiplied else BLEND_FACTORS["SRC_ALPHA"]
    return blend.func[:2] == (src, BLEND_FACTORS["ONE_MINUS_SRC_ALPHA"]) and \
        blend.equation[0] == BLEND_EQUATIONS["add"]


# GLRenderer._current pauses the cyclic collector while a renderer's context is current
_GC_LOCK = threading.Lock()
_GC_HOLDS = 0
_GC_WAS_ENABLED = True


def _collect(ctx) -> None:
    """``ctx.gc()`` that skips objects released explicitly before Python dropped them:
    moderngl queues their ``InvalidObject`` placeholder, whose missing ``release`` makes
    ``gc()`` raise (moderngl 5.x, gc_mode "context_gc")."""
    import moderngl

    while ctx.objects:
        obj = ctx.objects.popleft()
        if not isinstance(obj, moderngl.InvalidObject):
            obj.release()


class GLRenderer:
    """OpenGL renderer of Frames (off-screen, EGL).

    Args:
        width, height: Output image size [px].
        samples: Supersampling factor per axis (SSAA, the software rasterizer's box filter).
        interop: "auto" (CUDA-GL interop for CUDA arrays where available) or "off" (copies).
        backend: moderngl context backend ("egl" default, see :func:`create_context`).
        ctx: An existing moderngl context to draw with (then ``backend`` is ignored).

    Raises:
        GLUnavailable: no OpenGL 3.3 context (the message names the package or driver).

    Examples:
        >>> from render.gl import GLRenderer
        >>> r = GLRenderer(64, 48, samples=2)
        >>> # image = r.render(frame)   # (48, 64, 4) uint8, sRGB, row 0 on top
    """

    def __init__(self, width: int, height: int, *, samples: int = 1, interop: str = "auto",
                 backend: str | None = None, ctx=None):
        if width < 1 or height < 1 or samples < 1:
            raise ValueError("GLRenderer needs width, height, samples >= 1")
        self.width, self.height, self.samples = int(width), int(height), int(samples)
        self.interop = interop
        self._backend = backend
        self._owns_ctx = ctx is None
        self.ctx = ctx if ctx is not None else create_context(backend=backend)
        if self._owns_ctx:
            # dropped GL objects queue on the context (create_context: "context_gc") and
            # are freed by each frame with it current; the context goes with the renderer
            self._finalizer = weakref.finalize(self, self.ctx.release)
        # the EGL context's handle (0: not EGL), checked each time the context is entered
        self._egl_handle = egl_handle(self.ctx)
        with self._current():  # every GL call happens with this renderer's context current
            if not self._egl_handle:  # a context moderngl made: the handle it has now
                self._egl_handle = egl_current_context()
            self._create_targets()
        self._point_slots: dict[str, tuple] = {}
        self._mesh_slots: dict[str, _MeshSlot] = {}
        self._line_slots: dict[str, list] = {}
        self._ones = {}
        self._warned: set[str] = set()
        self._binder = None
        self._packed = None
        self._shadows = None  # render/gl/_shadow.GLShadowMaps, made when a light casts
        self._oit = None  # render/gl/_oit.GLWeightedBlended, made when [render] oit is used
        self._wide_lines_prog = None  # lines wider than one pixel, compiled on first use
        self._motion = None  # render/gl/_motion.GLMotionBlur, made when a mesh moves
        self._settings = RenderSettings()  # the last drawn frame's (resolve: tone mapping)
        self.texels_tex = self.meta_tex = self.border_tex = None

    def _create_targets(self) -> None:
        ctx = self.ctx
        sw, sh = self.sample_width, self.sample_height
        limit = ctx.info.get("GL_MAX_TEXTURE_SIZE", 16384)
        if max(sw, sh) > limit:
            raise ValueError(f"{sw}x{sh} samples exceed GL_MAX_TEXTURE_SIZE {limit}")
        self.color = ctx.texture((sw, sh), 4, dtype="f4")
        self.color.filter = (0x2600, 0x2600)  # NEAREST: the resolve uses texelFetch anyway
        self.depth = ctx.depth_texture((sw, sh))
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)
        self._fbo_single = self.fbo
        self._ms = None  # the multisample target (antialias = "msaa"), made on first use
        self.out = ctx.texture((self.width, self.height), 4, dtype="u1")
        self.out_fbo = ctx.framebuffer(color_attachments=[self.out])
        self.points_prog = ctx.program(vertex_shader=S.POINTS_VS, fragment_shader=S.POINTS_FS)
        self.mesh_prog = ctx.program(vertex_shader=S.MESH_VS, geometry_shader=S.MESH_GS,
                                     fragment_shader=S.MESH_FS)
        self.lines_prog = ctx.program(vertex_shader=S.LINES_VS, fragment_shader=S.LINES_FS)
        self.resolve_prog = ctx.program(vertex_shader=S.FULLSCREEN_VS, fragment_shader=S.RESOLVE_FS)
        self.empty_vao = ctx.vertex_array(self.resolve_prog, [])
        self.corners = ctx.buffer(_f4([0, 0, 1, 0, 0, 1, 1, 1]).tobytes())

    @property
    def sample_width(self) -> int:
        return self.width * self.samples

    @property
    def sample_height(self) -> int:
        return self.height * self.samples

    # -- uniforms ---------------------------------------------------------------------
    @staticmethod
    def _set(prog, name, value):
        if name in prog:
            u = prog[name]
            if isinstance(value, (bytes, bytearray)):
                u.write(value)
            else:
                u.value = value

    def _set_lights(self, prog, lights) -> None:
        n = len(lights)
        if n > S.MAX_LIGHTS:
            raise ValueError(f"the GL renderer supports at most {S.MAX_LIGHTS} lights, got {n}")
        pad = S.MAX_LIGHTS

        def vec3s(vals):
            a = np.zeros((pad, 3), np.float32)
            if n:
                a[:n] = np.asarray(vals, np.float32).reshape(n, 3)
            return a.tobytes()

        def floats(vals):
            a = np.zeros(pad, np.float32)
            a[:n] = vals
            return a.tobytes()

        dirs = []
        for li in lights:  # same normalization as make_lights
            d = np.asarray(li.direction, np.float64)
            nd = np.linalg.norm(d)
            dirs.append(d / nd if nd > 0 else np.array([0.0, -1.0, 0.0]))
        kinds = np.zeros(pad, np.int32)
        kinds[:n] = [int(li.kind) for li in lights]
        self._set(prog, "n_lights", n)
        self._set(prog, "light_kind", kinds.tobytes())
        self._set(prog, "light_position", vec3s([li.position for li in lights]))
        self._set(prog, "light_direction", vec3s(dirs))
        self._set(prog, "light_ambient", vec3s([li.ambient for li in lights]))
        self._set(prog, "light_diffuse", vec3s([li.diffuse for li in lights]))
        self._set(prog, "light_specular", vec3s([li.specular for li in lights]))
        self._set(prog, "light_attenuation", vec3s([li.attenuation for li in lights]))
        self._set(prog, "light_cos_cutoff", floats([np.cos(li.spot_cutoff) for li in lights]))
        self._set(prog, "light_exponent", floats([li.spot_exponent for li in lights]))
        self._set(prog, "light_cos_inner", floats([
            np.cos(li.spot_inner) if li.spot_inner is not None and li.spot_inner < li.spot_cutoff
            else -2.0 for li in lights]))
        if self._shadows is not None:  # shadow maps of this frame (render/gl/_shadow.py)
            self._shadows.set_uniforms(prog, n, pad)
            self._shadows.set_bias(prog, lights, pad)
        else:
            self._set(prog, "light_shadow_map", np.full(pad, -1, np.int32).tobytes())

    def _set_material(self, prog, m: Material) -> None:
        self._set(prog, "m_ka", tuple(map(float, m.ka)))
        self._set(prog, "m_kd", tuple(map(float, m.kd)))
        self._set(prog, "m_ks", tuple(map(float, m.ks)))
        self._set(prog, "m_shininess", float(m.shininess))
        self._set(prog, "m_emission", tuple(map(float, m.emission)))
        self._set(prog, "m_alpha", float(m.alpha))
        self._set(prog, "m_blinn", 1 if m.reflection == Reflection.BLINN_PHONG else 0)

    def _set_camera(self, prog, frame: Frame, view, proj) -> None:
        vp = (proj @ view).astype(np.float32)
        self._set(prog, "vp", _mat_bytes(vp))
        self._set(prog, "inv_vp", _mat_bytes(np.linalg.inv(proj @ view)))
        self._set(prog, "eye", tuple(map(float, frame.camera.eye)))
        self._set(prog, "ortho", 1 if frame.camera.projection == "orthographic" else 0)
        self._set(prog, "view_dir", tuple(map(float, -np.asarray(view[2, :3], np.float32))))
        self._set(prog, "size", (float(self.sample_width), float(self.sample_height)))

    # -- stages -----------------------------------------------------------------------
    def _constant(self, n: int, dtype, value, device):
        key = (n, dtype, value, str(device))
        if key not in self._ones:
            self._ones = {k: v for k, v in self._ones.items() if k[0] == n}  # bounded cache
            if dtype in (wp.vec2, wp.vec3):
                self._ones[key] = wp.array(np.tile(_f4(value), (n, 1)), dtype=dtype, device=device)
            else:
                self._ones[key] = wp.full(n, value, dtype=dtype, device=device)
        return self._ones[key]

    def draw_points(self, frame: Frame, view, proj, *, pass_: str = "opaque") -> None:
        """One of the three point passes, as the software rasterizer orders them.

        ``"opaque"``: impostors depth-tested and depth-written. ``"blended"`` (after the
        blended meshes): point sets with a non-additive blend (translucent droplets,
        smoke), drawn back to front by their centre's window depth (a stable sort, the
        software ``BlendedPoints`` order) and combined by the material's blend state;
        depth written only with ``params["depth_write"]``. ``"additive"`` (last): point
        sets whose material blends additively (dst factor ONE, equation add: sparks); each
        covered pixel in front of the depth buffer gets Fs * shade added, no depth write
        (the software ``AdditivePoints`` stage)."""
        if pass_ not in ("opaque", "blended", "additive"):
            raise ValueError(f"point pass {pass_!r}: expected 'opaque', 'blended' or 'additive'")
        prog = self.points_prog
        self._set_camera(prog, frame, view, proj)
        self._set(prog, "radius_scale", float(proj[1, 1] * 0.5 * self.sample_height))
        self._set(prog, "max_radius_px", float(max(self.sample_width, self.sample_height)))
        self._set_lights(prog, frame.lights)
        vp = (proj @ view).astype(np.float32)
        for pts in frame.points:
            n = pts.size
            mat = frame.material(pts.material)
            blend = gl_blend(mat)
            kind = "opaque" if blend is None else ("additive" if blend.additive else "blended")
            if n <= 0 or kind != pass_:
                continue
            slot = self._point_slot(pts, prog)
            bufs, vao, _ = slot
            dev, cap = pts.positions.device, pts.positions.shape[0]
            alive = pts.alive if pts.alive is not None else self._constant(cap, wp.int32, 1, dev)
            opacity = pts.opacity if pts.opacity is not None else \
                self._constant(cap, wp.float32, 1.0, dev)
            vel = pts.velocities if pts.velocities is not None else \
                self._constant(cap, wp.vec3, (0.0, 0.0, 0.0), dev)
            srcs = [pts.positions, pts.radii, pts.colors, alive, opacity, vel]
            # motion blur: opaque particles as capsules (the software draw_points), blended
            # and additive ones spread over their sweep (_blend.py)
            hs = frame.settings.half_shutter if pts.velocities is not None else 0.0
            self._set(prog, "half_shutter", float(hs))
            # antialias = "msaa": each impostor covers (or adds to) the samples its sphere does
            self._set(prog, "coverage", 1 if frame.settings.antialias == "msaa" else 0)
            oit = kind == "blended" and frame.settings.oit and _is_over(blend)
            if oit:  # weighted blended OIT (render/gl/_oit.py): any order, no sort
                for buf, arr in zip(bufs, srcs, strict=True):
                    buf.upload(arr, start=pts.start, count=n)
                self._set_material(prog, mat)
                self._set(prog, "mode", 3)
                self._set(prog, "unlit", 1 if mat.shading == Shading.UNLIT else 0)
                if self._oit is None:
                    from ._oit import GLWeightedBlended

                    self._oit = GLWeightedBlended(self)
                self._oit.begin(self.fbo)
                vao.render(mode=0x0005, vertices=4, instances=n)  # TRIANGLE_STRIP
                self._oit.composite()
                continue
            if kind == "blended":  # instances in back-to-front order (host sort and gather)
                self._upload_sorted_points(bufs, srcs, pts, vp)
            else:
                for buf, arr in zip(bufs, srcs, strict=True):
                    buf.upload(arr, start=pts.start, count=n)
            self._set_material(prog, mat)
            self._set(prog, "mode", {"opaque": 0, "blended": 1, "additive": 2}[kind])
            self._set(prog, "unlit", 1 if mat.shading == Shading.UNLIT else 0)
            if kind == "opaque":
                self.ctx.disable(_BLEND)  # impostors are opaque, as in software
                self.fbo.depth_mask = True
            else:
                self.ctx.enable(_BLEND)
                if kind == "additive":
                    self._set(prog, "src_factor", _additive_src_code(blend))
                    self._set(prog, "blend_const", blend.color)
                    self.ctx.blend_func = (BLEND_FACTORS["ONE"], BLEND_FACTORS["ONE"],
                                           BLEND_FACTORS["ZERO"], BLEND_FACTORS["ONE"])
                    self.ctx.blend_equation = (BLEND_EQUATIONS["add"], BLEND_EQUATIONS["add"])
                    self.fbo.depth_mask = False
                else:
                    self._set(prog, "premultiplied", 1 if blend.premultiplied else 0)
                    self.ctx.blend_func = blend.func
                    self.ctx.blend_equation = blend.equation
                    if any(f in _CONSTANT_FACTORS for f in blend.func):
                        _set_blend_color(blend.color)
                    self.fbo.depth_mask = bool(mat.params.get("depth_write", False))
            vao.render(mode=0x0005, vertices=4, instances=n)  # TRIANGLE_STRIP
        self.ctx.disable(_BLEND)
        self.fbo.depth_mask = True

    def _point_slot(self, pts, prog):
        slot = self._point_slots.get(pts.name)
        if slot is None:
            bufs = tuple(GeometryBuffer(self.ctx, dt, interop=self.interop)
                         for dt in (wp.vec3, wp.float32, wp.vec3, wp.int32, wp.float32,
                                    wp.vec3))
            vao = self.ctx.vertex_array(prog, [
                (self.corners, "2f", "in_corner"),
                (bufs[0].buffer, "3f/i", "in_center"),
                (bufs[1].buffer, "1f/i", "in_radius"),
                (bufs[2].buffer, "3f/i", "in_color"),
                (bufs[3].buffer, "1i/i", "in_alive"),
                (bufs[4].buffer, "1f/i", "in_opacity"),
                (bufs[5].buffer, "3f/i", "in_velocity"),
            ])
            slot = self._point_slots[pts.name] = (bufs, vao, pts)
        return slot

    @staticmethod
    def _upload_sorted_points(bufs, srcs, pts, vp: np.ndarray) -> None:
        """Per-instance attributes of ``pts`` ordered far to near: key = minus the window
        depth of the centre, 0.5 z / w + 0.5 (float32), stable, so equal keys keep
        particle order; particles the vertex shader drops (dead, w <= 0) sort anywhere.
        Host work, as the blended meshes' order: translucent sets are small."""
        a, n = int(pts.start), int(pts.size)
        host = [s.numpy()[a:a + n] for s in srcs]
        c = np.c_[host[0].astype(np.float32), np.ones(n, np.float32)] @ vp.T
        w = c[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            key = np.where(w > 0, -(np.float32(0.5) * c[:, 2] / w + np.float32(0.5)),
                           np.float32(0.0)).astype(np.float32)
        order = np.argsort(key, kind="stable")
        for buf, h in zip(bufs, host, strict=True):
            buf.write_host(np.ascontiguousarray(h[order]))

    def _mesh_slot(self, mesh: MeshDrawable) -> _MeshSlot:
        slot = self._mesh_slots.get(mesh.name)
        if slot is None:
            slot = self._mesh_slots[mesh.name] = _MeshSlot(self.ctx, self.interop)
        return slot

    def _upload_mesh(self, mesh: MeshDrawable, material: Material, *,
                     moving: bool = False) -> tuple[_MeshSlot, int, int]:
        slot = self._mesh_slot(mesh)
        nv = mesh.points.shape[0]
        ni = mesh.indices.shape[0]
        slot.pos.upload(mesh.points)
        if mesh.normals is not None:
            slot.nrm.upload(mesh.normals)
        else:  # the engine's normals module, as the software rasterizer (on the device)
            if slot.normals_cache is None or slot.normals_cache[0] is not mesh.indices:
                from sim.springs.normals import VertexNormals

                vn = VertexNormals(mesh.indices, nv, device=mesh.points.device)
                slot.normals_cache = (mesh.indices, vn, vn.allocate(), None)
            idx, vn, out, last = slot.normals_cache
            if last is None or mesh.deforming:
                vn.compute(mesh.points, out)
                slot.normals_cache = (idx, vn, out, True)
            slot.nrm.upload(out)
        if mesh.colors is not None:
            slot.col.upload(mesh.colors)
        else:
            slot.col.upload(self._constant(nv, wp.vec3, tuple(map(float, material.kd)),
                                           mesh.points.device))
        if slot.idx_src is not mesh.indices:  # topology is static unless the array changes
            slot.idx.upload(mesh.indices)
            slot.idx_src = mesh.indices
        dev = mesh.points.device
        slot.uv.upload(mesh.uvs if mesh.uvs is not None else
                       self._constant(nv, wp.vec2, (0.0, 0.0), dev))
        slot.tan.upload(mesh.tangents if mesh.tangents is not None else
                        self._constant(nv, wp.vec3, (0.0, 0.0, 0.0), dev))
        if mesh.instances is not None:  # row-major mat44s as they are (device to device)
            ninst = slot.inst.upload(mesh.instances)
            slot.inst_identity = False
        else:  # one identity, written once while the mesh stays uninstanced
            if not slot.inst_identity:
                slot.inst.write_host(np.eye(4, dtype=np.float32))
                slot.inst_identity = True
            ninst = 1
        mo = mesh.motion if moving else None
        if mo is not None and mo.velocities is not None:
            slot.vel.upload(mo.velocities)
        if mo is not None and mo.instances_prev is not None and mesh.instances is not None:
            slot.inst_prev.upload(mo.instances_prev)
        # the vertex array fetches every attribute: room for them whether written or not
        slot.vel._reserve(nv)
        slot.inst_prev._reserve(ninst)
        key = (nv, ni)
        if slot.key != key:
            slot.vao = self.ctx.vertex_array(self.mesh_prog, [
                (slot.pos.buffer, "3f", "in_position"),
                (slot.nrm.buffer, "3f", "in_normal"),
                (slot.col.buffer, "3f", "in_color"),
                (slot.uv.buffer, "2f", "in_uv"),
                (slot.tan.buffer, "3f", "in_tangent"),
                (slot.inst.buffer, "4f 4f 4f 4f/i", "in_inst0", "in_inst1", "in_inst2", "in_inst3"),
                (slot.vel.buffer, "3f", "in_velocity"),
                (slot.inst_prev.buffer, "4f 4f 4f 16x/i", "in_prev0", "in_prev1", "in_prev2"),
            ], index_buffer=slot.idx.buffer, index_element_size=4)
            slot.key = key
        return slot, ni, ninst

    def draw_meshes(self, frame: Frame, view, proj, *, blended: bool, moving=()) -> None:
        """Opaque meshes in list order, or the blended ones back to front: like the software
        blend stage, every blended triangle is ordered by its mean window depth, farthest
        first (a stable sort across meshes), and drawn in runs of consecutive triangles of
        one mesh. Instanced blended meshes keep their triangle order (no base instance).
        ``moving``: meshes left out (motion blur draws them, ``_draw_moving_meshes``)."""
        items = self._mesh_items(frame, view, proj, blended=blended,
                                 skip={id(m) for m in moving})
        if blended and items:
            runs = self._blend_order(items, (proj @ view).astype(np.float32))
        else:
            runs = [(k, None, 0, it[4]) for k, it in enumerate(items)]
        self._render_meshes(items, runs)

    def _mesh_items(self, frame: Frame, view, proj, *, blended: bool, skip=frozenset(),
                    only=None) -> list:
        """Set the mesh program's frame uniforms and upload the meshes to draw: (mesh,
        material, blend, slot, indices, instances) of the opaque or the blended ones, less
        ``skip`` (ids), or the meshes of ``only`` with their motion buffers."""
        prog = self.mesh_prog
        self._set_camera(prog, frame, view, proj)
        self._set_lights(prog, frame.lights)
        self._tex_fields = self._bind_textures(frame)
        items = []
        for mesh in frame.meshes if only is None else only:
            mat = frame.material(mesh.material)
            blend = gl_blend(mat)
            if (blend is not None) != blended or id(mesh) in skip:
                continue
            slot, ni, ninst = self._upload_mesh(mesh, mat, moving=only is not None)
            if ni:
                items.append((mesh, mat, blend, slot, ni, ninst))
        return items

    def _render_meshes(self, items: list, runs: list, tau: float = 0.0) -> None:
        """Draw runs (item, vertex array or None, first index, count) of ``items``, the moving
        meshes posed at sub-frame time ``tau`` [s] (``MeshMotion``)."""
        prog = self.mesh_prog
        tex_fields = self._tex_fields
        for k, vao, first, count in runs:
            mesh, mat, blend, slot, ni, ninst = items[k]
            mo = mesh.motion
            vel = tau != 0.0 and mo is not None and mo.velocities is not None
            inst = tau != 0.0 and mo is not None and mo.instances_prev is not None \
                and mesh.instances is not None and mo.dt > 0
            self._set(prog, "motion_tau", float(tau) if vel else 0.0)
            self._set(prog, "motion_f", float(tau / mo.dt) if inst else 0.0)
            self._set_material(prog, mat)
            for name, value in tex_fields[mat.name].items():
                self._set(prog, name, value)
            self._set(prog, "model", _mat_bytes(mesh.world))
            self._set(prog, "shading", int(mat.shading))
            self._set(prog, "two_sided", 0 if mat.cull_backfaces else 1)
            self._set(prog, "blended", 0 if blend is None else 1)
            # as the software blend stage: blended surfaces write depth only if asked to
            self.fbo.depth_mask = bool(mat.params.get("depth_write", blend is None))
            if mat.cull_backfaces:
                self.ctx.enable(_CULL_FACE)  # counter-clockwise front faces
            else:
                self.ctx.disable(_CULL_FACE)
            self._set(prog, "premultiplied", 1 if blend is not None and blend.premultiplied else 0)
            if blend is None:
                self.ctx.disable(_BLEND)
            else:
                self.ctx.enable(_BLEND)
                self.ctx.blend_func = blend.func
                self.ctx.blend_equation = blend.equation
                if any(f in _CONSTANT_FACTORS for f in blend.func):
                    _set_blend_color(blend.color)
            (vao or slot.vao).render(mode=0x0004, first=first, vertices=count,
                                     instances=ninst if vao is None else 1)
        self.ctx.disable(_BLEND)
        self.ctx.disable(_CULL_FACE)
        self.fbo.depth_mask = True

    def _bind_textures(self, frame: Frame) -> dict:
        """Pack the maps of the frame's mesh materials exactly as the software rasterizer
        does (its TextureBinder: same texel array, ids, wrap / filter codes), upload them
        when they change, and return each material's texture uniforms by name."""
        from ..raster._shading import make_material
        from ..raster._texture import TextureBinder

        names = list(dict.fromkeys(m.material for m in frame.meshes))
        mats = [frame.material(n) for n in names]
        structs = [make_material(m) for m in mats]
        if self._binder is None:
            self._binder = TextureBinder("cpu")
        packed = self._binder.bind(mats, structs)
        if packed is not self._packed:
            self._upload_textures(packed)
            self._packed = packed
        self.texels_tex.use(location=1)
        self.meta_tex.use(location=2)
        self.border_tex.use(location=3)
        fields = {}
        for name, st in zip(names, structs, strict=True):
            fields[name] = {
                "texels": 1, "tex_meta": 2, "tex_border": 3,
                "textured": int(st.textured), "tex_diffuse": int(st.tex_diffuse),
                "tex_height": int(st.tex_height), "tex_normal": int(st.tex_normal),
                "tex_env": int(st.tex_env), "reflectivity": float(st.reflectivity),
                "bump_scale": float(st.bump_scale), "mapping": int(st.mapping),
                "mapping_center": tuple(map(float, st.mapping_center)),
                "mapping_scale": float(st.mapping_scale),
                "anisotropy": float(st.anisotropy),
                "uv_transform": tuple(map(float, st.uv_transform)),
                "premultiplied": int(st.premultiplied),
            }
        return fields

    def _upload_textures(self, t) -> None:
        for old in (self.texels_tex, self.meta_tex, self.border_tex):
            if old is not None:
                old.release()
        texels = t.texels.numpy().astype(np.float32).reshape(-1, 4)
        row = 4096  # TEX_ROW of the shader
        rows = max(1, -(-len(texels) // row))
        pad = np.zeros((rows * row, 4), np.float32)
        pad[: len(texels)] = texels
        self.texels_tex = self.ctx.texture((row, rows), 4, pad.tobytes(), dtype="f4")
        first, count = t.first_level.numpy(), t.level_count.numpy()
        ws, wt, filt = t.wrap_s.numpy(), t.wrap_t.numpy(), t.filter.numpy()
        off, lw, lh = t.level_offset.numpy(), t.level_width.numpy(), t.level_height.numpy()
        n = max(len(first), len(off))
        meta = np.zeros((3, n, 4), np.int32)
        meta[0, : len(first)] = np.stack([first, count, ws, wt], 1)
        meta[1, : len(filt), 0] = filt
        meta[2, : len(off)] = np.stack([off, lw, lh, np.zeros_like(off)], 1)
        self.meta_tex = self.ctx.texture((n, 3), 4, meta.tobytes(), dtype="i4")
        border = np.ascontiguousarray(t.border.numpy().astype(np.float32).reshape(-1, 4))
        self.border_tex = self.ctx.texture((len(border), 1), 4, border.tobytes(), dtype="f4")
        for tex in (self.texels_tex, self.meta_tex, self.border_tex):
            tex.filter = (0x2600, 0x2600)  # NEAREST: read with texelFetch only

    def _blend_order(self, items, vp: np.ndarray) -> list:
        """Runs (item, vao, first index, index count) of the blended triangles sorted back
        to front by mean window depth (host work: blended geometry is small, glass panes)."""
        keys, owner, tri = [], [], []
        for k, (mesh, _m, _b, _slot, _ni, ninst) in enumerate(items):
            if ninst != 1 or mesh.instances is not None:
                continue
            p = mesh.points.numpy().astype(np.float32)
            t = mesh.indices.numpy().reshape(-1, 3)
            m = (vp @ np.asarray(mesh.world, np.float32)).astype(np.float32)
            clip = np.c_[p, np.ones(len(p), np.float32)] @ m.T
            z = np.clip(clip[:, 2] / clip[:, 3] * np.float32(0.5) + np.float32(0.5), 0, 1)
            keys.append(-(z[t[:, 0]] + z[t[:, 1]] + z[t[:, 2]]) / np.float32(3.0))
            owner.append(np.full(len(t), k))
            tri.append(np.arange(len(t)))
        runs_unsorted = [(k, None, 0, it[4]) for k, it in enumerate(items)
                         if it[5] != 1 or it[0].instances is not None]
        if not keys:
            return runs_unsorted
        keys, owner, tri = np.concatenate(keys), np.concatenate(owner), np.concatenate(tri)
        order = np.argsort(keys.astype(np.float32), kind="stable")
        owner, tri = owner[order], tri[order]
        runs = list(runs_unsorted)  # instanced blended meshes first, unsorted
        cuts = np.flatnonzero(np.diff(owner)) + 1
        starts = np.r_[0, cuts]
        ends = np.r_[cuts, len(owner)]
        per_mesh: dict[int, list] = {}
        for a, b in zip(starts, ends, strict=True):
            k = int(owner[a])
            lst = per_mesh.setdefault(k, [])
            first = sum(len(x) for x in lst)
            lst.append(tri[a:b])
            runs.append((k, None, first, b - a))
        vaos = {}
        for k, parts in per_mesh.items():
            mesh, slot = items[k][0], items[k][3]
            t = mesh.indices.numpy().reshape(-1, 3)[np.concatenate(parts)]
            if getattr(slot, "sorted_idx", None) is None:
                slot.sorted_idx = GeometryBuffer(self.ctx, wp.int32, interop="off")
                slot.sorted_vao = None
            n_before = slot.sorted_idx.capacity
            slot.sorted_idx.write_host(t.astype(np.int32).ravel())
            if slot.sorted_vao is None or slot.sorted_idx.capacity != n_before:
                slot.sorted_vao = self.ctx.vertex_array(self.mesh_prog, [
                    (slot.pos.buffer, "3f", "in_position"),
                    (slot.nrm.buffer, "3f", "in_normal"),
                    (slot.col.buffer, "3f", "in_color"),
                    (slot.uv.buffer, "2f", "in_uv"),
                    (slot.tan.buffer, "3f", "in_tangent"),
                    (slot.inst.buffer, "4f 4f 4f 4f/i", "in_inst0", "in_inst1", "in_inst2",
                     "in_inst3"),
                ], index_buffer=slot.sorted_idx.buffer, index_element_size=4)
            vaos[k] = slot.sorted_vao
        # sorted runs count triangles of the sorted index buffer; unsorted ones indices
        return [(k, vaos[k], 3 * first, 3 * count) if k in vaos else (k, vao, first, count)
                for k, vao, first, count in runs]

    def draw_lines(self, frame: Frame, view, proj) -> None:
        prog = self.lines_prog
        self._set(prog, "vp", _mat_bytes((proj @ view).astype(np.float32)))
        for ls in frame.lines:
            slot = self._line_slots.get(ls.name)
            if slot is None:
                bufs = tuple(GeometryBuffer(self.ctx, dt, interop=self.interop)
                             for dt in (wp.vec3, wp.vec3, wp.int32))
                slot = self._line_slots[ls.name] = [bufs, None, None]
            bufs = slot[0]
            nv, ni = ls.points.shape[0], ls.indices.shape[0]
            bufs[0].upload(ls.points)
            colors = ls.colors if ls.colors is not None else self._constant(
                nv, wp.vec3, tuple(map(float, ls.color)), ls.points.device)
            bufs[1].upload(colors)
            bufs[2].upload(ls.indices)
            if slot[2] != (nv, ni):
                slot[1] = self.ctx.vertex_array(prog, [
                    (bufs[0].buffer, "3f", "in_position"), (bufs[1].buffer, "3f", "in_color"),
                ], index_buffer=bufs[2].buffer, index_element_size=4)
                slot[2] = (nv, ni)
            if float(ls.width) > 1.0:
                self._draw_wide_lines(slot, ls, view, proj, ni)
                continue
            self._set(prog, "model", _mat_bytes(ls.world))
            slot[1].render(mode=0x0001, vertices=ni)  # LINES (1 px wide)

    def _draw_wide_lines(self, slot, ls, view, proj, ni: int) -> None:
        """Antialiased capsules (the software ``rasterize_wide_lines``): a color pass laid
        "over" by coverage without depth writes, then a depth pass where coverage >= 1/2.
        A first pass keeps each pixel's largest coverage (blend MAX into an R32F target over
        the frame's depth), so that, as in software, only the segment covering a pixel most
        is laid over it (ties: both, in turn)."""
        if self._wide_lines_prog is None:
            self._wide_lines_prog = self.ctx.program(vertex_shader=S.WIDE_LINES_VS,
                                                     geometry_shader=S.WIDE_LINES_GS,
                                                     fragment_shader=S.WIDE_LINES_FS)
            # the two samplers on units of their own: both default to unit 0, and two
            # sampler types on one unit make every draw GL_INVALID_OPERATION (pass 0 drew
            # nothing on a renderer's first frame, so every segment won the MAX test)
            self._set(self._wide_lines_prog, "cov_max", 7)
            self._set(self._wide_lines_prog, "cov_max_ms", 6)
        prog = self._wide_lines_prog
        if len(slot) < 4 or slot[3] is None or slot[3][1] != slot[2]:
            bufs = slot[0]
            vao = self.ctx.vertex_array(prog, [
                (bufs[0].buffer, "3f", "in_position"), (bufs[1].buffer, "3f", "in_color"),
            ], index_buffer=bufs[2].buffer, index_element_size=4)
            if len(slot) < 4:
                slot.append(None)
            elif slot[3] is not None:
                slot[3][0].release()
            slot[3] = (vao, slot[2])
        vao = slot[3][0]
        self._set(prog, "vp", _mat_bytes((proj @ view).astype(np.float32)))
        self._set(prog, "model", _mat_bytes(ls.world))
        self._set(prog, "size", (float(self.sample_width), float(self.sample_height)))
        self._set(prog, "half_width", 0.5 * float(ls.width) * self.samples)
        ctx = self.ctx
        cov_fbo, cov_tex, ms = self._line_coverage_target()
        # 0: the largest coverage per pixel (blend MAX), depth-tested against the frame
        self._cov_clear_fbo.use()
        self._cov_clear_fbo.clear(0.0, 0.0, 0.0, 0.0)
        cov_fbo.use()
        cov_fbo.depth_mask = False
        ctx.enable(_BLEND)
        ctx.blend_func = (BLEND_FACTORS["ONE"], BLEND_FACTORS["ONE"])
        ctx.blend_equation = (BLEND_EQUATIONS["max"], BLEND_EQUATIONS["max"])
        self._set(prog, "pass_", 0)
        vao.render(mode=0x0001, vertices=ni)
        # 1: the winners' colors "over" by coverage; 2: their depth where coverage >= 1/2
        self.fbo.use()
        cov_tex.use(location=6 if ms else 7)
        self._set(prog, "ms", ms)
        ctx.blend_func = (BLEND_FACTORS["SRC_ALPHA"], BLEND_FACTORS["ONE_MINUS_SRC_ALPHA"],
                          BLEND_FACTORS["ONE"], BLEND_FACTORS["ONE_MINUS_SRC_ALPHA"])
        ctx.blend_equation = (BLEND_EQUATIONS["add"], BLEND_EQUATIONS["add"])
        self.fbo.depth_mask = False
        self._set(prog, "pass_", 1)
        vao.render(mode=0x0001, vertices=ni)
        # depth only: blend ZERO, ONE keeps the color (a color_mask set on the bound
        # framebuffer did not reach GL here)
        ctx.blend_func = (BLEND_FACTORS["ZERO"], BLEND_FACTORS["ONE"])
        self.fbo.depth_mask = True
        self._set(prog, "pass_", 2)
        vao.render(mode=0x0001, vertices=ni)
        ctx.disable(_BLEND)

    def _line_coverage_target(self):
        """(framebuffer: an R32F coverage texture over the frame's depth, the texture,
        its samples) for the wide lines' MAX pass, remade when the frame target changes."""
        depth = self.fbo.depth_attachment
        ms = int(getattr(depth, "samples", 0) or 0)
        key = (id(depth), ms)
        if getattr(self, "_cov_key", None) != key:
            for obj in getattr(self, "_cov_objs", ()):
                obj.release()
            tex = self.ctx.texture(depth.size, 1, dtype="f4", samples=ms)
            if not ms:
                tex.filter = (0x2600, 0x2600)  # NEAREST: read by texelFetch only
            fbo = self.ctx.framebuffer(color_attachments=[tex], depth_attachment=depth)
            self._cov_clear_fbo = self.ctx.framebuffer(color_attachments=[tex])
            self._cov_objs = (fbo, self._cov_clear_fbo, tex)
            self._cov_target = (fbo, tex, ms)
            self._cov_key = key
        return self._cov_target

    @contextlib.contextmanager
    def _current(self):
        """This renderer's context current, with Python's cyclic collector paused.

        A collection inside would run other libraries' GL teardown in our context: a
        closed PyVista window collected there deleted VTK's buffer names, which are also
        names of ours (names repeat across contexts), and our next bind failed.
        """
        global _GC_HOLDS, _GC_WAS_ENABLED
        with _GC_LOCK:  # renderers in several threads: the last one out restores it
            if _GC_HOLDS == 0:
                _GC_WAS_ENABLED = gc.isenabled()
                gc.disable()
            _GC_HOLDS += 1
        try:
            for rebuilt in (False, True):
                with self.ctx:
                    if rebuilt or self._is_current():
                        yield
                        return
                self._rebuild()  # the context is gone (see _rebuild); a new one draws
        finally:
            with _GC_LOCK:
                _GC_HOLDS -= 1
                if _GC_HOLDS == 0 and _GC_WAS_ENABLED:
                    gc.enable()

    def _is_current(self) -> bool:
        """Whether entering ``self.ctx`` made our context current (not where it's gone)."""
        return not self._egl_handle or egl_current_context() == self._egl_handle

    def _rebuild(self) -> None:
        """A new context and every GL object again, for a context that no longer exists.

        Another EGL user in this process can terminate the display our contexts live on
        (one per device): a VTK/PyVista EGL window does when it opens and when it closes,
        and every context of ours then fails to become current, so frames came out empty.
        """
        if not self._owns_ctx:
            raise GLContextLost(
                "the OpenGL context this GLRenderer was given no longer exists (another "
                "library terminated its EGL display: a PyVista/VTK window opening or closing "
                "in this process does); make a new context, or let the renderer own one "
                "(GLRenderer without ctx= rebuilds itself)")
        args = dict(width=self.width, height=self.height, samples=self.samples,
                    interop=self.interop, backend=self._backend)
        self._finalizer.detach()  # its context is gone with the display: nothing to release
        self.__dict__.clear()  # the old objects only queue on the dead context (context_gc)
        self.__init__(**args)

    # -- frame --------------------------------------------------------------------------
    def draw(self, frame: Frame) -> None:
        """Run the pipeline for ``frame`` into the sample-resolution linear target."""
        with self._current():
            self._draw(frame)

    def _draw(self, frame: Frame) -> None:
        """The pipeline (in the current context), with the driver's error flag read around
        it: a draw call that errs is dropped, so an error is said, never a silent hole."""
        self.ctx.error  # noqa: B018 (reading clears an error left by other code)
        self._draw_passes(frame)
        err = self.ctx.error
        if err != "GL_NO_ERROR" and err not in self._warned:
            self._warned.add(err)
            warnings.warn(f"GL renderer: the driver reported {err} while drawing a frame; "
                          "parts of the image may be missing (a renderer bug: please "
                          "report it with the scene)", GLErrorWarning, stacklevel=3)

    def _draw_passes(self, frame: Frame) -> None:
        ctx = self.ctx
        if ctx.gc_mode == "context_gc":
            _collect(ctx)  # GL objects Python dropped since the last frame, in this context
        self._settings = frame.settings
        # antialias = "msaa": draw into the 4-sample target (render/gl/_aa.py)
        self.fbo = self._fbo_single
        if frame.settings.antialias == "msaa":
            if self._ms is None:
                from ._aa import GLMultisample

                self._ms = GLMultisample(self)
            self.fbo = self._ms.fbo
        painter = getattr(frame, "hidden_surface", "zbuffer") != "zbuffer"
        if painter and "painter" not in self._warned:
            self._warned.add("painter")
            warnings.warn("GL renderer: hidden_surface = 'painter' is software-only; "
                          "the GL renderer z-buffers", stacklevel=3)
        self.fbo.use()
        ctx.viewport = (0, 0, self.sample_width, self.sample_height)
        ctx.enable(_DEPTH_TEST)  # LESS, as in software
        self.fbo.clear(*map(float, frame.background), 1.0, depth=1.0)
        view, proj = camera_matrices(frame.camera, self.sample_width, self.sample_height)
        if self._shadows is not None or any(li.casts_shadows(frame.settings)
                                            for li in frame.lights):
            if self._shadows is None:
                from ._shadow import GLShadowMaps

                self._shadows = GLShadowMaps(self)
            self._shadows.update(frame)
        if frame.meshes:
            # motion blur: moving meshes drawn at sub-frame times over the static ones
            moving = moving_meshes(frame)
            self.draw_meshes(frame, view, proj, blended=False, moving=moving)
            if moving:
                if self._motion is None:
                    self._motion = GLMotionBlur(self)
                self._motion.run(frame, moving, view, proj)
        if frame.lines:
            self.draw_lines(frame, view, proj)
        if frame.points:
            self.draw_points(frame, view, proj)
        if frame.meshes:
            self.draw_meshes(frame, view, proj, blended=True)
        if frame.points:
            self.draw_points(frame, view, proj, pass_="blended")
            self.draw_points(frame, view, proj, pass_="additive")
        self._forget_stale(frame)

    def _forget_stale(self, frame: Frame) -> None:
        """Drop GL buffers of drawables no longer in any frame (keeps memory steady)."""
        live = {d.name for d in (*frame.points, *frame.meshes, *frame.lines)}
        for slots in (self._point_slots, self._mesh_slots, self._line_slots):
            for k in [k for k in slots if k not in live]:
                _release_slot(slots.pop(k))

    def resolve(self) -> np.ndarray:
        """Box filter + sRGB into RGBA8 and read back: (H, W, 4) uint8, row 0 on top."""
        with self._current():
            return self._resolve()

    def _resolve(self) -> np.ndarray:
        ctx = self.ctx
        self.out_fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.disable(_DEPTH_TEST)
        if self._ms is not None and self.fbo is self._ms.fbo:
            self._ms.resolve(self._settings)
        else:
            self.color.use(location=0)
            self.resolve_prog["color"].value = 0
            self.resolve_prog["samples"].value = self.samples
            _tonemap.set_uniforms(self.resolve_prog, self._settings)  # exposure, tone curve
            self.empty_vao.render(mode=0x0004, vertices=3)
        data = self.out.read()
        img = np.frombuffer(data, np.uint8).reshape(self.height, self.width, 4)
        return np.ascontiguousarray(img[::-1])  # GL rows are bottom-up

    def render(self, frame: Frame) -> np.ndarray:
        """Draw, resolve and copy back: (height, width, 4) uint8 sRGB, row 0 on top."""
        with self._current():  # current for this thread (several renderers, CUDA-GL interop)
            self._draw(frame)
            return self._resolve()

    def render_linear(self, frame: Frame) -> np.ndarray:
        """Linear float RGBA (height, width, 4), box-filtered on the host (tests)."""
        with self._current():
            self._draw(frame)
            if self._ms is not None and self.fbo is self._ms.fbo:
                data = self._ms.linear()
            else:
                data = self.color.read()
        a = np.frombuffer(data, np.float32).reshape(
            self.sample_height, self.sample_width, 4)[::-1]
        s = self.samples
        return a.reshape(self.height, s, self.width, s, 4).mean(axis=(1, 3))

    def geometry_path(self) -> dict:
        """Which upload path the last frame's geometry took (see :mod:`render.gl.interop`)."""
        bufs = []
        for bs, *_ in self._point_slots.values():
            bufs.extend(bs)
        for slot in self._mesh_slots.values():
            bufs.extend(slot.buffers())
        for bs, *_ in self._line_slots.values():
            bufs.extend(bs)
        return interop_report(bufs)

    def release(self) -> None:
        """Free the GL objects and the context (a second call does nothing)."""
        if self._owns_ctx and not self._finalizer.alive:
            return
        with self.ctx:
            gone = not self._is_current()
        if gone:  # nothing of ours is left to free (see _rebuild)
            if self._owns_ctx:
                self._finalizer.detach()
            return
        with self._current():
            for slots in (self._point_slots, self._mesh_slots, self._line_slots):
                for slot in slots.values():
                    _release_slot(slot)
                slots.clear()
            if self._shadows is not None:
                self._shadows.release()
                self._shadows = None
            if self._oit is not None:
                self._oit.release()
                self._oit = None
            for obj in getattr(self, "_cov_objs", ()):
                obj.release()
            self._cov_objs, self._cov_key = (), None
            if self._wide_lines_prog is not None:
                self._wide_lines_prog.release()
                self._wide_lines_prog = None
            if self._ms is not None:
                self._ms.release()
                self._ms = None
            if self._motion is not None:
                self._motion.release()
                self._motion = None
            bound = self.ctx.fbo
            if bound is not None and type(bound.mglo).__name__ == "InvalidObject":
                # moderngl re-binds its last bound framebuffer after making a new one: a
                # released one there makes the next renderer's first target in this
                # context GL_INVALID_OPERATION, so leave the default framebuffer bound
                self.ctx.detect_framebuffer(0).use()
        if self._owns_ctx:
            self._finalizer()  # releases the context (once)


def _release_slot(slot) -> None:
    """Free the GL buffers and vertex arrays of one drawable's slot."""
    if isinstance(slot, _MeshSlot):
        bufs, vao = (*slot.buffers(), slot.inst, *slot.motion_buffers()), getattr(slot, "vao", None)
        if getattr(slot, "sorted_idx", None) is not None:
            bufs = (*bufs, slot.sorted_idx)
            if slot.sorted_vao is not None:
                slot.sorted_vao.release()
    else:  # (buffers, vao, ...) of points and lines
        bufs, vao = slot[0], slot[1]
    if vao is not None:
        vao.release()
    for b in bufs:
        b.release()


__all__ = ["GLRenderer", "GLUnavailable", "gl_blend", "BlendState", "BLEND_FACTORS",
           "BLEND_EQUATIONS", "vertex_normals"]
