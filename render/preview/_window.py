"""The preview window: VTK views of a source, a frame-rate readout, a time slider, keys.

Interactive, the window's own loop (window events, then one tick at up to ``max_fps``)
advances, updates the readout and draws when the view changed, while a producer thread
simulates the live scene (or reads the stage) ahead of it (Warp's kernels and VTK's renders
release the GIL, and the loop sleeps between ticks rather than waiting inside VTK's
``Start()``, which holds it; so on two cores the simulation and llvmpipe's drawing
overlap). Playback advances at the scene's fps in wall time, or as fast as frames come when
that is slower; orbit and zoom stay at the drawing rate either way.
Every frame shown goes into the history (host memory, bounded by ``history_mb``), which the
slider and the arrow keys scrub. :meth:`Preview.play` runs the same ticks without the
window's events (off-screen: tests, benchmarks). :meth:`Preview.run` /
:meth:`Preview.record` run in the calling thread, one frame per image.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..frame import Frame, LightKind
from ._history import History, Snapshot, capture, linear_to_srgb8
from ._sources import as_source
from ._views import LinesView, MeshView, PointsView

KEYS = [
    ("space", "pause / play"),
    ("n", "step one frame"),
    ("Left/Right", "frame back / forward (history)"),
    ("b", "reset to frame 0"),
    ("1", "toggle particles"),
    ("2", "toggle meshes"),
    ("x", "toggle wireframe"),
    ("k", "screenshot"),
    ("q", "quit"),
]
POINT_STYLES = ("spheres", "gaussian")
# Default triangle budget: above it, static symbols drawn many times are drawn simplified.
# llvmpipe on two cores draws about this many lit triangles at 640x360 in ~10 ms.
DEFAULT_MAX_TRIANGLES = 60_000
DEFAULT_HISTORY_MB = 256.0
# Frames the simulation thread may run ahead of the one shown.
AHEAD = 2


def resident_memory_bytes() -> int:
    """This process's resident set size [bytes] (Linux /proc; 0 where unavailable)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _require_pyvista():
    try:
        import pyvista as pv
    except ImportError as exc:
        raise RuntimeError(f"the preview needs the Python package 'pyvista' "
                           f"(pip install pyvista): {exc}") from exc
    return pv


@dataclass
class PreviewStats:
    """What a run or a window session measured.

    Attributes:
        frames: Frames shown (distinct frame indices drawn in order).
        draws: Redraws of the window asked for by the preview (a new frame, the readout).
        renders: Every render of the window: the preview's draws plus the ones VTK's
            interactor makes itself (orbit, zoom, widgets).
        wall_time: [s] from the first to the last draw.
        draw_times: [s] per draw: applying the frame to VTK plus VTK's render.
        sim_frames: Frames the simulation produced; sim_time: [s] it spent on them;
            sim_cpu: [s] CPU time of the thread that produced them (the simulation's
            floor: 1000 / ``sim_cpu_ms`` frames/s on a core of its own).
        cpu_time: [s] CPU time of the whole process (all threads: llvmpipe's, the
            simulation's) over the session; unlike wall time it does not grow when other
            processes share the cores.
    """

    frames: int = 0
    draws: int = 0
    renders: int = 0
    wall_time: float = 0.0
    rss_start: int = 0
    rss_end: int = 0
    actors: list[int] = field(default_factory=list)
    draw_times: list[float] = field(default_factory=list)
    sim_frames: int = 0
    sim_time: float = 0.0
    sim_cpu: float = 0.0
    cpu_time: float = 0.0

    @property
    def fps(self) -> float:
        """Draws per second of wall time."""
        return self.draws / self.wall_time if self.draws and self.wall_time > 0 else 0.0

    @property
    def frames_fps(self) -> float:
        """Distinct frames shown per second of wall time."""
        return self.frames / self.wall_time if self.wall_time > 0 else 0.0

    @property
    def cpu_ms(self) -> float:
        """[ms] process CPU time per draw."""
        return 1e3 * self.cpu_time / self.draws if self.draws else 0.0

    @property
    def draw_ms(self) -> float:
        return 1e3 * float(np.median(self.draw_times)) if self.draw_times else 0.0

    @property
    def sim_fps(self) -> float:
        return self.sim_frames / self.sim_time if self.sim_time > 0 else 0.0

    @property
    def sim_cpu_ms(self) -> float:
        """[ms] CPU time per simulated frame (stepping, Frame assembly, host snapshot)."""
        return 1e3 * self.sim_cpu / self.sim_frames if self.sim_frames else 0.0

    def summary(self) -> str:
        return (f"{self.frames} frames shown, {self.draws} draws ({self.renders} renders of "
                f"the window) in {self.wall_time:.2f} s: "
                f"{self.fps:.1f} frames/s drawn (median draw {self.draw_ms:.1f} ms, "
                f"{self.cpu_ms:.1f} ms CPU per draw); {self.frames_fps:.1f} new frames/s; "
                f"simulation {self.sim_fps:.1f} frames/s ({self.sim_cpu_ms:.1f} ms CPU per "
                f"frame)")


