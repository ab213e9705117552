"""Texturing through the rasterizer: perspective-correct uvs, bump and normal maps (flat =
no bump, a ramp tilts by the analytic angle), mirror reflections from a cube map, the
materials gallery (golden image, CPU vs CUDA) and scene-file errors."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from render import primitives as P
from render import textures as T
from render.frame import Camera, Frame, Light, LightKind, Material
from render.raster import Rasterizer

N = 16


def _frame(meshes, mats, lights, camera, device="cpu"):
    return Frame(0, 0.0, camera, lights, {m.name: m for m in mats}, meshes=list(meshes),
                 background=(0.0, 0.0, 0.0), device=wp.get_device(device))


def _top_camera():
    return Camera(eye=(0.0, 5.0, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0),
                  projection="orthographic", ortho_height=2.0, near=0.1, far=20.0)


def _sun(direction):
    return [Light(LightKind.DIRECTIONAL, direction=tuple(direction), diffuse=(1.0, 1.0, 1.0),
                  specular=(0.0, 0.0, 0.0))]


def _diffuse(name, **kw):
    return Material(name, ka=(0, 0, 0), kd=(1.0, 1.0, 1.0), ks=(0, 0, 0), **kw)


def _render_plane(material, lights, size=N):
    plane = P.mesh_drawable("p", P.plane(2.0, subdivisions=2), material=material.name)
    r = Rasterizer(size, size)
    return r.draw(_frame([plane], [material], lights, _top_camera())).resolve_linear(), r


def _ramp(w=64, **kw):
    h = np.tile(((np.arange(w) + 0.5) / w)[None, :], (8, 1)).astype(np.float32)
    return T.Texture(h, colorspace="linear", wrap_s="clamp_to_edge", wrap_t="clamp_to_edge",
                     filter="bilinear", **kw)


def test_flat_height_map_shades_exactly_like_no_bump_map():
    lights = _sun((-0.3, -1.0, 0.2))
    flat = T.Texture(np.full((8, 8), 0.5, np.float32), colorspace="linear")
    plain, r0 = _render_plane(_diffuse("m"), lights)
    bumped, r1 = _render_plane(_diffuse("m", textures={"height": flat},
                                        params={"bump_scale": 3.0}), lights)
    assert plain[N // 2, N // 2, 0] > 0.5
    np.testing.assert_allclose(bumped, plain, atol=1e-6)
    assert np.array_equal(r0.fb.resolve().numpy(), r1.fb.resolve().numpy())


@pytest.mark.parametrize("k", [0.3, 0.75, 2.0])
def test_height_ramp_tilts_the_normal_by_the_analytic_angle(k):
    """h(u) = u, n_t = (-k, 0, 1): the normal tilts by atan(k) toward -u (= -x on the plane).
    Lit from straight above the diffuse term is cos(atan k); lit from the tilt direction 1."""
    inner = slice(3, N - 3)
    mat = _diffuse("m", textures={"height": _ramp()}, params={"bump_scale": k})
    above, _ = _render_plane(mat, _sun((0.0, -1.0, 0.0)))
    np.testing.assert_allclose(above[inner, inner, 0], 1.0 / np.sqrt(1 + k * k), atol=2e-5)
    tilt = np.array([-k, 1.0, 0.0]) / np.sqrt(1 + k * k)  # the perturbed normal
    facing, _ = _render_plane(mat, _sun(-tilt))
    np.testing.assert_allclose(facing[inner, inner, 0], 1.0, atol=2e-5)
    other = np.array([k, 1.0, 0.0]) / np.sqrt(1 + k * k)  # mirrored light: cos(2 atan k)
    away, _ = _render_plane(mat, _sun(-other))
    np.testing.assert_allclose(away[inner, inner, 0], max(np.cos(2 * np.arctan(k)), 0.0),
                               atol=2e-5)


def test_normal_map_of_the_ramp_matches_the_height_map():
    k = 0.75
    nmap = T.height_to_normal(_ramp(), scale=k)
    lights = _sun((0.3, -1.0, 0.1))
    a, _ = _render_plane(_diffuse("m", textures={"height": _ramp()}, params={"bump_scale": k}),
                         lights)
    b, _ = _render_plane(_diffuse("m", textures={"normal": nmap}), lights)
    inner = slice(3, N - 3)
    np.testing.assert_allclose(b[inner, inner], a[inner, inner], atol=2e-4)


def test_mesh_tangents_give_the_same_bump_on_a_plane_and_a_close_one_on_a_sphere():
    """Per-vertex tangents from uvs (with_tangents) vs the per-fragment frame from the
    screen-space derivatives: identical where uvs are affine (a plane), close on a sphere."""
    k = 0.5
    mat = _diffuse("m", textures={"height": T.noise(64, octaves=3, seed=1)},
                   params={"bump_scale": k})
    lights = _sun((-0.3, -1.0, 0.2))
    cam = Camera(eye=(0.0, 1.8, 2.4), target=(0.0, 0.0, 0.0))
    for shape, tol_mean in ((P.plane(2.0, subdivisions=2), 1e-5), (P.sphere(1.0), 0.01)):
        a = P.mesh_drawable("m", shape, material="m")
        b = T.with_tangents(P.mesh_drawable("m", shape, material="m"))
        assert b.tangents is not None
        ia = Rasterizer(48, 48).draw(_frame([a], [mat], lights, cam)).resolve_linear()
        ib = Rasterizer(48, 48).draw(_frame([b], [mat], lights, cam)).resolve_linear()
        cov = ia[..., 0] > 0.01
        assert cov.mean() > 0.2
        assert np.abs(ia - ib)[cov].mean() < tol_mean
        assert np.abs(ia - ib)[cov].max() < 0.15


def test_software_trilinear_matches_moderngl():
    """An independent implementation of the same filtering: Mesa's / the driver's
    LINEAR_MIPMAP_LINEAR on the same textured grid, same lighting (benchmarks' scene)."""
    moderngl = pytest.importorskip("moderngl")
    from benchmarks import bench_textures as BT
    from render.camera import camera_matrices

    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # no EGL here: nothing to compare against
        pytest.skip(f"no EGL context: {exc}")
    w, h = 96, 64
    frame = BT._frame("trilinear", w, h, "cpu")
    sw = np.clip(Rasterizer(w, h).draw(frame).resolve_linear()[..., :3], 0, 1)
    try:
        t = frame.materials["m"].textures["diffuse"]
        tex = ctx.texture((t.width, t.height), 4,
                          np.ascontiguousarray(t.premultiplied(), np.float32).tobytes(),
                          dtype="f4")
        tex.build_mipmaps()
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        prog = ctx.program(vertex_shader=BT._VS, fragment_shader=BT._FS)
        view, proj = camera_matrices(frame.camera, w, h)
        prog["mvp"].write((proj @ view).astype("f4").T.tobytes())
        prog["to_eye"].value = tuple(float(x) for x in view[2, :3])
        d = np.asarray(frame.lights[1].direction, np.float64)
        prog["ldir"].value = tuple(d / np.linalg.norm(d))
        prog["lpos"].value = tuple(frame.lights[2].position)
        grid = BT._grid(w / h)
        data = np.hstack([grid.points, grid.normals, grid.uvs]).astype("f4")
        vao = ctx.vertex_array(prog, [(ctx.buffer(data.tobytes()), "3f 3f 2f", "in_pos",
                                       "in_nrm", "in_uv")],
                               ctx.buffer(grid.indices.astype("i4").tobytes()))
        fbo = ctx.simple_framebuffer((w, h), components=4)
        fbo.use()
        tex.use(0)
        fbo.clear(0.0, 0.0, 0.0, 1.0)
        vao.render()
        gl = np.frombuffer(fbo.read(components=4), np.uint8).reshape(h, w, 4)[::-1, :, :3] / 255.
    finally:
        ctx.release()
    diff = np.abs(sw - gl)
    assert diff.mean() < 2.0 / 255 and np.quantile(diff, 0.99) < 8.0 / 255


def test_uvs_are_interpolated_perspective_correctly():
    """A floor seen in perspective with a texture whose red channel is u: every pixel reads
    the u of the floor point its ray hits (screen-linear interpolation would not)."""
    w = 256
    ramp = np.zeros((4, w, 4), np.float32)
    ramp[..., 0] = ((np.arange(w) + 0.5) / w)[None, :]
    ramp[..., 3] = 1.0
    tex = T.Texture(ramp, colorspace="linear", filter="nearest", wrap_s="clamp_to_edge")
    mat = Material("m", shading=3, kd=(1, 1, 1), textures={"diffuse": tex})
    cam = Camera(eye=(0.0, 0.6, 0.0), target=(0.8, 0.0, -1.0), fov_y=np.deg2rad(60.0))
    size = 32
    floor = P.mesh_drawable("f", P.plane(4.0, subdivisions=1), material="m")
    r = Rasterizer(size, size)
    img = r.draw(_frame([floor], [mat], [], cam)).resolve_linear()
    from render.camera import camera_matrices

    view, proj = camera_matrices(cam, size, size)
    inv = np.linalg.inv(proj @ view)
    checked = 0
    for y in range(size // 2 + 2, size, 3):
        for x in range(0, size, 3):
            nx, ny = 2 * (x + 0.5) / size - 1, 1 - 2 * (y + 0.5) / size
            a = inv @ [nx, ny, -1, 1]
            b = inv @ [nx, ny, 1, 1]
            a, b = a[:3] / a[3], b[:3] / b[3]
            t = -a[1] / (b[1] - a[1])
            p = a + t * (b - a)
            if 0 < t < 1 and abs(p[0]) < 1.9 and abs(p[2]) < 1.9:
                u = p[0] / 4.0 + 0.5
                assert abs(img[y, x, 0] - u) <= 1.0 / w + 1e-4, (x, y, img[y, x, 0], u)
                checked += 1
    assert checked > 20


# -- cube-map reflections ----------------------------------------------------------------------
def _labelled_cube(n=3):
    faces = []
    for f in range(6):
        img = np.zeros((n, n, 4), np.float32)
        j, i = np.mgrid[0:n, 0:n]
        img[..., 0], img[..., 1], img[..., 2], img[..., 3] = f / 10.0, i / 10.0, j / 10.0, 1.0
        faces.append(T.Texture(img, colorspace="linear"))
    return T.CubeMap(faces)


@pytest.mark.parametrize("normal,face", [((0, 0, 1), 4), ((0, 1, 1), 2), ((1, 0, 1), 0),
                                         ((-1, 0, 1), 1), ((0, -1, 1), 3)])
def test_mirror_reflects_the_expected_face_and_texel(normal, face):
    """An orthographic view along -z on a flat mirror with normal n: r = 2 (n.v) n - v is
    +z, +y, +x, -x, -y for these mirrors: the centre texel (1, 1) of that face."""
    n = np.asarray(normal, np.float64)
    n /= np.linalg.norm(n)
    mirror = Material("mirror", ka=(0, 0, 0), kd=(0, 0, 0), ks=(0, 0, 0),
                      textures={"environment": _labelled_cube()},
                      params={"reflectivity": 1.0})
    # a square with normal n through the origin
    a = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    corners = np.array([-a - b, a - b, a + b, -a + b], np.float32) * 3.0
    idx = np.array([0, 1, 2, 0, 2, 3], np.int32)
    if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) < 0:
        idx = idx[[0, 2, 1, 3, 5, 4]]
    from render.frame import MeshDrawable

    mesh = MeshDrawable("mirror", wp.array(corners, dtype=wp.vec3),
                        wp.array(idx, dtype=wp.int32),
                        normals=wp.array(np.tile(n, (4, 1)).astype(np.float32), dtype=wp.vec3),
                        material="mirror")
    cam = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), projection="orthographic",
                 ortho_height=2.0)
    img = Rasterizer(8, 8).draw(_frame([mesh], [mirror], [], cam)).resolve_linear()
    np.testing.assert_allclose(img[4, 4, :3], [face / 10.0, 0.1, 0.1], atol=1e-6)
    assert T.cube_face_texel(2 * n[2] * n - [0, 0, 1])[0] == face


