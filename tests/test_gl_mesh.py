"""GL renderer, mesh path: pixel probes of flat / Gouraud / Phong / unlit shading, blending,
back-face culling, instancing and derived normals (NumPy / analytic oracles)."""

from __future__ import annotations

import numpy as np
import pytest

from render import primitives
from render.frame import Camera, Frame, Light, LightKind, Material, Shading
from render.gl import GLRenderer, create_context

W, H = 64, 48


@pytest.fixture(scope="module")
def gl_ctx():
    return create_context()


def mesh_frame(mesh, mat, lights, *, eye=(0, 0, 4), target=(0, 0, 0), background=(0, 0, 0)):
    mat.name = "m"
    return Frame(0, 0.0, Camera(eye=eye, target=target), lights, {"m": mat}, meshes=[mesh],
                 background=background)


HEADLIGHT = Light(kind=LightKind.DIRECTIONAL, direction=(0, 0, -1), ambient=(0.2, 0.2, 0.2),
                  diffuse=(0.5, 0.5, 0.5), specular=(0.4, 0.4, 0.4))


@pytest.mark.parametrize("shading", [Shading.PHONG, Shading.GOURAUD])
def test_sphere_centre_headlight(gl_ctx, shading):
    """At the sphere's centre n ~ l = v: emission + ka La + kd Ld + ks Ls (faceting error
    of a 64 x 32 sphere is < 1e-3 in n)."""
    m = primitives.mesh_drawable("s", primitives.sphere(0.8, segments=64, rings=32), material="m")
    mat = Material(ka=(0.1, 0.1, 0.1), kd=(0.6, 0.5, 0.4), ks=(0.3, 0.2, 0.1), shininess=4,
                   emission=(0.05, 0, 0), shading=shading)
    img = GLRenderer(W + 1, H + 1, ctx=gl_ctx).render_linear(mesh_frame(m, mat, [HEADLIGHT]))
    want = np.array([0.05, 0, 0]) + 0.02 + np.array([0.6, 0.5, 0.4]) * 0.5 + np.array(mat.ks) * 0.4
    assert img[H // 2, W // 2, :3] == pytest.approx(want, abs=4e-3)


def test_flat_cube_faces_match_lambert(gl_ctx):
    """Flat shading, directional light, no specular: every visible face has the single color
    ka La + kd Ld max(n.l, 0) of its face normal, and nothing else appears."""
    m = primitives.mesh_drawable("c", primitives.cube(1.0), material="m")
    light = Light(kind=LightKind.DIRECTIONAL, direction=(-0.3, -1.0, -0.5),
                  ambient=(0.1, 0.1, 0.1), diffuse=(1, 1, 1))
    mat = Material(ka=(1, 1, 1), kd=(0.7, 0.7, 0.7), ks=(0, 0, 0), shading=Shading.FLAT)
    fr = mesh_frame(m, mat, [light], eye=(2.5, 2.0, 3.0))
    img = GLRenderer(W, H, ctx=gl_ctx).render_linear(fr)[..., 0]
    l = -np.array(light.direction) / np.linalg.norm(light.direction)
    faces = {(1, 0, 0), (0, 1, 0), (0, 0, 1)}  # visible from the eye's octant
    want = sorted(0.1 + 0.7 * max(np.dot(n, l), 0.0) for n in faces)
    got = np.unique(np.round(img[img > 0], 5))
    assert len(got) == 3
    assert got == pytest.approx(want, abs=1e-4)


def test_unlit_is_base_plus_emission(gl_ctx):
    m = primitives.mesh_drawable("q", primitives.sphere(0.8), material="m")
    mat = Material(kd=(0.3, 0.2, 0.1), emission=(0.1, 0.1, 0.1), shading=Shading.UNLIT)
    img = GLRenderer(W, H, ctx=gl_ctx).render_linear(mesh_frame(m, mat, [HEADLIGHT]))
    assert img[H // 2, W // 2, :3] == pytest.approx([0.4, 0.3, 0.2], abs=1e-6)
    assert img[0, 0, :3] == pytest.approx([0, 0, 0], abs=1e-7)


def _quad_facing(z_sign: float):
    """A 2 x 2 quad in the z = 0 plane whose front face (counter-clockwise) faces +z or -z."""
    p = primitives.plane(2.0)  # y-up plane: rotate it to face the camera
    rot = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], np.float32)
    if z_sign < 0:
        rot = np.diag([1, -1, -1, 1]).astype(np.float32) @ rot
    return p, rot


