"""The fragment and blend stages as Warp functions: the hooks later features extend.

``shade_fragment`` turns interpolated surface data into a linear RGBA color; textures,
environment and bump mapping (the mapping issue) change ``base`` / ``n`` here from ``uv``
and the material's parameters. ``blend`` combines a fragment with the framebuffer color by
the material's OpenGL-style factors and equation.
"""

from __future__ import annotations

import warp as wp

from ._blend import blend_rgba
from ._shading import Lights, SurfaceMaterial, shade

# window coordinates are snapped to 1/SUBPIXEL pixel (the pipeline's setup stage); here so
# the texture stage, which the pipeline imports, reads the same constant
SUBPIXEL = wp.constant(256)  # 8 bits of sub-pixel precision, as GPUs snap vertices
HALF_SUBPIXEL = wp.constant(128)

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
def blend(src: wp.vec4, dst: wp.vec4, m: SurfaceMaterial):
    """The blending equation C = Fs * src (op) Fd * dst of the material, RGB and alpha
    factors/equations separately, constant color (the arithmetic is in ``_blend.py``)."""
    return blend_rgba(src, dst, m)
