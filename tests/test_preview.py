"""PyVista preview, off-screen (VTK through EGL): GIF output, in-place updates over a long
run with a constant actor count and bounded memory, key actions, meshes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import render
from render import primitives
from render.frame import Camera, Frame, Light, LightKind, Material
from render.preview import KEYS, Preview, linear_to_srgb8

TINY = ["particles[0].count=150", "sim.substeps=1"]
# Resident memory may grow by at most this much between frame 20 and frame 200 (VTK and
# llvmpipe warm up in the first frames). Measured here: ~0.1 MB over 400 frames; re-adding
# one actor per frame instead grows it by megabytes.
RSS_GROWTH_BOUND = 16 * 2 ** 20


def test_cli_off_screen_gif_frames_differ(tmp_path):
    import imageio.v3 as iio

    from render.cli import main

    rc = main(["preview", "demo", "--off-screen", "--frames", "3", "--out", str(tmp_path),
               "--device", "cpu", "--resolution", "96x64", *sum((["--set", s] for s in TINY), [])])
    assert rc == 0
    frames = iio.imread(tmp_path / "demo.gif", index=None)
    assert frames.shape[0] == 3 and frames.shape[1:3] == (64, 96)
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        assert np.abs(a.astype(int) - b.astype(int)).sum() > 0  # the particles moved


def test_off_screen_preview_refuses_an_out_held_by_another_run(tmp_path, capsys):
    from render.cli import main
    from render.outdir import EXIT_LOCKED, OutputLock

    lock = OutputLock(tmp_path)  # a kinema run writing into the same --out
    try:
        rc = main(["preview", "demo", "--off-screen", "--frames", "2", "--out", str(tmp_path),
                   "--device", "cpu", "--resolution", "48x32",
                   *sum((["--set", s] for s in TINY), [])])
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert rc == EXIT_LOCKED and "in use by another kinema run" in err, err[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".kinema.lock"]  # no demo.gif


@pytest.fixture()
def demo_preview():
    shot = render.load("demo", overrides=TINY, device="cpu")
    p = Preview(shot, off_screen=True, window_size=(96, 64))
    yield p
    p.close()


def test_long_run_updates_in_place(demo_preview):
    p = demo_preview
    view = p.point_views["cloud"]
    ids = (id(view.poly), id(view.points), id(view.rgb), id(view.radius), id(view.actor))
    vtk_data = view.poly.GetPoints().GetData()
    ptr = view.points.__array_interface__["data"][0]
    seen = {}

    def check(pv_, i):
        v = pv_.point_views["cloud"]
        assert (id(v.poly), id(v.points), id(v.rgb), id(v.radius), id(v.actor)) == ids
        assert v.points.__array_interface__["data"][0] == ptr  # same VTK memory
        assert v.poly.GetPoints().GetData() is vtk_data  # same vtkFloatArray
        # the VTK dataset shows exactly the simulator's positions of this frame
        grp = next(g for g in pv_.shot.visuals if getattr(g, "name", None) == "cloud")
        x = pv_.shot.simulator.state.particle_x.numpy()[grp.start:grp.start + grp.count]
        assert np.array_equal(np.asarray(v.poly.points), x)
        if i in (0, 199):
            seen[i] = pv_.plotter.screenshot(return_img=True)  # really rendered
        if i == 20:
            from render.preview import resident_memory_bytes

            seen["rss20"] = resident_memory_bytes()

    assert view.actor.mapper.dataset is view.poly  # VTK draws our dataset, not a copy
    n0 = p.n_actors()
    stats = p.run(200, on_frame=check)
    assert stats.frames == 200 and set(stats.actors) == {n0}
    assert np.abs(seen[0].astype(int) - seen[199]).sum() > 0
    assert p.shot.simulator.frame == 199
    assert stats.rss_end - seen["rss20"] < RSS_GROWTH_BOUND, (stats.rss_end - seen["rss20"])


def test_keys_are_listed_and_act(demo_preview, tmp_path):
    p = demo_preview
    p.out_dir = tmp_path
    ann = p.plotter.actors["keys"]
    text = "".join(ann.GetText(i) or "" for i in range(4))
    for k, what in KEYS:
        assert k in text and what in text
    x0 = p.point_views["cloud"].points.copy()
    p.playing = False
    p.step()
    assert not np.array_equal(x0, p.point_views["cloud"].points)
    p.reset()
    assert p.shot.simulator.frame == 0
    assert np.allclose(p.point_views["cloud"].points, x0)
    p.toggle("points")
    assert not p.point_views["cloud"].actor.GetVisibility()
    p.toggle("points")
    assert p.point_views["cloud"].actor.GetVisibility()
    shot_path = p.screenshot()
    assert shot_path.exists() and shot_path.stat().st_size > 0


class _MeshShot:
    """A stand-in Shot: one deforming sphere mesh, 'simulated' by scaling its points."""

    def __init__(self):
        self.sph = primitives.sphere(0.6, segments=16, rings=8)
        self.mesh = primitives.mesh_drawable("ball", self.sph, material="m")
        self.mesh.deforming = True
        self.k = 0
        self.name, self.fps = "meshshot", 30.0
        self.render_settings = SimpleNamespace(resolution=(96, 64))
        self.simulator = SimpleNamespace(step_frame=self._step)

    def _step(self):
        self.k += 1
        self.mesh.points.assign(self.sph.points * (1.0 + 0.1 * self.k))

    def frame(self):
        return Frame(self.k, self.k / 30.0, Camera(eye=(0, 0, 4), target=(0, 0, 0)),
                     [Light(kind=LightKind.POINT, position=(2, 2, 3))],
                     {"m": Material("m", kd=(0.8, 0.3, 0.2))}, meshes=[self.mesh])


def test_mesh_updates_and_wireframe():
    # no text: the pixel count below is the ball's (the readout's lines change every frame)
    p = Preview(_MeshShot(), off_screen=True, window_size=(96, 64), show_readout=False,
                show_keys=False)
    try:
        v = p.mesh_views["ball"]
        assert v.actors[0].mapper.dataset is v.poly  # VTK draws our dataset, not a copy
        pts_id = id(v.points)
        p.plotter.render()
        img0 = p.plotter.screenshot(return_img=True)
        p.step()
        p.step()
        assert id(p.mesh_views["ball"].points) == pts_id
        assert np.allclose(v.points, p.shot.sph.points * 1.2, atol=1e-6)
        p.plotter.render()
        img1 = p.plotter.screenshot(return_img=True)
        # the bigger ball covers more pixels
        bg = img0[0, 0]
        assert (np.any(img1 != bg, -1)).sum() > (np.any(img0 != bg, -1)).sum()
        p.toggle_wireframe()
        assert v.actors[0].prop.style.lower() == "wireframe"
        # smooth-shaded with the scene material's color (sRGB-encoded)
        want = linear_to_srgb8((0.8, 0.3, 0.2)) / 255.0
        assert np.allclose(v.actors[0].prop.color.float_rgb, want, atol=1e-2)
    finally:
        p.close()


def test_mp4_and_gaussian_points(tmp_path):
    import imageio.v3 as iio

    from render.cli import main

    rc = main(["preview", "demo", "--off-screen", "--frames", "2", "--out", str(tmp_path),
               "--video", "mp4", "--points", "gaussian", "--device", "cpu",
               "--resolution", "64x48", *sum((["--set", s] for s in TINY), [])])
    assert rc == 0
    frames = iio.imread(tmp_path / "demo.mp4", index=None)
    assert frames.shape[0] == 2 and frames.std() > 0


def test_bad_output_suffix_is_a_clear_error(demo_preview, tmp_path):
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        demo_preview.record(tmp_path / "x.avi", frames=1)
    with pytest.raises(ValueError, match="point_style"):
        Preview(demo_preview.shot, off_screen=True, point_style="cubes")


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".tmp-"))


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_recording_is_atomic(tmp_path, suffix):
    """A recording that fails part-way leaves no file (an existing one keeps its bytes) and
    no temporary file; a complete one appears at once under its name."""
    import imageio.v3 as iio

    out = tmp_path / f"ball{suffix}"
    out.write_bytes(b"previous take")
    p = Preview(_MeshShot(), off_screen=True, window_size=(64, 48))
    try:
        step = p.step
        calls = []

        def failing_step():
            calls.append(1)
            if len(calls) == 2:
                raise RuntimeError("simulation blew up")
            step()

        p.step = failing_step
        with pytest.raises(RuntimeError, match="blew up"):
            p.record(out, frames=4)
        assert out.read_bytes() == b"previous take"
        assert _leftovers(tmp_path) == []
        p.step = step
        stats = p.record(out, frames=3)
    finally:
        p.close()
    assert stats.frames == 3 and _leftovers(tmp_path) == []
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 3 and frames.std() > 0


def test_screenshot_is_atomic(tmp_path):
    p = Preview(_MeshShot(), off_screen=True, window_size=(64, 48), out_dir=tmp_path)
    try:
        p.plotter.render()
        real = p.plotter.screenshot

        def half_written(filename=None, **kw):
            real(filename, **kw)  # the bytes land (in the temp file) ...
            raise OSError("disk full")  # ... then the write fails

        p.plotter.screenshot = half_written
        with pytest.raises(OSError, match="disk full"):
            p.screenshot()
        assert list(tmp_path.iterdir()) == []  # neither the PNG nor a temp file
        p.plotter.screenshot = real
        path = p.screenshot()
    finally:
        p.close()
    assert path == tmp_path / "meshshot_0000.png" and _leftovers(tmp_path) == []
    import imageio.v3 as iio

    assert iio.imread(path).shape[:2] == (48, 64)


# Shipped scenes too slow on the CPU at full size for a test get smaller overrides.
GRAPH_CHECK_OVERRIDES = {"galaxy_collision": ["plummer[0].count=256", "plummer[1].count=256"]}


@pytest.mark.parametrize("name", sorted(render.scene.shipped_scenes()))
def test_cpu_graph_replay_gives_the_bits_of_plain_launches(name):
    """The preview replays each frame's substeps as a Warp CPU graph; the frames must be
    the very bits of plain launches (what ``kinema run`` does), for every shipped scene,
    across the capture frame and replays of both buffer parities."""
    from render.preview import LiveSource

    over = GRAPH_CHECK_OVERRIDES.get(name, [])
    plain = render.load(name, overrides=over, device="cpu")
    live = LiveSource(render.load(name, overrides=over, device="cpu"))
    assert not plain.simulator.use_graph
    for _ in range(4):
        plain.simulator.step_frame()
        live.step()
    sim_live = live.shot.simulator
    if not getattr(sim_live.solver, "graph_capturable", True):
        assert not sim_live._graphs  # a solver that reads back runs plain launches
    elif sim_live.model.particle_count:
        assert sim_live._graphs  # the frames did run as CPU graphs
    a, b = plain.frame(), live.frame()
    assert a.index == b.index == 4
    pairs = [(pa.positions, pb.positions) for pa, pb in zip(a.points, b.points, strict=True)]
    pairs += [(pa.colors, pb.colors) for pa, pb in zip(a.points, b.points, strict=True)]
    for ma, mb in zip(a.meshes, b.meshes, strict=True):
        pairs.append((ma.points, mb.points))
        if ma.instances is not None:
            pairs.append((ma.instances, mb.instances))
    pairs += [(la.points, lb.points) for la, lb in zip(a.lines, b.lines, strict=True)]
    sa, sb = plain.simulator.state, live.shot.simulator.state
    pairs += [(sa.particle_x, sb.particle_x), (sa.particle_v, sb.particle_v)]
    for x, y in pairs:
        assert np.array_equal(x.numpy(), y.numpy()), name
