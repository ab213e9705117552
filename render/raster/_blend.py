"""The blend stage's arithmetic: OpenGL blend factors and equations, separate for RGB and
alpha, with a constant blend color; back-to-front keys for blended triangles; additive
particles.

The blending equation of the lecture notes, per component: c' = b * s (op) c * d, with
b the source (fragment) color, c the destination (framebuffer) color and s, d the factors
(glBlendFuncSeparate / glBlendEquationSeparate). MIN and MAX ignore the factors, as in GL.

Premultiplied alpha: a material with ``premultiplied = true`` emits (alpha rgb, alpha)
and is composited with (ONE, ONE_MINUS_SRC_ALPHA) for color and alpha alike, which is the
Porter-Duff "over" for both color and coverage. Straight-alpha "over" is (SRC_ALPHA,
ONE_MINUS_SRC_ALPHA) for RGB and (ONE, ONE_MINUS_SRC_ALPHA) for alpha (the scene presets
``alpha`` and ``premultiplied`` set these); using SRC_ALPHA for alpha too would leave
a_s^2 + (1 - a_s) a_d in the framebuffer.

Additive particles: ``splat_points_additive`` accumulates each sphere impostor's
contribution into 64-bit fixed point with integer atomics, so the sum is the same bits on
every device whatever the thread order (float atomics would not be).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ._shading import BlendEquation, BlendFactor, Lights, SurfaceMaterial
from .points import (
    impostor_bbox,
    msaa_sample,
    pixel_ray,
    ray_capsule,
    shade_hit,
    streak,
    streak_bbox,
    window_depth,
)

F_ZERO = wp.constant(int(BlendFactor.ZERO))
F_ONE = wp.constant(int(BlendFactor.ONE))
F_SRC_COLOR = wp.constant(int(BlendFactor.SRC_COLOR))
F_ONE_MINUS_SRC_COLOR = wp.constant(int(BlendFactor.ONE_MINUS_SRC_COLOR))
F_DST_COLOR = wp.constant(int(BlendFactor.DST_COLOR))
F_ONE_MINUS_DST_COLOR = wp.constant(int(BlendFactor.ONE_MINUS_DST_COLOR))
F_SRC_ALPHA = wp.constant(int(BlendFactor.SRC_ALPHA))
F_ONE_MINUS_SRC_ALPHA = wp.constant(int(BlendFactor.ONE_MINUS_SRC_ALPHA))
F_DST_ALPHA = wp.constant(int(BlendFactor.DST_ALPHA))
F_ONE_MINUS_DST_ALPHA = wp.constant(int(BlendFactor.ONE_MINUS_DST_ALPHA))
F_CONSTANT_COLOR = wp.constant(int(BlendFactor.CONSTANT_COLOR))
F_ONE_MINUS_CONSTANT_COLOR = wp.constant(int(BlendFactor.ONE_MINUS_CONSTANT_COLOR))
F_CONSTANT_ALPHA = wp.constant(int(BlendFactor.CONSTANT_ALPHA))
F_ONE_MINUS_CONSTANT_ALPHA = wp.constant(int(BlendFactor.ONE_MINUS_CONSTANT_ALPHA))
F_SRC_ALPHA_SATURATE = wp.constant(int(BlendFactor.SRC_ALPHA_SATURATE))

EQ_ADD = wp.constant(int(BlendEquation.ADD))
EQ_SUBTRACT = wp.constant(int(BlendEquation.SUBTRACT))
EQ_REVERSE_SUBTRACT = wp.constant(int(BlendEquation.REVERSE_SUBTRACT))
EQ_MIN = wp.constant(int(BlendEquation.MIN))
EQ_MAX = wp.constant(int(BlendEquation.MAX))


@wp.func
def blend_factor(f: int, src: wp.vec4, dst: wp.vec4, const: wp.vec4):
    """The four components of factor ``f`` (BlendFactor) for source, destination, constant."""
    one = wp.vec4(1.0)
    if f == F_ZERO:
        return wp.vec4(0.0)
    if f == F_ONE:
        return one
    if f == F_SRC_COLOR:
        return src
    if f == F_ONE_MINUS_SRC_COLOR:
        return one - src
    if f == F_DST_COLOR:
        return dst
    if f == F_ONE_MINUS_DST_COLOR:
        return one - dst
    if f == F_SRC_ALPHA:
        return wp.vec4(src[3])
    if f == F_ONE_MINUS_SRC_ALPHA:
        return wp.vec4(1.0 - src[3])
    if f == F_DST_ALPHA:
        return wp.vec4(dst[3])
    if f == F_ONE_MINUS_DST_ALPHA:
        return wp.vec4(1.0 - dst[3])
    if f == F_CONSTANT_COLOR:
        return const
    if f == F_ONE_MINUS_CONSTANT_COLOR:
        return one - const
    if f == F_CONSTANT_ALPHA:
        return wp.vec4(const[3])
    if f == F_ONE_MINUS_CONSTANT_ALPHA:
        return wp.vec4(1.0 - const[3])
    # SRC_ALPHA_SATURATE: (i, i, i, 1) with i = min(a_s, 1 - a_d)
    i = wp.min(src[3], 1.0 - dst[3])
    return wp.vec4(i, i, i, 1.0)


@wp.func
def blend_op(eq: int, b: float, s: float, c: float, d: float):
    """One component of the blending equation: b s (op) c d (min / max ignore factors)."""
    if eq == EQ_SUBTRACT:
        return b * s - c * d
    if eq == EQ_REVERSE_SUBTRACT:
        return c * d - b * s
    if eq == EQ_MIN:
        return wp.min(b, c)
    if eq == EQ_MAX:
        return wp.max(b, c)
    return b * s + c * d


@wp.func
def blend_rgba(src: wp.vec4, dst: wp.vec4, m: SurfaceMaterial):
    """c' = b s (op) c d per component: RGB by (src_factor, dst_factor, equation), alpha by
    (src_alpha_factor, dst_alpha_factor, equation_alpha)."""
    k = m.blend_color
    s = blend_factor(m.src_factor, src, dst, k)
    d = blend_factor(m.dst_factor, src, dst, k)
    sa = blend_factor(m.src_alpha_factor, src, dst, k)
    da = blend_factor(m.dst_alpha_factor, src, dst, k)
    return wp.vec4(
        blend_op(m.equation, src[0], s[0], dst[0], d[0]),
        blend_op(m.equation, src[1], s[1], dst[1], d[1]),
        blend_op(m.equation, src[2], s[2], dst[2], d[2]),
        blend_op(m.equation_alpha, src[3], sa[3], dst[3], da[3]),
    )


# -- host: material blend state -----------------------------------------------------------------
def parse_factor(name, what: str) -> int:
    try:
        return int(BlendFactor[str(name).upper().removeprefix("GL_")])
    except KeyError:
        raise ValueError(f"unknown {what} blend factor {name!r}; expected one of "
                         f"{[f.name for f in BlendFactor]}") from None


def parse_equation(name, what: str = "blend_equation") -> int:
    try:
        return int(BlendEquation[str(name).upper().removeprefix("FUNC_")])
    except KeyError:
        raise ValueError(f"{what} {name!r}: expected one of "
                         f"{[e.name.lower() for e in BlendEquation]}") from None


def material_blend_fields(s: SurfaceMaterial, m) -> None:
    """Fill the blend fields of a material's device struct from ``Material.blend``,
    ``blend_equation`` and the params ``blend_alpha`` (src, dst alpha factors; default: the
    RGB pair, as glBlendFunc), ``blend_equation_alpha`` and ``blend_color`` (RGBA)."""
    name = getattr(m, "name", "?")
    try:
        src, dst = m.blend if m.blend is not None else ("ONE", "ZERO")
        s.src_factor = parse_factor(src, "source")
        s.dst_factor = parse_factor(dst, "destination")
        sa, da = m.params.get("blend_alpha", (src, dst))
        s.src_alpha_factor = parse_factor(sa, "source alpha")
        s.dst_alpha_factor = parse_factor(da, "destination alpha")
        s.equation = parse_equation(m.blend_equation)
        s.equation_alpha = parse_equation(m.params.get("blend_equation_alpha", m.blend_equation),
                                          "blend_equation_alpha")
    except ValueError as exc:
        raise ValueError(f"material {name!r}: {exc}") from None
    k = tuple(float(c) for c in m.params.get("blend_color", (0.0, 0.0, 0.0, 0.0)))
    if len(k) != 4:
        raise ValueError(f"material {name!r}: blend_color needs 4 components (RGBA), got {k}")
    s.blend_color = wp.vec4(*k)


# -- blended triangles back to front ---------------------------------------------------------
@wp.kernel
def blend_sort_keys(
    sz: wp.array[wp.vec3],
    flags: wp.array[wp.int32],
    blended_flag: int,
    unused_flag: int,
    # Out:
    keys_out: wp.array[float],
    order_out: wp.array[wp.int32],
):
    """Sort keys that keep opaque triangles first in their draw order (a stable sort of
    equal keys) and put blended ones after them, farthest first (minus the mean depth);
    unused capacity slots last."""
    t = wp.tid()
    k = float(-2.0)  # noqa: UP018 (a typed, mutable Warp local)
    if (flags[t] & blended_flag) != 0:
        z = sz[t]
        k = -(z[0] + z[1] + z[2]) / 3.0
    if (flags[t] & unused_flag) != 0:
        k = 1.0e30
    keys_out[t] = k
    order_out[t] = t


# -- additive particles ----------------------------------------------------------------------
FIXED_SCALE = wp.constant(16777216.0)  # 2^24 per unit of linear color, int64 accumulators


@wp.func
def sphere_sample_in_front(o: wp.vec3, d: wp.vec3, t: float, vp: wp.mat44, dz: float):
    """Whether the hit o + d t lies in the depth range and in front of depth ``dz``."""
    p = o + d * t
    z = window_depth(p, vp)
    return z >= 0.0 and z < dz


@wp.func
def sweep_fraction(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, r: float):
    """The fraction of the shutter during which a sphere of radius ``r`` moving from ``a``
    to ``b`` at constant velocity meets the ray o + d t (unit d): the s in [0, 1] where the
    ray's line passes within r of a + (b - a) s (a quadratic in s)."""
    q0 = (a - o) - d * wp.dot(a - o, d)
    u = b - a
    q1 = u - d * wp.dot(u, d)
    qa = wp.dot(q1, q1)
    qb = wp.dot(q0, q1)
    qc = wp.dot(q0, q0) - r * r
    if qa <= 1.0e-12 * wp.max(r * r, 1.0e-30):
        if qc < 0.0:
            return 1.0
        return 0.0
    disc = qb * qb - qa * qc
    if disc <= 0.0:
        return 0.0
    h = wp.sqrt(disc)
    s0 = wp.max((-qb - h) / qa, 0.0)
    s1 = wp.min((-qb + h) / qa, 1.0)
    return wp.max(s1 - s0, 0.0)


