"""The preview's interactive loop driven off-screen (VTK through EGL): frames advance with a
readout, the slider and keys scrub back through the host history (within its memory bound),
a written USD stage (Kinema's or any with animated Points / PointInstancer / Mesh / Xform)
plays back at the live run's positions, and the CLI's bad-input paths exit 2."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import render
from render.cli import main
from render.preview import KEYS, Preview, UsdSource

TINY = ["particles[0].count=150", "sim.substeps=1"]
SETS = sum((["--set", s] for s in TINY), [])


def _cloud(shot) -> np.ndarray:
    grp = next(g for g in shot.visuals if getattr(g, "name", None) == "cloud")
    return shot.simulator.state.particle_x.numpy()[grp.start:grp.start + grp.count].copy()


def _reference_cloud(frames: int) -> list[np.ndarray]:
    """The cloud's positions at frames 0..frames-1 from a second, independent run."""
    shot = render.load("demo", overrides=TINY, device="cpu")
    out = [_cloud(shot)]
    for _ in range(frames - 1):
        shot.simulator.step_frame()
        out.append(_cloud(shot))
    return out


def _status(p: Preview) -> str:
    return p.plotter.actors["status"].GetText(0)


def test_play_advances_scrub_goes_back_keys_step():
    ref = _reference_cloud(7)
    shot = render.load("demo", overrides=TINY, device="cpu")
    p = Preview(shot, off_screen=True, window_size=(96, 64), slider=True, realtime=False,
                max_fps=120)
    try:
        seen = []
        stats = p.play(6, on_draw=lambda pv_: seen.append(pv_.cursor))
        # frames advance in order on the simulation thread, each one drawn
        assert stats.frames == 6 and p.cursor == 5 and stats.draws >= 5
        assert seen == sorted(seen) and seen[-1] == 5
        assert shot.simulator.frame == 5  # the producer stops at the session's end
        assert np.array_equal(p.point_views["cloud"].points, ref[5])
        # the readout names the frame, the simulated time and the frame rate
        text = _status(p)
        assert f"frame 5  t = {5 / shot.fps:.3f} s" in text and "frames/s" in text
        fps, draw_ms, cpu_ms = map(float, re.search(
            r"([\d.]+) frames/s \(draw ([\d.]+) ms, CPU ([\d.]+) ms\)", text).groups())
        assert fps > 0 and draw_ms > 0 and cpu_ms > 0
        assert stats.fps > 0 and stats.cpu_time > 0
        # ... and the simulation's rate with its thread's CPU time per frame (its floor),
        # which cannot exceed the wall time it took
        sim_fps, sim_ms = map(float, re.search(r"sim ([\d.]+) frames/s \((\d+) ms CPU\)",
                                               text).groups())
        assert sim_fps > 0 and stats.sim_cpu_ms > 0
        assert stats.sim_cpu * 0.999 <= stats.sim_time + 1e-3
        assert p.history.span() == (0, 5)
        # scrub back (the slider's callback): exactly the positions of frame 2
        p._on_slider(2.2)
        assert p.cursor == 2 and not p.playing
        assert np.array_equal(p.point_views["cloud"].points, ref[2])
        assert p._slider.GetRepresentation().GetValue() == 2
        assert "frame 2  t = " in _status(p) and "(paused)" in _status(p)
        # keys: Left / Right walk the history without simulating
        p.press("Left")
        assert p.cursor == 1 and np.array_equal(p.point_views["cloud"].points, ref[1])
        for _ in range(4):
            p.press("Right")
        assert p.cursor == 5 and shot.simulator.frame == 5
        p.press("n")  # past the history: simulated now
        assert p.cursor == 6 and shot.simulator.frame == 6
        assert np.array_equal(p.point_views["cloud"].points, ref[6])
        listed = {k for key, _ in KEYS for k in key.split("/")}
        assert listed - {"q"} <= set(p.actions)  # q: VTK's own quit
    finally:
        p.close()