class _Clock:
    """Frames/s over the last second of draws, the time of the last draws, and the CPU
    time the drawing took (the process's CPU time less the simulation's): wall-clock
    rates drop when other processes share the cores, CPU time per draw does not."""

    def __init__(self):
        self.ticks: deque = deque(maxlen=240)
        self.draw: deque = deque(maxlen=30)
        self.cpu: deque = deque(maxlen=30)  # [s] drawing CPU time (cumulative) at each tick

    def tick(self, t: float, draw_s: float, cpu: float = 0.0) -> None:
        self.ticks.append(t)
        self.draw.append(draw_s)
        self.cpu.append(cpu)

    def cpu_ms(self) -> float:
        """[ms] CPU time per draw over the last draws (all threads but the simulation's)."""
        if len(self.cpu) < 2:
            return 0.0
        return 1e3 * (self.cpu[-1] - self.cpu[0]) / (len(self.cpu) - 1)

    def fps(self) -> float:
        if len(self.ticks) < 2:
            return 0.0
        last = self.ticks[-1]
        recent = [t for t in self.ticks if t >= last - 1.0]
        if len(recent) < 2:
            recent = list(self.ticks)[-2:]
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def draw_ms(self) -> float:
        return 1e3 * float(np.median(self.draw)) if self.draw else 0.0


