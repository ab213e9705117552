"""Motion blur of meshes (``[render] motion_blur``, ``motion_samples``): meshes with a
``MeshMotion`` are drawn at stratified sub-frame times over the open shutter and averaged,
in the software rasterizer and in GL.

References: the time average of a translating quad's coverage is a box filter of its edge,
a linear ramp as wide as the distance travelled while the shutter is open (closed form
here); a rotating square against the exact rotation at the same times (NumPy inside test);
the scene graph's previous instance matrices against its host traversal at t - dt; the
other renderer (software vs GL); and the same frame with motion blur off (static meshes).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from render import primitives as P
from render.frame import (
    Camera,
    Frame,
    Light,
    LightKind,
    Material,
    MeshDrawable,
    MeshMotion,
    RenderSettings,
    Shading,
)
from render.gl import GLRenderer, create_context
from render.raster import Rasterizer

W, H = 64, 32  # orthographic: 4 m x 2 m, 16 px per metre
ORTHO = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), projection="orthographic",
               ortho_height=2.0)
FPS, SHUTTER = 30.0, 0.5
QUAD = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float32)
QUAD_IDX = np.array([0, 1, 2, 0, 2, 3], np.int32)


@pytest.fixture(scope="module")
def gl_ctx():
    return create_context()


def _mat_rz(angle: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4, dtype=np.float32)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


def quad_frame(vx: float, *, how: str, samples: int = 16, blur: bool = True,
               spin: float = 0.0) -> Frame:
    """A white unlit unit quad moving at vx [m/s] along x (per-vertex velocities or the
    previous frame's instance matrix), spinning at ``spin`` [rad/s] (instances only)."""
    mesh = MeshDrawable("quad", wp.array(QUAD, dtype=wp.vec3), wp.array(QUAD_IDX, dtype=wp.int32),
                        material="white")
    dt = 1.0 / FPS
    if how == "velocities":
        vel = np.tile(np.float32([vx, 0.0, 0.0]), (4, 1))
        mesh.motion = MeshMotion(velocities=wp.array(vel, dtype=wp.vec3))
    else:
        mesh.instances = wp.array(_mat_rz(0.0)[None], dtype=wp.mat44)
        prev = _mat_rz(-spin * dt, (-vx * dt, 0.0, 0.0))[None]
        mesh.motion = MeshMotion(instances_prev=wp.array(prev, dtype=wp.mat44), dt=dt)
    mats = {"white": Material("white", kd=(1.0, 1.0, 1.0), shading=Shading.UNLIT,
                              cull_backfaces=False)}
    return Frame(0, 0.0, ORTHO, [], mats, meshes=[mesh], background=(0.0, 0.0, 0.0),
                 settings=RenderSettings(motion_blur=blur, shutter=SHUTTER, fps=FPS,
                                         motion_samples=samples))


def draw_linear(renderer: str, frame: Frame, gl_ctx=None, w=W, h=H) -> np.ndarray:
    if renderer == "software":
        return Rasterizer(w, h).draw(frame).resolve_linear()
    r = GLRenderer(w, h, ctx=gl_ctx)
    try:
        return r.render_linear(frame)
    finally:
        r.release()


def ramp_reference(vx: float) -> np.ndarray:
    """Per pixel centre of a row through the quad: the fraction of the open shutter
    [-h, h] during which [-1/2 + vx tau, 1/2 + vx tau] covers it (closed form)."""
    x = (np.arange(W) + 0.5) / 16.0 - 2.0
    h = 0.5 * SHUTTER / FPS
    lo = np.maximum((x - 0.5) / vx, -h)  # tau where the right edge has passed x
    hi = np.minimum((x + 0.5) / vx, h)  # tau until the left edge passes x
    return np.clip(hi - lo, 0.0, None) / (2 * h)


@pytest.mark.parametrize("renderer", ["software", "gl"])
@pytest.mark.parametrize("how", ["velocities", "instances"])
def test_translating_quad_blurs_into_the_box_filtered_ramp(renderer, how, gl_ctx):
    vx, s = 30.0, 16  # 0.5 m = 8 px travelled while the shutter is open
    img = draw_linear(renderer, quad_frame(vx, how=how, samples=s), gl_ctx)[..., 0]
    ref = ramp_reference(vx)
    row = img[H // 2]
    assert np.all(img[H // 2 - 6:H // 2 + 6] == row)  # every row through the quad alike
    err = np.abs(row - ref)
    # S stratified samples of a linear ramp: off by at most half a stratum
    assert err.max() <= 0.5 / s + 1e-5, err.max()
    assert err.mean() <= 0.1 / s, err.mean()
    ramp = (row > 0.01) & (row < 0.99)
    assert ramp.sum() == 2 * 8  # two ramps, each as wide as the distance travelled
    still = draw_linear(renderer, quad_frame(vx, how=how, blur=False), gl_ctx)[..., 0][H // 2]
    assert set(np.unique(still)) == {0.0, 1.0} and still.sum() == 16  # a sharp 1 m quad


def square_reference(spin: float, s: int) -> np.ndarray:
    """The mean over the S sub-frame times of the exactly rotated square's coverage of
    each pixel centre."""
    x, y = np.meshgrid((np.arange(W) + 0.5) / 16.0 - 2.0, 1.0 - (np.arange(H) + 0.5) / 16.0)
    acc = np.zeros((H, W))
    for tau in RenderSettings(motion_blur=True, shutter=SHUTTER, fps=FPS,
                              motion_samples=s).motion_times():
        c, sn = np.cos(-spin * tau), np.sin(-spin * tau)  # into the square's frame
        u, v = c * x - sn * y, sn * x + c * y
        acc += (np.abs(u) <= 0.5) & (np.abs(v) <= 0.5)
    return acc / s


@pytest.mark.parametrize("renderer", ["software", "gl"])
def test_spinning_square_matches_the_exact_rotation(renderer, gl_ctx):
    # 30 rad/s: 1 rad per frame, 0.5 rad while the shutter is open. The columns turn by
    # slerp from the previous frame's matrix, which is exact for a spin about one axis (a
    # lerp of the columns turned 25 % short at the shutter's ends: 4.5 px of 22 wrong)
    spin, s = 30.0, 8
    img = draw_linear(renderer, quad_frame(0.0, how="instances", samples=s, spin=spin),
                      gl_ctx)[..., 0]
    ref = square_reference(spin, s)
    still = square_reference(0.0, 1)
    assert np.abs(ref - still).sum() > 20  # the blur is large enough to tell
    err = np.abs(img - ref)
    assert err.sum() <= 1.0, err.sum()  # at most a sample on a pixel centre's edge
    assert err.max() <= 1.0 / s + 1e-5


def lit_scene(*, blur: bool, aa: str = "none", move: bool = True) -> Frame:
    """A static ground, three spinning and sliding instanced cubes and a sphere whose
    vertices move (a per-vertex velocity field), lit, with a static cube in front."""
    dev = "cpu"
    ground = P.mesh_drawable("ground", P.plane(6.0, subdivisions=4, y=-0.5), device=dev,
                             material="ground")
    front = P.mesh_drawable("front", P.cube(0.3), device=dev, material="ground")
    front.world = _mat_rz(0.0, (0.3, -0.2, 1.2))
    cubes = P.mesh_drawable("cubes", P.cube(0.5), device=dev, material="red")
    now, prev = [], []
    for i, x in enumerate([-1.2, 0.0, 1.2]):
        now.append(_mat_rz(0.3 * i + 0.4, (x, 0.2, 0.0)))
        prev.append(_mat_rz(0.3 * i - 0.4, (x - 0.3, 0.1, 0.0)))
    cubes.instances = wp.array(np.array(now), dtype=wp.mat44, device=dev)
    sphere_data = P.sphere(0.35, segments=24, rings=12)
    sphere = P.mesh_drawable("ball", sphere_data, device=dev, material="blue")
    sphere.world = _mat_rz(0.0, (0.6, 0.9, -0.5))
    vel = np.cross(sphere_data.points, np.float32([0.0, 0.0, 8.0])) + np.float32([-6.0, 0, 0])
    if move:
        cubes.motion = MeshMotion(instances_prev=wp.array(np.array(prev), dtype=wp.mat44,
                                                          device=dev), dt=1.0 / FPS)
        sphere.motion = MeshMotion(velocities=wp.array(vel.astype(np.float32), dtype=wp.vec3,
                                                       device=dev))
    mats = {"ground": Material("ground", kd=(0.5, 0.6, 0.5)),
            "red": Material("red", kd=(0.9, 0.3, 0.2)),
            "blue": Material("blue", kd=(0.2, 0.3, 0.9), shading=Shading.GOURAUD)}
    lights = [Light(LightKind.AMBIENT, ambient=(0.2, 0.2, 0.2)),
              Light(LightKind.DIRECTIONAL, direction=(-0.3, -1.0, -0.6))]
    cam = Camera(eye=(0.0, 2.0, 4.5), target=(0.0, 0.2, 0.0))
    return Frame(0, 0.0, cam, lights, mats, meshes=[ground, cubes, sphere, front],
                 background=(0.02, 0.02, 0.03),
                 settings=RenderSettings(motion_blur=blur, shutter=1.0, fps=FPS,
                                         motion_samples=6, antialias=aa))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a[..., :3].astype(np.float64) - b[..., :3].astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.mark.parametrize("aa", ["none", "msaa"])
def test_software_and_gl_agree_with_mesh_motion_blur(aa, gl_ctx):
    sw = Rasterizer(128, 80).render(lit_scene(blur=True, aa=aa))
    g = GLRenderer(128, 80, ctx=gl_ctx)
    try:
        gl = g.render(lit_scene(blur=True, aa=aa))
    finally:
        g.release()
    sharp = Rasterizer(128, 80).render(lit_scene(blur=False, aa=aa))
    assert psnr(sw, sharp) < 35  # the blur changes the image a lot
    assert psnr(sw, gl) >= (60 if aa == "none" else 45), psnr(sw, gl)


@pytest.mark.parametrize("renderer", ["software", "gl"])
def test_static_scene_is_unchanged_bit_for_bit_and_drawn_once(renderer, gl_ctx):
    if renderer == "software":
        r = Rasterizer(96, 64)
    else:
        r = GLRenderer(96, 64, ctx=gl_ctx)
    try:
        off = r.render(lit_scene(blur=False, move=False))
        on = r.render(lit_scene(blur=True, move=False))
        assert np.array_equal(on, off)
        assert getattr(r, "_motion", None) is None  # no sub-frame pass was made
    finally:
        if renderer == "gl":
            r.release()


def test_motion_times_are_stratified_and_centred():
    s = RenderSettings(motion_blur=True, shutter=0.5, fps=25.0, motion_samples=4)
    t = np.array(s.motion_times())
    half = 0.5 * 0.5 / 25.0
    np.testing.assert_allclose(t, [-0.75 * half, -0.25 * half, 0.25 * half, 0.75 * half],
                               rtol=1e-12)
    assert RenderSettings(motion_blur=False).motion_times() == [0.0]


def test_scene_graph_gives_the_previous_frames_instances():
    import render

    shot = render.load("car", overrides=["render.motion_blur=true", "sim.frames=3"],
                       device="cpu")
    shot.simulator.run(3)
    frame = shot.frame()
    g = shot.extras.get("graph") or next(v for v in shot.visuals
                                         if type(v).__name__ == "SceneGraph")
    by_name = {m.name: m for m in frame.meshes}
    assert by_name["wheel"].motion is not None and by_name["chassis"].motion is not None
    assert by_name["slab"].motion is None  # static prototypes stay single-drawn
    dt = 1.0 / shot.fps
    ref = g.world_at(shot.simulator.time - dt)  # host traversal, float64
    g.pose(shot.simulator.time)
    k = g.prototype_index("wheel")
    prev = by_name["wheel"].motion.instances_prev.numpy().reshape(-1, 4, 4)
    np.testing.assert_allclose(prev, ref[g.instances[k]], atol=2e-5)
    assert by_name["wheel"].motion.dt == pytest.approx(dt)
    now = by_name["wheel"].instances.numpy().reshape(-1, 4, 4)
    np.testing.assert_allclose(now, g.world_reference()[g.instances[k]], atol=2e-5)
    assert np.abs(now - prev).max() > 1e-3  # the car moved in between