@wp.kernel
def splat_points_additive(
    # Points:
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    colors: wp.array[wp.vec3],
    opacity: wp.array[float],
    use_opacity: int,
    alive: wp.array[wp.int32],
    use_alive: int,
    start: int,
    # Camera and look:
    vp: wp.mat44,
    inv_vp: wp.mat44,
    radius_scale: float,
    ortho: int,
    eye: wp.vec3,
    view_dir: wp.vec3,
    lights: Lights,
    material: SurfaceMaterial,
    width: int,
    height: int,
    max_radius_px: float,
    coverage: int,  # 1: weight by the MSAA pattern's 4-sample coverage (antialias = "msaa")
    # Motion blur: velocities [m/s], whether to use them, half the shutter time [s]
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    # Buffers:
    depth: wp.array2d[float],
    acc: wp.array3d[wp.int64],
):
    """Each particle adds Fs * (its shaded impostor color) to the pixels it covers in front
    of the depth buffer (no depth write), Fs = its opacity for SRC_ALPHA, else ONE /
    constant; the sum is taken in fixed point so it does not depend on thread order.
    With ``coverage`` the pixel's share is the fraction of GL's 4x rotated-grid samples
    (``msaa_sample``) the sphere covers in front of the depth buffer, shaded once per pixel
    (at the centre's hit, else the first covered sample's), as GL's 4x MSAA resolves it.
    With ``use_vel`` (motion blur) the particle sweeps c -+ v half_shutter and each ray
    (pixel centre or sample) adds its colour x the fraction of the shutter the moving sphere
    covers it (``sweep_fraction``): the streak keeps the particle's total light."""
    i = wp.tid()
    pid = start + i
    if use_alive != 0:
        if alive[pid] == 0:
            return
    c = positions[pid]
    r = radii[pid]
    ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
    a = material.alpha
    if use_opacity != 0:
        a = a * opacity[pid]
    fs = wp.vec4(1.0)
    if material.src_factor == F_SRC_ALPHA:
        fs = wp.vec4(a)
    elif material.src_factor == F_CONSTANT_COLOR:
        fs = material.blend_color
    elif material.src_factor == F_CONSTANT_ALPHA:
        fs = wp.vec4(material.blend_color[3])
    elif material.src_factor == F_ZERO:
        return
    b = streak_bbox(ca, cb, r, vp, radius_scale, ortho, width, height, max_radius_px, use_vel)
    for y in range(b[1], b[3] + 1):
        for x in range(b[0], b[2] + 1):
            o, d = pixel_ray(float(x) + 0.5, float(y) + 0.5, float(width), float(height),
                              inv_vp)
            t = ray_capsule(o, d, ca, cb, r)
            cover = float(1.0)  # noqa: UP018 (a typed, mutable Warp local)
            if use_vel != 0:
                cover = sweep_fraction(o, d, ca, cb, r)
            if coverage != 0:
                dz = depth[y, x]
                if t >= 0.0:
                    if not sphere_sample_in_front(o, d, t, vp, dz):
                        t = -1.0
                cover = 0.0
                for s in range(4):
                    sq = msaa_sample(s)
                    os, ds = pixel_ray(float(x) + sq[0], float(y) + sq[1], float(width),
                                       float(height), inv_vp)
                    ts = ray_capsule(os, ds, ca, cb, r)
                    if ts >= 0.0:
                        if sphere_sample_in_front(os, ds, ts, vp, dz):
                            ws = float(1.0)  # noqa: UP018 (a typed, mutable Warp local)
                            if use_vel != 0:
                                ws = sweep_fraction(os, ds, ca, cb, r)
                            if t < 0.0:  # shade at the first covered sample
                                o = os
                                d = ds
                                t = ts
                            cover += 0.25 * ws
                if cover <= 0.0:
                    t = -1.0
            if t >= 0.0:
                p = o + d * t
                z = window_depth(p, vp)
                # with coverage each sample was depth-tested above
                if coverage != 0 or (z >= 0.0 and z < depth[y, x]):
                    rgb = shade_hit(lights, material, p, ca, cb, colors[pid], eye, ortho, view_dir)
                    for k in range(3):
                        q = wp.clamp(rgb[k] * fs[k], 0.0, 64.0) * cover
                        wp.atomic_add(acc, y, x, k, wp.int64(q * FIXED_SCALE + 0.5))


