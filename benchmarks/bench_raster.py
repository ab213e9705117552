"""Software rasterizer vs moderngl drawing the same geometry with the same Blinn-Phong shading.

Rows (group "raster"), at 1920x1080 (smoke: 96x64, tiny meshes):

* ``raster grid``: an n x n grid of 2 n^2 small triangles facing the camera, opaque,
  z-buffered, Phong-shaded (per fragment) Blinn-Phong with an ambient, a directional and an
  attenuated point light. 10^4 .. 10^7 triangles (what fits: up to ~2 M on the CPU) and the
  1000 x 1000 grid (2 M triangles) of the issue.
* ``raster fill``: a few hundred large, overlapping, alpha-blended triangles
  (SRC_ALPHA, ONE_MINUS_SRC_ALPHA, depth-tested, no depth write): fill-bound.

Both sides are timed the same way: geometry uploaded once outside the timed region, one
timed frame = clear + draw, ending with a device synchronize (software: Warp events / a
sync; moderngl: ``ctx.finish()``), no readback. The moderngl side runs in a child process
with a standalone EGL context so that ``LP_NUM_THREADS`` (Mesa llvmpipe's thread count) is
set before the context exists: on the CPU the rows carry llvmpipe with 1 thread (the
baseline: Warp's CPU kernels use one core), 2 threads, and the default.
``work`` is triangles; ``Mpix_per_s`` counts the frame's samples (grid) or the fragments
shaded (fill: the sum of the triangles' screen areas).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import warp as wp

from .runner import Bench, Timing, benchmark

LIGHTS = dict(ambient=(0.12, 0.12, 0.15), dir_dir=(-0.3, -0.6, -0.75), dir_col=(0.6, 0.6, 0.6),
              pt_pos=(0.8, 0.6, 2.0), pt_col=(0.9, 0.85, 0.8), pt_att=(1.0, 0.2, 0.1))
MATERIAL = dict(ka=(0.3, 0.3, 0.3), kd=(0.7, 0.6, 0.5), ks=(0.5, 0.5, 0.5), shininess=32.0)


# -- geometry (NumPy, shared by both renderers) ----------------------------------------------
def grid_geometry(n: int, aspect: float):
    """n x n quads (2 n^2 triangles) filling the view at z = 0, camera at z = 2.4."""
    h = 2.0 * 2.4 * np.tan(np.deg2rad(45.0) / 2) * 0.98
    w = h * aspect
    u = np.linspace(-0.5, 0.5, n + 1, dtype=np.float32)
    X, Y = np.meshgrid(u * w, u * h)
    pts = np.stack([X.ravel(), Y.ravel(), 0.02 * np.sin(7 * X.ravel()) * np.cos(5 * Y.ravel())], 1)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (pts.shape[0], 1))
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (j * (n + 1) + i).ravel()
    idx = np.stack([a, a + 1, a + n + 2, a, a + n + 2, a + n + 1], 1).astype(np.int32).ravel()
    return pts.astype(np.float32), nrm, idx


def fill_geometry(count: int, aspect: float, seed: int = 0):
    """Large triangles spanning most of the view, at distinct depths (far to near)."""
    rng = np.random.default_rng(seed)
    h = 2.0 * 2.4 * np.tan(np.deg2rad(45.0) / 2)
    w = h * aspect
    c = rng.uniform([-0.2 * w, -0.2 * h], [0.2 * w, 0.2 * h], (count, 1, 2))
    off = rng.uniform([-0.6 * w, -0.6 * h], [0.6 * w, 0.6 * h], (count, 3, 2))
    z = np.linspace(-0.5, 0.5, count)[:, None, None] * np.ones((count, 3, 1))
    pts = np.concatenate([c + off, z], 2).reshape(-1, 3).astype(np.float32)
    t = pts.reshape(-1, 3, 3)
    cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = cr[:, 2] < 0  # make them all front-facing
    t[flip] = t[flip][:, [0, 2, 1]]
    pts = t.reshape(-1, 3)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (pts.shape[0], 1))
    return pts, nrm, np.arange(pts.shape[0], dtype=np.int32)


def screen_area(pts: np.ndarray, width: int, height: int) -> float:
    """Sum of the triangles' areas in pixels (fragments shaded when nothing is hidden)."""
    from render.camera import look_at, perspective

    vp = perspective(np.deg2rad(45.0), width / height, 0.1, 10.0) @ look_at((0, 0, 2.4), (0, 0, 0),
                                                                           (0, 1, 0))
    c = np.c_[pts, np.ones(len(pts))] @ vp.T
    s = (c[:, :2] / c[:, 3:]) * [width / 2, height / 2]
    t = s.reshape(-1, 3, 2)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return float(np.abs(0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])).sum())


