"""Two-part mapping (planar, cylindrical, spherical, box): known points map to the expected
(u, v), the device functions equal the NumPy ones, the mappings reproduce the primitives'
own uvs; tangents from uvs."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from render import primitives as P
from render import textures as T
from render.raster._texture import MAP_BOX, MAP_CYLINDRICAL, MAP_PLANAR, MAP_SPHERICAL, map_uv

MODES = {"planar": MAP_PLANAR, "cylindrical": MAP_CYLINDRICAL, "spherical": MAP_SPHERICAL,
         "box": MAP_BOX}


@wp.kernel
def _map_kernel(mode: int, q: wp.array[wp.vec3], n: wp.array[wp.vec3], scale: float,
                out: wp.array[wp.vec2]):
    i = wp.tid()
    out[i] = map_uv(mode, q[i], n[i], scale)


def _device_map(device, mode, q, n, scale=1.0):
    out = wp.zeros(len(q), dtype=wp.vec2, device=device)
    wp.launch(_map_kernel, dim=len(q), inputs=[int(MODES[mode]),
                                               wp.array(np.asarray(q, np.float32), dtype=wp.vec3,
                                                        device=device),
                                               wp.array(np.asarray(n, np.float32), dtype=wp.vec3,
                                                        device=device), float(scale)],
              outputs=[out], device=device)
    return out.numpy()


def test_cylinder_known_points():
    q = [[1, 0, 0], [0, 0, -1], [-1, 0, 0], [0, 0, 1], [2, 0.25, 0], [0, -0.5, -3]]
    uv = T.cylindrical_uv(q)
    np.testing.assert_allclose(uv, [[0, 0.5], [0.25, 0.5], [0.5, 0.5], [0.75, 0.5],
                                    [0, 0.25], [0.25, 1.0]], atol=1e-6)
    # the radius does not matter (projection from the axis), scale stretches v
    np.testing.assert_allclose(T.cylindrical_uv([[3, 0.1, 0]], scale=2.0), [[0, 0.3]],
                               atol=1e-6)


def test_sphere_known_points():
    s = np.sqrt(0.5)
    q = [[0, 1, 0], [0, -1, 0], [1, 0, 0], [0, 0, -1], [-s, s, 0], [0, -s, s]]
    uv = T.spherical_uv(q)
    np.testing.assert_allclose(uv[:, 1], [0, 1, 0.5, 0.5, 0.25, 0.75], atol=1e-6)
    np.testing.assert_allclose(uv[2:, 0], [0, 0.25, 0.5, 0.75], atol=1e-6)
    # through the centre: every point on a ray maps to the same (u, v)
    np.testing.assert_allclose(T.spherical_uv([[0.2, 0.3, -0.4], [2, 3, -4]], center=(0, 0, 0))[0],
                               T.spherical_uv([[2, 3, -4]])[0], atol=1e-6)


def test_box_and_planar_known_points():
    q = [[0.5, 0.2, -0.1], [-0.5, 0.2, -0.1], [0.1, 0.5, 0.3], [0.3, -0.1, 0.5]]
    n = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1]]
    uv = T.box_uv(q, n)
    # +-x faces span (y, z), y faces span (z, x), z faces span (x, y)
    np.testing.assert_allclose(uv, [[0.7, 0.6], [0.7, 0.6], [0.8, 0.4], [0.8, 0.6]],
                               atol=1e-6)
    np.testing.assert_allclose(T.planar_uv([[0.25, 7.0, -0.25]], scale=2.0), [[1.0, 1.0]])
    np.testing.assert_allclose(T.planar_uv([[1.0, 0, 1.0]], center=(1.0, 0, 1.0)), [[0.5, 0.5]])


@pytest.mark.parametrize("mode", list(MODES))
def test_device_mapping_equals_numpy(device, mode):
    rng = np.random.default_rng(2)
    q = rng.normal(size=(300, 3))
    n = rng.normal(size=(300, 3))
    want = T.map_uvs(mode, q, n, scale=1.7) if mode != "spherical" else T.spherical_uv(q)
    got = _device_map(device, mode, q, n, scale=1.7)
    du = np.abs(got[:, 0] - want[:, 0])
    du = np.minimum(du, 1 - du) if mode in ("cylindrical", "spherical") else du  # seam
    assert du.max() < 1e-5 and np.abs(got[:, 1] - want[:, 1]).max() < 1e-5


def test_mappings_reproduce_the_primitives_uvs():
    sph = P.sphere(1.0, segments=16, rings=8)
    uv = T.spherical_uv(sph.points)
    inner = (sph.uvs[:, 1] > 1e-6) & (sph.uvs[:, 1] < 1 - 1e-6) & (sph.uvs[:, 0] < 1 - 1e-6)
    np.testing.assert_allclose(uv[inner], sph.uvs[inner], atol=1e-5)
    cyl = P.cylinder(0.5, 1.0, segments=16, caps=False)
    uv = T.cylindrical_uv(cyl.points)
    side = cyl.uvs[:, 0] < 1 - 1e-6
    np.testing.assert_allclose(uv[side], cyl.uvs[side], atol=1e-5)
    pl = P.plane(2.0, subdivisions=3)
    np.testing.assert_allclose(T.planar_uv(pl.points, scale=0.5), pl.uvs, atol=1e-6)
    cube = P.cube(1.0, subdivisions=2)
    np.testing.assert_allclose(T.box_uv(cube.points, cube.normals), cube.uvs, atol=1e-6)


def test_tangents_from_uvs():
    pl = P.plane(2.0, subdivisions=2)
    t = T.compute_tangents(pl.points, pl.normals, pl.uvs, pl.indices)
    np.testing.assert_allclose(t, np.tile([1.0, 0.0, 0.0], (len(t), 1)), atol=1e-6)
    sph = P.sphere(1.0, segments=24, rings=12)
    t = T.compute_tangents(sph.points, sph.normals, sph.uvs, sph.indices)
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    assert np.abs(np.sum(t * sph.normals, 1)).max() < 1e-5
    # away from the poles the tangent is dp/du of the parametrisation: (-sin phi, 0, -cos phi)
    phi = 2 * np.pi * sph.uvs[:, 0]
    band = np.abs(sph.points[:, 1]) < 0.8
    want = np.stack([-np.sin(phi), np.zeros_like(phi), -np.cos(phi)], 1)
    assert np.sum(t[band] * want[band], 1).min() > 0.98


def test_map_uvs_errors():
    with pytest.raises(ValueError, match="mapping"):
        T.map_uvs("toroidal", np.zeros((1, 3)))
    with pytest.raises(ValueError, match="normals"):
        T.map_uvs("box", np.zeros((1, 3)))
