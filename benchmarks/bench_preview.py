"""The PyVista preview on the shipped scenes it must keep up with, beside the GL renderer.

Rows (group "preview"): ``preview demo`` / ``flock`` / ``forest``: frames/s of the preview
drawing new frames of the scene at 640x360 (the kept host snapshot written into the VTK
arrays, then one render, off-screen), baseline the GL renderer on the same Frame.
``preview sim demo`` / ...: the live simulation as the preview runs it (each frame's
substeps replayed as a Warp CPU graph, same bits) beside plain launches (``kinema run``).
Issue 16's target: >= 30 frames/s on the 2-core CPU machine (llvmpipe).

Run under ``xvfb-run`` (or with any display) to add the real window's figures
(``window_*`` extras: ``Preview.show_window`` playing the scene at its fps).
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

from .runner import Bench, _timing, benchmark

# Shipped scenes the preview must keep up with (issue 16: >= 30 frames/s at 640x360).
PREVIEW_SCENES = ("demo", "flock", "forest")


@benchmark("preview")
def bench_preview_scenes(b: Bench) -> None:
    """``preview <scene>``: the preview drawing a new frame of a shipped scene (its host
    snapshot written into the VTK arrays + one render, off-screen, with the key legend and
    the readout), beside the GL renderer on the same Frame and resolution.

    Extras: ``cpu_ms`` is the process CPU time per frame (all threads, llvmpipe's included),
    which unlike wall time does not grow when other processes share the cores; ``redraw_fps``
    is a redraw of an unchanged frame (orbiting the camera); ``live_*`` come from
    :meth:`Preview.play`, the window's own loop with the simulation on its thread
    (``live_fps``: redraws/s, ``live_new_fps``: new frames/s, ``sim_fps``, ``sim_cpu_ms``:
    the simulation thread's CPU time per frame, its floor) as fast as frames come;
    ``live_rt_*``: the same loop at the scene's fps (as the window plays; ``live_rt_cpu_ms``
    is the process CPU time per frame shown); ``window_*`` (only where a display opens, e.g.
    under ``xvfb-run``): a real window; ``load`` is the 1-minute load average when the row
    was measured (2 cores here: above 2 means the figures are pessimistic).
    """
    w, h = (96, 64) if b.smoke else (640, 360)
    frames = 4 if b.smoke else 30
    for scene in PREVIEW_SCENES[:1] if b.smoke else PREVIEW_SCENES:
        over = ["particles[0].count=200", "sim.substeps=1"] if b.smoke else []
        _preview_scene_row(b, scene, over, w, h, frames)
        _preview_sim_row(b, scene, over, 3 if b.smoke else 20)


def _preview_sim_row(b: Bench, scene: str, overrides: list[str], frames: int) -> None:
    """``preview sim <scene>``: frames/s of the live simulation the preview runs (a CPU
    graph replay per frame) vs plain launches, timed alternately (both see the same load);
    ``same_bits``: their positions are equal after the run."""
    import render
    from render.preview import replay_frames_on_cpu

    plain = render.load(scene, overrides=overrides, device=b.device)
    graph = render.load(scene, overrides=overrides, device=b.device)
    if not replay_frames_on_cpu(graph.simulator):
        return  # CUDA: the simulator captures graphs itself
    steps = {"plain": (plain.simulator, []), "graph": (graph.simulator, [])}
    for sim_, _ in steps.values():
        for _ in range(max(b.warmup, 2)):
            sim_.step_frame()  # compilation; the graph's two captures (buffer parities)
    for _ in range(b.repeat):  # alternately, so that both see the same machine load
        for sim_, samples in steps.values():
            t0 = time.perf_counter()
            for _ in range(frames):
                sim_.step_frame()
            samples.append((time.perf_counter() - t0) / frames)
    t_plain, t_graph = (_timing(samples) for _, samples in steps.values())
    same = bool((plain.simulator.state.particle_x.numpy()
                 == graph.simulator.state.particle_x.numpy()).all())
    b.add(f"preview sim {scene}", n=graph.model.particle_count, timing=t_graph, work=1.0,
          unit="frames/s", baseline="plain launches", baseline_timing=t_plain, scene=scene,
          same_bits=same)


def _preview_scene_row(b: Bench, scene: str, overrides: list[str], w: int, h: int,
                       frames: int) -> None:
    import render
    from render.gl import GLRenderer
    from render.preview import Preview

    shot = render.load(scene, overrides=overrides, device=b.device)
    p = Preview(shot, off_screen=True, window_size=(w, h), realtime=False, max_fps=1000.0)
    try:
        live = replace(p.play(frames))  # copies: the frames shown below count in p.stats
        p.realtime, p.max_fps = True, 60.0  # as the window plays: at the scene's fps
        live_rt = replace(p.play(2 * frames))
        kept = list(range(*p.history.span()))
        order = iter(kept * (4 * b.repeat + 8))

        def new_frame():
            p.show_frame(next(order))
            p.plotter.render()

        c0 = time.process_time()
        t = b.time_host(new_frame, inner=2)
        cpu_ms = 1e3 * (time.process_time() - c0) / (2 * (b.warmup + b.repeat))
        cam = p.plotter.camera

        def redraw():
            cam.azimuth = cam.azimuth + 0.5
            p.plotter.render()

        t_redraw = b.time_host(redraw, inner=2)
        tris, actors = p.triangles, p.n_actors()
    finally:
        p.close()
    window = _window_stats(scene, overrides, w, h, 2 * frames, b.device)
    frame = shot.frame()
    gl = GLRenderer(w, h, samples=1)
    try:
        t_gl = b.time(lambda: gl.render(frame))
    finally:
        gl.release()
    b.add(f"preview {scene}", n=tris, timing=t, work=1.0, unit="frames/s",
          baseline="gl renderer", baseline_timing=t_gl, resolution=f"{w}x{h}",
          scene=scene, actors=actors, cpu_ms=cpu_ms,
          redraw_fps=1.0 / t_redraw.median, live_fps=live.fps,
          live_new_fps=live.frames_fps, sim_fps=live.sim_fps, sim_cpu_ms=live.sim_cpu_ms,
          live_rt_fps=live_rt.frames_fps, live_rt_cpu_ms=_cpu_per_frame(live_rt),
          gl_fps=1.0 / t_gl.median, **window, load=os.getloadavg()[0])


def _cpu_per_frame(stats) -> float:
    """[ms] process CPU time (all threads) per frame shown."""
    return 1e3 * stats.cpu_time / stats.frames if stats.frames else 0.0


def _window_stats(scene: str, overrides: list[str], w: int, h: int, frames: int,
                  device) -> dict:
    """The real window playing ``frames`` frames at the scene's fps (only where a display
    opens, e.g. under xvfb-run): new frames/s, CPU ms per frame, renders per frame."""
    import render
    from render.preview import Preview, display_problem

    if display_problem() is not None or os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"):
        return {}
    p = Preview(render.load(scene, overrides=overrides, device=device), window_size=(w, h))
    try:
        p.show_window(frames=min(frames, 3))  # warm-up (first draws, compilation)
        st = p.show_window(frames=frames)
    finally:
        p.close()
    return dict(window_fps=st.frames_fps, window_cpu_ms=_cpu_per_frame(st),
                window_sim_cpu_ms=st.sim_cpu_ms,
                window_renders_per_frame=st.renders / max(st.frames, 1))