def test_alpha_blend_over(gl_ctx):
    """SRC_ALPHA / ONE_MINUS_SRC_ALPHA of unlit red at alpha 0.25 over blue: (0.25, 0, 0.75)."""
    p, rot = _quad_facing(+1)
    m = primitives.mesh_drawable("q", p, material="m", world=rot)
    mat = Material(kd=(1, 0, 0), emission=(0, 0, 0), shading=Shading.UNLIT, alpha=0.25,
                   blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"), cull_backfaces=False)
    img = GLRenderer(W, H, ctx=gl_ctx).render_linear(
        mesh_frame(m, mat, [], background=(0, 0, 1)))
    assert img[H // 2, W // 2, :3] == pytest.approx([0.25, 0, 0.75], abs=1e-6)
    mat.blend, mat.blend_equation = ("ONE", "ONE"), "add"
    img = GLRenderer(W, H, ctx=gl_ctx).render_linear(mesh_frame(m, mat, [], background=(0, 0, 1)))
    assert img[H // 2, W // 2, :3] == pytest.approx([1, 0, 1], abs=1e-6)


def test_backface_culling(gl_ctx):
    p, rot = _quad_facing(-1)  # faces away from the camera
    m = primitives.mesh_drawable("q", p, material="m", world=rot)
    mat = Material(kd=(1, 1, 1), shading=Shading.UNLIT, cull_backfaces=True)
    r = GLRenderer(W, H, ctx=gl_ctx)
    assert r.render_linear(mesh_frame(m, mat, []))[H // 2, W // 2, 0] == 0.0
    mat.cull_backfaces = False
    assert r.render_linear(mesh_frame(m, mat, []))[H // 2, W // 2, 0] == pytest.approx(1.0)


def test_instances_draw_every_copy(gl_ctx):
    inst = np.stack([np.eye(4, dtype=np.float32)] * 2)
    inst[0, 0, 3], inst[1, 0, 3] = -1.0, 1.0  # x translations (row-major, column vectors)
    m = primitives.mesh_drawable("s", primitives.sphere(0.4), material="m", instances=inst)
    mat = Material(kd=(1, 1, 1), shading=Shading.UNLIT)
    img = GLRenderer(W, H, ctx=gl_ctx).render_linear(mesh_frame(m, mat, []))[..., 0]
    row = img[H // 2]
    assert row[W // 2] == 0.0  # the gap between the copies
    assert row[: W // 2].max() == pytest.approx(1.0) and row[W // 2:].max() == pytest.approx(1.0)


def test_derived_normals_match_analytic(gl_ctx):
    """A mesh without normals gets area-weighted vertex normals; on a fine sphere they are
    close to the analytic ones, so the images agree."""
    sph = primitives.sphere(0.8, segments=48, rings=24)
    mat = Material(kd=(0.7, 0.6, 0.5), ks=(0, 0, 0), shading=Shading.PHONG)
    light = Light(kind=LightKind.POINT, position=(2, 2, 3))
    r = GLRenderer(W, H, ctx=gl_ctx)
    a = r.render_linear(mesh_frame(primitives.mesh_drawable("a", sph, material="m"), mat, [light]))
    b = r.render_linear(mesh_frame(primitives.mesh_drawable("b", sph, material="m",
                                                            with_normals=False), mat, [light]))
    assert np.abs(a - b).max() < 0.02
    assert a[..., 0].max() > 0.3
