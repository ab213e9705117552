"""The engine's normals module: face normals by cross product, smooth vertex normals by
averaging adjacent faces (CSR gather, deterministic)."""

import numpy as np
import pytest
import warp as wp

from sim.springs import NormalWeighting, VertexNormals, face_normals, vertex_normals


def uv_sphere(radius, n_lat, n_lon, center=(0.0, 0.0, 0.0)):
    """Latitude/longitude sphere with pole vertices; counter-clockwise seen from outside."""
    th = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.cos(T), -np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    pts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * radius + np.asarray(center)
    top, bot = 0, len(pts) - 1

    def rv(i, j):
        return 1 + i * n_lon + (j % n_lon)

    tris = []
    for j in range(n_lon):
        tris.append((top, rv(0, j), rv(0, j + 1)))
        tris.append((bot, rv(n_lat - 2, j + 1), rv(n_lat - 2, j)))
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = rv(i, j), rv(i, j + 1), rv(i + 1, j), rv(i + 1, j + 1)
            tris += [(a, c, b), (b, c, d)]
    return pts.astype(np.float32), np.asarray(tris, np.int32)


def numpy_vertex_normals(pts, tris, area=False):
    fn = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    if not area:
        fn = fn / np.linalg.norm(fn, axis=1, keepdims=True)
    acc = np.zeros_like(pts, dtype=np.float64)
    for k in range(3):
        np.add.at(acc, tris[:, k], fn)
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


def test_face_normals_cross_product(device):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(30, 3)).astype(np.float32)
    tris = rng.integers(0, 30, size=(40, 3)).astype(np.int32)
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2])
                & (tris[:, 0] != tris[:, 2])]
    p = wp.array(pts, dtype=wp.vec3, device=device)
    i = wp.array(tris.reshape(-1), dtype=wp.int32, device=device)
    out = wp.zeros(len(tris), dtype=wp.vec3, device=device)
    face_normals(p, i, out, normalize=False)
    ref = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-5)
    face_normals(p, i, out)
    np.testing.assert_allclose(np.linalg.norm(out.numpy(), axis=1), 1.0, atol=1e-6)
    # counter-clockwise in the xy plane faces +z
    q = wp.array(np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0]], np.float32), dtype=wp.vec3,
                 device=device)
    o = wp.zeros(1, dtype=wp.vec3, device=device)
    face_normals(q, wp.array([0, 1, 2], dtype=wp.int32, device=device), o)
    np.testing.assert_allclose(o.numpy()[0], [0, 0, 1], atol=1e-7)


@pytest.mark.parametrize("weighting", ["uniform", "area"])
def test_sphere_vertex_normals_match_gradient(device, weighting):
    center = np.array([0.3, -0.2, 1.0])
    pts, tris = uv_sphere(2.0, 48, 96, center)
    p = wp.array(pts, dtype=wp.vec3, device=device)
    vn = VertexNormals(tris, len(pts), device=device, weighting=weighting)
    out = vn.compute(p, vn.allocate()).numpy()
    # implicit form f = |x - c|^2 - r^2: grad f / |grad f| = (x - c) / |x - c|
    g = pts - center
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(out * g, axis=1), -1, 1)))
    assert ang.max() < 1.0, ang.max()  # grid spacing is 3.75 deg
    np.testing.assert_allclose(out, numpy_vertex_normals(pts, tris, weighting == "area"),
                               atol=2e-6)
    # a coarse sphere is visibly worse: the test can fail
    pts_c, tris_c = uv_sphere(2.0, 6, 8, center)
    out_c = vertex_normals(wp.array(pts_c, dtype=wp.vec3, device=device), tris_c).numpy()
    gc = (pts_c - center) / np.linalg.norm(pts_c - center, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.sum(out_c * gc, 1), -1, 1))).max() > ang.max()


def test_vertex_normals_deterministic_and_isolated(device):
    pts, tris = uv_sphere(1.0, 12, 16)
    pts = np.concatenate([pts, [[5.0, 5.0, 5.0]]]).astype(np.float32)  # unreferenced vertex
    rng = np.random.default_rng(0)
    tris = tris[rng.permutation(len(tris))]
    p = wp.array(pts + rng.normal(scale=0.01, size=pts.shape).astype(np.float32), dtype=wp.vec3,
                 device=device)
    vn = VertexNormals(wp.array(tris.reshape(-1), dtype=wp.int32, device=device), len(pts))
    a = vn.compute(p, vn.allocate()).numpy()
    b = vn.compute(p, vn.allocate()).numpy()
    assert np.array_equal(a, b)
    np.testing.assert_array_equal(a[-1], 0.0)
    assert vn.weighting == NormalWeighting.UNIFORM


def test_bad_indices_raise():
    with pytest.raises(ValueError, match="multiple of 3"):
        VertexNormals(np.array([0, 1]), 3, device="cpu")
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        VertexNormals(np.array([0, 1, 3]), 3, device="cpu")