def test_reflectivity_mixes_the_environment_with_the_lit_color():
    sky = _labelled_cube()
    lights = [Light(LightKind.AMBIENT, ambient=(1.0, 1.0, 1.0))]
    cam = Camera(eye=(0.0, 5.0, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0),
                 projection="orthographic", ortho_height=2.0)
    vals = []
    for refl in (0.0, 0.25, 1.0):
        m = Material("m", ka=(0.5, 0.5, 0.5), kd=(0, 0, 0), ks=(0, 0, 0),
                     textures={"environment": sky}, params={"reflectivity": refl})
        plane = P.mesh_drawable("p", P.plane(2.0), material="m")
        vals.append(Rasterizer(8, 8).draw(_frame([plane], [m], lights, cam))
                    .resolve_linear()[4, 4, :3])
    env = np.array([0.2, 0.1, 0.1])  # r = +y: the +Y face centre
    np.testing.assert_allclose(vals[0], 0.5, atol=1e-6)
    np.testing.assert_allclose(vals[1], 0.75 * 0.5 + 0.25 * env, atol=1e-6)
    np.testing.assert_allclose(vals[2], env, atol=1e-6)


def test_trilinear_floor_does_not_shimmer_at_a_distance():
    """Far away, a fine checker averages to its mean under trilinear filtering; nearest
    filtering aliases to the colors of single texels."""
    chk = dict(squares=64, color0=(1.0, 1.0, 1.0), color1=(0.0, 0.0, 0.0))
    cam = Camera(eye=(0.0, 0.4, 3.0), target=(0.0, 0.0, -20.0), fov_y=np.deg2rad(40.0))
    floor = P.mesh_drawable("f", P.plane(60.0), material="m")
    rows = {}
    for filt in ("trilinear", "nearest"):
        mat = Material("m", shading=3, kd=(1, 1, 1),
                       textures={"diffuse": T.checker(128, filter=filt, **chk)},
                       params={"uv_scale": (4.0, 4.0)})
        img = Rasterizer(48, 32).draw(_frame([floor], [mat], [], cam)).resolve_linear()
        rows[filt] = img[17:19, :, 0]  # just below the horizon: many texels per pixel
    assert np.abs(rows["trilinear"] - 0.5).max() < 0.1
    assert np.abs(rows["nearest"] - 0.5).min() > 0.4  # 0 or 1 texels


