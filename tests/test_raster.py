"""Software rasterizer: analytic pixel probes (Phong / Blinn-Phong, attenuation, spot
falloff), exact coverage of shared edges, z-buffer vs painter, interpenetration, the depth
stage shared with points and lines, instancing, engine normals, golden gallery images."""

import numpy as np
import pytest
import warp as wp

from render import primitives as P
from render.frame import (Camera, Frame, Light, LightKind, LineSetDrawable, Material,
                          MeshDrawable, PointSetDrawable, Reflection, Shading)
from render.raster import Rasterizer

W, H = 48, 32


def ortho_camera(w=W, h=H):
    """1 world unit = 1 pixel; world (x, y) -> window (x + w/2, h/2 - y)."""
    return Camera(eye=(0.0, 0.0, 10.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                  near=1.0, far=20.0, projection="orthographic", ortho_height=float(h))


def mesh(points, indices, material="m", normals=None, colors=None, world=None, instances=None,
         device="cpu"):
    arr = lambda a, dt: None if a is None else wp.array(np.asarray(a, np.float32), dtype=dt,
                                                        device=device)
    return MeshDrawable("m", arr(points, wp.vec3),
                        wp.array(np.asarray(indices, np.int32).ravel(), dtype=wp.int32,
                                 device=device),
                        normals=arr(normals, wp.vec3), colors=arr(colors, wp.vec3),
                        world=np.eye(4, dtype=np.float32) if world is None else world,
                        instances=arr(instances, wp.mat44), material=material)


def frame_of(meshes, materials, lights=(), camera=None, points=(), lines=(), **kw):
    return Frame(0, 0.0, camera or ortho_camera(), list(lights), materials, meshes=list(meshes),
                 points=list(points), lines=list(lines), background=(0.0, 0.0, 0.0),
                 device="cpu", **kw)


def linear(r: Rasterizer, frame) -> np.ndarray:
    r.draw(frame)
    return r.fb.color.numpy()


# -- NumPy lighting oracle (the lecture notes' model) --------------------------------------
def np_shade(p, n, v, lights, m: Material):
    p, n, v = (np.asarray(a, np.float64) for a in (p, n, v))
    c = np.broadcast_to(np.asarray(m.emission, np.float64), p.shape).copy()
    ka, kd, ks = (np.asarray(a, np.float64) for a in (m.ka, m.kd, m.ks))
    dot = lambda a, b: np.sum(a * b, axis=-1, keepdims=True)
    for li in lights:
        c += ka * np.asarray(li.ambient)
        if li.kind == LightKind.AMBIENT:
            continue
        d = np.asarray(li.direction, np.float64)
        d = d / np.linalg.norm(d)
        if li.kind == LightKind.DIRECTIONAL:
            l = np.broadcast_to(-d, p.shape)
            att = spot = 1.0
        else:
            lv = np.asarray(li.position) - p
            dist = np.linalg.norm(lv, axis=-1, keepdims=True)
            l = lv / dist
            a, b, cq = li.attenuation
            att = 1.0 / (a + b * dist + cq * dist**2)
            spot = 1.0
            if li.kind == LightKind.SPOT:
                cs = dot(-l, d)
                spot = np.where(cs < np.cos(li.spot_cutoff), 0.0,
                                np.maximum(cs, 0) ** li.spot_exponent)
        ndl = dot(n, l)
        diff = kd * np.asarray(li.diffuse) * np.maximum(ndl, 0)
        if m.reflection == Reflection.BLINN_PHONG:
            h = (l + v) / np.linalg.norm(l + v, axis=-1, keepdims=True)
            sf = np.maximum(dot(n, h), 0) ** m.shininess
        else:
            r = 2 * ndl * n - l
            sf = np.maximum(dot(r, v), 0) ** m.shininess
        sf = np.where(ndl > 0, sf, 0.0)
        c += (diff + ks * np.asarray(li.specular) * sf) * att * spot
    return c


LIGHTS = [
    Light(LightKind.AMBIENT, ambient=(0.2, 0.15, 0.1)),
    Light(LightKind.DIRECTIONAL, direction=(0.3, -0.5, -1.0), diffuse=(0.3, 0.3, 0.35),
          specular=(0.2, 0.2, 0.2)),
    Light(LightKind.POINT, position=(-10.0, 6.0, 12.0), diffuse=(0.9, 0.8, 0.7),
          specular=(1.0, 1.0, 1.0), attenuation=(0.5, 0.02, 0.002)),
    Light(LightKind.SPOT, position=(8.0, -3.0, 9.0), direction=(-0.1, 0.05, -1.0),
          diffuse=(0.6, 0.9, 0.6), specular=(0.5, 0.5, 0.5), attenuation=(1.0, 0.01, 0.0),
          spot_cutoff=np.deg2rad(25.0), spot_exponent=5.0),
]


def wall(w=W, h=H, sub=4):
    """A plane covering the view, facing the camera (+z)."""
    m = P.plane((w + 4.0, h + 4.0), subdivisions=sub)
    rot = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], np.float64)
    return m.transformed(rot)  # y-up plane -> facing +z