# -- software side ----------------------------------------------------------------------------
def software_frame(pts, nrm, idx, device, *, blended: bool):
    from render.frame import Camera, Frame, Light, LightKind, Material, MeshDrawable, Shading

    L = LIGHTS
    lights = [Light(LightKind.AMBIENT, ambient=L["ambient"]),
              Light(LightKind.DIRECTIONAL, direction=L["dir_dir"], diffuse=L["dir_col"],
                    specular=L["dir_col"]),
              Light(LightKind.POINT, position=L["pt_pos"], diffuse=L["pt_col"],
                    specular=L["pt_col"], attenuation=L["pt_att"])]
    mat = Material("m", shading=Shading.PHONG, cull_backfaces=False, **MATERIAL,
                   alpha=0.35 if blended else 1.0,
                   blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA") if blended else None)
    mesh = MeshDrawable("bench", wp.array(pts, dtype=wp.vec3, device=device),
                        wp.array(idx, dtype=wp.int32, device=device),
                        normals=wp.array(nrm, dtype=wp.vec3, device=device), material="m")
    cam = Camera(eye=(0.0, 0.0, 2.4), target=(0.0, 0.0, 0.0), fov_y=np.deg2rad(45.0), near=0.1,
                 far=10.0)
    return Frame(0, 0.0, cam, lights, {"m": mat}, meshes=[mesh], device=wp.get_device(device))


# -- moderngl side (child process) ---------------------------------------------------------
VERT = """
#version 330
uniform mat4 vp;
in vec3 in_position;
in vec3 in_normal;
out vec3 v_pos;
out vec3 v_nrm;
void main() {
    v_pos = in_position;
    v_nrm = in_normal;
    gl_Position = vp * vec4(in_position, 1.0);
}
"""
FRAG = """
#version 330
uniform vec3 eye, ka, kd, ks, amb, dir_dir, dir_col, pt_pos, pt_col, pt_att;
uniform float shininess, alpha;
in vec3 v_pos;
in vec3 v_nrm;
out vec4 f_color;
vec3 blinn(vec3 n, vec3 v, vec3 l, vec3 col) {
    float ndl = dot(n, l);
    vec3 c = kd * col * max(ndl, 0.0);
    if (ndl > 0.0) c += ks * col * pow(max(dot(n, normalize(l + v)), 0.0), shininess);
    return c;
}
void main() {
    vec3 n = normalize(v_nrm);
    vec3 v = normalize(eye - v_pos);
    if (!gl_FrontFacing) n = -n;
    vec3 c = ka * amb;
    c += blinn(n, v, -normalize(dir_dir), dir_col);
    vec3 d = pt_pos - v_pos;
    float dist = length(d);
    c += blinn(n, v, d / dist, pt_col) / (pt_att.x + pt_att.y * dist + pt_att.z * dist * dist);
    f_color = vec4(c, alpha);
}
"""


def gl_child(spec: dict) -> dict:
    """Time clear + draw + finish in moderngl (runs in its own process)."""
    import time

    import moderngl

    from render.camera import look_at, perspective

    w, h = spec["width"], spec["height"]
    if spec["kind"] == "grid":
        pts, nrm, idx = grid_geometry(spec["n"], w / h)
    else:
        pts, nrm, idx = fill_geometry(spec["n"], w / h)
    ctx = moderngl.create_standalone_context(backend="egl")
    prog = ctx.program(vertex_shader=VERT, fragment_shader=FRAG)
    vp = perspective(np.deg2rad(45.0), w / h, 0.1, 10.0) @ look_at((0, 0, 2.4), (0, 0, 0),
                                                                  (0, 1, 0))
    prog["vp"].write(vp.T.astype("f4").tobytes())
    L, M = LIGHTS, MATERIAL
    for k, v in [("eye", (0, 0, 2.4)), ("ka", M["ka"]), ("kd", M["kd"]), ("ks", M["ks"]),
                 ("amb", L["ambient"]), ("dir_dir", L["dir_dir"]), ("dir_col", L["dir_col"]),
                 ("pt_pos", L["pt_pos"]), ("pt_col", L["pt_col"]), ("pt_att", L["pt_att"])]:
        prog[k].value = tuple(float(x) for x in v)
    prog["shininess"].value = M["shininess"]
    blended = spec["kind"] == "fill"
    prog["alpha"].value = 0.35 if blended else 1.0
    vbo = ctx.buffer(np.hstack([pts, nrm]).astype("f4").tobytes())
    ibo = ctx.buffer(idx.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "in_position", "in_normal")], index_buffer=ibo,
                           index_element_size=4)
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((w, h), 4, dtype="f1")],
                          depth_attachment=ctx.depth_texture((w, h)))

    def frame():
        fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        if blended:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            ctx.depth_mask = False
        fbo.depth_mask = True
        fbo.clear(0.02, 0.02, 0.03, 1.0, depth=1.0)
        fbo.depth_mask = not blended
        vao.render(moderngl.TRIANGLES)
        ctx.finish()

    for _ in range(spec["warmup"]):
        frame()
    samples = []
    for _ in range(spec["repeat"]):
        t0 = time.perf_counter()
        frame()
        samples.append(time.perf_counter() - t0)
    info = ctx.info.get("GL_RENDERER", "?")
    ctx.release()
    return {"samples": samples, "renderer": info}