class _Producer(threading.Thread):
    """Steps a live source (or reads a stage) ahead of the window on its own thread."""

    def __init__(self, preview: Preview):
        super().__init__(name="kinema-preview-sim", daemon=True)
        self.preview = preview
        self.cond = threading.Condition()
        self.want = -1
        self.stopping = False
        self.error: BaseException | None = None

    def request(self, index: int) -> None:
        """Have the frames up to ``index`` ready (the cursor may have moved: look again)."""
        with self.cond:
            self.want = max(self.want, index)
            self.cond.notify()

    def stop(self) -> None:
        with self.cond:
            self.stopping = True
            self.cond.notify()
        self.join()

    def run(self) -> None:
        import warp as wp

        p = self.preview
        device = p.source.device
        try:
            with wp.ScopedDevice(device) if device is not None else _nullcontext():
                while True:
                    with self.cond:
                        while not self.stopping and (index := p._next_missing(self.want)) \
                                is None:
                            self.cond.wait()
                        if self.stopping:
                            return
                    p._produce(index)
        except BaseException as exc:  # reported by the window (readout and on close)
            self.error = exc


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class Preview:
    """A PyVista window (or off-screen plotter) that plays a shot or a USD stage.

    Args:
        source: A loaded shot (``render.load(...)``), a :class:`render.preview.UsdSource`,
            or any object with the shot's ``frame()`` / ``simulator.step_frame()``.
        off_screen: Render without a window (EGL/OSMesa builds of VTK).
        window_size: (width, height) [px]; default: the scene's resolution, capped at 1280.
        point_style: "spheres" (lit spheres with per-particle radius) or "gaussian"
            (gaussian splats with per-particle radius).
        show_keys: Draw the key bindings in the window.
        show_readout: Draw the frame / time / frames-per-second readout.
        slider: Show the time slider (default: in windows, not off-screen).
        out_dir: Where screenshots go (default: ``out/<name>``, the run's output folder).
        history_mb: Host memory [MB] for frames kept for scrubbing back (oldest dropped).
        max_triangles: Triangle budget; above it static instanced symbols are drawn with
            simplified prototypes (None: always the full meshes).
        max_fps: Upper bound of the window's redraw rate.
        multi_samples: MSAA samples (0: off; on llvmpipe 4 samples cost ~4x the time).
        realtime: Play at the scene's fps in wall time (False: each frame as soon as it is
            simulated, as benchmarks do).
        cpu_graph: Simulate a live scene on the CPU by replaying each frame's substeps as
            a Warp CPU graph (:func:`render.preview.replay_frames_on_cpu`: the same bits,
            less Python per kernel launch; False: plain launches, as ``kinema run``).

    Examples:
        >>> import render
        >>> from render.preview import Preview
        >>> shot = render.load("demo", overrides=["particles[0].count=100"], device="cpu")
        >>> p = Preview(shot, off_screen=True, window_size=(160, 120))
        >>> p.record("/tmp/demo_preview.gif", frames=3)   # doctest: +SKIP
    """

    def __init__(self, source, *, off_screen: bool = False,
                 window_size: tuple[int, int] | None = None, point_style: str = "spheres",
                 show_keys: bool = True, show_readout: bool = True, slider: bool | None = None,
                 out_dir: Path | None = None, history_mb: float = DEFAULT_HISTORY_MB,
                 max_triangles: int | None = DEFAULT_MAX_TRIANGLES, max_fps: float = 60.0,
                 multi_samples: int = 0, realtime: bool = True, cpu_graph: bool = True):
        if off_screen and not os.environ.get("DISPLAY"):
            # VTK's wheels try X first and warn; headless, go straight to EGL
            os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        pv = _require_pyvista()
        if point_style not in POINT_STYLES:
            raise ValueError(f"point_style must be one of {POINT_STYLES}, got '{point_style}'")
        if history_mb < 0:
            raise ValueError(f"history_mb must be >= 0, got {history_mb}")
        self.pv = pv
        self.source = as_source(source, cpu_graph=cpu_graph)
        self.point_style = point_style
        self.out_dir = Path(out_dir) if out_dir is not None else Path("out") / self.source.name
        if window_size is None:
            w, h = self.source.resolution
            scale = min(1.0, 1280 / max(w, 1))
            window_size = (max(int(w * scale), 16), max(int(h * scale), 16))
        self.window_size = tuple(int(v) for v in window_size)
        self.max_triangles = max_triangles
        self.max_fps = float(max_fps)
        self.history = History(int(history_mb * 2 ** 20))
        self._pinned: dict = {}
        self._lock = threading.Lock()  # guards latest / the source while a producer runs
        self.playing = True
        self.show = {"points": True, "meshes": True}
        self.wireframe = False
        self.screenshots = 0
        self.clock = _Clock()
        self.stats = PreviewStats()
        self._producer: _Producer | None = None
        self._end: int | None = None  # last frame index of a playing session
        self._done = False
        self._pending: int | None = None  # a stepped frame the simulation thread delivers
        self._dirty = True  # the view changed since it was last drawn
        self._sim_cpu = 0.0  # [s] CPU time spent simulating / reading frames (all threads)
        self.redraw_always = False  # draw on every tick even when nothing changed
        self._cpu0 = 0.0
        self.realtime = realtime
        self._due = 0.0
        self._readout_at = 0.0
        self.error: BaseException | None = None
        self.shown: Snapshot | None = None
        self.cursor = 0
        theme = pv.themes.DocumentTheme()
        theme.multi_samples = int(multi_samples)
        theme.anti_aliasing = "msaa" if multi_samples else None
        self.plotter = pv.Plotter(off_screen=off_screen, window_size=list(self.window_size),
                                  theme=theme)
        self.off_screen = off_screen
        frame = self.source.frame()
        self.plotter.set_background(tuple(linear_to_srgb8(frame.background) / 255.0))
        self.point_views: dict[str, PointsView] = {}
        self.mesh_views: dict = {}
        self._tris: dict[str, np.ndarray] = {}
        self._build(frame)
        self._lights(frame)
        self.apply_camera(frame)
        self._keys_actor = None
        if show_keys:
            text = "\n".join(f"{k:>10s}  {what}" for k, what in KEYS)
            self._keys_actor = self.plotter.add_text(text, position="upper_left", font_size=7,
                                                     name="keys")
        self._status = (self.plotter.add_text("", position="lower_left", font_size=8,
                                              name="status") if show_readout else None)
        self._slider = None
        if slider if slider is not None else not off_screen:
            self._add_slider()
        self._bind_keys()
        self._watch_renders()
        snap = capture(frame, self._host, camera=self.follow_camera, indices=self._tris)
        self.history.append(snap)
        self.latest = snap.index
        self.cursor = snap.index
        self._apply(snap)

    # -- building (once) -------------------------------------------------------------
    def _build(self, frame: Frame) -> None:
        pv, plotter = self.pv, self.plotter
        for pts in frame.points:
            self.point_views[pts.name] = PointsView(plotter, pv, pts.name,
                                                    frame.material(pts.material), pts.size,
                                                    self.point_style)
        targets = self._lod_targets(frame)
        for mesh in frame.meshes:
            tris = mesh.indices.numpy().reshape(-1, 3)
            self._tris[mesh.name] = tris
            k = 1 if mesh.instances is None else mesh.instances.shape[0]
            mats = None
            if mesh.instances is not None:
                mats = mesh.instances.numpy().reshape(-1, 4, 4) @ np.asarray(mesh.world)
            mirrored = bool(mats is not None and len(mats)
                            and (np.linalg.det(mats[:, :3, :3]) < 0).any())
            normals = None if mesh.normals is None else mesh.normals.numpy()
            rgb = None if mesh.colors is None else linear_to_srgb8(mesh.colors.numpy())
            self.mesh_views[mesh.name] = MeshView(
                plotter, pv, mesh.name, frame.material(mesh.material), mesh.points.numpy(),
                tris, normals, rgb, k, deforming=mesh.deforming,
                target_tris=targets.get(mesh.name), mirrored=mirrored)
        for ls in frame.lines:
            self.mesh_views[f"lines:{ls.name}"] = LinesView(
                plotter, pv, ls.name, ls.points.numpy(), ls.indices.numpy(), ls.color,
                ls.width, ls.world)

    def _lod_targets(self, frame: Frame) -> dict[str, int]:
        """Triangles per prototype for meshes that must be simplified to fit the budget.

        Only static, uncoloured meshes are simplified, in proportion: each keeps the same
        fraction of its triangles so that all meshes together fit ``max_triangles``."""
        if self.max_triangles is None:
            return {}
        fixed, free = 0, {}
        for m in frame.meshes:
            t = m.indices.shape[0] // 3
            k = 1 if m.instances is None else m.instances.shape[0]
            if m.deforming or m.colors is not None:
                fixed += t * k
            else:
                free[m.name] = (t, k)
        total = sum(t * k for t, k in free.values())
        room = self.max_triangles - fixed
        if total <= room or total == 0:
            return {}
        frac = max(room, 0) / total
        return {name: int(t * frac) for name, (t, k) in free.items()}

    def _lights(self, frame: Frame) -> None:
        """Scene lights approximated by VTK lights (same positions, cones, attenuation)."""
        pv = self.pv
        self.plotter.remove_all_lights()
        for li in frame.lights:
            color = np.asarray(li.diffuse, np.float64)
            intensity = float(color.max())
            if li.kind == LightKind.AMBIENT or intensity <= 0:
                continue  # VTK has no ambient light; the actors' ambient term stands in
            c = tuple(color / intensity)
            d = np.asarray(li.direction, np.float64)
            d = d / (np.linalg.norm(d) or 1.0)
            if li.kind == LightKind.DIRECTIONAL:
                light = pv.Light(position=tuple(-d), focal_point=(0, 0, 0), color=c,
                                 intensity=intensity, positional=False)
            else:
                pos = np.asarray(li.position, np.float64)
                light = pv.Light(position=tuple(pos), focal_point=tuple(pos + d), color=c,
                                 intensity=intensity, positional=True)
                light.attenuation_values = tuple(map(float, li.attenuation))
                light.cone_angle = (float(np.degrees(li.spot_cutoff))
                                    if li.kind == LightKind.SPOT else 180.0)
                if li.kind == LightKind.SPOT:
                    light.exponent = float(li.spot_exponent)
            self.plotter.add_light(light)
        if not self.plotter.renderer.lights:
            self.plotter.add_light(pv.Light(light_type="headlight"))

    def apply_camera(self, frame_or_camera) -> None:
        cam = getattr(frame_or_camera, "camera", frame_or_camera)
        self._dirty = True
        c = self.plotter.camera
        c.position, c.focal_point, c.up = tuple(cam.eye), tuple(cam.target), tuple(cam.up)
        if cam.projection == "orthographic":
            c.enable_parallel_projection()
            c.parallel_scale = 0.5 * cam.ortho_height
        else:
            c.view_angle = float(np.degrees(cam.fov_y))
        c.clipping_range = (cam.near, cam.far)

    def _add_slider(self) -> None:
        lo = self.source.first
        hi = self.source.last if self.source.seekable else lo + 1
        self._slider = self.plotter.add_slider_widget(
            self._on_slider, rng=[lo, max(hi, lo + 1)], value=lo, title="frame",
            pointa=(0.45, 0.07), pointb=(0.97, 0.07), style="modern", fmt="%.0f",
            interaction_event="always")

    # -- frames ----------------------------------------------------------------------
    @property
    def shot(self):
        """The live Shot played (None when playing back a USD stage)."""
        return getattr(self.source, "shot", None)

    @property
    def follow_camera(self) -> bool:
        """True when the scene animates its camera (then the view follows it)."""
        return bool(self.source.camera_animated)

    def _host(self, arr) -> np.ndarray:
        """NumPy view of a Warp array: the array itself on the CPU, a reused pinned host
        buffer on CUDA (one device-to-host copy per array and frame, no allocation)."""
        if not arr.device.is_cuda:
            return arr.numpy()
        import warp as wp

        key = (id(arr), arr.dtype, arr.shape)
        buf = self._pinned.get(key)
        if buf is None:
            if len(self._pinned) > 64:  # arrays made fresh every frame: do not pile up
                self._pinned.clear()
            buf = self._pinned[key] = (wp.empty(arr.shape, dtype=arr.dtype, device="cpu",
                                                pinned=True), arr)
        wp.copy(buf[0], arr)
        wp.synchronize_device(arr.device)
        return buf[0].numpy()

    def _capture(self, frame: Frame) -> Snapshot:
        return capture(frame, self._host, previous=self.history.latest(),
                       camera=self.follow_camera, indices=self._tris)

    def _next_missing(self, want: int) -> int | None:
        """The next frame to simulate (live: the one after the latest) or to read (a
        stage: the first after the cursor that is not kept) up to ``want``, or None."""
        if not self.source.seekable:
            return self.latest + 1 if self.latest < want else None
        for i in range(self.cursor + 1, min(want, self.source.last) + 1):
            if i not in self.history:
                return i
        return None

    def _produce(self, index: int | None = None) -> Snapshot:
        """Simulate the next frame (live) or read frame ``index`` (a stage) into the
        history (any thread)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        if self.source.seekable:
            frame = self.source.frame_at(self.cursor + 1 if index is None else index)
        else:
            self.source.step()
            frame = self.source.frame()
        snap = self._capture(frame)
        self.history.append(snap)
        with self._lock:
            self.latest = max(self.latest, snap.index)
            self.stats.sim_frames += 1
            self.stats.sim_time += time.perf_counter() - t0
            cpu = time.thread_time() - c0  # Warp's CPU kernels run in this thread
            self.stats.sim_cpu += cpu
            self._sim_cpu += cpu
        return snap

    def _snapshot(self, index: int) -> Snapshot | None:
        """The frame ``index`` from the history, or read from a seekable source."""
        snap = self.history.get(index)
        if snap is None and self.source.seekable and \
                self.source.first <= index <= self.source.last:
            snap = capture(self.source.frame_at(index), self._host,
                           previous=self.history.latest(), camera=self.follow_camera,
                           indices=self._tris)
            self.history.append(snap)
            self.latest = max(self.latest, index)
        return snap

    def _apply(self, snap: Snapshot) -> None:
        """Write ``snap`` into the VTK arrays (nothing is re-added)."""
        for name, s in snap.points.items():
            v = self.point_views.get(name)
            if v is not None:
                v.apply(s)
        for name, s in snap.meshes.items():
            v = self.mesh_views.get(name)
            if v is not None:
                v.apply(s)
        for name, pts in snap.lines.items():
            v = self.mesh_views.get(f"lines:{name}")
            if v is not None:
                v.apply(pts)
        if snap.camera is not None:
            self.apply_camera(snap.camera)
        if self.shown is None or snap.index != self.shown.index:
            self.stats.frames += 1
        self.shown = snap
        self.cursor = snap.index
        self._dirty = True
        self._update_slider()
        self._update_readout(force=True)

    def update(self, frame: Frame) -> None:
        """Show ``frame`` (captured into the history first)."""
        snap = self._capture(frame)
        self.history.append(snap)
        self.latest = max(self.latest, snap.index)
        self._apply(snap)

    def show_frame(self, index: int) -> bool:
        """Show frame ``index`` from the history (or the stage); False if it is not kept."""
        snap = self._snapshot(int(index))
        if snap is None:
            return False
        self._apply(snap)
        return True

    def n_actors(self) -> int:
        return len(self.plotter.renderer.actors)

    @property
    def triangles(self) -> int:
        """Triangles drawn per frame over all meshes (after simplification)."""
        return sum(v.triangles for v in self.mesh_views.values() if isinstance(v, MeshView))

    # -- readout and slider ----------------------------------------------------------
    def readout(self) -> str:
        """The readout's lines: frame and time (and "(paused)"), the drawing's rates, the
        simulation's rates and the history kept (short lines: the slider shares the bottom)."""
        snap = self.shown
        lines = [f"frame {snap.index}  t = {snap.time:.3f} s" if snap is not None else ""]
        if not self.playing:
            lines[0] += "   (paused)"
        lines.append(f"{self.clock.fps():5.1f} frames/s (draw {self.clock.draw_ms():.1f} ms, "
                     f"CPU {self.clock.cpu_ms():.1f} ms)")
        more = []
        if self.stats.sim_time > 0:
            what = "read" if self.source.seekable else "sim"
            more.append(f"{what} {self.stats.sim_fps:.1f} frames/s "
                        f"({self.stats.sim_cpu_ms:.0f} ms CPU)")
        span = self.history.span()
        if span is not None:
            mb = 2 ** 20
            more.append(f"history {span[0]}-{span[1]} "
                        f"({self.history.nbytes / mb:.0f}/{self.history.max_bytes / mb:.0f} MB)")
        if more:
            lines.append("   ".join(more))
        if self.error is not None:
            lines.append(f"error: {self.error}")
        return "\n".join(lines)

    def _update_readout(self, *, force: bool = False) -> None:
        if self._status is None:
            return
        now = time.perf_counter()
        if force or now - self._readout_at > 0.25:  # text is re-rasterized when it changes
            text = self.readout()
            if text != self._status.GetText(0):
                self._status.SetText(0, text)
                self._dirty = True
            self._readout_at = now

    def _update_slider(self) -> None:
        if self._slider is None:
            return
        rep = self._slider.GetRepresentation()
        if self.source.seekable:
            lo, hi = self.source.first, self.source.last
        else:
            span = self.history.span() or (self.cursor, self.cursor)
            lo, hi = span[0], max(span[1], self.latest)
        rep.SetMinimumValue(lo)
        rep.SetMaximumValue(max(hi, lo + 1))
        rep.SetValue(self.cursor)

    def _on_slider(self, value) -> None:
        index = int(round(float(value)))
        if self.shown is not None and index != self.cursor:  # (VTK also calls on creation)
            self.scrub(index)

    # -- controls --------------------------------------------------------------------
    def scrub(self, index: int) -> None:
        """Pause and show frame ``index`` (the nearest one kept, for a live source)."""
        self.playing = False
        snap = self._snapshot(index)
        if snap is None:
            snap = self.history.nearest(index)
        if snap is not None:
            self._apply(snap)

    def step(self) -> None:
        """Show the next frame: from the history when scrubbed back, else simulate it."""
        nxt = self.cursor + 1
        snap = self._snapshot(nxt)
        if snap is None:
            if self.source.seekable:
                return  # at the end of the stage
            if self._producer is not None:  # the simulation thread delivers it (next tick)
                self._pending = nxt
                self._producer.request(nxt)
                return
            snap = self._produce()
        self._apply(snap)

    def step_back(self) -> None:
        snap = self._snapshot(self.cursor - 1)
        if snap is not None:
            self._apply(snap)

    def reset(self) -> None:
        """Back to frame 0: a live scene is reloaded (history cleared), a stage rewound."""
        running = self._producer is not None
        self._stop_producer()
        self.source.reset()
        self.history.clear()
        snap = capture(self.source.frame(), self._host, camera=self.follow_camera,
                       indices=self._tris)
        self.history.append(snap)
        self.latest = snap.index
        self.shown = None
        self._apply(snap)
        self.apply_camera(self.source.frame())
        if running:
            self._start_producer()

    def toggle(self, what: str) -> None:
        self._dirty = True
        self.show[what] = not self.show[what]
        views = self.point_views.values() if what == "points" else self.mesh_views.values()
        for v in views:
            for a in v.actors:
                a.SetVisibility(self.show[what])

    def toggle_wireframe(self) -> None:
        self._dirty = True
        self.wireframe = not self.wireframe
        for v in self.mesh_views.values():
            for a in v.actors:
                a.prop.style = "wireframe" if self.wireframe else "surface"

    def screenshot(self) -> Path:
        """Write the view as ``<out_dir>/<name>_NNNN.png`` (atomically: temp file, rename)."""
        from ..io import atomic_path

        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / f"{self.source.name}_{self.screenshots:04d}.png"
        with atomic_path(path) as tmp:
            self.plotter.screenshot(str(tmp))
        self.screenshots += 1
        return path

    def _bind_keys(self) -> None:
        def play():
            self.playing = not self.playing
            self._due = time.perf_counter()

        def step():
            if not self.playing:
                self.step()

        def back():
            self.playing = False
            self.step_back()

        self.actions = {"space": play, "n": step, "Right": step, "Left": back, "b": self.reset,
                        "1": lambda: self.toggle("points"), "2": lambda: self.toggle("meshes"),
                        "x": self.toggle_wireframe, "k": self._key_screenshot}
        for k, fn in self.actions.items():
            self.plotter.add_key_event(k, fn)

    def press(self, key: str) -> None:
        """Do what pressing ``key`` in the window does (the bindings of :data:`KEYS`)."""
        if key not in self.actions:
            raise KeyError(f"no key '{key}' (keys: {', '.join(self.actions)})")
        self.actions[key]()

    def _key_screenshot(self) -> None:
        path = self.screenshot()
        print(f"kinema preview: wrote {path}", file=sys.stderr)

    # -- drawing ---------------------------------------------------------------------
    def draw(self) -> float:
        """Render once; returns the seconds VTK took."""
        t0 = time.perf_counter()
        self._dirty = False
        self.plotter.render()
        t1 = time.perf_counter()
        self.stats.draws += 1
        self.stats.draw_times.append(t1 - t0)
        return t1 - t0

    def _watch_renders(self) -> None:
        """Feed every render of the window to the readout's clock: ours and the ones VTK's
        interactor makes while the user orbits or zooms."""
        win = self.plotter.render_window
        if win is None:
            return
        start = [0.0]

        def on_start(*_):
            start[0] = time.perf_counter()

        def on_end(*_):
            t = time.perf_counter()
            self.stats.renders += 1
            self.clock.tick(t, t - start[0], time.process_time() - self._sim_cpu)

        win.AddObserver("StartEvent", on_start)
        win.AddObserver("EndEvent", on_end)

    def _advance(self, now: float) -> None:
        """Interactive playback: move to the next frame when it is due and available."""
        period = 1.0 / max(self.source.fps, 1e-3)
        if self._producer is not None and self._producer.error is not None and \
                self.error is None:
            self.error = self._producer.error
            self.playing = False
            print(f"kinema preview: simulation stopped: {self.error}", file=sys.stderr)
        if self._pending is not None:  # a step asked of the simulation thread, while paused
            snap = self.history.get(self._pending)
            if snap is not None:
                self._pending = None
                self._apply(snap)
        if not self.playing or self.error is not None:
            return
        end = self._end
        nxt = self.cursor + 1
        if end is not None and nxt > end:
            return
        if self._producer is not None:
            want = nxt + AHEAD - 1
            self._producer.request(want if end is None else min(want, end))
        if self.realtime and now < self._due:
            return
        if self.source.seekable and nxt > self.source.last:
            self.playing = False  # end of the stage
            return
        # with a producer the next frame comes from its thread (drawing goes on meanwhile)
        snap = self.history.get(nxt) if self._producer is not None else self._snapshot(nxt)
        if snap is None:
            return
        self._apply(snap)
        self._due = max(self._due + period, now - period)

    def _tick(self, *_):
        """One turn of the interactive loop: advance when due, update the readout, and
        draw when something changed (an unchanged view is not drawn again: on two cores
        the CPU goes to the simulation thread instead; VTK draws orbit and zoom itself)."""
        t0 = time.perf_counter()
        self._advance(t0)
        self._update_readout()
        apply_s = time.perf_counter() - t0
        if self._dirty or self.redraw_always:
            self.draw()
            self.stats.draw_times[-1] += apply_s
        if self._end is not None and self.cursor >= self._end:
            self._done = True

    def _start_producer(self) -> None:
        if self._producer is not None:
            return
        self._producer = _Producer(self)
        self._producer.start()

    def _stop_producer(self) -> None:
        if self._producer is not None:
            self._producer.stop()
            self._producer = None

    def _begin(self, frames: int | None) -> None:
        """Start a playing session: ``frames`` frames from the current one (None: no end)."""
        self._end = None if frames is None else self.cursor + max(int(frames), 1) - 1
        self._done = False
        self.playing = True
        self._due = time.perf_counter()
        self.stats = PreviewStats(frames=1, rss_start=resident_memory_bytes())
        self._cpu0 = time.process_time()
        self._start_producer()

    def _finish(self, t0: float) -> PreviewStats:
        self._stop_producer()
        self.stats.wall_time = time.perf_counter() - t0
        self.stats.cpu_time = time.process_time() - self._cpu0
        self.stats.rss_end = resident_memory_bytes()
        if self.error is not None:
            raise self.error
        return self.stats

    def show_window(self, *, frames: int | None = None) -> PreviewStats:
        """Open the window and play until it is closed (or ``frames`` frames were shown)."""
        self._begin(frames)
        t0 = time.perf_counter()
        try:
            # pyvista's show() opens the window and, with interactive_update, returns
            # instead of entering VTK's event loop: the loop below is our own. VTK's
            # interactor Start() holds the GIL while it waits for events, so the simulation
            # thread advanced only inside the window's Python callbacks (measured under
            # Xvfb: demo's simulation at 211 ms per frame beside a 200 ms timer, 68 ms
            # beside a 16 ms one, for 36 ms of CPU). And pyvista's add_timer_event renders
            # the whole window after every tick even when nothing changed.
            self.plotter.show(title=f"kinema preview: {self.source.name}", auto_close=False,
                              interactive_update=True)
            iren = self.plotter.iren.interactor
            if not iren.GetInitialized():
                iren.Initialize()
            self._window_loop(iren)
        finally:
            stats = self._finish(t0)
        return stats

    def _window_loop(self, iren) -> None:
        """Until the window closes (q, the close button) or the session ends: the window's
        events (keys, mouse: VTK renders orbit and zoom itself), then one :meth:`_tick`
        (advance, readout, draw a changed view) at up to ``max_fps``. Between ticks the
        thread sleeps without the GIL, so the simulation thread runs."""
        period = 1.0 / self.max_fps if self.max_fps > 0 else 0.0
        nxt = time.perf_counter()
        while not self._done:
            iren.ProcessEvents()
            if iren.GetDone():
                break
            now = time.perf_counter()
            if now < nxt:
                time.sleep(nxt - now)
            nxt = max(nxt + period, time.perf_counter() - period)
            self._tick()

    def play(self, frames: int | None = None, *, seconds: float | None = None,
             on_draw=None) -> PreviewStats:
        """Play as the window does, without its event loop (so also off-screen).

        The same loop as :meth:`show_window`: the live simulation steps on its own thread,
        redraws come at up to ``max_fps`` (each one a :meth:`_tick`: advance when the next
        frame is due and simulated, readout, render), frames advance at the scene's fps
        (``realtime``) or as soon as they are simulated. Ends after ``frames`` frames from
        the current one, after ``seconds`` of wall time, or at the end of a stage.

        Args:
            on_draw: Called as ``on_draw(preview)`` after every redraw (tests, benchmarks).
        """
        if frames is None and seconds is None and not self.source.seekable:
            raise ValueError("play() of a live scene needs frames or seconds")
        if self.plotter._first_time:  # off-screen plotters render only after a first show()
            self.plotter.show(auto_close=False, interactive=False)
        self._begin(frames)
        period = 1.0 / self.max_fps if self.max_fps > 0 else 0.0
        t0 = time.perf_counter()
        try:
            nxt = t0
            while not self._done:
                now = time.perf_counter()
                if seconds is not None and now - t0 >= seconds:
                    break
                if not self.playing and self.source.seekable and self.error is None:
                    break  # played to the end of the stage
                if self.error is not None or (self._producer is not None
                                              and self._producer.error is not None):
                    self._advance(now)  # reports the simulation's error and stops
                    break
                if now < nxt:
                    time.sleep(nxt - now)
                nxt = max(nxt + period, time.perf_counter() - period)
                self._tick()
                if on_draw is not None:
                    on_draw(self)
        finally:
            stats = self._finish(t0)
        return stats

    def run(self, frames: int, *, writer=None, on_frame=None) -> PreviewStats:
        """Off-screen: render ``frames`` frames (the current one, then ``frames - 1`` steps)."""
        if self.plotter._first_time:  # off-screen plotters render only after a first show()
            self.plotter.show(auto_close=False, interactive=False)
        stats = self.stats = PreviewStats(rss_start=resident_memory_bytes())
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(frames):
            if i:
                self.step()
            else:
                stats.frames = 1
            self._update_readout(force=True)
            self.draw()
            if writer is not None:
                writer()
            stats.actors.append(self.n_actors())
            if on_frame is not None:
                on_frame(self, i)
        stats.wall_time = time.perf_counter() - t0
        stats.cpu_time = time.process_time() - c0
        stats.rss_end = resident_memory_bytes()
        return stats

    def record(self, path: str | Path, frames: int) -> PreviewStats:
        """Write ``frames`` frames to a GIF or MP4 (by the suffix of ``path``).

        The video is written to a temporary file beside ``path`` and renamed onto it once
        complete: an interrupted or failed recording leaves no (partial) file at ``path``.
        """
        from ..io import atomic_path

        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise ValueError(f"preview output must end in .gif or .mp4, got '{path.name}'")
        rate = max(int(round(self.source.fps)), 1)
        with atomic_path(path, suffix=suffix) as tmp:
            if suffix == ".gif":
                self.plotter.open_gif(str(tmp), fps=rate)
            else:
                self.plotter.open_movie(str(tmp), framerate=rate)
            try:
                return self.run(frames, writer=self.plotter.write_frame)
            finally:
                mw = getattr(self.plotter, "mwriter", None)
                if mw is not None:
                    self.plotter.mwriter = None
                    mw.close()

    def close(self) -> None:
        self._stop_producer()
        self.plotter.close()


