"""2-D raster utilities beside the pipeline, as Warp kernels: inside tests (odd-even rule
and winding number), scanline polygon fill with color interpolation, flood fill, and bitblt
with write modes (copy, XOR, OR, AND, ...).

Pixel (x, y) has its centre at (x + 1/2, y + 1/2); row 0 is the top row. Polygons are
(M, 2) arrays of vertices [px], closed implicitly, possibly self-intersecting.

Examples:
    >>> import numpy as np
    >>> from render.raster import raster2d
    >>> star = np.array([[10, 1], [16, 19], [1, 7], [19, 7], [4, 19]], float)
    >>> odd = raster2d.polygon_mask(star, 20, 20, rule="even_odd")
    >>> nz = raster2d.polygon_mask(star, 20, 20, rule="nonzero")
    >>> bool(odd[10, 10]), bool(nz[10, 10])   # the pentagon in the middle
    (False, True)
"""

from __future__ import annotations

import enum

import numpy as np
import warp as wp

__all__ = ["FillRule", "BlitMode", "inside", "polygon_mask", "scanline_fill", "flood_fill",
           "bitblt"]

wp.set_module_options({"enable_backward": False})  # no gradients: half the compile time

MAX_CROSSINGS = wp.constant(64)  # edges one scanline may cross (scanline_fill)
vec64 = wp.types.vector(length=64, dtype=wp.float32)


class FillRule(enum.IntEnum):
    EVEN_ODD = 0  # inside when a ray crosses the boundary an odd number of times
    NONZERO = 1  # inside when the winding number is not zero


class BlitMode(enum.IntEnum):
    """bitblt write modes: dst <- f(src, dst) per channel."""

    COPY = 0
    XOR = 1
    OR = 2
    AND = 3
    NOT_SRC = 4  # dst <- ~src
    INVERT = 5  # dst <- ~dst (src ignored)
    CLEAR = 6  # dst <- 0


def _parse(enum_cls, v):
    if isinstance(v, enum_cls):
        return v
    try:
        return enum_cls[str(v).upper()]
    except KeyError:
        raise ValueError(f"{v!r}: expected one of {[e.name.lower() for e in enum_cls]}") from None


# -- kernels ------------------------------------------------------------------------------
@wp.func
def crossing_and_winding(p: wp.vec2, poly: wp.array[wp.vec2], m: int):
    """Crossings of the ray from p towards +x with the polygon boundary, and the winding
    number (upward crossings count +1, downward -1). Half-open in y: a vertex on the ray
    counts once, so both rules agree on simple polygons."""
    crossings = int(0)
    winding = int(0)
    for i in range(m):
        a = poly[i]
        b = poly[(i + 1) % m]
        up = a[1] <= p[1] and b[1] > p[1]
        down = b[1] <= p[1] and a[1] > p[1]
        if up or down:
            # x of the edge at height p.y, compared by the sign of a cross product
            side = (b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1])
            if up and side > 0.0:
                crossings += 1
                winding += 1
            elif down and side < 0.0:
                crossings += 1
                winding -= 1
    return crossings, winding


@wp.kernel
def inside_points(
    points: wp.array[wp.vec2],
    poly: wp.array[wp.vec2],
    m: int,
    rule: int,
    # Out:
    out: wp.array[wp.int32],
):
    i = wp.tid()
    c, w = crossing_and_winding(points[i], poly, m)
    if rule == 0:
        out[i] = c % 2
    else:
        out[i] = 1 if w != 0 else 0


@wp.kernel
def inside_pixels(
    poly: wp.array[wp.vec2],
    m: int,
    rule: int,
    # Out:
    mask: wp.array2d[wp.uint8],
):
    y, x = wp.tid()
    c, w = crossing_and_winding(wp.vec2(float(x) + 0.5, float(y) + 0.5), poly, m)
    v = c % 2
    if rule == 1:
        v = 1 if w != 0 else 0
    mask[y, x] = wp.uint8(v)


