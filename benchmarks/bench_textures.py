"""Texturing and blending in the software rasterizer, against itself and against moderngl.

Rows (group "textures"), all on one full-screen Frame (a camera-facing grid of 2 x 8 x 8
triangles filling the view, Blinn-Phong lit by an ambient, a directional and a point
light), work = shaded fragments:
* ``textured fragments bilinear`` / ``trilinear``: a 256^2 checker minified ~3x
  (uv_scale 8), baseline: the same frame untextured (same run).
* ``bump+env fragments``: height-map bump mapping plus a cube-map reflection, baseline
  untextured.
* ``blended fragments``: four full-screen layers alpha-blended (4 W H fragments shaded and
  blended, back to front), baseline: the same four layers opaque (z-buffer + deferred
  shading: W H fragments shaded).
* ``additive particles`` / ``translucent particles``: 10^4 sphere impostors summed in
  fixed point (SRC_ALPHA, ONE) / sorted and alpha-composited, baseline: the same particles
  opaque (z-buffer impostors); work = particles.
* ``moderngl textured``: plain moderngl (standalone EGL context) drawing the same grid with
  the same texture, trilinear-mipmapped, lit the same way, with readback; baseline: the
  software rasterizer's trilinear row. On this machine GL is Mesa llvmpipe (CPU).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .runner import Bench, benchmark

LAYERS = 4


def _look():
    from render.frame import Camera, Light, LightKind

    cam = Camera(eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), projection="orthographic",
                 ortho_height=2.0, near=0.1, far=20.0)
    lights = [Light(LightKind.AMBIENT, ambient=(0.15, 0.15, 0.15)),
              Light(LightKind.DIRECTIONAL, direction=(-0.3, -0.4, -1.0)),
              Light(LightKind.POINT, position=(1.0, 1.0, 2.0), attenuation=(1.0, 0.1, 0.02))]
    return cam, lights


def _grid(aspect: float, z: float = 0.0):
    """The plane primitive stood up to face +z, scaled to cover the view."""
    from render import primitives as P

    m = np.array([[aspect, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, z], [0, 0, 0, 1]], np.float64)
    return P.plane(2.0, subdivisions=8).transformed(m)


def _materials(kind: str):
    from render import textures as T
    from render.frame import Material

    chk = T.checker(256, squares=32, filter="bilinear" if kind == "bilinear" else "trilinear")
    base = dict(ka=(0.2, 0.2, 0.2), kd=(0.8, 0.8, 0.8), ks=(0.3, 0.3, 0.3), shininess=32.0)
    if kind == "plain":
        return Material("m", **base)
    if kind in ("bilinear", "trilinear"):
        return Material("m", textures={"diffuse": chk}, params={"uv_scale": (8.0, 8.0)}, **base)
    if kind == "bump_env":
        return Material("m", textures={"diffuse": chk, "height": T.noise(128, octaves=4),
                                       "environment": T.sky_cube_map(64)},
                        params={"uv_scale": (8.0, 8.0), "bump_scale": 0.05,
                                "reflectivity": 0.4}, **base)
    if kind == "blended":
        return Material("m", alpha=0.3, blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"),
                        params={"blend_alpha": ("ONE", "ONE_MINUS_SRC_ALPHA")}, **base)
    raise ValueError(kind)


def _frame(kind: str, w: int, h: int, device, layers: int = 1):
    from render.frame import Frame
    from render.primitives import mesh_drawable

    cam, lights = _look()
    mat = _materials(kind)
    meshes = [mesh_drawable(f"grid{k}", _grid(w / h, z=-0.2 * k), device=device, material="m")
              for k in range(layers)]
    return Frame(0, 0.0, cam, lights, {"m": mat}, meshes=meshes, device=wp.get_device(device))


def _covered(r, frame) -> None:
    """Guard: the frame really covers the view (a culled grid would time an empty frame)."""
    img = r.render(frame)
    bg = np.round(255 * np.clip(np.asarray(frame.background), 0, 1) ** (1 / 2.2))
    frac = np.mean(np.any(np.abs(img[..., :3].astype(float) - bg) > 8, axis=-1))
    if frac < 0.95:
        raise RuntimeError(f"benchmark frame covers only {frac:.0%} of the view")


@benchmark("textures")
def bench_textured_fragments(b: Bench) -> None:
    from render.raster import Rasterizer

    w, h = (64, 48) if b.smoke else (640, 360)
    r = Rasterizer(w, h)
    frags = float(w * h)
    plain = _frame("plain", w, h, b.device)
    _covered(r, plain)
    t_plain = b.time(lambda: r.render_device(plain))
    for kind, name in (("bilinear", "textured fragments bilinear"),
                       ("trilinear", "textured fragments trilinear"),
                       ("bump_env", "bump+env fragments")):
        f = _frame(kind, w, h, b.device)
        _covered(r, f)
        t = b.time(lambda f=f: r.render_device(f))
        b.add(name, n=w * h, timing=t, work=frags, unit="fragments/s",
              baseline="untextured (same frame)", baseline_timing=t_plain,
              resolution=f"{w}x{h}", untextured_rate=frags / t_plain.median)


@benchmark("textures")
def bench_blended_fragments(b: Bench) -> None:
    from render.raster import Rasterizer

    w, h = (64, 48) if b.smoke else (640, 360)
    r = Rasterizer(w, h)
    opaque = _frame("plain", w, h, b.device, layers=LAYERS)
    blended = _frame("blended", w, h, b.device, layers=LAYERS)
    _covered(r, opaque)
    t_op = b.time(lambda: r.render_device(opaque))
    t_bl = b.time(lambda: r.render_device(blended))
    b.add("blended fragments", n=w * h * LAYERS, timing=t_bl, work=float(w * h * LAYERS),
          unit="fragments/s", baseline=f"opaque {LAYERS} layers (z-buffer, W H shaded)",
          baseline_timing=t_op, layers=LAYERS, resolution=f"{w}x{h}",
          opaque_frames_per_s=1.0 / t_op.median, blended_frames_per_s=1.0 / t_bl.median)


@benchmark("textures")
def bench_blended_particles(b: Bench) -> None:
    from render.frame import Frame, Material, PointSetDrawable
    from render.raster import Rasterizer

    w, h = (64, 48) if b.smoke else (640, 360)
    cam, lights = _look()
    r = Rasterizer(w, h)
    for n in b.sizes([10**4], smoke=[300]):
        rng = np.random.default_rng(0)
        pos = rng.uniform([-1.6, -0.9, -0.5], [1.6, 0.9, 0.5], (n, 3)).astype(np.float32)
        rad = np.full(n, 0.6 / np.sqrt(n), np.float32)
        col = rng.uniform(0.1, 0.6, (n, 3)).astype(np.float32)

        def frame(blend, pos=pos, rad=rad, col=col):
            pts = PointSetDrawable("p", wp.array(pos, dtype=wp.vec3, device=b.device),
                                   wp.array(rad, dtype=wp.float32, device=b.device),
                                   wp.array(col, dtype=wp.vec3, device=b.device))
            mat = Material("particles", alpha=0.5, shading=3, blend=blend)
            return Frame(0, 0.0, cam, lights, {"particles": mat}, points=[pts],
                         device=wp.get_device(b.device))

        opaque = frame(None)
        t_op = b.time(lambda f=opaque: r.render_device(f))
        for name, blend in (("additive particles", ("SRC_ALPHA", "ONE")),
                            ("translucent particles", ("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))):
            f = frame(blend)
            t = b.time(lambda f=f: r.render_device(f))
            b.add(name, n=n, timing=t, work=float(n), unit="particles/s",
                  baseline="opaque impostors (same particles)", baseline_timing=t_op,
                  resolution=f"{w}x{h}", opaque_rate=n / t_op.median)


_VS = """
#version 330
uniform mat4 mvp;
in vec3 in_pos; in vec3 in_nrm; in vec2 in_uv;
out vec3 v_pos; out vec3 v_nrm; out vec2 v_uv;
void main() { v_pos = in_pos; v_nrm = in_nrm; v_uv = in_uv * 8.0;
              gl_Position = mvp * vec4(in_pos, 1.0); }