def test_history_stays_within_its_bound():
    shot = render.load("demo", overrides=TINY, device="cpu")
    first = Preview(shot, off_screen=True, window_size=(64, 48), realtime=False)
    try:
        first.play(2)
        one = first.history.get(1)
        # bytes of one frame that changes every frame (the cloud, the cloth, ...)
        per_frame = sum(a.nbytes for a in one.arrays()
                        if not any(a is b for b in first.history.get(0).arrays()))
    finally:
        first.close()
    assert per_frame > 0
    bound = 3.5 * per_frame  # room for the shared static arrays and about two frames
    shot = render.load("demo", overrides=TINY, device="cpu")
    p = Preview(shot, off_screen=True, window_size=(64, 48), realtime=False,
                history_mb=bound / 2 ** 20)
    try:
        p.play(10)
        kept = [p.history.get(i) for i in range(10) if i in p.history]
        assert p.history.nbytes <= p.history.max_bytes
        # the bound is counted over distinct arrays (shared static ones once)
        distinct = {id(a): a.nbytes for s in kept for a in s.arrays()}
        assert p.history.nbytes == sum(distinct.values())
        lo, hi = p.history.span()
        assert hi == 9 and 0 < lo < 9 and len(kept) == hi - lo + 1
        p.scrub(0)  # evicted: the oldest frame kept is shown
        assert p.cursor == lo
    finally:
        p.close()


def _world_vertices(view) -> np.ndarray:
    return np.asarray(view.points[: view.k], np.float64)  # (k, V, 3)


def _match_instances(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between each instance block of ``a`` and its nearest one in ``b``."""
    d = np.abs(a[:, None] - b[None]).max(axis=(2, 3))  # (ka, kb)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _match_points(name: str, lv, usd: Preview) -> None:
    """A live point set in the played-back stage: a Points prim (or a PointInstancer of
    spheres) drawn as points, or a PointInstancer of a sphere mesh drawn as instances
    (bounding-box centre = position, half its height = radius, dead ones collapsed)."""
    uv = next((v for k, v in usd.point_views.items()
               if k.split("/")[2].split("[")[0] == name), None)
    alive = lv.radius > 0
    if uv is not None and len(uv.radius) != len(lv.radius):
        # a compact Points prim (emitted particles: only the live ones, in slot order of the
        # writer): the same set of positions and radii as the live run's live slots
        ur = np.asarray(uv.radius)
        up, lp = np.asarray(uv.points)[ur > 0], np.asarray(lv.points)[alive]
        assert len(up) == len(lp), (name, len(up), len(lp))
        ou, ol = np.lexsort(up.T[::-1]), np.lexsort(lp.T[::-1])
        np.testing.assert_allclose(up[ou], lp[ol], atol=1e-6)
        np.testing.assert_allclose(ur[ur > 0][ou], np.asarray(lv.radius)[alive][ol], rtol=1e-5)
        return
    if uv is not None:
        assert np.array_equal(alive, uv.radius > 0), name
        np.testing.assert_allclose(uv.points[alive], lv.points[alive], atol=1e-6)
        np.testing.assert_allclose(uv.radius, lv.radius, rtol=1e-5)
        return
    mv = next(v for k, v in usd.mesh_views.items() if f"/{name}[" in k)
    pts = np.asarray(mv.points[: mv.k], np.float64)
    assert mv.k == len(lv.points), name
    lo, hi = pts.min(axis=1), pts.max(axis=1)
    np.testing.assert_allclose((lo + hi)[alive] / 2, lv.points[alive], atol=1e-5)
    np.testing.assert_allclose((hi - lo)[alive, 1] / 2, lv.radius[alive], rtol=1e-4)
    assert not pts[~alive].any(), name  # dead particles: hidden instances


def test_written_stage_plays_back_at_the_live_positions(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "demo", "--frames", "3", "--renderer", "none", "--device", "cpu",
                 "--out", str(out), *SETS]) == 0
    stage = out / "demo.usdc"
    assert main(["preview", str(stage), "--off-screen", "--out", str(tmp_path / "pv"),
                 "--resolution", "64x48"]) == 0
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "pv" / "demo.gif", index=None).shape[0] == 4  # frames 0..3

    live = Preview(render.load("demo", overrides=TINY, device="cpu"), off_screen=True,
                   window_size=(64, 48), max_triangles=None)
    usd = Preview(UsdSource(stage), off_screen=True, window_size=(64, 48), max_triangles=None)
    try:
        assert usd.source.frames == 4
        usd.play()  # the whole stage, to its end
        assert usd.cursor == 3 and usd.stats.frames == 4
        compared = set()
        for i in range(4):
            if i:
                live.step()
            assert usd.show_frame(i) and usd.cursor == i == live.cursor
            for name, lv in live.point_views.items():
                _match_points(name, lv, usd)
                compared.add(name)
            for name, lv in live.mesh_views.items():
                if name.startswith("lines:"):
                    continue
                a = _world_vertices(lv)
                cands = [_world_vertices(v) for k, v in usd.mesh_views.items()
                         if not k.startswith("lines:") and v.k == lv.k
                         and len(v.base_points) == len(lv.base_points)]
                err = min(_match_instances(a, b) for b in cands)
                assert err < 1e-4, (name, i, err)
                compared.add(name)
        assert {"cloud", "fountain", "cloth", "wheel", "chassis"} <= compared
        # the fountain emits: it has live particles by the last frame
        assert (live.point_views["fountain"].radius > 0).sum() > 0
    finally:
        live.close()
        usd.close()


def _generic_stage(path):
    """A stage Kinema did not write: an animated Xform over a Mesh, time-sampled Points,
    a PointInstancer of a cube mesh with a moving instance and a hidden one."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    st = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.y)
    st.SetStartTimeCode(1)
    st.SetEndTimeCode(3)
    st.SetTimeCodesPerSecond(10)
    xf = UsdGeom.Xform.Define(st, "/root/mover")
    op = xf.AddTranslateOp()
    for t in (1, 2, 3):
        op.Set(Gf.Vec3d(t, 0, 0), t)
    quad = UsdGeom.Mesh.Define(st, "/root/mover/quad")
    quad.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    quad.CreateFaceVertexCountsAttr([4])
    quad.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    pts = UsdGeom.Points.Define(st, "/root/dots")
    for t in (1, 2, 3):
        pts.GetPointsAttr().Set([(0, t, 0), (0, 0, 2 * t)], t)
        pts.GetWidthsAttr().Set([0.2 * t, 0.4], t)
    pi = UsdGeom.PointInstancer.Define(st, "/root/boxes")
    cube = UsdGeom.Mesh.Define(st, "/root/boxes/protos/cube")
    c = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    cube.CreatePointsAttr(c)
    cube.CreateFaceVertexCountsAttr([4] * 6)
    cube.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6,
                                      0, 2, 6, 4, 1, 5, 7, 3])
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/root/boxes/protos/cube")])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    for t in (1, 2, 3):
        pi.CreatePositionsAttr().Set(Vt.Vec3fArray([(0, 0, -5), (0, 10 * t, 0), (3, 0, 0)]), t)
    pi.CreateScalesAttr([(0.5, 0.5, 0.5)] * 3)
    pi.CreateInvisibleIdsAttr([2])
    st.GetRootLayer().Save()