@wp.kernel
def scanline_fill_kernel(
    poly: wp.array[wp.vec2],
    colors: wp.array[wp.vec3],
    m: int,
    rule: int,
    width: int,
    # Out:
    image: wp.array2d[wp.vec3],
    overflow: wp.array[wp.int32],
):
    """One thread per scanline: intersect the scanline y + 1/2 with every edge (the color
    interpolated along the edge), sort the crossings by x, fill the inside spans with the
    color interpolated along the span."""
    y = wp.tid()
    py = float(y) + 0.5
    xs, rs, gs, bs, ws = vec64(), vec64(), vec64(), vec64(), vec64()
    n = int(0)
    for i in range(m):
        j = (i + 1) % m
        a, b = poly[i], poly[j]
        up = a[1] <= py and b[1] > py
        down = b[1] <= py and a[1] > py
        if up or down:
            if n >= MAX_CROSSINGS:
                overflow[0] = 1
            else:
                t = (py - a[1]) / (b[1] - a[1])
                c = colors[i] + (colors[j] - colors[i]) * t
                # insertion sort by x, ties by edge order (deterministic)
                xc = a[0] + (b[0] - a[0]) * t
                k = n
                while k > 0 and xs[k - 1] > xc:
                    xs[k] = xs[k - 1]
                    rs[k] = rs[k - 1]
                    gs[k] = gs[k - 1]
                    bs[k] = bs[k - 1]
                    ws[k] = ws[k - 1]
                    k -= 1
                xs[k] = xc
                rs[k] = c[0]
                gs[k] = c[1]
                bs[k] = c[2]
                ws[k] = 1.0 if up else -1.0
                n += 1
    wind = int(0)
    for s in range(n - 1):
        wind += int(ws[s])
        inside = (s % 2) == 0
        if rule == 1:
            inside = wind != 0
        if inside:
            x0, x1 = xs[s], xs[s + 1]
            # pixels whose centre lies in [x0, x1)
            p0 = wp.max(int(wp.ceil(x0 - 0.5)), 0)
            p1 = wp.min(int(wp.ceil(x1 - 0.5)) - 1, width - 1)
            ca = wp.vec3(rs[s], gs[s], bs[s])
            cb = wp.vec3(rs[s + 1], gs[s + 1], bs[s + 1])
            for px in range(p0, p1 + 1):
                u = float(0.0)
                if x1 > x0:
                    u = (float(px) + 0.5 - x0) / (x1 - x0)
                image[y, px] = ca + (cb - ca) * u


@wp.kernel
def flood_step(
    target: wp.array2d[wp.int32],  # 1 where the pixel may be filled (matches the seed)
    connectivity: int,
    filled: wp.array2d[wp.int32],
    # Out:
    filled_out: wp.array2d[wp.int32],
    changed: wp.array[wp.int32],
):
    """One Jacobi step of the flood: a fillable pixel joins when a neighbour is filled. The
    fixed point (the seed's connected component) does not depend on thread order."""
    y, x = wp.tid()
    h, w = filled.shape[0], filled.shape[1]
    f = filled[y, x]
    if f == 0 and target[y, x] != 0:
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                if (dx != 0 or dy != 0) and (connectivity == 8 or dx == 0 or dy == 0):
                    yy, xx = y + dy, x + dx
                    if yy >= 0 and yy < h and xx >= 0 and xx < w:
                        if filled[yy, xx] != 0:
                            f = 1
        if f != 0:
            changed[0] = 1
    filled_out[y, x] = f


@wp.kernel
def blit(
    src: wp.array3d[wp.uint8],
    sx: int,
    sy: int,
    dx: int,
    dy: int,
    mode: int,
    # In/out:
    dst: wp.array3d[wp.uint8],
):
    y, x, c = wp.tid()
    s = int(src[sy + y, sx + x, c])
    d = int(dst[dy + y, dx + x, c])
    r = s
    if mode == 1:
        r = s ^ d
    elif mode == 2:
        r = s | d
    elif mode == 3:
        r = s & d
    elif mode == 4:
        r = ~s
    elif mode == 5:
        r = ~d
    elif mode == 6:
        r = 0
    dst[dy + y, dx + x, c] = wp.uint8(r & 255)


# -- launchers ----------------------------------------------------------------------------
def _poly(polygon, device):
    p = np.asarray(polygon, np.float32).reshape(-1, 2)
    if p.shape[0] < 3:
        raise ValueError("polygon needs at least 3 vertices")
    return wp.array(p, dtype=wp.vec2, device=device), p.shape[0]


def inside(points, polygon, *, rule: FillRule | str = FillRule.EVEN_ODD,
           device="cpu") -> np.ndarray:
    """Inside test of (N, 2) points against a polygon: bool (N,)."""
    rule = _parse(FillRule, rule)
    poly, m = _poly(polygon, device)
    pts = wp.array(np.asarray(points, np.float32).reshape(-1, 2), dtype=wp.vec2, device=device)
    out = wp.zeros(pts.shape[0], dtype=wp.int32, device=device)
    wp.launch(inside_points, dim=pts.shape[0], inputs=[pts, poly, m, int(rule)], outputs=[out],
              device=device)
    return out.numpy().astype(bool)


def polygon_mask(polygon, width: int, height: int, *, rule: FillRule | str = FillRule.EVEN_ODD,
                 device="cpu") -> np.ndarray:
    """(H, W) bool: pixels whose centre is inside the polygon by ``rule``."""
    rule = _parse(FillRule, rule)
    poly, m = _poly(polygon, device)
    mask = wp.zeros((height, width), dtype=wp.uint8, device=device)
    wp.launch(inside_pixels, dim=(height, width), inputs=[poly, m, int(rule)], outputs=[mask],
              device=device)
    return mask.numpy().astype(bool)


