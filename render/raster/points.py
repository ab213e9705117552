"""Particles as lit sphere impostors with a z-buffer.

Two passes, deterministic on every device:

1. ``splat_points`` (one thread per particle): for each pixel of the particle's screen
   bounding box, intersect the pixel's ray with the sphere; where it hits in front of the
   depth buffer, ``atomic_min`` a 64-bit key (depth bits << 32 | particle id). Ties between
   equal depths go to the lower id, so the winner never depends on thread order.
2. ``shade_points`` (one thread per pixel): decode the winner, recompute the exact hit point
   and normal (the gradient of |p - c|^2 - r^2, i.e. (p - c) / r), light it, write color and
   depth.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ._shading import Lights, SurfaceMaterial, shade
from .framebuffer import KEY_CLEAR, Framebuffer

wp.set_module_options({"enable_backward": False})  # no gradients: half the compile time


# depth in [0, 1] quantized to 30 bits: finer than float32's resolution near the far plane
DEPTH_KEY_SCALE = wp.constant(1073741824.0)


@wp.func
def pixel_ray(px: float, py: float, width: float, height: float, inv_vp: wp.mat44):
    """World-space ray (origin on the near plane, unit direction) through window (px, py)."""
    nx = 2.0 * px / width - 1.0
    ny = 1.0 - 2.0 * py / height
    a = inv_vp * wp.vec4(nx, ny, -1.0, 1.0)
    b = inv_vp * wp.vec4(nx, ny, 1.0, 1.0)
    pa = wp.vec3(a[0], a[1], a[2]) / a[3]
    pb = wp.vec3(b[0], b[1], b[2]) / b[3]
    return pa, wp.normalize(pb - pa)


@wp.func
def ray_sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float):
    """Nearest t >= 0 with |o + t d - c| = r, or -1 (d a unit vector).

    The discriminant is r^2 - |h|^2 with h = oc - (oc . d) d, the ray's closest approach
    to the centre, not b^2 - (|oc|^2 - r^2): for a small sphere far away (stars 18 m off,
    r = 0.025 m) b^2 and |oc|^2 cancel and float32 keeps only a few percent of r^2, so
    whether a grazing ray hits was a coin toss of rounding (and differed between renderers)."""
    oc = o - c
    b = wp.dot(oc, d)
    h = oc - d * b
    disc = r * r - wp.dot(h, h)
    if disc < 0.0:
        return -1.0
    s = wp.sqrt(disc)
    t = -b - s
    if t < 0.0:
        t = -b + s
    if t < 0.0:
        return -1.0
    return t


@wp.func
def ray_capsule(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, r: float):
    """Nearest t >= 0 where the ray meets the capsule of radius r around segment a-b, or
    -1: the nearest of the end spheres' hits (:func:`ray_sphere`) and the cylinder's
    between them (a velocity-stretched particle: its sweep over the shutter)."""
    t = ray_sphere(o, d, a, r)
    tb = ray_sphere(o, d, b, r)
    if tb >= 0.0 and (t < 0.0 or tb < t):
        t = tb
    ba = b - a
    baba = wp.dot(ba, ba)
    if baba <= 0.0:
        return t
    oa = o - a
    bard = wp.dot(ba, d)
    baoa = wp.dot(ba, oa)
    qa = baba - bard * bard
    qb = baba * wp.dot(d, oa) - baoa * bard
    qc = baba * wp.dot(oa, oa) - baoa * baoa - r * r * baba
    h = qb * qb - qa * qc
    if qa > 0.0 and h >= 0.0:
        tc = (-qb - wp.sqrt(h)) / qa
        y = baoa + tc * bard
        if tc >= 0.0 and y > 0.0 and y < baba and (t < 0.0 or tc < t):
            t = tc
    return t


@wp.func
def capsule_normal(p: wp.vec3, a: wp.vec3, b: wp.vec3):
    """Unit normal of the capsule around a-b at surface point p."""
    ba = b - a
    baba = wp.dot(ba, ba)
    s = float(0.0)  # noqa: UP018 (a typed, mutable Warp local)
    if baba > 0.0:
        s = wp.clamp(wp.dot(p - a, ba) / baba, 0.0, 1.0)
    return wp.normalize(p - (a + ba * s))


@wp.func
def shade_hit(lights: Lights, material: SurfaceMaterial, p: wp.vec3, ca: wp.vec3, cb: wp.vec3,
              kd: wp.vec3, eye: wp.vec3, ortho: int, view_dir: wp.vec3):
    """The colour of a particle (the capsule around ca-cb; a sphere when ca = cb) seen at its
    surface point p: lit with per-particle colour kd, or kd plus emission when unlit."""
    n = capsule_normal(p, ca, cb)
    v = wp.normalize(eye - p)
    if ortho != 0:
        v = -view_dir
    rgb = shade(lights, p, n, v, kd, material)
    if material.shading == 3:  # unlit: the particle's color plus emission
        rgb = kd + material.emission
    return rgb


@wp.func
def streak(c: wp.vec3, velocities: wp.array[wp.vec3], pid: int, use_vel: int,
           half_shutter: float):
    """The ends of a particle's sweep over the shutter: c -+ v half_shutter (c, c without
    motion blur)."""
    if use_vel == 0:
        return c, c
    dv = velocities[pid] * half_shutter
    return c - dv, c + dv


@wp.func
def impostor_bbox(clip: wp.vec4, r: float, radius_scale: float, ortho: int, width: int,
                  height: int, max_radius_px: float):
    """Inclusive pixel bounds (x0, y0, x1, y1) of the screen footprint of a sphere of radius
    ``r`` whose centre has clip coordinates ``clip`` (w > 0): the projected radius (r / w
    scaled under perspective) widened conservatively (x 1.25 + 1 px; the ray test decides
    the pixels), capped at ``max_radius_px``, clamped to the image (x1 < x0 or y1 < y0: off
    screen). Shared by the opaque, additive and blended impostor passes."""
    w = clip[3]
    cx = (clip[0] / w * 0.5 + 0.5) * float(width)
    cy = (0.5 - clip[1] / w * 0.5) * float(height)
    rpx = r * radius_scale
    if ortho == 0:
        rpx = rpx / w
    rpx = wp.min(rpx * 1.25 + 1.0, max_radius_px)
    x0 = wp.max(int(wp.floor(cx - rpx)), 0)
    x1 = wp.min(int(wp.ceil(cx + rpx)), width - 1)
    y0 = wp.max(int(wp.floor(cy - rpx)), 0)
    y1 = wp.min(int(wp.ceil(cy + rpx)), height - 1)
    return wp.vec4i(x0, y0, x1, y1)


@wp.func
def streak_bbox(ca: wp.vec3, cb: wp.vec3, r: float, vp: wp.mat44, radius_scale: float,
                ortho: int, width: int, height: int, max_radius_px: float, use_vel: int):
    """Pixel bounds of a sweep's footprint: the union of both ends' impostor boxes (one box
    without motion blur). An end behind the eye (w <= 0) gives an empty box."""
    clip = vp * wp.vec4(ca[0], ca[1], ca[2], 1.0)
    clip_b = vp * wp.vec4(cb[0], cb[1], cb[2], 1.0)
    if clip[3] <= 0.0 or clip_b[3] <= 0.0:
        return wp.vec4i(0, 0, -1, -1)
    b = impostor_bbox(clip, r, radius_scale, ortho, width, height, max_radius_px)
    if use_vel != 0:
        b2 = impostor_bbox(clip_b, r, radius_scale, ortho, width, height, max_radius_px)
        b = wp.vec4i(wp.min(b[0], b2[0]), wp.min(b[1], b2[1]), wp.max(b[2], b2[2]),
                     wp.max(b[3], b2[3]))
    return b


@wp.func
def msaa_sample(s: int):
    """Sample ``s`` of GL / Vulkan's standard 4x pattern, from the pixel's top-left corner
    [px] (y down; ``_pipeline.sample_point``'s PATTERN_ROTATED)."""
    if s == 0:
        return wp.vec2(0.375, 0.875)
    if s == 1:
        return wp.vec2(0.875, 0.625)
    if s == 2:
        return wp.vec2(0.125, 0.375)
    return wp.vec2(0.625, 0.125)


@wp.func
def window_depth(p: wp.vec3, vp: wp.mat44):
    clip = vp * wp.vec4(p[0], p[1], p[2], 1.0)
    return 0.5 * clip[2] / clip[3] + 0.5


@wp.kernel
def splat_points(
    # Points:
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    alive: wp.array[wp.int32],
    use_alive: int,
    start: int,
    # Camera:
    vp: wp.mat44,
    inv_vp: wp.mat44,
    radius_scale: float,  # pixels per metre at unit clip w (P[1,1] * H / 2)
    ortho: int,
    width: int,
    height: int,
    max_radius_px: float,
    # Motion blur: velocities [m/s], whether to use them, half the shutter time [s]
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    # Buffers:
    depth: wp.array2d[float],
    key: wp.array2d[wp.int64],
):
    i = wp.tid()
    pid = start + i
    if use_alive != 0:
        if alive[pid] == 0:
            return
    c = positions[pid]
    r = radii[pid]
    ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
    b = streak_bbox(ca, cb, r, vp, radius_scale, ortho, width, height, max_radius_px, use_vel)
    for y in range(b[1], b[3] + 1):
        for x in range(b[0], b[2] + 1):
            o, d = pixel_ray(float(x) + 0.5, float(y) + 0.5, float(width), float(height), inv_vp)
            t = ray_capsule(o, d, ca, cb, r)
            if t >= 0.0:
                z = window_depth(o + d * t, vp)
                if z >= 0.0 and z < depth[y, x]:
                    k = (wp.int64(z * DEPTH_KEY_SCALE) << wp.int64(32)) | wp.int64(pid)
                    wp.atomic_min(key, y, x, k)


@wp.kernel
def shade_points(
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    colors: wp.array[wp.vec3],
    inv_vp: wp.mat44,
    vp: wp.mat44,
    eye: wp.vec3,
    ortho: int,
    view_dir: wp.vec3,
    lights: Lights,
    material: SurfaceMaterial,
    width: int,
    height: int,
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    key: wp.array2d[wp.int64],
    color: wp.array2d[wp.vec4],
    depth: wp.array2d[float],
):
    y, x = wp.tid()
    k = key[y, x]
    if k == KEY_CLEAR:
        return
    pid = int(k & wp.int64(0xFFFFFFFF))
    c = positions[pid]
    r = radii[pid]
    ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
    o, d = pixel_ray(float(x) + 0.5, float(y) + 0.5, float(width), float(height), inv_vp)
    t = ray_capsule(o, d, ca, cb, r)
    if t < 0.0:
        t = wp.dot(c - o, d)  # grazing hit lost to rounding: use the closest approach
    p = o + d * t
    rgb = shade_hit(lights, material, p, ca, cb, colors[pid], eye, ortho, view_dir)
    color[y, x] = wp.vec4(rgb[0], rgb[1], rgb[2], 1.0)
    depth[y, x] = window_depth(p, vp)


@wp.kernel
def splat_points_msaa(
    # Points:
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    alive: wp.array[wp.int32],
    use_alive: int,
    start: int,
    # Camera:
    vp: wp.mat44,
    inv_vp: wp.mat44,
    radius_scale: float,
    ortho: int,
    width: int,
    height: int,
    max_radius_px: float,
    # Motion blur:
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    # Buffers:
    depth: wp.array2d[float],
    sample_key: wp.array2d[wp.int64],  # (height, 4 width): the 4x pattern's samples
):
    """``splat_points`` at the four samples of GL's 4x pattern of every pixel (antialias =
    "msaa"): a key per sample, depth-tested against the pixel's depth."""
    i = wp.tid()
    pid = start + i
    if use_alive != 0:
        if alive[pid] == 0:
            return
    c = positions[pid]
    r = radii[pid]
    ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
    b = streak_bbox(ca, cb, r, vp, radius_scale, ortho, width, height, max_radius_px, use_vel)
    for y in range(b[1], b[3] + 1):
        for x in range(b[0], b[2] + 1):
            for s in range(4):
                q = msaa_sample(s)
                o, d = pixel_ray(float(x) + q[0], float(y) + q[1], float(width),
                                 float(height), inv_vp)
                t = ray_capsule(o, d, ca, cb, r)
                if t >= 0.0:
                    z = window_depth(o + d * t, vp)
                    if z >= 0.0 and z < depth[y, x]:
                        k = (wp.int64(z * DEPTH_KEY_SCALE) << wp.int64(32)) | wp.int64(pid)
                        wp.atomic_min(sample_key, y, 4 * x + s, k)


@wp.func
def shade_point_at(pid: int, x: int, y: int, s: int, positions: wp.array[wp.vec3],
                   radii: wp.array[float], colors: wp.array[wp.vec3], inv_vp: wp.mat44,
                   vp: wp.mat44, eye: wp.vec3, ortho: int, view_dir: wp.vec3, lights: Lights,
                   material: SurfaceMaterial, width: int, height: int,
                   velocities: wp.array[wp.vec3], use_vel: int, half_shutter: float):
    """(colour, depth, whether the centre was hit) of particle ``pid`` in pixel (x, y),
    shaded once per pixel as GL's MSAA does: at the pixel centre's hit, else at sample
    ``s`` (covered)."""
    c = positions[pid]
    r = radii[pid]
    ca, cb = streak(c, velocities, pid, use_vel, half_shutter)
    o, d = pixel_ray(float(x) + 0.5, float(y) + 0.5, float(width), float(height), inv_vp)
    t = ray_capsule(o, d, ca, cb, r)
    hit_centre = t >= 0.0
    if not hit_centre:
        q = msaa_sample(s)
        o, d = pixel_ray(float(x) + q[0], float(y) + q[1], float(width), float(height), inv_vp)
        t = ray_capsule(o, d, ca, cb, r)
        if t < 0.0:
            t = wp.dot(c - o, d)  # grazing hit lost to rounding: the closest approach
    p = o + d * t
    rgb = shade_hit(lights, material, p, ca, cb, colors[pid], eye, ortho, view_dir)
    return rgb, window_depth(p, vp), hit_centre


@wp.kernel
def shade_points_msaa(
    positions: wp.array[wp.vec3],
    radii: wp.array[float],
    colors: wp.array[wp.vec3],
    inv_vp: wp.mat44,
    vp: wp.mat44,
    eye: wp.vec3,
    ortho: int,
    view_dir: wp.vec3,
    lights: Lights,
    material: SurfaceMaterial,
    width: int,
    height: int,
    velocities: wp.array[wp.vec3],
    use_vel: int,
    half_shutter: float,
    sample_key: wp.array2d[wp.int64],
    color: wp.array2d[wp.vec4],
    depth: wp.array2d[float],
):
    """Per pixel, the mean over its 4 samples of the winning particle's colour (each
    particle shaded once per pixel) or what was there; the depth of the nearest particle
    whose sphere the pixel centre meets, for the later single-sample passes."""
    y, x = wp.tid()
    old = color[y, x]
    acc = wp.vec3(0.0)
    p0 = int(-1)  # noqa: UP018 (a typed, mutable Warp local)
    p1 = int(-1)  # noqa: UP018 (a typed, mutable Warp local)
    c0 = wp.vec3(0.0)
    c1 = wp.vec3(0.0)
    drawn = int(0)  # noqa: UP018 (a typed, mutable Warp local)
    zc = float(2.0)
    for s in range(4):
        k = sample_key[y, 4 * x + s]
        if k == KEY_CLEAR:
            acc = acc + wp.vec3(old[0], old[1], old[2])
            continue
        drawn = 1
        pid = int(k & wp.int64(0xFFFFFFFF))
        if pid == p0:
            acc = acc + c0
            continue
        if pid == p1:
            acc = acc + c1
            continue
        rgb, z, centre = shade_point_at(pid, x, y, s, positions, radii, colors, inv_vp, vp,
                                        eye, ortho, view_dir, lights, material, width, height,
                                        velocities, use_vel, half_shutter)
        if centre and z < zc:
            zc = z
        acc = acc + rgb
        if p0 < 0:
            p0 = pid
            c0 = rgb
        else:
            p1 = pid
            c1 = rgb
    if drawn == 0:
        return
    color[y, x] = wp.vec4(acc[0] * 0.25, acc[1] * 0.25, acc[2] * 0.25, old[3])
    if zc < depth[y, x]:
        depth[y, x] = zc


def _sample_keys(fb: Framebuffer) -> wp.array:
    """The (height, 4 width) per-sample key buffer of ``fb`` (made once)."""
    keys = getattr(fb, "_point_sample_keys", None)
    if keys is None:
        keys = wp.zeros((fb.sample_height, 4 * fb.sample_width), dtype=wp.int64,
                        device=fb.device)
        fb._point_sample_keys = keys
    return keys


def draw_points(
    fb: Framebuffer,
    positions: wp.array,
    radii: wp.array,
    colors: wp.array,
    alive: wp.array | None,
    *,
    start: int,
    count: int,
    view: np.ndarray,
    proj: np.ndarray,
    eye,
    ortho: bool,
    lights: Lights,
    material: SurfaceMaterial,
    velocities: wp.array | None = None,
    half_shutter: float = 0.0,
    coverage: bool = False,
) -> None:
    """Splat, then shade, ``count`` particles from ``start`` into ``fb`` (depth-tested).

    With ``velocities`` and ``half_shutter`` > 0 [s] (motion blur) each particle is the
    capsule it sweeps over the shutter, c -+ v half_shutter: a velocity-stretched impostor.
    ``coverage`` (antialias = "msaa"): splatted at the four samples of GL's 4x pattern of
    each pixel, each pixel the mean of its samples' particles (shaded once per pixel and
    particle) and of what is behind the uncovered ones, as GL's multisampled impostors."""
    if count <= 0:
        return
    use_vel = 1 if velocities is not None and half_shutter > 0.0 else 0
    vel = velocities if use_vel else fb.scratch("unused_vec3", 1, wp.vec3)
    w, h = fb.sample_width, fb.sample_height
    vp = (proj @ view).astype(np.float32)
    inv_vp = np.linalg.inv(proj @ view).astype(np.float32)
    dev = fb.device
    use_alive = 0 if alive is None else 1
    alive_arr = alive if alive is not None else fb.scratch("unused_i32", 1, wp.int32)
    scale = float(proj[1, 1] * 0.5 * h)
    view_dir = -np.asarray(view[2, :3], np.float32)
    if coverage:
        keys = _sample_keys(fb)
        keys.fill_(KEY_CLEAR)
        wp.launch(splat_points_msaa, dim=count, inputs=[
            positions, radii, alive_arr, use_alive, int(start), wp.mat44(vp), wp.mat44(inv_vp),
            scale, 1 if ortho else 0, w, h, float(max(w, h)), vel, use_vel,
            float(half_shutter)], outputs=[fb.depth, keys], device=dev)
        wp.launch(shade_points_msaa, dim=(h, w), inputs=[
            positions, radii, colors, wp.mat44(inv_vp), wp.mat44(vp),
            wp.vec3(*np.asarray(eye, np.float32)), 1 if ortho else 0, wp.vec3(*view_dir),
            lights, material, w, h, vel, use_vel, float(half_shutter), keys],
            outputs=[fb.color, fb.depth], device=dev)
        return
    fb.key.fill_(KEY_CLEAR)
    wp.launch(
        splat_points, dim=count,
        inputs=[positions, radii, alive_arr, use_alive, int(start), wp.mat44(vp), wp.mat44(inv_vp),
                scale, 1 if ortho else 0, w, h, float(max(w, h)), vel, use_vel,
                float(half_shutter)],
        outputs=[fb.depth, fb.key], device=dev,
    )
    view_dir = -np.asarray(view[2, :3], np.float32)
    wp.launch(
        shade_points, dim=(h, w),
        inputs=[positions, radii, colors, wp.mat44(inv_vp), wp.mat44(vp),
                wp.vec3(*np.asarray(eye, np.float32)), 1 if ortho else 0, wp.vec3(*view_dir),
                lights, material, w, h, vel, use_vel, float(half_shutter), fb.key],
        outputs=[fb.color, fb.depth], device=dev,
    )
