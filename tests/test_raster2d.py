"""2-D raster utilities: odd-even vs winding (vs an angle-sum oracle), scanline fill vs the
inside test, colour interpolation, flood fill vs a BFS oracle, bitblt modes and XOR swap,
DDA vs Bresenham."""

from collections import deque

import numpy as np
import pytest

from render.raster import raster2d as R
from render.raster.lines import rasterize_segment

STAR = np.array([[10.0, 1.2], [16.3, 19.1], [1.1, 7.3], [19.2, 7.1], [3.9, 19.3]])


def winding_oracle(points, poly):
    """Winding number by summing the angles the edges subtend (independent of crossings)."""
    d = poly[None, :, :] - points[:, None, :]
    a = np.arctan2(d[..., 1], d[..., 0])
    da = np.diff(np.concatenate([a, a[:, :1]], axis=1), axis=1)
    da = (da + np.pi) % (2 * np.pi) - np.pi
    return np.rint(da.sum(1) / (2 * np.pi)).astype(int)


def test_odd_even_and_winding_on_self_intersecting_polygons():
    rng = np.random.default_rng(4)
    polys = [STAR] + [rng.uniform(0, 20, (k, 2)) for k in (5, 7, 9, 12)]
    pts = rng.uniform(0, 20, (3000, 2))
    some_differ = 0
    for poly in polys:
        w = winding_oracle(pts, poly)
        odd = R.inside(pts, poly, rule="even_odd")
        nz = R.inside(pts, poly, rule="nonzero")
        np.testing.assert_array_equal(nz, w != 0)
        np.testing.assert_array_equal(odd, w % 2 != 0)
        some_differ += (odd != nz).sum()
    assert some_differ > 50  # the rules really differ where |winding| >= 2
    # the pentagram's centre has winding 2: outside by odd-even, inside by nonzero
    assert not R.inside([[10.0, 10.5]], STAR)[0] and R.inside([[10.0, 10.5]], STAR, rule="nonzero")[0]


def test_simple_polygon_rules_agree_with_shapely():
    from shapely.geometry import Point, Polygon

    ang = np.linspace(0, 2 * np.pi, 9)[:-1]
    poly = np.stack([10 + 7 * np.cos(ang) * (1 + 0.3 * np.sin(3 * ang)), 10 + 7 * np.sin(ang)], 1)
    pts = np.random.default_rng(1).uniform(0, 20, (800, 2))
    ref = np.array([Polygon(poly).contains(Point(p)) for p in pts])
    np.testing.assert_array_equal(R.inside(pts, poly), ref)
    np.testing.assert_array_equal(R.inside(pts, poly, rule="nonzero"), ref)


@pytest.mark.parametrize("rule", ["even_odd", "nonzero"])
def test_scanline_fill_covers_the_inside_test_pixels_and_interpolates(rule):
    cols = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1]], float)
    img = R.scanline_fill(STAR, cols, 20, 20, rule=rule)
    mask = R.polygon_mask(STAR, 20, 20, rule=rule)
    np.testing.assert_array_equal(img.sum(-1) > 0, mask)
    # a triangle: the scanline colour equals barycentric interpolation at pixel centres
    tri = np.array([[1.31, 2.13], [18.63, 5.41], [6.27, 17.83]])  # no pixel centre on an edge
    c = np.eye(3)
    img = R.scanline_fill(tri, c, 20, 20)
    m = R.polygon_mask(tri, 20, 20)
    ys, xs = np.nonzero(m)
    q = np.stack([xs + 0.5, ys + 0.5], 1)
    l12 = np.linalg.solve(np.array([tri[1] - tri[0], tri[2] - tri[0]]).T, (q - tri[0]).T).T
    lam = np.c_[1 - l12.sum(1), l12]
    np.testing.assert_allclose(img[ys, xs], lam, atol=1e-5)


