"""Clipping: homogeneous Sutherland-Hodgman vs a NumPy oracle and vs shapely (2-D cases);
Cohen-Sutherland vs Liang-Barsky vs shapely on random segments; outcode trivial cases."""

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon, box

from render.raster.lines import clip_segments_2d
from render.raster.triangles import clip_triangles_homogeneous

PLANES = [  # inside: d(p) >= 0
    lambda p: p[3] + p[0], lambda p: p[3] - p[0], lambda p: p[3] + p[1],
    lambda p: p[3] - p[1], lambda p: p[3] + p[2], lambda p: p[3] - p[2],
]


def sh_oracle(tri: np.ndarray) -> np.ndarray:
    """Slow NumPy Sutherland-Hodgman in homogeneous clip space (float64)."""
    poly = [np.asarray(v, np.float64) for v in tri]
    for d in PLANES:
        if not poly:
            break
        out = []
        for i, a in enumerate(poly):
            b = poly[(i + 1) % len(poly)]
            da, db = d(a), d(b)
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                out.append(a + da / (da - db) * (b - a))
        poly = out
    return np.array(poly) if len(poly) >= 3 else np.zeros((0, 4))


def ndc_area(poly: np.ndarray) -> float:
    p = poly[:, :2] / poly[:, 3:4]
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def fan_area(pos: np.ndarray) -> float:
    return sum(ndc_area(t) for t in pos)


def random_clip_triangles(rng, n, spread=2.0):
    """Triangles in clip space with w in [0.5, 2] and coordinates up to spread * w."""
    w = rng.uniform(0.5, 2.0, (n, 3, 1))
    xyz = rng.uniform(-spread, spread, (n, 3, 3)) * w
    return np.concatenate([xyz, w], axis=2).astype(np.float32)


def test_clipped_triangles_match_numpy_oracle():
    rng = np.random.default_rng(1)
    tris = random_clip_triangles(rng, 300)
    pos, bary, src = clip_triangles_homogeneous(tris)
    assert np.all(np.diff(src) >= 0), "fan triangles must stay in primitive order"
    # every emitted vertex lies in the frustum (up to rounding)
    v = pos.reshape(-1, 4)
    tol = 1e-5 * np.abs(v[:, 3])
    for d in PLANES:
        assert np.all(d(v.T) >= -tol - 1e-6)
    # the barycentrics reproduce the vertex from the source triangle
    rebuilt = np.einsum("nkj,njc->nkc", bary, tris[src].astype(np.float64))
    np.testing.assert_allclose(rebuilt, pos, atol=2e-5)
    checked = 0
    for t in range(len(tris)):
        ref = sh_oracle(tris[t])
        mine = pos[src == t]
        if ref.shape[0] == 0:
            assert mine.shape[0] == 0
            continue
        assert mine.shape[0] == ref.shape[0] - 2  # a fan of the polygon
        assert fan_area(mine) == pytest.approx(ndc_area(ref), rel=1e-4, abs=1e-6)
        # same vertices as the oracle polygon (the fan's corners)
        corners = np.vstack([mine[0, 0:1], mine[:, 1], mine[-1:, 2]])
        np.testing.assert_allclose(corners, ref, atol=1e-4 * np.abs(ref).max())
        checked += 1
    assert checked > 100


@pytest.mark.parametrize("plane", range(6))
def test_triangle_crossing_each_plane(plane):
    """A triangle with one vertex beyond one plane becomes a quad (2 triangles)."""
    axis, sign = plane // 2, (-1.0 if plane % 2 == 0 else 1.0)
    tri = np.zeros((3, 4), np.float32)
    tri[:, 3] = 1.0
    tri[:, :3] = [[0.2, 0.1, 0.0], [-0.3, 0.2, 0.1], [0.0, -0.2, -0.1]]
    tri[0, axis] = 1.6 * sign  # outside this plane only
    pos, bary, src = clip_triangles_homogeneous(tri[None])
    assert len(src) == 2
    ref = sh_oracle(tri)
    assert ref.shape[0] == 4
    assert fan_area(pos) == pytest.approx(ndc_area(ref), rel=1e-5)
    assert np.abs(pos.reshape(-1, 4)[:, axis]).max() <= 1.0 + 1e-6


def test_trivial_accept_and_reject_by_outcodes():
    inside = np.array([[[0, 0, 0, 1], [0.5, 0, 0, 1], [0, 0.5, 0, 1]]], np.float32)
    pos, bary, src = clip_triangles_homogeneous(inside)
    np.testing.assert_array_equal(pos[0], inside[0])  # untouched
    np.testing.assert_array_equal(bary[0], np.eye(3))
    beyond = inside.copy()
    beyond[..., 0] += 3.0  # all three right of x = w: AND of outcodes != 0
    assert len(clip_triangles_homogeneous(beyond)[2]) == 0
    behind = inside.copy()
    behind[..., 3] = -1.0  # behind the eye: z = 0 > -w fails... all outside near (z < -w)
    behind[..., 2] = 2.0
    assert len(clip_triangles_homogeneous(behind)[2]) == 0


def test_2d_clip_matches_shapely():
    """With w = 1 and z = 0 the clip is a 2-D polygon intersection with the square."""
    rng = np.random.default_rng(2)
    square = box(-1, -1, 1, 1)
    n = 200
    tris = np.zeros((n, 3, 4), np.float32)
    tris[..., :2] = rng.uniform(-2.5, 2.5, (n, 3, 2))
    tris[..., 3] = 1.0
    pos, bary, src = clip_triangles_homogeneous(tris)
    for t in range(n):
        ref = Polygon(tris[t, :, :2]).intersection(square)
        mine = [Polygon(p[:, :2]) for p in pos[src == t]]
        if ref.area < 1e-9:
            assert sum(m.area for m in mine) < 1e-6
            continue
        union = shapely.union_all(mine)
        assert union.area == pytest.approx(ref.area, rel=1e-4)
        assert union.symmetric_difference(ref).area < 1e-6 + 1e-4 * ref.area  # float32 vs float64


def test_line_clippers_agree_with_each_other_and_shapely():
    rng = np.random.default_rng(3)
    rect = (0.0, 0.0, 10.0, 6.0)
    seg = rng.uniform(-6, 16, (2000, 4)).astype(np.float32)
    seg[:50, 1] = seg[:50, 3]  # horizontal
    seg[50:100, 0] = seg[50:100, 2]  # vertical
    cs, vis_cs = clip_segments_2d(seg, rect, "cohen_sutherland")
    lb, vis_lb = clip_segments_2d(seg, rect, "liang_barsky")
    win = box(*rect)
    disagree = 0
    for i in range(len(seg)):
        ref = LineString([seg[i, :2], seg[i, 2:]]).intersection(win)
        ref_len = ref.length if not ref.is_empty else 0.0
        if vis_cs[i] != vis_lb[i]:
            disagree += 1
            continue
        if not vis_cs[i]:
            assert ref_len < 1e-3
            continue
        # same endpoints in the same orientation
        np.testing.assert_allclose(cs[i], lb[i], atol=2e-4)
        assert np.hypot(*(lb[i, 2:] - lb[i, :2])) == pytest.approx(ref_len, abs=2e-4)
    assert disagree <= 2  # only grazing corner cases may differ by rounding
    assert vis_lb.sum() > 300 and (~vis_lb).sum() > 300