@wp.kernel
def resolve_additive(acc: wp.array3d[wp.int64], color: wp.array2d[wp.vec4]):
    """dst + sum: the accumulated fixed-point particle light added to the framebuffer."""
    y, x = wp.tid()
    c = color[y, x]
    s = 1.0 / FIXED_SCALE
    color[y, x] = wp.vec4(c[0] + float(acc[y, x, 0]) * s, c[1] + float(acc[y, x, 1]) * s,
                          c[2] + float(acc[y, x, 2]) * s, c[3])


def is_additive(s: SurfaceMaterial) -> bool:
    """Blended point sets must be order-independent: dst factor ONE, equation add."""
    return bool(s.blended) and s.dst_factor == int(BlendFactor.ONE) and \
        s.equation == int(BlendEquation.ADD)


def is_over(s: SurfaceMaterial) -> bool:
    """Porter-Duff "over" (RGB: SRC_ALPHA or, premultiplied, ONE; ONE_MINUS_SRC_ALPHA;
    add): the blend weighted blended OIT approximates; other blends stay sorted."""
    src = int(BlendFactor.ONE) if s.premultiplied else int(BlendFactor.SRC_ALPHA)
    return bool(s.blended) and s.src_factor == src and \
        s.dst_factor == int(BlendFactor.ONE_MINUS_SRC_ALPHA) and \
        s.equation == int(BlendEquation.ADD)


