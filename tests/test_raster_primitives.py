"""Primitive meshes: closed and outward (divergence-theorem volume = analytic), counter-
clockwise from outside, analytic normals = the normalised gradient of the implicit form,
uvs in [0, 1]; mesh files through PyVista; collider adapter; [[primitives]] errors."""

import numpy as np
import pytest

from render import primitives as P


def volume(m):
    t = m.indices.reshape(-1, 3)
    p = m.points.astype(np.float64)
    return np.einsum("ij,ij->i", p[t[:, 0]], np.cross(p[t[:, 1]], p[t[:, 2]])).sum() / 6.0


def face_agreement(m):
    t = m.indices.reshape(-1, 3)
    p = m.points.astype(np.float64)
    g = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    return np.einsum("ij,ij->i", g, m.normals[t].sum(1))


@pytest.mark.parametrize("make,vol,tol", [
    (lambda: P.sphere(0.7, segments=96, rings=48), 4 / 3 * np.pi * 0.7**3, 2e-3),
    (lambda: P.cube(1.3), 1.3**3, 1e-6),
    (lambda: P.box((-1, 0, 2), (0.5, 0.25, 3.0)), 1.5 * 0.25 * 1.0, 1e-6),
    (lambda: P.cylinder(0.4, 1.2, segments=128), np.pi * 0.4**2 * 1.2, 1e-3),
    (lambda: P.cone(0.5, 0.9, segments=128), np.pi * 0.5**2 * 0.9 / 3, 1e-3),
    (lambda: P.torus(1.0, 0.25, segments=128, sides=64), 2 * np.pi**2 * 1.0 * 0.25**2, 4e-3),
])
def test_closed_outward_counter_clockwise(make, vol, tol):
    m = make()
    assert m.indices.dtype == np.int32 and m.points.dtype == np.float32
    assert volume(m) == pytest.approx(vol, rel=tol)  # > 0: outward, closed
    assert np.all(face_agreement(m) > 0)  # every face CCW from the side its normals face
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-6)
    assert m.uvs.min() >= 0.0 and m.uvs.max() <= 1.0


def numeric_gradient(f, p, h=1e-6):
    g = np.stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)], -1)
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def test_normals_are_gradients_of_the_implicit_forms():
    s = P.sphere(0.8)
    np.testing.assert_allclose(s.normals, s.points / 0.8, atol=1e-6)
    t = P.torus(1.0, 0.3)
    f = lambda p: (np.hypot(p[:, 0], p[:, 2]) - 1.0) ** 2 + p[:, 1] ** 2 - 0.09
    np.testing.assert_allclose(t.normals, numeric_gradient(f, t.points.astype(np.float64)),
                               atol=1e-4)
    c = P.cone(0.5, 1.0, cap=False)
    side = c.points[:, 1] < 0.49  # away from the apex (where the gradient vanishes)
    g = lambda p: p[:, 0] ** 2 + p[:, 2] ** 2 - (0.5 * (0.5 - p[:, 1])) ** 2
    np.testing.assert_allclose(c.normals[side],
                               numeric_gradient(g, c.points[side].astype(np.float64)), atol=1e-4)


def test_plane_faces_up_and_transformed_keeps_orientation():
    p = P.plane((2.0, 3.0), subdivisions=3, y=0.5)
    assert np.all(p.normals == [0, 1, 0]) and np.allclose(p.points[:, 1], 0.5)
    assert p.triangle_count == 18
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    s = P.sphere(1.0).transformed(mirror)
    assert volume(s) > 0 and np.all(face_agreement(s) > 0)


def test_read_mesh_roundtrip(tmp_path):
    import pyvista as pv

    src = P.torus(1.0, 0.3, segments=24, sides=12)
    faces = np.c_[np.full(src.triangle_count, 3), src.indices.reshape(-1, 3)].ravel()
    poly = pv.PolyData(src.points.astype(np.float64), faces)
    for ext in ("ply", "stl", "vtk"):
        path = tmp_path / f"t.{ext}"
        poly.save(str(path))
        m = P.read_mesh(path)
        assert m.triangle_count == src.triangle_count
        assert volume(m) == pytest.approx(volume(src), rel=1e-4)
        assert np.all(face_agreement(m) > 0)  # file normals or PyVista's agree with winding
    with pytest.raises(FileNotFoundError):
        P.read_mesh(tmp_path / "missing.obj")


def test_mesh_drawable_and_collider_meshes(device):
    from render.adapters.core import collider_mesh
    from sim.core.visuals import ColliderVisual

    d = P.mesh_drawable("s", P.sphere(), device=device, with_normals=False)
    assert d.normals is None and d.indices.shape[0] % 3 == 0
    g = collider_mesh(ColliderVisual("g", "ground", 0.25, (0, 0, 0), 1.0, (0, 0, 0), (1, 1, 1)))
    assert np.allclose(g.points[:, 1], 0.25) and np.all(g.normals[:, 1] == 1)
    s = collider_mesh(ColliderVisual("s", "sphere", 0, (1, 2, 3), 0.5, (0, 0, 0), (1, 1, 1)))
    np.testing.assert_allclose(np.linalg.norm(s.points - [1, 2, 3], axis=1), 0.5, atol=1e-6)
    b = collider_mesh(ColliderVisual("b", "box", 0, (0, 0, 0), 1, (0, 0, 0), (1, 2, 3)))
    assert volume(b) == pytest.approx(6.0)


def test_primitives_section_errors_name_the_key(tmp_path):
    import render

    scene = tmp_path / "s.toml"
    scene.write_text('version = 1\nname = "s"\n[[primitives]]\nshape = "file"\n'
                     'file = "nope.obj"\n')
    with pytest.raises(render.SceneError, match=r"primitives\[0\]\.file"):
        render.load(str(scene), device="cpu")
    scene.write_text('version = 1\nname = "s"\n[[primitives]]\nshape = "dodecahedron"\n')
    with pytest.raises(render.SceneError, match="primitives"):
        render.load(str(scene), device="cpu")