@pytest.mark.parametrize("reflection", [Reflection.PHONG, Reflection.BLINN_PHONG])
def test_lit_plane_matches_numpy_formula(reflection):
    mat = Material("m", ka=(0.3, 0.3, 0.3), kd=(0.7, 0.5, 0.4), ks=(0.5, 0.5, 0.5),
                   shininess=12.0, emission=(0.02, 0.01, 0.0), shading=Shading.PHONG,
                   reflection=reflection)
    wm = wall()
    img = linear(Rasterizer(W, H), frame_of([mesh(wm.points, wm.indices, normals=wm.normals)],
                                             {"m": mat}, LIGHTS))
    ys, xs = np.mgrid[0:H, 0:W]
    p = np.stack([xs + 0.5 - W / 2, H / 2 - (ys + 0.5), np.zeros_like(xs, float)], -1)
    n = np.broadcast_to([0.0, 0.0, 1.0], p.shape)
    v = np.broadcast_to([0.0, 0.0, 1.0], p.shape)  # orthographic: v = -view direction
    ref = np_shade(p, n, v, LIGHTS, mat)
    np.testing.assert_allclose(img[..., :3], ref, atol=2e-5, rtol=1e-4)
    spot = np_shade(p, n, v, LIGHTS[3:], mat) - np.asarray(mat.emission)
    lit = spot.sum(-1)  # the spot's cone edge falls inside the image
    assert (lit > 0.05).sum() > 20 and (lit < 1e-12).sum() > 20


def test_perspective_correct_interpolation_matches_ray_cast():
    """With a perspective camera the fragment's world position (and so its lighting) must be
    the ray/plane intersection: only perspective-correct interpolation gives that."""
    cam = Camera(eye=(2.0, 3.0, 9.0), target=(0.0, 0.0, 0.0), fov_y=np.deg2rad(50), near=0.5,
                 far=50.0)
    mat = Material("m", ka=(0.2,) * 3, kd=(0.6, 0.6, 0.6), ks=(0.8,) * 3, shininess=40.0,
                   shading=Shading.PHONG, reflection=Reflection.BLINN_PHONG)
    # a big floor of only two triangles: affine interpolation would be far off
    floor = P.plane(30.0, subdivisions=1)
    lights = [Light(LightKind.POINT, position=(1.0, 2.0, 1.0), attenuation=(0.2, 0.1, 0.1))]
    r = Rasterizer(W, H)
    img = linear(r, frame_of([mesh(floor.points, floor.indices, normals=floor.normals)],
                             {"m": mat}, lights, camera=cam))
    from render.camera import camera_matrices

    view, proj = camera_matrices(cam, W, H)
    inv = np.linalg.inv(proj @ view)
    ys, xs = np.mgrid[0:H, 0:W]
    ndc = np.stack([2 * (xs + 0.5) / W - 1, 1 - 2 * (ys + 0.5) / H], -1)
    far = np.concatenate([ndc, np.ones_like(ndc[..., :1]), np.ones_like(ndc[..., :1])], -1) @ inv.T
    far = far[..., :3] / far[..., 3:]
    eye = np.asarray(cam.eye)
    d = far - eye
    t = -eye[1] / d[..., 1]
    hit = (t > 0)
    p = eye + t[..., None] * d
    v = (eye - p) / np.linalg.norm(eye - p, axis=-1, keepdims=True)
    ref = np_shade(p, np.broadcast_to([0, 1.0, 0], p.shape), v, lights, mat)
    inside = hit & (np.abs(p[..., 0]) < 14) & (np.abs(p[..., 2]) < 14)
    assert inside.sum() > 0.4 * W * H
    err = np.abs(img[..., :3] - ref)[inside]
    assert np.quantile(err, 0.999) < 2e-3 and err.mean() < 2e-4