# -- scenes ----------------------------------------------------------------------------------------
def test_gallery_scene_runs_and_matches_golden(run_scene, golden):
    shot = run_scene("scenes/materials_gallery.toml", frames=1,
                     overrides=["render.resolution=[128,80]"])
    f = shot.frame()
    names = {m.material for m in f.meshes}
    assert {"floor", "planet", "chrome", "bricks_bump", "bricks_normal", "glass",
            "sprite"} <= names
    img = Rasterizer(128, 80, samples=1).render(f)
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 800
    golden("materials_gallery", img)


def test_gallery_runs_headless_from_the_cli(tmp_path, monkeypatch, capsys):
    """kinema run from another working directory: scene-relative textures are found and the
    USD export gets its texture files."""
    from pathlib import Path

    from render.cli import main

    scene = Path(__file__).resolve().parents[1] / "scenes" / "materials_gallery.toml"
    monkeypatch.chdir(tmp_path)
    code = main(["run", str(scene), "--frames", "2", "--out", "out", "--device", "cpu",
                 "--quiet", "--resolution", "96x60"])
    assert code == 0, capsys.readouterr().err
    img = T.read_image_float(tmp_path / "out" / "frames" / "frame_0002.png")
    assert img.shape[:2] == (60, 96) and img[..., :3].std() > 0.05
    baked = sorted(p.name for p in (tmp_path / "out" / "materials_gallery_textures").iterdir())
    assert "planet_diffuse.png" in baked and "floor_diffuse.png" in baked


