"""The blend stage: c' = b s (op) c d per channel for every factor pair and equation against
NumPy; over-compositing, back-to-front order of transparent surfaces, premultiplied alpha
and additive particles through the rasterizer."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import warp as wp

from render.frame import Camera, Frame, Light, LightKind, Material, MeshDrawable, PointSetDrawable
from render.raster import Rasterizer
from render.raster._blend import blend_rgba
from render.raster._shading import BlendEquation, BlendFactor, SurfaceMaterial, make_material


@wp.kernel
def _blend_kernel(src: wp.array[wp.vec4], dst: wp.array[wp.vec4],
                  mats: wp.array[SurfaceMaterial], out: wp.array2d[wp.vec4]):
    m, i = wp.tid()
    out[m, i] = blend_rgba(src[i], dst[i], mats[m])


def np_factor(name, s, d, k):
    one = np.ones_like(s)
    return {
        "ZERO": 0 * one, "ONE": one, "SRC_COLOR": s, "ONE_MINUS_SRC_COLOR": one - s,
        "DST_COLOR": d, "ONE_MINUS_DST_COLOR": one - d,
        "SRC_ALPHA": s[:, 3:4] * one, "ONE_MINUS_SRC_ALPHA": (1 - s[:, 3:4]) * one,
        "DST_ALPHA": d[:, 3:4] * one, "ONE_MINUS_DST_ALPHA": (1 - d[:, 3:4]) * one,
        "CONSTANT_COLOR": k * one, "ONE_MINUS_CONSTANT_COLOR": (1 - k) * one,
        "CONSTANT_ALPHA": k[3] * one, "ONE_MINUS_CONSTANT_ALPHA": (1 - k[3]) * one,
        "SRC_ALPHA_SATURATE": np.concatenate(
            [np.repeat(np.minimum(s[:, 3:4], 1 - d[:, 3:4]), 3, 1), np.ones((len(s), 1))], 1),
    }[name]


def np_blend(eq, b, s, c, d):
    return {"ADD": b * s + c * d, "SUBTRACT": b * s - c * d, "REVERSE_SUBTRACT": c * d - b * s,
            "MIN": np.minimum(b, c), "MAX": np.maximum(b, c)}[eq]


def test_every_factor_pair_and_equation_matches_numpy(device):
    rng = np.random.default_rng(0)
    n = 64
    src = rng.random((n, 4)).astype(np.float32)
    dst = rng.random((n, 4)).astype(np.float32)
    const = (0.3, 0.6, 0.2, 0.7)
    combos = []
    mats = []
    factors = [f.name for f in BlendFactor]
    for fs, fd in itertools.product(factors, factors):
        for eq in (BlendEquation.ADD, BlendEquation.REVERSE_SUBTRACT):
            combos.append((fs, fd, fs, fd, eq.name, eq.name))
    # separate alpha factors and equations, every equation once per factor pair sample
    for eq_rgb, eq_a in itertools.product([e.name for e in BlendEquation], repeat=2):
        fs, fd, sa, da = rng.choice(factors, 4)
        combos.append((fs, fd, sa, da, eq_rgb, eq_a))
    for fs, fd, sa, da, eq, eqa in combos:
        mats.append(make_material(Material(
            "m", blend=(fs, fd), blend_equation=eq.lower(),
            params={"blend_alpha": (sa, da), "blend_equation_alpha": eqa.lower(),
                    "blend_color": const})))
    out = wp.zeros((len(mats), n), dtype=wp.vec4, device=device)
    wp.launch(_blend_kernel, dim=(len(mats), n), inputs=[
        wp.array(src, dtype=wp.vec4, device=device), wp.array(dst, dtype=wp.vec4, device=device),
        wp.array(mats, dtype=SurfaceMaterial, device=device)], outputs=[out], device=device)
    got = out.numpy()
    s64, d64, k = src.astype(np.float64), dst.astype(np.float64), np.asarray(const)
    for m, (fs, fd, sa, da, eq, eqa) in enumerate(combos):
        rgb = np_blend(eq, s64, np_factor(fs, s64, d64, k), d64, np_factor(fd, s64, d64, k))
        a = np_blend(eqa, s64, np_factor(sa, s64, d64, k), d64, np_factor(da, s64, d64, k))
        want = np.concatenate([rgb[:, :3], a[:, 3:]], 1)
        np.testing.assert_allclose(got[m], want, atol=1e-6,
                                   err_msg=f"{fs}/{fd} alpha {sa}/{da} {eq}/{eqa}")


# -- through the rasterizer -------------------------------------------------------------------
W = H = 16


def _quad(name, z, material, half=1.5, device="cpu"):
    p = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]],
                 np.float32)
    return MeshDrawable(name, wp.array(p, dtype=wp.vec3, device=device),
                        wp.array(np.array([0, 1, 2, 0, 2, 3], np.int32), dtype=wp.int32,
                                 device=device),
                        normals=wp.array(np.tile([0, 0, 1], (4, 1)).astype(np.float32),
                                         dtype=wp.vec3, device=device),
                        material=material)


def _frame(meshes, mats, points=(), device="cpu"):
    cam = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), projection="orthographic",
                 ortho_height=2.0, near=0.1, far=20.0)
    return Frame(0, 0.0, cam, [Light(LightKind.AMBIENT, ambient=(0.0, 0.0, 0.0))],
                 {m.name: m for m in mats}, meshes=list(meshes), points=list(points),
                 background=(0.0, 0.0, 0.0), device=wp.get_device(device))


def _unlit(name, rgb, alpha=1.0, **kw):
    return Material(name, ka=(0, 0, 0), kd=rgb, ks=(0, 0, 0), alpha=alpha, shading=3, **kw)


def _linear(frame):
    return Rasterizer(W, H).draw(frame).resolve_linear()


def test_src_alpha_over_opaque_background(device):
    r0, r1, a = np.array([0.2, 0.5, 0.9]), np.array([0.9, 0.3, 0.1]), 0.35
    mats = [_unlit("bg", tuple(r0)),
            _unlit("glass", tuple(r1), a, blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))]
    img = _linear(_frame([_quad("bg", -1.0, "bg"), _quad("g", 0.0, "glass", half=0.5)], mats))
    np.testing.assert_allclose(img[H // 2, W // 2, :3], a * r1 + (1 - a) * r0, atol=1e-6)
    np.testing.assert_allclose(img[0, 0, :3], r0, atol=1e-6)  # outside the glass


def test_transparent_surfaces_are_composited_back_to_front(device):
    """Submitted near-first, drawn far-first: over is not commutative, so the draw order
    is visible in the result."""
    r0, rf, rn = np.array([0.1, 0.1, 0.1]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    af, an = 0.6, 0.5
    mats = [_unlit("bg", tuple(r0)),
            _unlit("far", tuple(rf), af, blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA")),
            _unlit("near", tuple(rn), an, blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))]
    want = an * rn + (1 - an) * (af * rf + (1 - af) * r0)
    for order in ([0, 1, 2], [0, 2, 1]):
        quads = [_quad("bg", -2.0, "bg"), _quad("far", -1.0, "far"), _quad("near", 0.5, "near")]
        img = _linear(_frame([quads[i] for i in order], mats))
        np.testing.assert_allclose(img[H // 2, W // 2, :3], want, atol=1e-6)
    wrong = af * rf + (1 - af) * (an * rn + (1 - an) * r0)
    assert np.abs(want - wrong).max() > 0.1  # the test can tell the orders apart


def test_premultiplied_alpha_equals_straight_alpha_and_keeps_coverage(device):
    r0, r1, a = np.array([0.2, 0.6, 0.3]), np.array([0.8, 0.4, 0.9]), 0.4
    straight = [_unlit("bg", tuple(r0)), _unlit("g", tuple(r1), a,
                                                blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"),
                                                params={"blend_alpha": ("ONE",
                                                                        "ONE_MINUS_SRC_ALPHA")})]
    premult = [_unlit("bg", tuple(r0)), _unlit("g", tuple(r1), a,
                                               blend=("ONE", "ONE_MINUS_SRC_ALPHA"),
                                               params={"premultiplied": True})]
    quads = [_quad("bg", -1.0, "bg"), _quad("g", 0.0, "g", half=0.5)]
    img_s = _linear(_frame(quads, straight))
    img_p = _linear(_frame(quads, premult))
    np.testing.assert_allclose(img_p[..., :3], img_s[..., :3], atol=1e-6)
    np.testing.assert_allclose(img_p[H // 2, W // 2, :3], a * r1 + (1 - a) * r0, atol=1e-6)
    # coverage over an opaque background stays 1 (a_s + (1 - a_s) a_d), in both forms
    np.testing.assert_allclose(img_p[H // 2, W // 2, 3], 1.0, atol=1e-6)
    np.testing.assert_allclose(img_s[H // 2, W // 2, 3], 1.0, atol=1e-6)


def _points(pos, col, radius=0.6, opacity=None, device="cpu"):
    n = len(pos)
    return PointSetDrawable(
        "sparks", wp.array(np.asarray(pos, np.float32), dtype=wp.vec3, device=device),
        wp.array(np.full(n, radius, np.float32), dtype=wp.float32, device=device),
        wp.array(np.asarray(col, np.float32), dtype=wp.vec3, device=device),
        opacity=None if opacity is None else wp.array(np.asarray(opacity, np.float32),
                                                      dtype=wp.float32, device=device),
        material="spark")


def test_additive_particles_sum_and_do_not_depend_on_order(device):
    pos = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.5], [-0.1, 0.05, -0.5]]
    col = [[0.2, 0.1, 0.05], [0.3, 0.05, 0.0], [0.1, 0.2, 0.4]]
    op = [1.0, 0.5, 0.25]
    mats = [_unlit("bg", (0.1, 0.1, 0.1)), _unlit("spark", (1, 1, 1), 1.0,
                                                   blend=("SRC_ALPHA", "ONE"))]
    bg = _quad("bg", -3.0, "bg", half=3.0)
    img = _linear(_frame([bg], mats, [_points(pos, col, opacity=op)]))
    want = 0.1 + sum(o * np.asarray(c) for o, c in zip(op, col, strict=True))
    np.testing.assert_allclose(img[H // 2, W // 2, :3], want, atol=1e-6)
    perm = [2, 0, 1]
    img2 = _linear(_frame([bg], mats, [_points(np.take(pos, perm, 0), np.take(col, perm, 0),
                                               opacity=np.take(op, perm))]))
    assert np.array_equal(img, img2)  # fixed-point sums: the same bits in any order
    # an opaque surface in front hides them (depth-tested, drawn after the opaque pass)
    front = _quad("front", 2.0, "bg", half=3.0)
    img3 = _linear(_frame([bg, front], mats, [_points(pos, col, opacity=op)]))
    np.testing.assert_allclose(img3[H // 2, W // 2, :3], 0.1, atol=1e-7)


def test_blend_errors_name_the_material():
    with pytest.raises(ValueError, match="'m'.*SRC_ALPHA_PLUS"):
        make_material(Material("m", blend=("SRC_ALPHA_PLUS", "ONE")))
    with pytest.raises(ValueError, match="blend_equation_alpha"):
        make_material(Material("m", blend=("ONE", "ONE"), params={"blend_equation_alpha": "xor"}))


def test_translucent_particles_are_composited_back_to_front(device):
    """Three overlapping unlit spheres with alpha blending, listed near-first: the result is
    the far-to-near over composite; a permutation of the arrays gives the same bits."""
    pos = [[0.0, 0.0, 1.0], [0.05, 0.0, 0.0], [-0.05, 0.0, -1.0]]  # near ... far
    col = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
    op = [0.5, 0.4, 0.8]
    r0 = np.array([0.1, 0.1, 0.1])
    mats = [_unlit("bg", tuple(r0)),
            _unlit("spark", (1, 1, 1), 1.0, blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))]
    bg = _quad("bg", -3.0, "bg", half=3.0)
    img = _linear(_frame([bg], mats, [_points(pos, col, opacity=op)]))
    want = r0
    for k in (2, 1, 0):  # far to near
        want = op[k] * np.asarray(col[k]) + (1 - op[k]) * want
    np.testing.assert_allclose(img[H // 2, W // 2, :3], want, atol=1e-6)
    perm = [1, 2, 0]
    img2 = _linear(_frame([bg], mats, [_points(np.take(pos, perm, 0), np.take(col, perm, 0),
                                               opacity=np.take(op, perm))]))
    assert np.array_equal(img, img2)
    # premultiplied particles give the same color
    mats_p = [mats[0], _unlit("spark", (1, 1, 1), 1.0, blend=("ONE", "ONE_MINUS_SRC_ALPHA"),
                              params={"premultiplied": True})]
    img3 = _linear(_frame([bg], mats_p, [_points(pos, col, opacity=op)]))
    np.testing.assert_allclose(img3[..., :3], img[..., :3], atol=1e-6)