class AdditivePoints:
    """Draws blended point sets (emissive sparks) additively after every other surface."""

    def __init__(self):
        self.acc = None

    def draw(self, fb, pts, material: SurfaceMaterial, *, view, proj, eye, ortho: bool,
             lights: Lights, name: str = "particles", coverage: bool = False,
             half_shutter: float = 0.0) -> None:
        """``coverage``: weight each pixel by the 4x MSAA pattern's coverage (antialias
        = "msaa"), instead of testing the pixel centre only. ``half_shutter`` > 0 [s] with
        ``pts.velocities``: motion blur (each particle's light spread over its sweep)."""
        if not is_additive(material):
            raise ValueError(f"material {name!r} on point set {pts.name!r}: point sets blend "
                             "additively only (destination factor ONE, equation add), e.g. "
                             "blend = ['SRC_ALPHA', 'ONE']")
        if material.src_factor not in (int(BlendFactor.ONE), int(BlendFactor.SRC_ALPHA),
                                        int(BlendFactor.CONSTANT_COLOR),
                                        int(BlendFactor.CONSTANT_ALPHA), int(BlendFactor.ZERO)):
            raise ValueError(f"material {name!r}: additive points take a source factor of ONE, "
                             "SRC_ALPHA, CONSTANT_COLOR, CONSTANT_ALPHA or ZERO")
        count = pts.size
        if count <= 0:
            return
        w, h, dev = fb.sample_width, fb.sample_height, fb.device
        if self.acc is None or self.acc.shape != (h, w, 3) or self.acc.device != dev:
            self.acc = wp.zeros((h, w, 3), dtype=wp.int64, device=dev)
        self.acc.zero_()
        vp = (proj @ view).astype(np.float32)
        inv_vp = np.linalg.inv(proj @ view).astype(np.float32)
        dummy_f = fb.scratch("unused_f32", 1, wp.float32)
        dummy_i = fb.scratch("unused_i32", 1, wp.int32)
        view_dir = -np.asarray(view[2, :3], np.float32)
        use_vel = 1 if pts.velocities is not None and half_shutter > 0.0 else 0
        vel = pts.velocities if use_vel else fb.scratch("unused_vec3", 1, wp.vec3)
        wp.launch(splat_points_additive, dim=count, inputs=[
            pts.positions, pts.radii, pts.colors,
            pts.opacity if pts.opacity is not None else dummy_f, 0 if pts.opacity is None else 1,
            pts.alive if pts.alive is not None else dummy_i, 0 if pts.alive is None else 1,
            int(pts.start), wp.mat44(vp), wp.mat44(inv_vp), float(proj[1, 1] * 0.5 * h),
            1 if ortho else 0, wp.vec3(*np.asarray(eye, np.float32)), wp.vec3(*view_dir),
            lights, material, w, h, float(max(w, h)), 1 if coverage else 0,
            vel, use_vel, float(half_shutter), fb.depth,
        ], outputs=[self.acc], device=dev)
        wp.launch(resolve_additive, dim=(h, w), inputs=[self.acc], outputs=[fb.color],
                  device=dev)


