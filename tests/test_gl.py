"""GL renderer (moderngl on EGL, Mesa llvmpipe on CI): context and errors, readback
orientation, pixel probes of the shading model, blend-factor mapping, the copy fallback of
the geometry upload, and software-vs-GL agreement on particle frames.

Agreement criterion (issue 8): PSNR >= 35 dB and >= 99 % of pixels within 4/255, with the
same SSAA factor on both sides.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
import warp as wp

from render.frame import (
    Camera,
    Frame,
    Light,
    LightKind,
    Material,
    PointSetDrawable,
    Reflection,
    RenderSettings,
)
from render.gl import (
    BLEND_EQUATIONS,
    BLEND_FACTORS,
    COPY,
    GLRenderer,
    GLUnavailable,
    create_context,
    gl_blend,
)
from render.raster import Rasterizer

W, H = 64, 48


@pytest.fixture(scope="module")
def gl_ctx():
    # No skip: CI must have a GL (Mesa llvmpipe through EGL, installed by .ci/run).
    return create_context()


def srgb(c):
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def agreement(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(PSNR [dB] over RGB, fraction of pixels with every channel within 4/255)."""
    d = a[..., :3].astype(np.float64) - b[..., :3]
    mse = float(np.mean(d ** 2))
    psnr = float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)
    return psnr, float(np.mean(np.abs(d).max(axis=-1) <= 4))


def point_frame(lights, *, n=30, seed=0, material=None, camera=None, device="cpu"):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
    pos[:, 1] += 0.5
    rad = rng.uniform(0.08, 0.3, n).astype(np.float32)
    col = rng.uniform(0.2, 1.0, (n, 3)).astype(np.float32)
    alive = (rng.uniform(size=n) > 0.15).astype(np.int32)
    pts = PointSetDrawable("p", wp.array(pos, dtype=wp.vec3, device=device),
                           wp.array(rad, dtype=wp.float32, device=device),
                           wp.array(col, dtype=wp.vec3, device=device),
                           alive=wp.array(alive, dtype=wp.int32, device=device))
    mat = material or Material(name="particles", ks=(0.5, 0.5, 0.5), shininess=24.0,
                               emission=(0.02, 0.0, 0.01))
    return Frame(0, 0.0, camera or Camera(), lights, {"particles": mat}, points=[pts],
                 device=wp.get_device(device))


LIGHTS = {
    "ambient": Light(kind=LightKind.AMBIENT, ambient=(0.4, 0.35, 0.3)),
    "point": Light(kind=LightKind.POINT, position=(1.5, 3.0, 3.0), attenuation=(1.0, 0.1, 0.03)),
    "directional": Light(kind=LightKind.DIRECTIONAL, direction=(-1.0, -1.0, -0.6),
                         diffuse=(0.9, 0.8, 0.7)),
    "spot": Light(kind=LightKind.SPOT, position=(0.0, 4.0, 1.5), direction=(0.0, -1.0, -0.3),
                  spot_cutoff=0.5, spot_exponent=6.0, attenuation=(1.0, 0.0, 0.02)),
}


def test_context_is_gl33(gl_ctx):
    assert gl_ctx.version_code >= 330


def test_missing_moderngl_names_the_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "moderngl", None)  # import fails
    with pytest.raises(GLUnavailable, match="moderngl"):
        create_context()


def test_missing_driver_names_what_to_install():
    with pytest.raises(GLUnavailable, match="libegl1|EGL"):
        create_context(backend="no-such-backend")


def test_readback_orientation_row0_on_top(gl_ctx):
    """One white emissive particle in the upper-left of the view lands in the top-left
    quadrant of the returned image (GL reads rows bottom-up; render() flips them)."""
    cam = Camera(eye=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0))
    pts = PointSetDrawable("p", wp.array([[-1.0, 0.8, 0.0]], dtype=wp.vec3),
                           wp.array([0.3], dtype=wp.float32), wp.array([[1, 1, 1]], dtype=wp.vec3))
    mat = Material(name="particles", ka=(0, 0, 0), kd=(0, 0, 0), ks=(0, 0, 0),
                   emission=(1.0, 1.0, 1.0))
    fr = Frame(0, 0.0, cam, [], {"particles": mat}, points=[pts], background=(0, 0, 0))
    img = GLRenderer(W, H, ctx=gl_ctx).render(fr)
    lit = img[..., 0] > 128
    ys, xs = np.nonzero(lit)
    assert lit.sum() > 10
    assert ys.mean() < H / 2 and xs.mean() < W / 2
    assert img[..., 3].min() == 255
    assert np.array_equal(lit, Rasterizer(W, H).render(fr)[..., 0] > 128)