@pytest.mark.gpu
def test_gallery_cpu_and_cuda_agree(run_scene, cuda_device):
    a = Rasterizer(320, 200).render(run_scene("scenes/materials_gallery.toml", frames=0).frame())
    b = Rasterizer(320, 200).render(run_scene("scenes/materials_gallery.toml", frames=0,
                                              device="cuda:0").frame())
    close = np.all(np.abs(a.astype(int) - b.astype(int)) <= 1, axis=-1)
    assert close.mean() >= 0.999, f"{close.mean():.5f} of pixels within 1/255"


def _scene(tmp_path, material: str, extra: str = "") -> str:
    p = tmp_path / "s.toml"
    p.write_text(f"""version = 1
[sim]
frames = 1
[[primitives]]
shape = "sphere"
material = "m"
{extra}
[[materials]]
name = "m"
{material}
""")
    return str(p)


def test_scene_assets_resolve_relative_to_the_scene_file(tmp_path):
    import render

    (tmp_path / "tex").mkdir()
    T.bake(T.checker(8), tmp_path / "tex" / "c.png")
    shot = render.load(_scene(tmp_path, 'texture = "tex/c.png"\nwrap = ["repeat", '
                                        '"clamp_to_edge"]\nfilter = "nearest"'), device="cpu")
    tex = shot.look.materials["m"].textures["diffuse"]
    assert tex.wrap_s == "repeat" and tex.wrap_t == "clamp_to_edge" and tex.filter == "nearest"
    assert tex.path == str(tmp_path / "tex" / "c.png")