# -- alpha-blended particles: sorted back to front, composited per pixel ----------------------
PTILE = wp.constant(16)  # tile edge [samples] of the point bins (as the triangle pipeline's)


@wp.kernel
def setup_blended_points(
    # Points:
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    alive: wp.array[wp.int32],
    use_alive: int,
    start: int,
    # Camera:
    vp: wp.mat44,
    radius_scale: float,
    ortho: int,
    width: int,
    height: int,
    max_radius_px: float,
    # Motion blur: velocities [m/s], whether to use them, half the shutter time [s]
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    # Out:
    bbox_out: wp.array[wp.vec4i],  # inclusive pixel bounds; x1 < x0 when not drawn
    key_out: wp.array[float],  # minus the centre's window depth: far particles first
    order_out: wp.array[wp.int32],
):
    i = wp.tid()
    pid = start + i
    order_out[i] = i
    key_out[i] = 0.0
    bbox_out[i] = wp.vec4i(1, 1, 0, 0)
    if use_alive != 0:
        if alive[pid] == 0:
            return
    c = positions[pid]
    clip = vp * wp.vec4(c[0], c[1], c[2], 1.0)
    w = clip[3]
    if w <= 0.0:
        return
    b = impostor_bbox(clip, radii[pid], radius_scale, ortho, width, height, max_radius_px)
    if use_vel != 0:  # the union of the sweep's ends' footprints
        ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
        clip_a = vp * wp.vec4(ca[0], ca[1], ca[2], 1.0)
        clip_b = vp * wp.vec4(cb[0], cb[1], cb[2], 1.0)
        if clip_a[3] <= 0.0 or clip_b[3] <= 0.0:
            return
        b1 = impostor_bbox(clip_a, radii[pid], radius_scale, ortho, width, height,
                           max_radius_px)
        b2 = impostor_bbox(clip_b, radii[pid], radius_scale, ortho, width, height,
                           max_radius_px)
        b = wp.vec4i(wp.min(b1[0], b2[0]), wp.min(b1[1], b2[1]), wp.max(b1[2], b2[2]),
                     wp.max(b1[3], b2[3]))
    if b[2] < b[0] or b[3] < b[1]:
        return
    bbox_out[i] = b
    key_out[i] = -(0.5 * clip[2] / w + 0.5)


@wp.kernel
def count_point_tiles(order: wp.array[wp.int32], bbox: wp.array[wp.vec4i],
                      count_out: wp.array[wp.int32]):
    s = wp.tid()
    b = bbox[order[s]]
    cnt = int(0)  # noqa: UP018 (a typed, mutable Warp local)
    if b[2] >= b[0] and b[3] >= b[1]:
        cnt = (b[2] / PTILE - b[0] / PTILE + 1) * (b[3] / PTILE - b[1] / PTILE + 1)
    count_out[s] = cnt


@wp.kernel
def bin_points(order: wp.array[wp.int32], bbox: wp.array[wp.vec4i],
               counts: wp.array[wp.int32], offsets: wp.array[wp.int32], tiles_x: int,
               capacity: int,  # pairs the outputs hold; later ones are dropped (overflow)
               tile_key_out: wp.array[wp.int32], point_out: wp.array[wp.int32]):
    """(tile, particle) pairs in back-to-front order; a stable sort by tile keeps it."""
    s = wp.tid()
    cnt = counts[s]
    o = offsets[s] - cnt
    if cnt == 0 or o >= capacity:
        return
    i = order[s]
    b = bbox[i]
    for ty in range(b[1] / PTILE, b[3] / PTILE + 1):
        for tx in range(b[0] / PTILE, b[2] / PTILE + 1):
            if o < capacity:
                tile_key_out[o] = ty * tiles_x + tx
                point_out[o] = i
            o += 1


@wp.kernel
def point_tile_ranges(keys: wp.array[wp.int32], offsets: wp.array[wp.int32], last: int,
                      capacity: int, start_out: wp.array[wp.int32],
                      end_out: wp.array[wp.int32]):
    """Each tile's range in the sorted pairs (the first ``count`` of ``capacity``)."""
    i = wp.tid()
    count = wp.min(offsets[last], capacity)
    if i >= count:
        return
    k = keys[i]
    if i == 0 or keys[i - 1] != k:
        start_out[k] = i
    if i == count - 1 or keys[i + 1] != k:
        end_out[k] = i + 1


@wp.func
def oit_weight(a: float, d: float):
    """Weighted blended OIT weight of a fragment of coverage ``a`` at view depth ``d`` [m]
    (McGuire and Bavoil 2013, eq. 9): near fragments dominate the average colour."""
    return a * wp.clamp(10.0 / (1.0e-5 + wp.pow(d / 5.0, 2.0) + wp.pow(d / 200.0, 6.0)),
                        1.0e-2, 3.0e3)


mat43 = wp.types.matrix(shape=(4, 3), dtype=wp.float32)  # 4 rays' origins or directions