"""
_FS = """
#version 330
uniform sampler2D tex;
uniform vec3 to_eye; uniform vec3 ldir; uniform vec3 lpos;  // orthographic: v constant
in vec3 v_pos; in vec3 v_nrm; in vec2 v_uv;
out vec4 f_color;
void main() {
    vec4 t = texture(tex, v_uv);
    vec3 kd = vec3(0.8) * t.rgb, ka = vec3(0.2) * t.rgb, ks = vec3(0.3);
    vec3 n = normalize(v_nrm), v = to_eye;
    vec3 c = ka * 0.15;
    vec3 l = -ldir;
    c += kd * max(dot(n, l), 0.0) + ks * pow(max(dot(n, normalize(l + v)), 0.0), 32.0);
    vec3 d = lpos - v_pos; float dist = length(d); l = d / dist;
    float att = 1.0 / (1.0 + 0.1 * dist + 0.02 * dist * dist);
    c += (kd * max(dot(n, l), 0.0) + ks * pow(max(dot(n, normalize(l + v)), 0.0), 32.0)) * att;
    f_color = vec4(c, 1.0);
}
"""


@benchmark("textures")
def bench_moderngl_textured(b: Bench) -> None:
    """Plain moderngl on the same textured grid; baseline: the software trilinear frame."""
    import moderngl

    from render.camera import camera_matrices
    from render.raster import Rasterizer

    w, h = (64, 48) if b.smoke else (640, 360)
    frame = _frame("trilinear", w, h, b.device)
    r = Rasterizer(w, h)
    t_sw = b.time(lambda: r.render_device(frame))
    ctx = moderngl.create_standalone_context(backend="egl", require=330)
    try:
        grid = _grid(w / h)
        tex_obj = frame.materials["m"].textures["diffuse"]
        level0 = np.ascontiguousarray(tex_obj.premultiplied()[..., :4], np.float32)
        tex = ctx.texture((tex_obj.width, tex_obj.height), 4, level0.tobytes(), dtype="f4")
        tex.build_mipmaps()
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        view, proj = camera_matrices(frame.camera, w, h)
        prog["mvp"].write((proj @ view).astype("f4").T.tobytes())
        prog["to_eye"].value = tuple(float(x) for x in view[2, :3])  # -view direction
        d = np.asarray(frame.lights[1].direction, np.float64)
        prog["ldir"].value = tuple(d / np.linalg.norm(d))
        prog["lpos"].value = tuple(frame.lights[2].position)
        data = np.hstack([grid.points, grid.normals, grid.uvs]).astype("f4")
        vbo = ctx.buffer(data.tobytes())
        ibo = ctx.buffer(grid.indices.astype("i4").tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "3f 3f 2f", "in_pos", "in_nrm", "in_uv")], ibo)
        fbo = ctx.simple_framebuffer((w, h), components=4)
        fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        tex.use(0)

        def gl_frame():
            fbo.clear(0.02, 0.02, 0.03, 1.0, depth=1.0)
            vao.render()
            return fbo.read(components=4)

        t_gl = b.time_host(gl_frame)
        # same picture? GL wrote linear RGB into RGBA8; compare in linear units
        gl_img = np.frombuffer(gl_frame(), np.uint8).reshape(h, w, 4)[::-1, :, :3] / 255.0
        sw_img = r.draw(frame).resolve_linear()[..., :3]
        diff = float(np.mean(np.abs(np.clip(sw_img, 0, 1) - gl_img)))
        b.add("moderngl textured", n=w * h, timing=t_gl, work=float(w * h), unit="fragments/s",
              baseline="software rasterizer trilinear (same frame)", baseline_timing=t_sw,
              resolution=f"{w}x{h}", gl=ctx.info.get("GL_RENDERER", "?"),
              software_rate=float(w * h) / t_sw.median, mean_abs_diff_vs_software=diff)
    finally:
        ctx.release()