def test_environment_from_a_face_pattern_in_the_scene(tmp_path):
    import render

    (tmp_path / "env").mkdir()
    for k, f in enumerate(T.CUBE_FACES):
        T.bake(T.Texture(np.full((4, 4, 3), k / 5.0, np.float32)), tmp_path / "env" / f"{f}.png")
    shot = render.load(_scene(tmp_path, 'environment = "env"\nreflectivity = 1.0'),
                       device="cpu")
    cube = shot.look.materials["m"].textures["environment"]
    assert isinstance(cube, T.CubeMap) and cube.size == 4
    shot2 = render.load(_scene(tmp_path, 'environment = "env/{}.png"\nreflectivity = 1.0'),
                        device="cpu")
    env2 = shot2.look.materials["m"].textures["environment"]
    assert np.array_equal(env2.faces[5].data, cube.faces[5].data)


def test_bad_material_params_name_the_material():
    from render.raster._shading import make_material

    with pytest.raises(ValueError, match="'m'.*mapping"):
        make_material(Material("m", params={"mapping": "toroidal"}))


@pytest.mark.parametrize("material,where,what", [
    ('texture = "missing.png"', "materials[0].texture", "not found"),
    ('bump = "nope.png"', "materials[0].bump", "not found"),
    ('blend = ["SRC_ALPHA", "ONE_MINUS_SRC_ALHPA"]', "blend", "unknown blend factor"),
    ('wrap = "tile"', "wrap", "repeat"),
    ('filter = "anisotropic"', "filter", "trilinear"),
    ('mapping = "toroidal"', "mapping", "spherical"),
    ("reflectivity = 0.5", "materials", "environment"),
    ('environment = { faces = ["a.png"] }', "environment", "6 images"),
    ('texture = { procedural = "marble" }', "texture", "checker"),
])
def test_scene_errors_name_the_key(tmp_path, material, where, what):
    import render
    from render.scene import SceneError

    with pytest.raises(SceneError) as exc:
        render.load(_scene(tmp_path, material), device="cpu")
    msg = str(exc.value)
    assert where in msg and what in msg, msg
