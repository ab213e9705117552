"""The fragment and blend stages as Warp functions: the hooks later features extend.

``shade_fragment`` turns interpolated surface data into a linear RGBA color; textures,
environment and bump mapping (the mapping issue) change ``base`` / ``n`` here from ``uv``
and the material's parameters. ``blend`` combines a fragment with the framebuffer color by
the material's OpenGL-style factors and equation.
"""

from __future__ import annotations

import warp as wp

from ._shading import Lights, SurfaceMaterial, shade

SHADE_FLAT = wp.constant(0)
SHADE_GOURAUD = wp.constant(1)
SHADE_PHONG = wp.constant(2)
SHADE_UNLIT = wp.constant(3)


@wp.func
def shade_fragment(
    lights: Lights,
    m: SurfaceMaterial,
    p: wp.vec3,  # world position (the centroid for flat shading)
    n: wp.vec3,  # unit world normal facing the viewer (the face normal for flat shading)
    v: wp.vec3,  # unit vector to the eye
    uv: wp.vec2,
    base: wp.vec3,  # diffuse color: material kd or the mesh's vertex color
    gouraud: wp.vec3,  # the vertex stage's interpolated lit color (Gouraud)
):
    """Linear RGBA of one fragment by the material's shading mode."""
    rgb = wp.vec3(0.0)
    if m.shading == SHADE_GOURAUD:
        rgb = gouraud
    elif m.shading == SHADE_UNLIT:
        rgb = base + m.emission
    else:  # flat and Phong differ only in the p and n the caller passes
        rgb = shade(lights, p, n, v, base, m)
    return wp.vec4(rgb[0], rgb[1], rgb[2], m.alpha)


@wp.func
def blend_factor(f: int, src: wp.vec4, dst: wp.vec4):
    if f == 0:
        return wp.vec4(0.0)
    if f == 1:
        return wp.vec4(1.0)
    if f == 2:
        return src
    if f == 3:
        return wp.vec4(1.0) - src
    if f == 4:
        return dst
    if f == 5:
        return wp.vec4(1.0) - dst
    if f == 6:
        return wp.vec4(src[3])
    if f == 7:
        return wp.vec4(1.0 - src[3])
    if f == 8:
        return wp.vec4(dst[3])
    return wp.vec4(1.0 - dst[3])


@wp.func
def blend(src: wp.vec4, dst: wp.vec4, m: SurfaceMaterial):
    """The blending equation C = Fs * src (op) Fd * dst of the material (BlendEquation)."""
    s = wp.cw_mul(blend_factor(m.src_factor, src, dst), src)
    d = wp.cw_mul(blend_factor(m.dst_factor, src, dst), dst)
    if m.equation == 1:
        return s - d
    if m.equation == 2:
        return d - s
    if m.equation == 3:
        return wp.vec4(wp.min(src[0], dst[0]), wp.min(src[1], dst[1]),
                       wp.min(src[2], dst[2]), wp.min(src[3], dst[3]))
    if m.equation == 4:
        return wp.vec4(wp.max(src[0], dst[0]), wp.max(src[1], dst[1]),
                       wp.max(src[2], dst[2]), wp.max(src[3], dst[3]))
    return s + d