def test_any_usd_with_animated_points_instancer_mesh_xform(tmp_path):
    path = tmp_path / "generic.usda"
    _generic_stage(path)
    src = UsdSource(path)
    assert (src.first, src.last, src.fps) == (1, 3, 10.0)
    p = Preview(src, off_screen=True, window_size=(64, 48), max_triangles=None)
    try:
        assert p.cursor == 1
        for t in (1, 2, 3):
            assert p.show_frame(t)
            assert p.readout().startswith(f"frame {t}  t = {t / 10:.3f} s")
            quad = next(v for k, v in p.mesh_views.items() if k.endswith("quad"))
            want = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], float) + (t, 0, 0)
            np.testing.assert_allclose(quad.points[0], want, atol=1e-6)
            dots = p.point_views["/root/dots"]
            np.testing.assert_allclose(dots.points[:2], [(0, t, 0), (0, 0, 2 * t)], atol=1e-6)
            np.testing.assert_allclose(dots.radius[:2], [0.1 * t, 0.2], rtol=1e-6)
            boxes = next(v for k, v in p.mesh_views.items() if "boxes" in k)
            assert boxes.k == 3
            centres = boxes.points[:3].mean(axis=1)
            np.testing.assert_allclose(centres[:2], [(0, 0, -5), (0, 10 * t, 0)], atol=1e-5)
            ext = boxes.points[1].max(0) - boxes.points[1].min(0)
            np.testing.assert_allclose(ext, [1.0, 1.0, 1.0], atol=1e-5)  # 2 x scale 0.5
            assert np.allclose(boxes.points[2], 0.0)  # the invisible id is collapsed
    finally:
        p.close()


