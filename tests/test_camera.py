"""Camera matrices: look-at, perspective / orthographic projection, viewport, normal matrix."""

import numpy as np
import pytest

from render.camera import camera_matrices, look_at, normal_matrix, orthographic, perspective, viewport
from render.frame import Camera


def test_look_at_is_a_rigid_motion_to_the_eye():
    eye, target = np.array([1.0, 2.0, 3.0]), np.array([-2.0, 0.5, -1.0])
    v = look_at(eye, target, (0, 1, 0))
    r = v[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(v @ np.r_[eye, 1], [0, 0, 0, 1], atol=1e-12)
    f = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose((v @ np.r_[target, 1])[:3], [0, 0, -np.linalg.norm(target - eye)],
                               atol=1e-12)  # looks down -z
    assert (v @ np.r_[eye + [0, 1, 0], 1])[1] > 0  # up stays up
    with pytest.raises(ValueError):
        look_at(eye, eye, (0, 1, 0))
    with pytest.raises(ValueError):
        look_at(eye, eye + f, f)


def test_perspective_maps_near_and_far_to_ndc_bounds():
    n, f, fov, aspect = 0.5, 40.0, np.deg2rad(60), 1.5
    p = perspective(fov, aspect, n, f)
    for z, ndc in [(-n, -1.0), (-f, 1.0)]:
        c = p @ [0, 0, z, 1]
        assert c[2] / c[3] == pytest.approx(ndc)
    # the top of the frustum at distance d is y = d tan(fov/2)
    d = 7.0
    c = p @ [d * np.tan(fov / 2) * aspect, d * np.tan(fov / 2), -d, 1]
    np.testing.assert_allclose(c[:2] / c[3], [1, 1])
    assert c[3] == pytest.approx(d)  # w = -z_eye (homogeneous w = 1 points)
    with pytest.raises(ValueError):
        perspective(fov, aspect, 0.0, 1.0)


def test_orthographic_and_viewport():
    o = orthographic(4.0, 2.0, 1.0, 11.0)
    np.testing.assert_allclose(o @ [4, 2, -1, 1], [1, 1, -1, 1])
    np.testing.assert_allclose(o @ [-4, -2, -11, 1], [-1, -1, 1, 1])
    vp = viewport(64, 32)
    np.testing.assert_allclose(vp @ [-1, 1, -1, 1], [0, 0, 0, 1])  # top-left, near
    np.testing.assert_allclose(vp @ [1, -1, 1, 1], [64, 32, 1, 1])  # bottom-right, far


def test_normal_matrix_keeps_normals_perpendicular_under_nonuniform_scale():
    rng = np.random.default_rng(0)
    m = np.eye(4)
    m[:3, :3] = np.diag([3.0, 0.5, 1.7]) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
    nm = normal_matrix(m)
    t = rng.normal(size=(50, 3))  # tangents of a surface with normal n
    n = np.array([0.3, -0.5, 0.8])
    t -= np.outer(t @ n, n) / (n @ n)
    nt = nm @ n
    assert np.abs((t @ m[:3, :3].T) @ nt).max() < 1e-10
    assert np.abs((t @ m[:3, :3].T) @ (m[:3, :3] @ n)).max() > 1e-2  # the naive transform fails


def test_camera_matrices_follow_projection_kind():
    v, p = camera_matrices(Camera(projection="orthographic", ortho_height=2.0), 20, 10)
    assert p[3, 3] == 1.0 and p[3, 2] == 0.0
    v, p = camera_matrices(Camera(), 20, 10)
    assert p[3, 2] == -1.0
    assert p[1, 1] / p[0, 0] == pytest.approx(2.0)  # aspect