def gl_time(spec: dict, threads: int | None) -> tuple[Timing, str] | None:
    """moderngl timing in a child process with LP_NUM_THREADS set (None: default)."""
    from .runner import _timing

    env = dict(os.environ)
    if threads is not None:
        env["LP_NUM_THREADS"] = str(threads)
    code = ("import json,sys; from benchmarks.bench_raster import gl_child; "
            "print('RESULT' + json.dumps(gl_child(json.loads(sys.argv[1]))))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        out = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env, cwd=root,
                             capture_output=True, text=True, timeout=1800)
    except (subprocess.TimeoutExpired, OSError):
        return None
    for line in out.stdout.splitlines():
        if line.startswith("RESULT"):
            r = json.loads(line[6:])
            return _timing(r["samples"]), r["renderer"]
    return None


def _run_case(b: Bench, kind: str, n: int, w: int, h: int, *, label: str) -> None:
    from render.raster import Rasterizer

    if kind == "grid":
        pts, nrm, idx = grid_geometry(n, w / h)
    else:
        pts, nrm, idx = fill_geometry(n, w / h)
    tris = idx.size // 3
    frame = software_frame(pts, nrm, idx, b.device, blended=(kind == "fill"))
    sw = Rasterizer(w, h, samples=1)
    heavy = tris >= 10**6 and not b.device.is_cuda
    rep = dict(repeat=2, warmup=1) if heavy else {}
    t = b.time(lambda: sw.draw(frame), **rep)
    pixels = w * h if kind == "grid" else screen_area(pts, w, h)
    spec = {"kind": kind, "n": n, "width": w, "height": h, "repeat": 2 if heavy else b.repeat,
            "warmup": 1 if heavy else b.warmup}
    variants = [(None, "moderngl")]
    base = gl_time(spec, None)
    if base is not None and "llvmpipe" in base[1]:
        variants = [(1, "llvmpipe 1 thread"), (2, "llvmpipe 2 threads"), (None, "llvmpipe default")]
    results = {None: base}
    for threads, _name in variants:
        if threads not in results:
            results[threads] = gl_time(spec, threads)
    stats = sw.triangles.stats
    for threads, name in variants:
        r = results.get(threads)
        b.add(label, n=tris, timing=t, work=tris / 1e6, unit="M tri/s",
              baseline=name if r else None, baseline_timing=r[0] if r else None,
              resolution=f"{w}x{h}", Mpix_per_s=pixels / t.median / 1e6,
              gl_renderer=r[1] if r else "unavailable",
              gl_Mpix_per_s=(pixels / r[0].median / 1e6) if r else None,
              tile_pairs=stats.get("tile_pairs"))


@benchmark("raster")
def bench_raster_grid(b: Bench) -> None:
    w, h = (96, 64) if b.smoke else (1920, 1080)
    full = [71, 224, 707, 1000, 2236] if b.device.is_cuda else [71, 224, 707, 1000]
    for n in b.sizes(full, smoke=[10]):  # 2 n^2 triangles: 1e4, 1e5, 1e6, 2e6, 1e7
        _run_case(b, "grid", n, w, h,
                  label="raster grid 1000x1000" if n == 1000 else "raster grid")


@benchmark("raster")
def bench_raster_fill(b: Bench) -> None:
    w, h = (96, 64) if b.smoke else (1920, 1080)
    for n in b.sizes([100, 300], smoke=[12]):
        _run_case(b, "fill", n, w, h, label="raster fill blended")