@wp.kernel
def composite_points(
    # Bins:
    tile_start: wp.array[wp.int32],
    tile_end: wp.array[wp.int32],
    tile_points: wp.array[wp.int32],
    tiles_x: int,
    # Points:
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    colors: wp.array[wp.vec3],
    opacity: wp.array[float],
    use_opacity: int,
    start: int,
    # Camera and look:
    vp: wp.mat44,
    inv_vp: wp.mat44,
    ortho: int,
    eye: wp.vec3,
    view_dir: wp.vec3,
    lights: Lights,
    material: SurfaceMaterial,
    width: int,
    height: int,
    oit: int,  # 1: weighted blended order-independent "over" instead of the blend equation
    coverage: int,  # 1 (antialias = "msaa"): blended at the 4 samples of GL's 4x pattern
    # Motion blur: velocities [m/s], whether to use them, half the shutter time [s]
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    # Buffers (in/out):
    depth: wp.array2d[float],
    color: wp.array2d[wp.vec4],
):
    """One thread per sample walks its tile's particles far to near: ray-sphere hit in
    front of the depth buffer -> shaded impostor color -> the material's blend equation.
    No atomics: the order is the sort's, the same on every device.

    ``oit``: the fragments' premultiplied colours are averaged with weights
    :func:`oit_weight` and laid over the sample by the product of their transmittances
    (1 - a), which needs no order: C = sum(w a c) / sum(w a) (1 - T) + C_dst T.

    ``coverage`` (antialias = "msaa"), as GL's multisampled impostors: each particle is
    shaded once per pixel (at the pixel centre's hit, else at its first covered sample) and
    blended into each of the 4 samples its sphere covers, each sample with its own colour,
    depth and transmittance (all starting from the pixel's); the pixel is their mean (OIT:
    the weighted sums over the samples, the mean transmittance, as GL's composite pass).
    The depth left is the nearest written fragment whose sphere the pixel centre meets."""
    tid = wp.tid()
    tile = tid / (PTILE * PTILE)
    local = tid - tile * PTILE * PTILE
    ty = tile / tiles_x
    x = (tile - ty * tiles_x) * PTILE + local % PTILE
    y = ty * PTILE + local / PTILE
    if x >= width or y >= height:
        return
    zbuf = depth[y, x]
    dst = color[y, x]
    ns = int(1)  # noqa: UP018 (a typed, mutable Warp local)
    if coverage != 0:
        ns = 4
    dsts = wp.outer(wp.vec4(1.0), dst)  # row s: sample s's colour
    zs = wp.vec4(zbuf)  # sample s's depth
    trans = wp.vec4(1.0)  # sample s's transmittance (oit)
    zc = zbuf  # coverage: the depth left for the later single-sample passes
    oc, dc = pixel_ray(float(x) + 0.5, float(y) + 0.5, float(width), float(height), inv_vp)
    so = mat43(0.0)  # coverage: row s, sample s's ray (made once per pixel)
    sd = mat43(0.0)
    ospread = float(0.0)  # how far the sample rays' origins and directions stray from the
    dspread = float(0.0)  # centre's: a bound on their distance from it at any depth
    if coverage != 0:
        for s in range(4):
            q = msaa_sample(s)
            os, ds = pixel_ray(float(x) + q[0], float(y) + q[1], float(width), float(height),
                               inv_vp)
            so[s] = os
            sd[s] = ds
            ospread = wp.max(ospread, wp.length(os - oc))
            dspread = wp.max(dspread, wp.length(ds - dc))
    acc = wp.vec4(0.0)
    for k in range(tile_start[tile], tile_end[tile]):
        i = tile_points[k]
        pid = start + i
        c = positions[pid]
        r = radii[pid]
        ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
        o = oc
        d = dc
        full = False
        if coverage != 0:
            # the capsule's bounding sphere against the centre ray, widened by how far a
            # sample ray can stray there: clear of it, no sample is hit (most of a tile's
            # particles); well inside a still sphere, all four are (GL tests them all)
            mc = (ca + cb) * 0.5
            big = r + 0.5 * wp.length(cb - ca)
            w = mc - oc
            tau = wp.dot(w, dc)
            reach = wp.abs(tau) + big
            gap = wp.sqrt(wp.max(wp.dot(w, w) - tau * tau, 0.0))
            margin = (ospread + dspread * reach) * 1.01 + 1.0e-6 * reach
            if gap - margin > big:
                continue
            full = use_vel == 0 and gap + margin < r
        t = ray_capsule(o, d, ca, cb, r)
        mask = int(1)  # noqa: UP018 (a typed, mutable Warp local)
        centre = t >= 0.0
        if full and centre:  # (off the near plane: every sample's hit is in front too)
            full = window_depth(o + d * t, vp) > 1.0e-3
        if full and centre:
            mask = 15
        elif coverage != 0:
            if t >= 0.0 and not sphere_sample_in_front(o, d, t, vp, 2.0):
                t = -1.0
                centre = False
            mask = 0
            for s in range(4):
                ts = ray_capsule(so[s], sd[s], ca, cb, r)
                if ts >= 0.0 and sphere_sample_in_front(so[s], sd[s], ts, vp, 2.0):
                    if t < 0.0:
                        o = so[s]
                        d = sd[s]
                        t = ts
                    mask = mask | (1 << s)
        if t < 0.0 or mask == 0:
            continue
        p = o + d * t
        z = window_depth(p, vp)
        if z < 0.0:
            continue
        passes = int(0)  # noqa: UP018 (a typed, mutable Warp local)
        for s in range(ns):
            if (mask >> s) & 1 != 0 and z < zs[s]:
                passes = passes | (1 << s)
        if passes == 0:
            continue
        rgb = shade_hit(lights, material, p, ca, cb, colors[pid], eye, ortho, view_dir)
        a = material.alpha
        if use_opacity != 0:
            a = a * opacity[pid]
        if use_vel != 0:  # the time average of "over" for the shutter's fraction
            a = a * sweep_fraction(o, d, ca, cb, r)
        if oit != 0:  # the premultiplied colour either way (see blend_rgba)
            rgb = rgb * a
            wgt = oit_weight(a, wp.dot(p - eye, view_dir))
            for s in range(ns):
                if (passes >> s) & 1 != 0:
                    acc = acc + wp.vec4(rgb[0] * wgt, rgb[1] * wgt, rgb[2] * wgt, a * wgt)
                    trans[s] = trans[s] * (1.0 - wp.min(a, 1.0))
            continue
        if material.premultiplied != 0:
            rgb = rgb * a
        src = wp.vec4(rgb[0], rgb[1], rgb[2], a)
        for s in range(ns):
            if (passes >> s) & 1 != 0:
                dsts[s] = blend_rgba(src, dsts[s], material)
                if material.depth_write != 0:
                    zs[s] = z
        if material.depth_write != 0 and centre and z < zc:
            zc = z
    if oit != 0:
        tm = trans[0]
        if ns == 4:
            tm = (trans[0] + trans[1] + trans[2] + trans[3]) * 0.25
        if acc[3] > 0.0:
            cov = (1.0 - tm) / wp.max(acc[3], 1.0e-20)
            dst = wp.vec4(acc[0] * cov + dst[0] * tm, acc[1] * cov + dst[1] * tm,
                          acc[2] * cov + dst[2] * tm, 1.0 - (1.0 - dst[3]) * tm)
        color[y, x] = dst
        return
    if ns == 1:
        color[y, x] = dsts[0]
        depth[y, x] = zs[0]
        return
    color[y, x] = (dsts[0] + dsts[1] + dsts[2] + dsts[3]) * 0.25
    depth[y, x] = zc