def _single_sphere_frame(light, material, *, radius=0.5, eye=(0, 0, 4)):
    cam = Camera(eye=eye, target=(0, 0, 0), up=(0, 1, 0))
    pts = PointSetDrawable("p", wp.array([[0.0, 0.0, 0.0]], dtype=wp.vec3),
                           wp.array([radius], dtype=wp.float32),
                           wp.array([[0.6, 0.5, 0.4]], dtype=wp.vec3))
    return Frame(0, 0.0, cam, [light], {"particles": material}, points=[pts], background=(0, 0, 0))


@pytest.mark.parametrize("reflection", [Reflection.PHONG, Reflection.BLINN_PHONG])
def test_probe_headlight_centre(gl_ctx, reflection):
    """Directional light along the view axis: at the sphere's centre n = l = v, so the pixel
    is emission + ka La + kd Ld + ks Ls exactly (both reflection models give 1)."""
    mat = Material(name="particles", ka=(0.1, 0.1, 0.1), ks=(0.3, 0.2, 0.1), shininess=16,
                   emission=(0.05, 0.0, 0.0), reflection=reflection)
    light = Light(kind=LightKind.DIRECTIONAL, direction=(0, 0, -1), ambient=(0.2, 0.2, 0.2),
                  diffuse=(0.5, 0.5, 0.5), specular=(0.4, 0.4, 0.4))
    img = GLRenderer(W + 1, H + 1, ctx=gl_ctx).render(_single_sphere_frame(light, mat))
    want = (np.array(mat.emission) + 0.1 * 0.2 + np.array([0.6, 0.5, 0.4]) * 0.5
            + np.array(mat.ks) * 0.4)
    got = img[H // 2, W // 2, :3].astype(int)
    assert np.abs(got - np.floor(srgb(want) * 255 + 0.5)).max() <= 1


def test_probe_point_attenuation(gl_ctx):
    """Point light on the view axis at distance d from the front of the sphere: the centre's
    diffuse term scales as 1 / (a + b d + c d^2)."""
    mat = Material(name="particles", ka=(0, 0, 0), ks=(0, 0, 0), emission=(0, 0, 0))
    r = GLRenderer(W + 1, H + 1, ctx=gl_ctx)
    vals = []
    for abc in [(1.0, 0.0, 0.0), (1.0, 0.5, 0.25)]:
        light = Light(kind=LightKind.POINT, position=(0, 0, 2.5), attenuation=abc,
                      diffuse=(1, 1, 1))
        vals.append(r.render_linear(_single_sphere_frame(light, mat))[H // 2, W // 2, 0])
    d = 2.0  # light at z = 2.5, sphere front at z = 0.5
    assert vals[0] == pytest.approx(0.6, rel=1e-3)
    assert vals[1] / vals[0] == pytest.approx(1.0 / (1.0 + 0.5 * d + 0.25 * d * d), rel=1e-3)


def test_probe_spot_falloff_and_cutoff(gl_ctx):
    """Spot on the view axis: the centre gets cos(0)^alpha = 1; a spot aimed away (cone
    missing the sphere) leaves only emission."""
    mat = Material(name="particles", ka=(0, 0, 0), ks=(0, 0, 0), emission=(0.1, 0.1, 0.1))
    r = GLRenderer(W + 1, H + 1, ctx=gl_ctx)
    on = Light(kind=LightKind.SPOT, position=(0, 0, 3), direction=(0, 0, -1), spot_cutoff=0.3,
               spot_exponent=20.0)
    off = Light(kind=LightKind.SPOT, position=(0, 0, 3), direction=(0, 1, 0), spot_cutoff=0.3)
    c_on = r.render_linear(_single_sphere_frame(on, mat))[H // 2, W // 2, 0]
    c_off = r.render_linear(_single_sphere_frame(off, mat))[H // 2, W // 2, 0]
    assert c_on == pytest.approx(0.1 + 0.6, rel=1e-3)
    assert c_off == pytest.approx(0.1, rel=1e-4)
    # off-centre: cos^alpha falloff makes the pixel darker than n.l alone would
    img = r.render_linear(_single_sphere_frame(on, mat))
    ring = img[H // 2, W // 2 + 6, 0]
    assert 0.1 < ring < c_on


@pytest.mark.parametrize("samples", [1, 2])
@pytest.mark.parametrize("reflection", [Reflection.PHONG, Reflection.BLINN_PHONG])
@pytest.mark.parametrize("light", list(LIGHTS))
def test_points_software_vs_gl(gl_ctx, light, reflection, samples):
    """Same particle Frame through both renderers: PSNR >= 35 dB, >= 99 % within 4/255."""
    lights = [LIGHTS["ambient"], LIGHTS[light]] if light != "ambient" else [LIGHTS["ambient"]]
    mat = Material(name="particles", ks=(0.5, 0.5, 0.5), shininess=24.0,
                   emission=(0.02, 0.0, 0.01), reflection=reflection)
    fr = point_frame(lights, material=mat)
    a = Rasterizer(W, H, samples=samples).render(fr)
    b = GLRenderer(W, H, samples=samples, ctx=gl_ctx).render(fr)
    psnr, within = agreement(a, b)
    assert psnr >= 35.0 and within >= 0.99, (psnr, within)
    assert (b[..., :3] != a[0, 0, :3]).any(axis=-1).mean() > 0.05  # particles were drawn


def test_points_orthographic_software_vs_gl(gl_ctx):
    cam = Camera(projection="orthographic", ortho_height=3.5)
    fr = point_frame([LIGHTS["ambient"], LIGHTS["point"]], camera=cam, seed=3)
    psnr, within = agreement(Rasterizer(W, H, samples=2).render(fr),
                             GLRenderer(W, H, samples=2, ctx=gl_ctx).render(fr))
    assert psnr >= 35.0 and within >= 0.99, (psnr, within)


def test_geometry_upload_falls_back_to_copy_on_cpu(gl_ctx):
    r = GLRenderer(W, H, ctx=gl_ctx)
    r.render(point_frame([LIGHTS["point"]]))
    assert r.geometry_path()["path"] == COPY


def test_blend_factors_map_to_gl_constants():
    import moderngl

    over = Material(blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))
    st = gl_blend(over)
    assert st.func == (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA) * 2  # glBlendFunc
    assert st.equation == (moderngl.FUNC_ADD, moderngl.FUNC_ADD) and not st.premultiplied
    premult = Material(blend=("ONE", "ONE_MINUS_SRC_ALPHA"),
                       params={"blend_alpha": ("ONE", "ONE_MINUS_SRC_ALPHA"),
                               "premultiplied": True})
    assert gl_blend(premult).func[:2] == (moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA)
    assert gl_blend(premult).premultiplied
    # moderngl's PREMULTIPLIED_ALPHA preset is additive (SRC_ALPHA, ONE): never used for it
    assert moderngl.PREMULTIPLIED_ALPHA == (moderngl.SRC_ALPHA, moderngl.ONE)
    assert gl_blend(premult).func[:2] != moderngl.PREMULTIPLIED_ALPHA
    sep = Material(blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"), blend_equation="add",
                   params={"blend_alpha": ("ONE", "ZERO"), "blend_equation_alpha": "max",
                           "blend_color": (0.1, 0.2, 0.3, 0.4)})
    st = gl_blend(sep)
    assert st.func == (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ONE,
                       moderngl.ZERO)
    assert st.equation == (moderngl.FUNC_ADD, moderngl.MAX) and st.color == (0.1, 0.2, 0.3, 0.4)
    for name, value in BLEND_FACTORS.items():
        assert getattr(moderngl, name, value) == value  # moderngl lacks the CONSTANT_* names
    assert BLEND_FACTORS["CONSTANT_COLOR"] == 0x8001
    assert BLEND_FACTORS["SRC_ALPHA_SATURATE"] == 0x0308
    assert BLEND_EQUATIONS["max"] == moderngl.MAX and BLEND_EQUATIONS["min"] == moderngl.MIN
    assert gl_blend(Material()) is None
    assert gl_blend(Material(blend=("SRC_ALPHA", "ONE"))).additive
    with pytest.raises(ValueError, match="software-only"):
        gl_blend(Material(blend=("ONE", "ONE"), blend_equation="xor"))
    with pytest.raises(ValueError, match="unknown source blend factor"):
        gl_blend(Material(blend=("HALF", "ONE")))


def test_runner_makes_gl_renderer():
    from render.runner import make_renderer

    r = make_renderer("gl", 32, 24, 2)
    assert isinstance(r, GLRenderer) and (r.width, r.height, r.samples) == (32, 24, 2)
    r.release()


@pytest.mark.gpu
def test_cuda_gl_interop_path(cuda_device):
    """On the GPU machine: geometry goes through CUDA-GL interop, and the image equals the
    copy fallback's and agrees with the software rasterizer."""
    from render.gl import INTEROP
    from render.gl.selftest import interop_check

    rep = interop_check(cuda_device, n=5000, width=160, height=90)
    assert rep["geometry_path"] == INTEROP, rep
    assert rep["identical_to_copy_path"], rep
    assert rep["psnr_vs_software_db"] >= 35.0 and rep["within_4_of_255"] >= 0.99, rep


def test_interop_check_reports_copy_on_cpu():
    from render.gl.selftest import interop_check

    rep = interop_check("cpu", n=300, width=48, height=32)
    assert rep["geometry_path"] == COPY and rep["identical_to_copy_path"]
    assert rep["psnr_vs_software_db"] >= 35.0 and rep["within_4_of_255"] >= 0.99
    assert rep["fps_copy"] > 0


def test_two_renderers_with_own_contexts_interleave():
    """Each render makes its own context current: two renderers alternate correctly."""
    fr = point_frame([LIGHTS["point"]])
    r1, r2 = GLRenderer(W, H), GLRenderer(W // 2, H // 2)
    a1 = r1.render(fr)
    a2 = r2.render(fr)
    assert np.array_equal(r1.render(fr), a1) and np.array_equal(r2.render(fr), a2)
    assert a2.shape == (H // 2, W // 2, 4)
    r1.release()
    r2.release()


def test_a_dropped_renderer_leaves_the_others_objects_alone():
    """Found by the scene matrix (issue 13): with moderngl's "auto" collection a renderer
    garbage-collected while another one's context was current deleted that context's
    objects of the same ids (its textures: materials_gallery came out as noise after 12
    other scenes in one process). Each renderer's dropped objects are freed in its own
    context now."""
    import gc

    import render

    gc.collect()  # earlier tests' garbage (a closed PyVista window) freed outside our contexts
    fr = render.load("materials_gallery", device="cpu", frames=0).frame()
    a = GLRenderer(W, H)
    want = a.render(fr)
    b = GLRenderer(W, H)
    np.testing.assert_array_equal(b.render(fr), want)
    with b.ctx:  # a is collected while b's context is current
        del a
        gc.collect()
    np.testing.assert_array_equal(b.render(fr), want)
    b.release()
    b.release()  # once is enough; twice is harmless


def test_kinema_run_renderer_gl_matches_software(tmp_path):
    """`kinema run --renderer gl` writes the same frames as the software renderer."""
    import imageio.v3 as iio

    from render.cli import main

    common = ["--frames", "1", "--resolution", "64x48", "--no-usd", "--video", "none",
              "--set", "particles[0].count=300", "--set", "sim.substeps=1", "--device", "cpu",
              "--quiet"]
    for kind in ("gl", "software"):
        assert main(["run", "demo", "--out", str(tmp_path / kind), "--renderer", kind,
                     *common]) == 0
    pngs = sorted((tmp_path / "gl" / "frames").glob("*.png"))
    assert len(pngs) == 2
    for p in pngs:
        a = iio.imread(p)
        b = iio.imread(tmp_path / "software" / "frames" / p.name)
        psnr, within = agreement(a, b)
        assert psnr >= 35.0 and within >= 0.99, (p.name, psnr, within)
        assert (a[..., :3] != a[0, 0, :3]).any(-1).mean() > 0.01


def test_stale_drawables_are_released(gl_ctx):
    r = GLRenderer(W, H, ctx=gl_ctx)
    fr = point_frame([LIGHTS["point"]])
    r.render(fr)
    fr.points[0].name = "renamed"
    r.render(fr)
    assert list(r._point_slots) == ["renamed"]


def test_a_gl_error_while_drawing_is_said_not_silent(gl_ctx, monkeypatch):
    """The driver drops a draw call that errs and sets its error flag; the renderer reads
    the flag around every frame and warns once per kind (GLErrorWarning; the suite's
    pytest configuration turns it into an error, so no GL error passes any test)."""
    from render.gl import GLErrorWarning

    frame = point_frame([])
    r = GLRenderer(32, 24, ctx=gl_ctx)
    r.render_linear(frame)  # a clean frame: no warning (the suite makes one an error)
    plain = GLRenderer._draw_passes

    def erring(self, f):
        plain(self, f)
        self.ctx.blend_equation = 0x1234  # not a blend equation: GL_INVALID_ENUM

    monkeypatch.setattr(GLRenderer, "_draw_passes", erring)
    with pytest.warns(GLErrorWarning, match="GL_INVALID_ENUM"):
        r.render_linear(frame)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r.render_linear(frame)  # said once per kind of error


def test_a_released_renderer_leaves_a_shared_context_clean(gl_ctx):
    """moderngl re-binds the last bound framebuffer after creating one; a released renderer
    must not leave its (deleted) framebuffer there, or the next renderer's first target in
    the context is GL_INVALID_OPERATION (found by the frame error check: test_msaa_particles)."""
    frame = point_frame([])
    frame.settings = RenderSettings(antialias="msaa")
    a = GLRenderer(32, 24, ctx=gl_ctx)
    a.render_linear(frame)
    a.release()
    with gl_ctx:
        gl_ctx.error  # noqa: B018 (cleared)
        b = GLRenderer(32, 24, ctx=gl_ctx)
        assert gl_ctx.error == "GL_NO_ERROR"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert b.render_linear(frame)[..., 3].max() > 0.0
    b.release()