def test_no_display_exits_2_with_the_off_screen_hint(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["preview", "demo"]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--off-screen" in err and "Traceback" not in err
    monkeypatch.setenv("DISPLAY", ":987")  # no X server there
    assert main(["preview", "demo"]) == 2
    assert "cannot open the X display" in capsys.readouterr().err


@pytest.mark.parametrize("argv, name, want", [
    (["preview", "{tmp}/broken.usdc", "--off-screen"], "broken.usdc", "not a readable USD stage"),
    (["preview", "{tmp}/missing.usda", "--off-screen"], "missing.usda", "no such file"),
    (["preview", "{tmp}/blob.bin", "--off-screen"], "blob.bin", "not UTF-8 text"),
    (["run", "{tmp}/broken.usdc", "--out", "{tmp}/runout"], "broken.usdc", "kinema preview"),
    (["preview", "{tmp}/empty.usda", "--off-screen"], "empty.usda", "no Mesh, Points"),
])
def test_unreadable_files_are_clear_errors(tmp_path, capsys, argv, name, want):
    rng = np.random.default_rng(1)
    (tmp_path / "broken.usdc").write_bytes(b"PXR-USDC" + rng.bytes(300))
    (tmp_path / "blob.bin").write_bytes(bytes([0xFF, 0xFE, 0x00, 0x81]) * 64)
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    argv = [a.format(tmp=tmp_path) for a in argv]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert name in err and want in err and "Traceback" not in err
    assert not (tmp_path / "runout").exists()


def test_usd_playback_refuses_set_overrides(tmp_path, capsys):
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    assert main(["preview", str(tmp_path / "empty.usda"), "--off-screen",
                 "--set", "sim.frames=3"]) == 2
    assert "--set" in capsys.readouterr().err


def test_k_writes_the_screenshot_into_the_output_folder(tmp_path):
    import imageio.v3 as iio

    shot = render.load("demo", overrides=TINY, device="cpu")
    assert Preview(shot, off_screen=True, window_size=(32, 24)).out_dir.as_posix() == "out/demo"
    p = Preview(shot, off_screen=True, window_size=(80, 48), out_dir=tmp_path / "demo")
    try:
        p.run(1)
        p.press("k")
        p.press("k")
    finally:
        p.close()
    files = sorted(f.name for f in (tmp_path / "demo").iterdir())
    assert files == ["demo_0000.png", "demo_0001.png"]
    assert iio.imread(tmp_path / "demo" / "demo_0000.png").shape[:2] == (48, 80)


def test_key_legend_left_out_of_recordings(tmp_path):
    import imageio.v3 as iio

    args = ["preview", "demo", "--off-screen", "--frames", "2", "--device", "cpu",
            "--resolution", "320x200", *SETS]
    assert main([*args, "--out", str(tmp_path / "keys")]) == 0
    assert main([*args, "--out", str(tmp_path / "nokeys"), "--no-keys"]) == 0
    with_keys = iio.imread(tmp_path / "keys" / "demo.gif", index=None)[..., :3].astype(int)
    without = iio.imread(tmp_path / "nokeys" / "demo.gif", index=None)[..., :3].astype(int)
    assert with_keys.shape == without.shape == (2, 200, 320, 3)
    # The legend's corner (upper left) differs; the picture elsewhere is the same up to
    # GIF palette quantization (the readout at the bottom left shows a different rate).
    legend = (slice(0, 60), slice(0, 100))
    rest = (slice(0, 120), slice(250, 320))
    for a, b in zip(with_keys, without, strict=True):
        assert np.abs(a[legend] - b[legend]).max(axis=-1).mean() > 4 * max(
            np.abs(a[rest] - b[rest]).max(axis=-1).mean(), 0.25)


def test_instances_merged_into_one_actor_with_inverse_transpose_normals():
    """K instances of one symbol are one actor whose points are M_k p and whose normals
    are (A_k^-1)^T n normalized (NumPy's inverse as the oracle), for rotations, non-uniform
    scales, shear, a mirror and a hidden (zero) instance."""
    from types import SimpleNamespace

    from render import primitives
    from render.frame import Camera, Frame, Light, LightKind, Material

    rng = np.random.default_rng(3)
    sph = primitives.sphere(0.5, segments=8, rings=4)
    k = 6
    mats = np.tile(np.eye(4, dtype=np.float32), (k, 1, 1))
    q, _ = np.linalg.qr(rng.normal(size=(k, 3, 3)))
    mats[:, :3, :3] = q @ np.diag([0.5, 1.0, 2.0]).astype(np.float32)  # rotation x scale
    mats[1, 0, 1] = 0.7  # shear
    mats[2, :3, 0] *= -1.0  # mirrored
    mats[:, :3, 3] = rng.normal(size=(k, 3)) * 3
    mats[4] = 0.0  # hidden
    mesh = primitives.mesh_drawable("ball", sph, material="m", device="cpu", instances=mats)
    frame = Frame(0, 0.0, Camera(eye=(0, 0, 12), target=(0, 0, 0)),
                  [Light(kind=LightKind.POINT, position=(2, 2, 3))],
                  {"m": Material("m")}, meshes=[mesh])
    shot = SimpleNamespace(name="balls", fps=30.0, frame=lambda: frame,
                           render_settings=SimpleNamespace(resolution=(64, 48)),
                           simulator=SimpleNamespace(step_frame=lambda: None))
    p = Preview(shot, off_screen=True, window_size=(64, 48), max_triangles=None)
    try:
        v = p.mesh_views["ball"]
        assert p.n_actors() == 2 + 1  # the merged mesh, the legend, the readout
        p0, n0 = np.asarray(sph.points, np.float64), np.asarray(mesh.normals.numpy(), float)
        for i in range(k):
            a, t = mats[i, :3, :3].astype(np.float64), mats[i, :3, 3]
            np.testing.assert_allclose(v.points[i], p0 @ a.T + t, atol=1e-5)
            if i == 4:
                assert not v.normals[i].any()
                continue
            want = n0 @ np.linalg.inv(a)  # rows: ((A^-1)^T n)^T
            want /= np.linalg.norm(want, axis=1, keepdims=True)
            np.testing.assert_allclose(v.normals[i], want, atol=1e-5)
    finally:
        p.close()


def test_pause_and_step_while_the_simulation_thread_runs():
    """Space then n in the window's loop: the step is simulated on the producer thread and
    shown on a later redraw (the drawing never waits for it)."""
    ref = _reference_cloud(4)
    shot = render.load("demo", overrides=TINY, device="cpu")
    p = Preview(shot, off_screen=True, window_size=(64, 48), realtime=False, max_fps=200)
    log = []

    def on_draw(pv_):
        if pv_.cursor == 2 and not log:
            pv_.press("space")  # pause at frame 2
            pv_.press("n")  # ... and step once
            log.append(pv_.stats.draws)
        elif log and pv_.cursor == 3:
            log.append(pv_.stats.draws)
            pv_._done = True  # end the session here

    try:
        p.play(seconds=600, on_draw=on_draw)  # a bound only: ends at frame 3
        assert len(log) == 2 and not p.playing and p.cursor == 3
        assert np.array_equal(p.point_views["cloud"].points, ref[3])
    finally:
        p.close()


@pytest.mark.parametrize("opt", [["--frames", "0"], ["--history-mb", "-1"],
                                 ["--max-triangles", "-5"]])
def test_bad_preview_options_exit_2(tmp_path, capsys, opt):
    assert main(["preview", "demo", "--off-screen", "--out", str(tmp_path), *opt]) == 2
    assert opt[0] in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.skipif(shutil.which("xvfb-run") is None,
                    reason="needs xvfb-run (apt-get install xvfb xauth) for a real window")
def test_real_window_under_xvfb():
    """Real preview windows (Xvfb, GLX on llvmpipe; ``tests/_preview_window_probe.py``):

    - the window renders only a changed view: once per new frame or readout change
      (pyvista's timer event rendered after every 60 Hz tick);
    - the q key ends the session;
    - the simulation thread is not starved of the GIL by the window's event loop: a step
      that takes the GIL 20 times (1 ms sleeps) costs ~0.02-0.03 s per frame (inside VTK's
      Start() loop it took 0.25 s: the GIL came free only in the window's callbacks).
    """
    import json

    env = {k: v for k, v in os.environ.items()  # (earlier off-screen previews set it to EGL)
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "VTK_DEFAULT_OPENGL_WINDOW")}
    probe = Path(__file__).with_name("_preview_window_probe.py")
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable,
                           str(probe)], capture_output=True, text=True, timeout=300, env=env,
                          cwd=probe.parent.parent)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("PROBE ")), None)
    assert line, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = json.loads(line[len("PROBE "):])
    play = out["play"]
    assert play["frames"] == 24
    # ticks come at max_fps (60/s): a render per tick would be ~60 * seconds
    assert play["draws"] <= 24 + 4 * play["seconds"] + 4, play
    assert play["draws"] <= play["renders"] <= play["draws"] + 2, play
    assert out["q"] == {"frames": 6, "cursor": 5}
    assert out["gil"]["frames"] == 12
    assert out["gil"]["seconds_per_sim_frame"] < 0.1, out["gil"]
