"""Opaque particle impostors under ``antialias = "msaa"``: each pixel takes the coverage of
the sphere at the four sample positions of GL's 4x pattern (as the meshes' samples and
the additive sparks do), in the software rasterizer and in GL (``gl_SampleMask``).

References: a 16 x 16 supersampled NumPy coverage of the spheres' silhouettes (each
sub-sample ray against every sphere, float64), and the GL renderer (software vs GL PSNR).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from render.camera import camera_matrices
from render.frame import (
    Camera,
    Frame,
    Light,
    LightKind,
    Material,
    PointSetDrawable,
    RenderSettings,
    Shading,
)
from render.gl import GLRenderer, create_context
from render.raster import Rasterizer

W, H = 96, 64
CAM = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def gl_ctx():
    return create_context()


def spheres(n=40, seed=3):
    rng = np.random.default_rng(seed)
    pos = np.c_[rng.uniform(-1.8, 1.8, n), rng.uniform(-1.1, 1.1, n), rng.uniform(-0.5, 0.5, n)]
    return pos.astype(np.float32), rng.uniform(0.03, 0.16, n).astype(np.float32)


def particle_frame(aa: str, *, lit: bool = False, alpha: float = 1.0,
                   oit: bool = False) -> Frame:
    pos, rad = spheres()
    n = len(pos)
    rng = np.random.default_rng(4)
    col = rng.uniform(0.3, 1.0, (n, 3)).astype(np.float32) if lit else np.ones((n, 3), np.float32)
    pts = PointSetDrawable("p", wp.array(pos, dtype=wp.vec3), wp.array(rad),
                           wp.array(col, dtype=wp.vec3), material="m")
    mat = Material("m", kd=(1.0, 1.0, 1.0), shading=Shading.PHONG if lit else Shading.UNLIT,
                   alpha=alpha,
                   blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA") if alpha < 1.0 else None)
    lights = [Light(LightKind.AMBIENT, ambient=(0.2, 0.2, 0.2)),
              Light(LightKind.DIRECTIONAL, direction=(-0.3, -1.0, -0.6))]
    return Frame(0, 0.0, CAM, lights, {"m": mat}, points=[pts], background=(0.0, 0.0, 0.0),
                 settings=RenderSettings(antialias=aa, oit=oit))


def supersampled_hits(k: int = 16) -> np.ndarray:
    """How many spheres each of k x k sub-pixel rays per pixel meets, (H k, W k) (float64)."""
    pos, rad = spheres()
    view, proj = camera_matrices(CAM, W, H)
    inv = np.linalg.inv(proj @ view)
    sub = (np.arange(k) + 0.5) / k
    x = (np.arange(W)[:, None] + sub[None]).ravel()
    y = (np.arange(H)[:, None] + sub[None]).ravel()
    X, Y = np.meshgrid(x, y)
    nx, ny = 2 * X / W - 1, 1 - 2 * Y / H
    one = np.ones_like(nx)
    a = np.stack([nx, ny, -one, one], -1) @ inv.T
    b = np.stack([nx, ny, one, one], -1) @ inv.T
    o, e = a[..., :3] / a[..., 3:], b[..., :3] / b[..., 3:]
    d = (e - o) / np.linalg.norm(e - o, axis=-1, keepdims=True)
    hits = np.zeros(X.shape)
    for c, r in zip(pos.astype(np.float64), rad.astype(np.float64), strict=True):
        q = c - o
        dist2 = (q * q).sum(-1) - (q * d).sum(-1) ** 2
        hits += dist2 <= r * r
    return hits


def supersampled_coverage(k: int = 16) -> np.ndarray:
    """Fraction of k x k sub-pixel rays per pixel that hit any sphere (float64)."""
    return (supersampled_hits(k) > 0).reshape(H, k, W, k).mean(axis=(1, 3))


def supersampled_over(alpha: float, k: int = 16) -> np.ndarray:
    """White spheres of opacity ``alpha`` laid "over" black: a ray through n of them sees
    1 - (1 - alpha)^n in any order (and so does weighted blended OIT: one colour is exact),
    averaged over k x k sub-pixel rays (float64)."""
    v = 1.0 - (1.0 - alpha) ** supersampled_hits(k)
    return v.reshape(H, k, W, k).mean(axis=(1, 3))


def test_msaa_particle_silhouettes_match_the_supersampled_coverage():
    ref = supersampled_coverage()
    edge = (ref > 0.0) & (ref < 1.0)
    assert edge.sum() > 200
    err = {}
    for aa in ("none", "msaa"):
        img = Rasterizer(W, H).draw(particle_frame(aa)).resolve_linear()[..., 0]
        err[aa] = float(np.abs(img - ref)[edge].mean())
        inner = ref == 1.0
        assert np.all(img[inner] == 1.0)  # fully covered pixels stay the particle's
    # four samples: the mean edge error drops by more than half (measured 0.202 -> 0.078)
    assert err["msaa"] < 0.5 * err["none"], err
    assert err["msaa"] < 0.09, err


def test_gl_msaa_particle_silhouettes_match_the_supersampled_coverage(gl_ctx):
    ref = supersampled_coverage()
    edge = (ref > 0.0) & (ref < 1.0)
    g = GLRenderer(W, H, ctx=gl_ctx)
    try:
        err = {aa: float(np.abs(g.render_linear(particle_frame(aa))[..., 0] - ref)[edge].mean())
               for aa in ("none", "msaa")}
    finally:
        g.release()
    assert err["msaa"] < 0.5 * err["none"], err  # measured 0.202 -> 0.078


def psnr(a, b):
    mse = np.mean((a[..., :3].astype(np.float64) - b[..., :3].astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.mark.parametrize("lit", [False, True])
def test_software_and_gl_agree_on_msaa_particles(lit, gl_ctx):
    g = GLRenderer(W, H, ctx=gl_ctx)
    try:
        gl = g.render(particle_frame("msaa", lit=lit))
    finally:
        g.release()
    sw = Rasterizer(W, H).render(particle_frame("msaa", lit=lit))
    # both single sampled before (identical images); now both antialiased the same way:
    # measured inf (unlit) / 53.0 dB (lit: shading rounding)
    assert psnr(sw, gl) >= (60.0 if not lit else 45.0), psnr(sw, gl)


ALPHA = 0.45


def _linear(renderer, frame):
    if isinstance(renderer, Rasterizer):
        return renderer.draw(frame).resolve_linear()
    return renderer.render_linear(frame)


@pytest.mark.parametrize("oit", [False, True])
def test_blended_msaa_particles_match_the_supersampled_over(gl_ctx, oit):
    """Translucent particles (sorted "over", or weighted blended OIT) under msaa: blended
    into each of the 4 samples their sphere covers, in both renderers (before, both took
    the pixel centre only). Against the 16 x 16 supersampled "over" of white spheres on
    black (exact for OIT too: one colour), over the pixels the silhouettes cross: measured
    0.0932 -> 0.0353 in both renderers, sorted and OIT alike."""
    ref = supersampled_over(ALPHA)
    edge = (supersampled_coverage() > 0.0) & (supersampled_coverage() < 1.0)
    g = GLRenderer(W, H, ctx=gl_ctx)
    try:
        err = {}
        for name, r in (("software", Rasterizer(W, H)), ("gl", g)):
            for aa in ("none", "msaa"):
                img = _linear(r, particle_frame(aa, alpha=ALPHA, oit=oit))
                err[name, aa] = float(np.abs(img[..., 0] - ref)[edge].mean())
    finally:
        g.release()
    for name in ("software", "gl"):
        assert err[name, "msaa"] < 0.5 * err[name, "none"], err
    assert abs(err["software", "msaa"] - err["gl", "msaa"]) < 0.1 * err["gl", "msaa"], err


@pytest.mark.parametrize("oit", [False, True])
def test_software_and_gl_agree_on_blended_msaa_particles(gl_ctx, oit):
    g = GLRenderer(W, H, ctx=gl_ctx)
    try:
        gl = g.render(particle_frame("msaa", lit=True, alpha=ALPHA, oit=oit))
    finally:
        g.release()
    sw = Rasterizer(W, H).render(particle_frame("msaa", lit=True, alpha=ALPHA, oit=oit))
    assert psnr(sw, gl) >= 60.0, psnr(sw, gl)  # measured inf (identical), lit and unlit