def scanline_fill(polygon, colors, width: int, height: int, *,
                  rule: FillRule | str = FillRule.EVEN_ODD, background=(0.0, 0.0, 0.0),
                  device="cpu") -> np.ndarray:
    """Scanline polygon fill; ``colors`` (M, 3) per vertex, interpolated along edges and
    spans. Returns (H, W, 3) float32. Covers the same pixels as :func:`polygon_mask`."""
    rule = _parse(FillRule, rule)
    poly, m = _poly(polygon, device)
    col = wp.array(np.asarray(colors, np.float32).reshape(m, 3), dtype=wp.vec3, device=device)
    img = wp.array(np.broadcast_to(np.asarray(background, np.float32), (height, width, 3)).copy(),
                   dtype=wp.vec3, device=device)
    overflow = wp.zeros(1, dtype=wp.int32, device=device)
    wp.launch(scanline_fill_kernel, dim=height, inputs=[poly, col, m, int(rule), width],
              outputs=[img, overflow], device=device)
    if overflow.numpy()[0]:
        raise ValueError(f"scanline_fill: a scanline crosses more than {int(MAX_CROSSINGS)} edges")
    return img.numpy()


def flood_fill(image: np.ndarray, seed: tuple[int, int], value, *, connectivity: int = 4,
               device="cpu", check_every: int = 16) -> np.ndarray:
    """Fill the region of pixels equal to ``image[seed]`` that is ``connectivity``-connected
    (4 or 8) to ``seed`` = (x, y) with ``value``. ``image`` is (H, W) or (H, W, C)."""
    if connectivity not in (4, 8):
        raise ValueError("flood_fill connectivity must be 4 or 8")
    img = np.asarray(image)
    h, w = img.shape[:2]
    x, y = seed
    if not (0 <= x < w and 0 <= y < h):
        raise ValueError(f"flood_fill seed {seed} outside the {w}x{h} image")
    same = img == img[y, x]
    if same.ndim == 3:
        same = same.all(axis=2)
    target = wp.array(same.astype(np.int32), dtype=wp.int32, device=device)
    f0 = np.zeros((h, w), np.int32)
    f0[y, x] = 1
    a = wp.array(f0, dtype=wp.int32, device=device)
    b = wp.zeros_like(a)
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    for _ in range(h * w):  # never reached: the region grows every step until done
        changed.zero_()
        for _k in range(check_every):
            wp.launch(flood_step, dim=(h, w), inputs=[target, connectivity, a],
                      outputs=[b, changed], device=device)
            a, b = b, a
        if changed.numpy()[0] == 0:
            break
    out = img.copy()
    out[a.numpy().astype(bool)] = value
    return out


def bitblt(src: np.ndarray, dst: np.ndarray, *, src_rect=None, dst_pos=(0, 0),
           mode: BlitMode | str = BlitMode.COPY, device="cpu") -> np.ndarray:
    """Block transfer of ``src_rect`` = (x, y, w, h) of ``src`` to ``dst`` at ``dst_pos``
    with a write mode; uint8 images (H, W) or (H, W, C); clipped to both images. Returns
    the new ``dst``. XOR twice restores: (d ^ s) ^ s = d, and three XOR blits swap."""
    mode = _parse(BlitMode, mode)
    s = np.asarray(src, np.uint8)
    d = np.asarray(dst, np.uint8)
    flat = d.ndim == 2
    if s.ndim == 2:
        s = s[..., None]
    if d.ndim == 2:
        d = d[..., None]
    if s.shape[2] != d.shape[2]:
        raise ValueError("bitblt: src and dst need the same number of channels")
    sx, sy, sw, sh = src_rect if src_rect is not None else (0, 0, s.shape[1], s.shape[0])
    dx, dy = dst_pos
    # clip the rectangle to the source, then to the destination
    x0, y0 = max(sx, 0, sx - dx), max(sy, 0, sy - dy)
    x1 = min(sx + sw, s.shape[1], sx + d.shape[1] - dx)
    y1 = min(sy + sh, s.shape[0], sy + d.shape[0] - dy)
    out = wp.array(d, dtype=wp.uint8, device=device)
    if x1 > x0 and y1 > y0:
        ws = wp.array(s, dtype=wp.uint8, device=device)
        wp.launch(blit, dim=(y1 - y0, x1 - x0, d.shape[2]),
                  inputs=[ws, x0, y0, dx + x0 - sx, dy + y0 - sy, int(mode)], outputs=[out],
                  device=device)
    r = out.numpy()
    return r[..., 0] if flat else r