def bfs_fill(img, seed, value, conn):
    out = img.copy()
    h, w = img.shape
    x, y = seed
    tgt = img[y, x]
    nb = [(1, 0), (-1, 0), (0, 1), (0, -1)] + ([(1, 1), (1, -1), (-1, 1), (-1, -1)] if conn == 8 else [])
    seen = np.zeros_like(img, bool)
    q = deque([(y, x)])
    seen[y, x] = True
    while q:
        cy, cx = q.popleft()
        out[cy, cx] = value
        for dx, dy in nb:
            ny, nx = cy + dy, cx + dx
            if 0 <= ny < h and 0 <= nx < w and not seen[ny, nx] and img[ny, nx] == tgt:
                seen[ny, nx] = True
                q.append((ny, nx))
    return out


@pytest.mark.parametrize("conn", [4, 8])
def test_flood_fill_matches_bfs(conn):
    rng = np.random.default_rng(conn)
    img = (rng.uniform(size=(24, 31)) < 0.42).astype(np.uint8)
    for seed in [(0, 0), (15, 12), (30, 23)]:
        np.testing.assert_array_equal(R.flood_fill(img, seed, 7, connectivity=conn),
                                      bfs_fill(img, seed, 7, conn))


def test_bitblt_modes_and_xor_swap():
    rng = np.random.default_rng(9)
    a = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    for mode, f in [("copy", lambda s, d: s), ("xor", np.bitwise_xor), ("or", np.bitwise_or),
                    ("and", np.bitwise_and), ("not_src", lambda s, d: ~s),
                    ("invert", lambda s, d: ~d), ("clear", lambda s, d: 0 * d)]:
        np.testing.assert_array_equal(R.bitblt(a, b, mode=mode), f(a, b))
    # the XOR swap: a ^= b; b ^= a; a ^= b exchanges a and b, with no third buffer
    a1 = R.bitblt(b, a, mode="xor")
    b1 = R.bitblt(a1, b, mode="xor")
    a2 = R.bitblt(b1, a1, mode="xor")
    np.testing.assert_array_equal(a2, b)
    np.testing.assert_array_equal(b1, a)
    # XOR drawing twice erases (rubber-band lines)
    np.testing.assert_array_equal(R.bitblt(a, R.bitblt(a, b, mode="xor"), mode="xor"), b)


def test_bitblt_clips_rectangles():
    src = np.full((4, 4), 9, np.uint8)
    dst = np.zeros((6, 6), np.uint8)
    out = R.bitblt(src, dst, dst_pos=(4, -2))
    ref = dst.copy()
    ref[0:2, 4:6] = 9
    np.testing.assert_array_equal(out, ref)
    out = R.bitblt(src, dst, src_rect=(1, 1, 2, 2), dst_pos=(0, 0))
    assert out.sum() == 4 * 9 and out[:2, :2].sum() == 36


def test_dda_and_bresenham_draw_connected_lines_between_the_endpoints():
    rng = np.random.default_rng(2)
    for _ in range(40):
        x0, y0, x1, y1 = rng.integers(0, 30, 4)
        n = max(abs(x1 - x0), abs(y1 - y0))
        masks = [rasterize_segment(x0, y0, x1, y1, m, width=30, height=30)
                 for m in ("bresenham", "dda")]
        for m in masks:
            assert m[y0, x0] and m[y1, x1]
            assert m.sum() == n + 1  # one pixel per step of the major axis
            ys, xs = np.nonzero(m)
            major = xs if abs(x1 - x0) >= abs(y1 - y0) else ys
            assert len(np.unique(major)) == n + 1
        # both stay within half a pixel of the ideal line (minor-axis distance <= 1 apart)
        ys_b, xs_b = np.nonzero(masks[0])
        ys_d, xs_d = np.nonzero(masks[1])
        if abs(x1 - x0) >= abs(y1 - y0):
            db = dict(zip(xs_b, ys_b)); dd = dict(zip(xs_d, ys_d))
        else:
            db = dict(zip(ys_b, xs_b)); dd = dict(zip(ys_d, xs_d))
        assert max(abs(int(db[k]) - int(dd[k])) for k in db) <= 1
    # axis-aligned and diagonal lines: identical
    for seg in [(2, 3, 20, 3), (5, 1, 5, 25), (1, 1, 21, 21), (25, 2, 3, 24)]:
        a = rasterize_segment(*seg, "bresenham", width=30, height=30)
        b = rasterize_segment(*seg, "dda", width=30, height=30)
        np.testing.assert_array_equal(a, b)