class BlendedPoints:
    """Point sets with a non-additive blend (translucent droplets, smoke): particles sorted
    back to front by their centre depth, binned into 16 x 16 tiles in that order, and
    composited per sample by the material's factors and equations.

    The tile pairs (and their sort) are sized by a capacity, as the triangle pipeline's:
    one host read on the first draw; then the CPU reads the count before binning (no sync
    there), while CUDA (``lazy_check``) records it on the device and :meth:`check_capacity`
    compares it later (``Rasterizer.render`` redraws a frame that ran short)."""

    def __init__(self):
        self._pool: dict[str, wp.array] = {}
        self._capacity: int | None = None
        self._pending: list = []
        self._host: dict[str, wp.array] = {}  # pinned landing slots of the counts (CUDA)
        self.lazy_check: bool | None = None  # None: lazy on CUDA

    def _fit(self, npairs: int) -> None:
        """Size the pairs for a draw that needed ``npairs``: afterwards a capacity is always
        set and holds them (a first draw needing none, e.g. every particle dead or off
        screen, still gets the 256-pair floor), with 12.5 % headroom; far too large ones
        shrink."""
        cap = self._capacity
        if cap is None or npairs > cap or 2 * (npairs + 256) < cap:
            self._capacity = npairs + npairs // 8 + 256

    def check_capacity(self, *, wait: bool) -> bool:
        """Take the recorded pair counts of earlier draws; True when one ran short (that
        frame must be drawn again). Waits (CUDA) only with ``wait``."""
        short, keep = False, []
        for needed, host, event, cap in self._pending:
            if event is not None and not wait and not event.is_complete:
                keep.append((needed, host, event, cap))
                continue
            if event is not None:
                wp.synchronize_event(event)
            n = int((host if event is not None else needed).numpy()[0])
            short = short or n > cap
            self._fit(n)
        self._pending = keep
        return short

    def _get(self, name, n, dtype, device):
        a = self._pool.get(name)
        n = max(int(n), 1)
        if a is None or a.shape[0] < n or a.device != device:
            a = wp.zeros(max(n, int(1.5 * (a.shape[0] if a is not None else 0))), dtype=dtype,
                         device=device)
            self._pool[name] = a
        return a

    def draw(self, fb, pts, material: SurfaceMaterial, *, view, proj, eye, ortho: bool,
             lights: Lights, oit: bool = False, coverage: bool = False,
             half_shutter: float = 0.0) -> None:
        """Composite ``pts``; ``oit`` (``RenderSettings.oit``) with an "over" material
        (:func:`is_over`): weighted blended order-independent transparency, no depth sort.
        ``coverage`` (antialias = "msaa"): blended at the 4 samples of GL's pattern.
        ``half_shutter`` > 0 [s] with ``pts.velocities``: motion blur, each particle's
        alpha x the fraction of the shutter its sweep covers the ray (sorted by centre)."""
        n = pts.size
        oit = bool(oit) and is_over(material)
        if n <= 0:
            return
        use_vel = 1 if pts.velocities is not None and half_shutter > 0.0 else 0
        vel = pts.velocities if use_vel else fb.scratch("unused_vec3", 1, wp.vec3)
        w, h, dev = fb.sample_width, fb.sample_height, fb.device
        tiles_x, tiles_y = -(-w // int(PTILE)), -(-h // int(PTILE))
        vp = (proj @ view).astype(np.float32)
        inv_vp = np.linalg.inv(proj @ view).astype(np.float32)
        bbox = self._get("bbox", n, wp.vec4i, dev)
        keys = self._get("keys", 2 * n, wp.float32, dev)
        order = self._get("order", 2 * n, wp.int32, dev)
        dummy_i = self._get("dummy_i", 1, wp.int32, dev)
        dummy_f = self._get("dummy_f", 1, wp.float32, dev)
        wp.launch(setup_blended_points, dim=n, inputs=[
            pts.positions, pts.radii, pts.alive if pts.alive is not None else dummy_i,
            0 if pts.alive is None else 1, int(pts.start), wp.mat44(vp),
            float(proj[1, 1] * 0.5 * h), 1 if ortho else 0, w, h, float(max(w, h)),
            vel, use_vel, float(half_shutter),
        ], outputs=[bbox, keys, order], device=dev)
        if not oit:  # far to near; weighted blended OIT needs no order
            wp.utils.radix_sort_pairs(keys, order, n)
        counts = self._get("counts", n, wp.int32, dev)
        offs = self._get("offsets", n, wp.int32, dev)
        wp.launch(count_point_tiles, dim=n, inputs=[order, bbox], outputs=[counts], device=dev)
        wp.utils.array_scan(counts[:n], offs[:n], inclusive=True)
        lazy = dev.is_cuda if self.lazy_check is None else self.lazy_check
        self.check_capacity(wait=False)
        if self._capacity is None or not lazy:  # first draw, or the CPU: no sync to read
            self._fit(int(offs[n - 1:n].numpy()[0]))
        npairs = self._capacity
        tkeys = self._get("tile_keys", 2 * npairs, wp.int32, dev)
        tpts = self._get("tile_points", 2 * npairs, wp.int32, dev)
        ntiles = tiles_x * tiles_y
        tkeys[:npairs].fill_(ntiles - 1)  # unused pairs: sorted after every real one
        wp.launch(bin_points, dim=n, inputs=[order, bbox, counts, offs, tiles_x, npairs],
                  outputs=[tkeys, tpts], device=dev)
        bits = max(1, int(ntiles - 1).bit_length())
        wp.utils.radix_sort_pairs(tkeys, tpts, npairs, 0, bits)
        ts = self._get("tile_start", ntiles, wp.int32, dev)
        te = self._get("tile_end", ntiles, wp.int32, dev)
        ts.zero_()
        te.zero_()
        wp.launch(point_tile_ranges, dim=npairs, inputs=[tkeys, offs, n - 1, npairs],
                  outputs=[ts, te], device=dev)
        if lazy:  # the count, for a later check_capacity (pinned copy on CUDA, no wait)
            needed = self._get(f"needed{len(self._pending)}", 1, wp.int32, dev)
            wp.copy(needed, offs, 0, n - 1, 1)
            host, event = needed, None
            if dev.is_cuda:
                key = f"needed_host{len(self._pending)}"
                host = self._host.get(key)
                if host is None:
                    host = self._host[key] = wp.zeros(1, dtype=wp.int32, device="cpu",
                                                      pinned=True)
                wp.copy(host, needed)
                event = wp.get_stream(dev).record_event()
            self._pending.append((needed, host, event, npairs))
        view_dir = -np.asarray(view[2, :3], np.float32)
        wp.launch(composite_points, dim=tiles_x * tiles_y * int(PTILE) ** 2, inputs=[
            ts, te, tpts, tiles_x, pts.positions, pts.radii, pts.colors,
            pts.opacity if pts.opacity is not None else dummy_f, 0 if pts.opacity is None else 1,
            int(pts.start), wp.mat44(vp), wp.mat44(inv_vp), 1 if ortho else 0,
            wp.vec3(*np.asarray(eye, np.float32)), wp.vec3(*view_dir), lights, material, w, h,
            1 if oit else 0, 1 if coverage else 0, vel, use_vel, float(half_shutter),
        ], outputs=[fb.depth, fb.color], device=dev)