def open_source(scene, *, overrides=(), device=None):
    """A source for ``scene``: a USD file is played back, anything else loaded as a scene."""
    from ._usd import UsdPlaybackError, UsdSource, is_usd_path

    if is_usd_path(scene):
        if overrides:
            raise UsdPlaybackError(f"{scene}: --set overrides scene keys; a USD stage plays "
                                   "back as written")
        return UsdSource(scene)
    from ..scene import load

    return load(scene, overrides=list(overrides), device=device)


def preview(scene, *, overrides=(), device=None, off_screen=False, frames: int | None = None,
            out_dir: Path | None = None, video: str = "gif", window_size=None,
            point_style: str = "spheres", show_keys: bool = True,
            history_mb: float = DEFAULT_HISTORY_MB,
            max_triangles: int | None = DEFAULT_MAX_TRIANGLES) -> Path | PreviewStats:
    """Load ``scene`` (a scene file, a shipped scene's name or a USD stage) and preview it.

    Off-screen, writes ``out_dir/<name>.<video>`` and returns its path; with a window,
    returns the session's :class:`PreviewStats`. Without a display (and not off-screen)
    raises :class:`NoDisplayError` before VTK is touched.
    """
    from ._display import require_display

    if not off_screen:
        require_display()
    source = open_source(scene, overrides=overrides, device=device)
    src = as_source(source)
    out = Path(out_dir) if out_dir is not None else Path("out") / src.name
    p = Preview(source, off_screen=off_screen, window_size=window_size, point_style=point_style,
                out_dir=out, show_keys=show_keys, history_mb=history_mb,
                max_triangles=max_triangles)
    try:
        if off_screen:
            n = frames if frames is not None else src.frames
            path = out / f"{src.name}.{video}"
            from ..outdir import claim

            with claim(out, files=[path]):  # one writer per --out, as kinema run
                p.record(path, max(int(n or 1), 1))
            return path
        return p.show_window(frames=frames)
    finally:
        p.close()