def test_flat_and_gouraud_shading():
    tri = np.array([[-14.0, -10.0, 0.0], [16.0, -8.0, 0.0], [-2.0, 13.0, 0.0]])
    nrm = np.array([[0.3, 0.0, 0.95], [-0.2, 0.3, 0.93], [0.0, -0.4, 0.92]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lights = LIGHTS[:3]
    base = dict(ka=(0.3,) * 3, kd=(0.6, 0.5, 0.4), ks=(0.4,) * 3, shininess=8.0)
    flat = Material("f", shading=Shading.FLAT, **base)
    gour = Material("g", shading=Shading.GOURAUD, **base)
    img_f = linear(Rasterizer(W, H), frame_of([mesh(tri, [0, 1, 2], "f", normals=nrm)],
                                               {"f": flat}, lights))
    img_g = linear(Rasterizer(W, H), frame_of([mesh(tri, [0, 1, 2], "g", normals=nrm)],
                                               {"g": gour}, lights))
    covered = img_f[..., :3].sum(-1) > 0
    assert covered.sum() > 200
    v = np.array([0.0, 0.0, 1.0])
    ref_f = np_shade(tri.mean(0), np.array([0, 0, 1.0]), v, lights, flat)  # one shade
    np.testing.assert_allclose(img_f[covered][:, :3], np.broadcast_to(ref_f, (covered.sum(), 3)),
                               atol=2e-5)
    # Gouraud: lit at the vertices, colours interpolated (ortho: affine in the window)
    vc = np_shade(tri, nrm, np.broadcast_to(v, tri.shape), lights, gour)
    ys, xs = np.mgrid[0:H, 0:W]
    q = np.stack([xs + 0.5 - W / 2, H / 2 - (ys + 0.5)], -1)[covered]
    a, b, c = tri[:, :2]
    m = np.array([b - a, c - a]).T
    l12 = np.linalg.solve(m, (q - a).T).T
    lam = np.c_[1 - l12.sum(1), l12]
    np.testing.assert_allclose(img_g[covered][:, :3], lam @ vc, atol=5e-5)
    assert np.ptp(img_g[covered][:, 0]) > 0.05  # really varies across the face


def count_material():
    """Additive, unlit: each fragment adds 1/8 to red, so red * 8 counts fragments."""
    return {"c": Material("c", kd=(0.125, 0.0, 0.0), ka=(0, 0, 0), ks=(0, 0, 0),
                          shading=Shading.UNLIT, blend=("ONE", "ONE"), cull_backfaces=False)}


def fragment_count(tris_world, w=W, h=H):
    pts = np.asarray(tris_world, np.float64).reshape(-1, 3)
    img = linear(Rasterizer(w, h), frame_of([mesh(pts, np.arange(len(pts)), "c")],
                                             count_material(), camera=ortho_camera(w, h)))
    return np.rint(img[..., 0] * 8).astype(int)


@pytest.mark.parametrize("jitter", [0.0, 0.37])
def test_shared_edges_cover_every_pixel_exactly_once(jitter):
    """A triangulated grid whose vertices sit on pixel centres (jitter 0: every interior
    edge passes through samples) or are randomly moved: each pixel centre inside the grid
    is covered exactly once, every one outside never. Mixed windings (two-sided) too."""
    rng = np.random.default_rng(5)
    nx, ny = 9, 6
    gx = np.linspace(-20.0, 20.0, nx + 1)  # outer boundary on pixel edges: no ties there
    gy = np.linspace(-12.0, 12.0, ny + 1)
    X, Y = np.meshgrid(gx, gy)
    inner = (slice(1, -1), slice(1, -1))
    X[inner] += 0.5 + rng.uniform(-jitter, jitter, X[inner].shape) * 4
    Y[inner] += 0.5 + rng.uniform(-jitter, jitter, Y[inner].shape) * 4
    V = np.stack([X, Y, np.zeros_like(X)], -1)
    tris = []
    for j in range(ny):
        for i in range(nx):
            a, b, c, d = V[j, i], V[j, i + 1], V[j + 1, i], V[j + 1, i + 1]
            if (i + j) % 2:
                tris += [[a, b, d], [a, d, c]]
            else:
                tris += [[a, c, b], [b, c, d]]  # other winding and diagonal
    count = fragment_count(tris)
    ys, xs = np.mgrid[0:H, 0:W]
    wx, wy = xs + 0.5 - W / 2, H / 2 - (ys + 0.5)
    inside = (wx > -20) & (wx < 20) & (wy > -12) & (wy < 12)
    assert set(np.unique(count[inside])) == {1}
    assert not count[~inside].any()


def test_fan_and_diagonal_ties_exactly_once():
    """Thin triangles fanned around a pixel centre, with edges through many samples."""
    c = np.array([0.5, 0.5, 0.0])
    ang = np.linspace(0, 2 * np.pi, 25)[:-1]
    ring = np.stack([15 * np.cos(ang), 15 * np.sin(ang), 0 * ang], 1)
    ring = np.round(ring) + [0.5, 0.5, 0.0]  # ring vertices on pixel centres too
    tris = [[c, ring[k], ring[(k + 1) % 24]] for k in range(24)]
    count = fragment_count(tris)
    ring2 = ring[:, :2] + [W / 2, H / 2]
    ring2[:, 1] = H - ring2[:, 1]
    from render.raster.raster2d import polygon_mask

    hull = polygon_mask(ring2, W, H)
    assert count.max() == 1
    # interior pixels (away from the outer boundary, where ties follow the fill rule)
    from render.raster.raster2d import inside

    ys, xs = np.mgrid[0:H, 0:W]
    centres = np.stack([xs + 0.5, ys + 0.5], -1).reshape(-1, 2)
    shrink = (ring2 - ring2.mean(0)) * 0.93 + ring2.mean(0)
    core = inside(centres, shrink).reshape(H, W)
    assert np.all(count[core] == 1)
    assert not count[~hull].any()


def test_zbuffer_and_painter_agree_without_cycles():
    rng = np.random.default_rng(7)
    tris, cols = [], []
    for k in range(25):
        cxy = rng.uniform([-20, -12], [20, 12])
        z = -k * 0.3 + rng.uniform(-0.1, 0.1) + 3.0
        pts = cxy + rng.uniform(-13, 13, (3, 2))
        tris.append(np.c_[pts, np.full(3, z)])
        cols.append(np.broadcast_to(rng.uniform(0.1, 1, 3), (3, 3)))
    pts = np.concatenate(tris)
    mats = {"m": Material("m", shading=Shading.UNLIT, cull_backfaces=False, kd=(1, 1, 1))}
    order = rng.permutation(25)  # draw order unrelated to depth
    idx = (order[:, None] * 3 + np.arange(3)).ravel()
    m = mesh(pts, idx, "m", colors=np.concatenate(cols))
    z = Rasterizer(W, H, hidden_surface="zbuffer").render(frame_of([m], mats))
    p = Rasterizer(W, H, hidden_surface="painter").render(frame_of([m], mats))
    assert (z[..., :3].sum(-1) > 0).mean() > 0.5
    np.testing.assert_array_equal(z, p)
    # and painter's follows the frame's setting when the rasterizer leaves it open
    f = frame_of([m], mats, hidden_surface="painter")
    np.testing.assert_array_equal(Rasterizer(W, H).render(f), p)


def test_interpenetrating_triangles_resolve_per_pixel():
    a = np.array([[-20.0, -12.0, -2.0], [20.0, -12.0, 2.0], [0.0, 14.0, 0.0]])  # tilted in z
    b = np.array([[-18.0, 10.0, 0.5], [0.0, -14.0, 0.5], [20.0, 10.0, 0.5]])  # flat, z = 0.5
    mats = {"m": Material("m", shading=Shading.UNLIT, cull_backfaces=False, kd=(1, 1, 1))}
    cols = np.array([[1, 0, 0]] * 3 + [[0, 0, 1]] * 3, float)
    m = mesh(np.vstack([a, b]), np.arange(6), "m", colors=cols)
    img = Rasterizer(W, H).render(frame_of([m], mats))
    ys, xs = np.mgrid[0:H, 0:W]
    wx, wy = xs + 0.5 - W / 2, H / 2 - (ys + 0.5)
    za = -2.0 + (wx + 20) / 40 * 4  # plane of a: z linear in x (the third vertex lies on it)
    # eye at +z: larger world z is nearer; which triangle wins where both cover
    red, blue = img[..., 0] > 128, img[..., 2] > 128
    both = red | blue
    nearer_a = za > 0.5
    sure = both & (np.abs(za - 0.5) > 0.15)
    from render.raster.raster2d import inside

    pa = inside(np.stack([wx, wy], -1).reshape(-1, 2), a[:, :2]).reshape(H, W)
    pb = inside(np.stack([wx, wy], -1).reshape(-1, 2), b[:, :2]).reshape(H, W)
    overlap = sure & pa & pb
    assert overlap.sum() > 100 and (overlap & nearer_a).sum() > 15 and (overlap & ~nearer_a).sum() > 15
    assert np.all(red[overlap] == nearer_a[overlap])
    assert np.all(blue[overlap] == ~nearer_a[overlap])
    # painter's cannot: one triangle wins everywhere it overlaps
    pimg = Rasterizer(W, H, hidden_surface="painter").render(frame_of([m], mats))
    pr = pimg[..., 0] > 128
    assert len(np.unique(pr[overlap])) == 1


def test_depth_functions():
    near = np.array([[-10.0, -10, 1.0], [10, -10, 1.0], [0, 10, 1.0]])
    far = near.copy()
    far[:, 2] = -1.0
    mats = {"m": Material("m", shading=Shading.UNLIT, cull_backfaces=False, kd=(1, 1, 1))}
    cols = np.array([[1, 0, 0]] * 3 + [[0, 0, 1]] * 3, float)
    m = mesh(np.vstack([near, far]), np.arange(6), "m", colors=cols)  # near drawn first
    centre = (H // 2, W // 2)
    less = Rasterizer(W, H, depth_func="less").render(frame_of([m], mats))[centre]
    greater = Rasterizer(W, H, depth_func="always").render(frame_of([m], mats))[centre]
    assert less[0] > 200 and less[2] < 10  # the near (red) one
    assert greater[2] > 200 and greater[0] < 10  # last drawn wins
    with pytest.raises(ValueError, match="depth_func"):
        Rasterizer(W, H, depth_func="sometimes")


def test_backface_culling_per_material():
    ccw = np.array([[-10.0, -10, 0], [10, -10, 0], [0, 10, 0]])  # counter-clockwise: front
    cw = ccw[[0, 2, 1]]
    for pts, culled in [(ccw, False), (cw, True)]:
        for cull in (True, False):
            mats = {"m": Material("m", shading=Shading.UNLIT, cull_backfaces=cull, kd=(1, 1, 1))}
            img = Rasterizer(W, H).render(frame_of([mesh(pts, [0, 1, 2])], mats))
            assert (img[..., 0] > 100).any() == (not (culled and cull))


def test_near_plane_crossing_mesh_renders_without_holes():
    """A floor extending behind the eye: clipped at the near plane, the image stays the
    fully covered lower half."""
    cam = Camera(eye=(0.0, 1.0, 0.0), target=(0.0, 1.0, -5.0), fov_y=np.deg2rad(60), near=0.1)
    floor = P.plane(200.0)
    mats = {"m": Material("m", shading=Shading.UNLIT, kd=(1, 1, 1))}
    img = Rasterizer(W, H).render(frame_of([mesh(floor.points, floor.indices)], mats, camera=cam))
    lower = img[H // 2 + 1:, :, 0]
    assert np.all(lower > 200)
    assert np.all(img[: H // 2 - 1, :, 0] < 10)


def test_instances_equal_separate_meshes():
    s = P.sphere(4.0, segments=12, rings=6)
    mats = {"m": Material("m")}
    lights = LIGHTS[:3]
    T = [np.eye(4), np.eye(4)]
    T[0][:3, 3] = (-8, 0, 0)
    T[1][:3, 3] = (9, 2, 0)
    world = np.diag([1.0, 1.5, 1.0, 1.0]).astype(np.float32)
    inst = mesh(s.points, s.indices, normals=s.normals, world=world,
                instances=np.array(T, np.float32))
    sep = [mesh(s.points, s.indices, normals=s.normals, world=(t @ world).astype(np.float32))
           for t in T]
    a = Rasterizer(W, H).render(frame_of([inst], mats, lights))
    b = Rasterizer(W, H).render(frame_of(sep, mats, lights))
    np.testing.assert_array_equal(a, b)
    assert (a[..., 0] > 30).sum() > 100


def test_missing_normals_come_from_engine_normals():
    s = P.sphere(10.0, segments=32, rings=16)
    mats = {"m": Material("m", shading=Shading.PHONG)}
    a = Rasterizer(W, H).render(frame_of([mesh(s.points, s.indices, normals=s.normals)], mats,
                                         LIGHTS[:3])).astype(float)
    b = Rasterizer(W, H).render(frame_of([mesh(s.points, s.indices)], mats, LIGHTS[:3]))
    diff = np.abs(a - b)[..., :3]
    assert diff.mean() < 1.5 and diff.max() < 40  # averaged normals ~ the analytic ones
    assert (a[..., 0] > 30).sum() > 200


def test_points_and_lines_share_the_depth_stage():
    wm = wall()
    mats = {"m": Material("m", shading=Shading.UNLIT, kd=(0.2, 0.2, 0.2)),
            "particles": Material("particles", shading=Shading.UNLIT)}
    pos = wp.array(np.array([[-8.0, 0, 4.0], [8.0, 0, -4.0]], np.float32), dtype=wp.vec3)
    pts = PointSetDrawable("p", pos, wp.array(np.array([3.0, 3.0], np.float32)),
                           wp.array(np.array([[1, 0, 0], [1, 0, 0]], np.float32), dtype=wp.vec3))
    lp = wp.array(np.array([[-20, 8, 1.0], [20, 8, 1.0], [-20, -8, -1.0], [20, -8, -1.0]],
                           np.float32), dtype=wp.vec3)
    lines = LineSetDrawable("l", lp, wp.array(np.array([0, 1, 2, 3], np.int32)), color=(0, 1, 0))
    f = frame_of([mesh(wm.points, wm.indices, normals=wm.normals)], mats, [], points=[pts],
                 lines=[lines])
    img = Rasterizer(W, H).render(f)
    cx = W // 2
    assert img[H // 2, cx - 8, 0] > 200  # particle in front of the wall
    assert img[H // 2, cx + 8, 0] < 150  # particle behind it: hidden
    assert img[H // 2 - 8, 4:44, 1].min() > 200  # line in front: every column it spans
    assert img[H // 2 + 8, :, 1].max() < 150  # line behind: hidden


def test_ssaa_smooths_edges():
    tri = np.array([[-15.3, -11.1, 0], [17.2, -6.4, 0], [-3.3, 13.7, 0]])
    mats = {"m": Material("m", shading=Shading.UNLIT, kd=(1, 1, 1))}
    one = Rasterizer(W, H, samples=1).render(frame_of([mesh(tri, [0, 1, 2])], mats))
    four = Rasterizer(W, H, samples=4).render(frame_of([mesh(tri, [0, 1, 2])], mats))
    assert set(np.unique(one[..., 0])) <= {0, 255}
    partial = (four[..., 0] > 0) & (four[..., 0] < 255)
    assert partial.sum() > 30
    # SSAA coverage is the area of the triangle: mean of linear coverage ~ area / pixels
    cov = (four[..., 0] / 255.0) ** 2.2  # ~ sRGB decode
    (ax, ay), (bx, by) = tri[1, :2] - tri[0, :2], tri[2, :2] - tri[0, :2]
    area = 0.5 * abs(ax * by - ay * bx)
    assert abs(cov.sum() - area) / area < 0.03


def test_blend_stage_source_over():
    wm = wall()
    front = np.array([[-10.0, -10, 1.0], [10, -10, 1.0], [0, 10, 1.0]])
    mats = {"bg": Material("bg", shading=Shading.UNLIT, kd=(0.0, 0.0, 1.0)),
            "glass": Material("glass", shading=Shading.UNLIT, kd=(1.0, 0.0, 0.0), alpha=0.25,
                              blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))}
    f = frame_of([mesh(wm.points, wm.indices, "bg"), mesh(front, [0, 1, 2], "glass")], mats)
    img = linear(Rasterizer(W, H), f)
    np.testing.assert_allclose(img[H // 2, W // 2, :3], [0.25, 0.0, 0.75], atol=1e-6)
    np.testing.assert_allclose(img[1, 1, :3], [0.0, 0.0, 1.0], atol=1e-6)


def test_gallery_scene_runs_and_matches_golden(run_scene, golden):
    shot = run_scene("scenes/shading_gallery.toml", frames=1,
                     overrides=["render.resolution=[96,64]"])
    img = Rasterizer(128, 86, samples=2).render(shot.frame())
    assert img.shape == (86, 128, 4)
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 500  # really shaded
    golden("raster_shading_gallery", img)


def test_gallery_painter_golden(run_scene, golden):
    shot = run_scene("scenes/shading_gallery.toml", frames=0,
                     overrides=["render.hidden_surface=painter"])
    f = shot.frame()
    assert f.hidden_surface == "painter"
    golden("raster_shading_gallery_painter", Rasterizer(96, 64, samples=1).render(f))


def test_bad_options_name_what_is_expected():
    with pytest.raises(ValueError, match="zbuffer|painter"):
        Rasterizer(8, 8, hidden_surface="sorted")
    with pytest.raises(ValueError, match="bresenham"):
        Rasterizer(8, 8, line_raster="wu")
    with pytest.raises(ValueError, match="factor"):
        Rasterizer(8, 8).render(frame_of([mesh(wall().points, wall().indices)],
                                         {"m": Material("m", blend=("SRC_ALHPA", "ONE"))}))


@pytest.mark.gpu
def test_cpu_and_cuda_images_agree(run_scene, cuda_device):
    shot_c = run_scene("scenes/shading_gallery.toml", frames=0)
    shot_g = run_scene("scenes/shading_gallery.toml", frames=0, device="cuda:0")
    for hs in ("zbuffer", "painter"):
        a = Rasterizer(320, 200, samples=2, hidden_surface=hs).render(shot_c.frame())
        b = Rasterizer(320, 200, samples=2, hidden_surface=hs).render(shot_g.frame())
        close = np.all(np.abs(a.astype(int) - b.astype(int)) <= 1, axis=-1)
        assert close.mean() >= 0.999, f"{hs}: {close.mean():.5f} of pixels within 1/255"


@pytest.mark.parametrize("small_area", [256, 1 << 30])  # CUDA's split, and the CPU's
@pytest.mark.parametrize("func,hs", [("less", "zbuffer"), ("lequal", "zbuffer"),
                                     ("always", "zbuffer"), ("less", "painter")])
def test_keyed_visibility_equals_the_ordered_pass(func, hs, small_area):
    """Small triangles (one thread each, atomic_min of keys) and large ones (tiles) give the
    very same image as every sample walking all its triangles in draw order."""
    rng = np.random.default_rng(11)
    tris = []
    for k in range(160):
        size = 1.5 if k % 3 else 14.0  # mixes the small path and the tile path
        c = rng.uniform([-22, -14, -3], [22, 14, 3])
        tris.append(c + rng.uniform(-size, size, (3, 3)))
    pts = np.concatenate(tris)
    pts[-6:] = pts[:6]  # exact duplicates: depth ties (first vs last drawn)
    cols = np.repeat(rng.uniform(0.1, 1.0, (len(tris), 3)), 3, axis=0)
    mats = {"m": Material("m", shading=Shading.UNLIT, cull_backfaces=False, kd=(1, 1, 1))}
    m = mesh(pts, np.arange(len(pts)), "m", colors=cols)
    imgs, pairs = [], []
    for mode in ("keyed", "ordered"):
        r = Rasterizer(W, H, depth_func=func, hidden_surface=hs)
        r.draw(frame_of([m], mats))
        r.triangles.visibility = mode
        r.triangles.small_area = small_area
        imgs.append((r.render(frame_of([m], mats)), r.triangles.vis.numpy().copy(),
                     r.fb.depth.numpy().copy()))
        pairs.append(r.triangles.stats["tile_pairs"])
    (a, va, da), (b, vb, db) = imgs
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(da, db)
    assert (va >= 0).mean() > 0.5
    if small_area == 256:  # both paths were exercised: some triangles binned, most not
        assert 0 < pairs[0] < pairs[1] / 2
    else:
        assert pairs[0] == 0


def test_software_matches_moderngl_on_the_gallery(run_scene):
    """The same Frame through the GL renderer (Mesa llvmpipe here): edges (SSAA vs the GL
    path's multisampling), hidden surfaces and every shading/light mode agree."""
    pytest.importorskip("moderngl")
    from render.gl import GLRenderer

    shot = run_scene("scenes/shading_gallery.toml", frames=0)
    f = shot.frame()
    try:
        gl = GLRenderer(160, 108, samples=2)
    except Exception as exc:  # no EGL on this machine: nothing to compare against
        pytest.skip(f"no standalone GL context: {exc}")
    try:
        b = gl.render(f).astype(int)
    finally:
        gl.release()
    a = Rasterizer(160, 108, samples=2).render(f).astype(int)
    close = np.all(np.abs(a - b)[..., :3] <= 1, axis=-1)
    assert close.mean() >= 0.999, f"{close.mean():.5f} of pixels within 1/255 of moderngl"
    assert len(np.unique(a[..., :3].reshape(-1, 3), axis=0)) > 500
