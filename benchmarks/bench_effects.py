"""What each effect beyond the classic pipeline costs: the same frame with and without it,
measured side by side in one run, in the software rasterizer and in GL.

Rows (group "effects"); ``ratio`` = time without the effect / time with it (< 1: the
effect's cost; 0.5 = twice the frame time):

* ``shadows <kind> (<renderer>)``: a lit scene (sphere, cube, torus on a ground plane) with
  one shadow-casting directional / spot / point light (cube map: six faces), vs the same
  light without shadows.
* ``msaa`` / ``ssaa 2x2`` / ``tone map filmic``: the same lit scene.
* ``oit weighted blended``: the lit scene behind 20 000 translucent particles, weighted
  blended OIT vs sorted back-to-front "over".
* ``msaa translucent particles [oit]``: that scene under msaa (the meshes' samples, and
  the cloud blended into the 4 samples its spheres cover) vs no antialiasing.
* ``motion blur particles``: the lit scene with 20 000 flying opaque particles drawn as
  their shutter sweeps (capsules) vs spheres; ``motion blur additive sparks`` /
  ``blended particles``: the same as additive / sorted "over" particles (alpha 0.5),
  spread over the sweep.
* ``motion blur meshes <k> sub-frames``: the lit scene with the ball deforming (per-vertex
  velocities) and the box and ring turning and sliding (previous instance matrices), drawn
  at k sub-frame times and averaged, vs drawn once; ``motion blur on, static meshes``: the
  lit scene with motion blur on and nothing moving (should cost nothing).
* ``wide lines 3 px``: the lit scene wound in a 2000-segment coloured helix, 3 px wide
  antialiased vs 1 px.
* ``anisotropy 16:1``: a receding checker floor filling the lower half of the frame, vs
  trilinear.
* ``shipped <scene> antialiased [(gl)]``: the frame time (simulation step + render) of a
  shipped scene with its antialiasing vs none (the "< 2x the frame time" of the
  antialiasing default), software and GL; fireworks from frame 90 (``WARM_FRAMES``).

Timing: render() of the whole frame (draw + resolve + readback) with warm-up first; GL on
the machine's GL implementation (llvmpipe here).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .runner import Bench, benchmark


def effects_frame(device, *, kind=None, shadows=False, **settings):
    """Sphere, cube and torus on a ground plane; ambient + one light of ``kind``."""
    import warp as wp

    from render import primitives
    from render.frame import Camera, Frame, Light, LightKind, Material, RenderSettings

    kind = LightKind.DIRECTIONAL if kind is None else kind

    def at(x, y, z):
        m = np.eye(4, dtype=np.float32)
        m[:3, 3] = (x, y, z)
        return m

    mats = {"red": Material("red", kd=(0.8, 0.25, 0.2), ks=(0.5, 0.5, 0.5), shininess=40.0),
            "blue": Material("blue", kd=(0.2, 0.35, 0.85)),
            "gold": Material("gold", kd=(0.85, 0.65, 0.2), ks=(0.8, 0.7, 0.4)),
            "ground": Material("ground", kd=(0.6, 0.6, 0.55), ks=(0.05, 0.05, 0.05))}
    dev = wp.get_device(device)
    meshes = [
        primitives.mesh_drawable("ground", primitives.plane(8.0, subdivisions=8),
                                 material="ground", device=dev),
        primitives.mesh_drawable("ball", primitives.sphere(0.5, segments=48, rings=24),
                                 material="red", world=at(-0.6, 0.5, 0.0), device=dev),
        primitives.mesh_drawable("box", primitives.cube(0.7), material="blue",
                                 world=at(0.8, 0.35, -0.4), device=dev),
        primitives.mesh_drawable("ring", primitives.torus(0.35, 0.12, segments=48, sides=16),
                                 material="gold", world=at(0.3, 0.12, 0.9), device=dev),
    ]
    light = Light(kind, position=(1.5, 3.0, 2.0), direction=(-0.4, -1.0, -0.5),
                  spot_cutoff=np.deg2rad(45.0), attenuation=(1.0, 0.0, 0.02), shadows=shadows)
    lights = [Light(LightKind.AMBIENT, ambient=(0.12, 0.12, 0.15)), light]
    cam = Camera(eye=(0.5, 2.2, 4.2), target=(0.0, 0.3, 0.0))
    return Frame(0, 0.0, cam, lights, mats, meshes=meshes, device=dev,
                 settings=RenderSettings(**settings))


def floor_frame(device, anisotropy):
    """A receding checker floor (trilinear, planar mapping) under a sun, with
    ``anisotropy`` probes at most."""
    import warp as wp

    from render import primitives
    from render import textures as T
    from render.frame import Camera, Frame, Light, LightKind, Material

    tex = T.checker(256, squares=16, color0=(0.85, 0.85, 0.8), color1=(0.15, 0.15, 0.17))
    mat = Material("floor", kd=(1.0, 1.0, 1.0), ks=(0.0, 0.0, 0.0), textures={"diffuse": tex},
                   params={"mapping": "planar", "mapping_scale": 0.25,
                           "anisotropy": anisotropy})
    dev = wp.get_device(device)
    floor = primitives.mesh_drawable("floor", primitives.plane(300.0, subdivisions=4),
                                     material="floor", device=dev)
    lights = [Light(LightKind.AMBIENT, ambient=(0.2, 0.2, 0.2)),
              Light(LightKind.DIRECTIONAL, direction=(-0.3, -1.0, -0.4))]
    cam = Camera(eye=(0.0, 0.6, 2.0), target=(0.0, 0.0, -6.0), far=200.0)
    return Frame(0, 0.0, cam, lights, {"floor": mat}, meshes=[floor], device=dev)


def cloud_frame(device, n, *, oit, antialias="none"):
    """The effects scene behind a cloud of ``n`` translucent unlit particles ("over")."""
    import warp as wp

    from render.frame import Material, PointSetDrawable, Shading

    f = effects_frame(device, oit=oit, antialias=antialias)
    rng = np.random.default_rng(5)
    dev = wp.get_device(device)
    pos = (rng.normal(0.0, 0.5, (n, 3)) + (0.0, 0.8, 0.5)).astype(np.float32)
    f.materials["smoke"] = Material("smoke", kd=(1.0, 1.0, 1.0), alpha=0.3,
                                    shading=Shading.UNLIT,
                                    blend=("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))
    f.points = [PointSetDrawable(
        "cloud", wp.array(pos, dtype=wp.vec3, device=dev),
        wp.array(rng.uniform(0.02, 0.06, n).astype(np.float32), device=dev),
        wp.array(rng.uniform(0.1, 1.0, (n, 3)).astype(np.float32), dtype=wp.vec3, device=dev),
        material="smoke")]
    return f


def moving_frame(device, n, blur, blend=None):
    """The effects scene with ``n`` opaque lit particles (``blend``: unlit ones of alpha
    0.5 with that blend, e.g. additive sparks) flying at 2..8 m/s, motion blur (shutter 0.5
    at 30 fps) on or off."""
    import warp as wp

    from render.frame import Material, PointSetDrawable, Shading

    f = effects_frame(device, motion_blur=blur)
    rng = np.random.default_rng(7)
    dev = wp.get_device(device)
    pos = (rng.normal(0.0, 0.6, (n, 3)) + (0.0, 1.0, 0.3)).astype(np.float32)
    vel = (rng.normal(0.0, 1.0, (n, 3)) * rng.uniform(2.0, 8.0, (n, 1))).astype(np.float32)
    f.materials["drops"] = Material("drops", kd=(0.3, 0.6, 0.9), ks=(0.5, 0.5, 0.5))
    if blend is not None:
        f.materials["drops"] = Material("drops", shading=Shading.UNLIT, blend=blend, alpha=0.5)
    f.points = [PointSetDrawable(
        "drops", wp.array(pos, dtype=wp.vec3, device=dev),
        wp.array(np.full(n, 0.03, np.float32), device=dev),
        wp.array(np.tile(np.float32([0.3, 0.6, 0.9]), (n, 1)), dtype=wp.vec3, device=dev),
        velocities=wp.array(vel, dtype=wp.vec3, device=dev), material="drops")]
    return f


def moving_meshes_frame(device, blur, samples=4):
    """The effects scene with its three objects moving: the ball's vertices (a spin about
    its vertical axis plus a slide, per-vertex velocities), the box and the ring as
    instances turning and sliding since the previous frame; motion blur (shutter 0.5 at 30
    fps, ``samples`` sub-frames) on or off. The ground stays static (drawn once)."""
    import warp as wp

    from render.frame import MeshMotion

    f = effects_frame(device, motion_blur=blur, motion_samples=samples)
    dev = wp.get_device(device)
    for m in f.meshes:
        if m.name == "ball":
            p = m.points.numpy()
            vel = np.cross(np.float32([0.0, 6.0, 0.0]), p) + np.float32([3.0, 0.0, 0.0])
            m.motion = MeshMotion(velocities=wp.array(vel.astype(np.float32), dtype=wp.vec3,
                                                      device=dev))
        elif m.name != "ground":
            c, s = np.cos(0.3), np.sin(0.3)
            turn = np.array([[c, 0, s, -0.1], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]],
                            np.float32)
            m.instances = wp.array(np.eye(4, dtype=np.float32)[None], dtype=wp.mat44,
                                   device=dev)
            m.motion = MeshMotion(instances_prev=wp.array(turn[None], dtype=wp.mat44,
                                                          device=dev), dt=1.0 / 30.0)
    return f


def lines_frame(device, width):
    """The effects scene with 2000 coloured line segments (a helix wound around it)
    ``width`` pixels wide."""
    import warp as wp

    from render.frame import LineSetDrawable

    f = effects_frame(device)
    dev = wp.get_device(device)
    t = np.linspace(0.0, 40.0 * np.pi, 2001)
    pts = np.c_[1.6 * np.cos(t), 0.05 + t / (40.0 * np.pi) * 1.5, 1.6 * np.sin(t)]
    cols = np.c_[0.5 + 0.5 * np.cos(t), 0.5 + 0.5 * np.sin(3 * t), np.full_like(t, 0.4)]
    idx = np.stack([np.arange(2000), np.arange(1, 2001)], 1).ravel().astype(np.int32)
    f.lines = [LineSetDrawable("helix", wp.array(pts.astype(np.float32), dtype=wp.vec3,
                                                 device=dev),
                               wp.array(idx, device=dev),
                               colors=wp.array(cols.astype(np.float32), dtype=wp.vec3,
                                               device=dev), width=width)]
    return f


def _renderers(b: Bench, w, h):
    from render.raster import Rasterizer

    out = {"software": lambda s=1: Rasterizer(w, h, samples=s, device=b.device)}
    try:
        from render.gl import GLRenderer, GLUnavailable
    except ImportError:
        return out
    try:
        GLRenderer(w, h).release()
    except GLUnavailable:
        return out
    out["gl"] = lambda s=1: GLRenderer(w, h, samples=s)
    return out


class _Renderers:
    """One renderer per SSAA factor of one kind, reused across rows (GL programs compile
    once)."""

    def __init__(self, make):
        self.make, self.made = make, {}

    def __call__(self, samples: int):
        if samples not in self.made:
            self.made[samples] = self.make(samples)
        return self.made[samples]

    def release(self):
        for r in self.made.values():
            if hasattr(r, "release"):
                r.release()


def _pair(b: Bench, name, rend, on, off, *, samples_on=1, samples_off=1, **extra):
    """One row: the frame ``on`` vs ``off``, timed one after the other in this run."""
    r_on, r_off = rend(samples_on), rend(samples_off)
    t_on = b.time(lambda: r_on.render(on))
    t_off = b.time(lambda: r_off.render(off))
    b.add(name, n=extra.pop("n", "-"), timing=t_on, work=1.0, unit="frames/s",
          baseline="same frame without it", baseline_timing=t_off, **extra)


@benchmark("effects")
def bench_effects(b: Bench) -> None:
    from render.frame import LightKind, ToneMap

    w, h = (96, 64) if b.smoke else (640, 360)
    res = 256 if b.smoke else 1024
    kinds = [LightKind.DIRECTIONAL] if b.smoke else [LightKind.DIRECTIONAL, LightKind.SPOT,
                                                      LightKind.POINT]
    for rname, make in _renderers(b, w, h).items():
        make = _Renderers(make)
        for kind in kinds:
            on = effects_frame(b.device, kind=kind, shadows=True, shadow_resolution=res)
            off = effects_frame(b.device, kind=kind)
            _pair(b, f"shadows {kind.name.lower()} ({rname})", make, on, off,
                  resolution=f"{w}x{h}", shadow_map=f"{res}^2 x {6 if kind == 1 else 1}")
        off = effects_frame(b.device)
        _pair(b, f"msaa ({rname})", make, effects_frame(b.device, antialias="msaa"), off,
              resolution=f"{w}x{h}")
        _pair(b, f"ssaa 2x2 ({rname})", make, off, off, samples_on=2, resolution=f"{w}x{h}")
        _pair(b, f"tone map filmic +1 EV ({rname})", make,
              effects_frame(b.device, tone_map=ToneMap.FILMIC, exposure=1.0), off,
              resolution=f"{w}x{h}")
        n = 500 if b.smoke else 20000
        _pair(b, f"oit weighted blended ({rname})", make, cloud_frame(b.device, n, oit=True),
              cloud_frame(b.device, n, oit=False), n=n, resolution=f"{w}x{h}",
              without="sorted over")
        for oit in (False, True):  # msaa: the cloud blended at the 4 samples it covers
            _pair(b, f"msaa translucent particles{' oit' if oit else ''} ({rname})", make,
                  cloud_frame(b.device, n, oit=oit, antialias="msaa"),
                  cloud_frame(b.device, n, oit=oit), n=n, resolution=f"{w}x{h}",
                  without="no antialiasing")
        _pair(b, f"motion blur particles ({rname})", make, moving_frame(b.device, n, True),
              moving_frame(b.device, n, False), n=n, resolution=f"{w}x{h}")
        for what, blend in (("additive sparks", ("SRC_ALPHA", "ONE")),
                            ("blended particles", ("SRC_ALPHA", "ONE_MINUS_SRC_ALPHA"))):
            _pair(b, f"motion blur {what} ({rname})", make,
                  moving_frame(b.device, n, True, blend=blend),
                  moving_frame(b.device, n, False, blend=blend), n=n, resolution=f"{w}x{h}")
        for k in (4, 8):
            _pair(b, f"motion blur meshes {k} sub-frames ({rname})", make,
                  moving_meshes_frame(b.device, True, k), moving_meshes_frame(b.device, False),
                  n=k, resolution=f"{w}x{h}")
        _pair(b, f"motion blur on, static meshes ({rname})", make,
              effects_frame(b.device, motion_blur=True), off, resolution=f"{w}x{h}")
        _pair(b, f"wide lines 3 px ({rname})", make, lines_frame(b.device, 3.0),
              lines_frame(b.device, 1.0), n=2000, resolution=f"{w}x{h}", without="1 px lines")
        _pair(b, f"anisotropy 16:1 ({rname})", make, floor_frame(b.device, 16.0),
              floor_frame(b.device, 1.0), resolution=f"{w}x{h}",
              without="trilinear")
        make.release()


# frames simulated before timing a shipped scene (default 3); fireworks' first rockets burst
# at frame ~65: before that its frame is an empty sky
WARM_FRAMES = {"fireworks": 90}
SHIPPED = ["car", "flock", "fountain", "materials_gallery", "fireworks", "forest",
           "shadows_gallery"]


@benchmark("effects")
def bench_shipped_antialiasing(b: Bench) -> None:
    """Frame time (step + render) of shipped scenes with their antialiasing vs without."""
    import render

    names = ["fireworks"] if b.smoke else SHIPPED
    for name in names:
        shot = render.load(name, device=b.device)
        rs = shot.render_settings
        w, h = (96, 64) if b.smoke else rs.resolution
        for _ in range(WARM_FRAMES.get(name, 3)):  # a few frames in: emitters have spawned
            shot.simulator.step_frame()

        def frame_with(renderer, aa, shot=shot):
            def run():
                shot.simulator.step_frame()
                f = shot.frame()
                if not aa:
                    f.settings = dataclasses.replace(f.settings, antialias="none")
                renderer.render(f)
            return run

        for rname, make in _renderers(b, w, h).items():  # software, then GL where it runs
            r_on, r_off = make(rs.samples), make(1)
            t_on = b.time(frame_with(r_on, True))
            t_off = b.time(frame_with(r_off, False))
            b.add(f"shipped {name} antialiased" + ("" if rname == "software" else f" ({rname})"),
                  n=f"{w}x{h}", timing=t_on, work=1.0, unit="frames/s",
                  baseline="same scene, no antialiasing", baseline_timing=t_off,
                  antialias=rs.antialias if rs.antialias != "none" else f"ssaa {rs.samples}x")
            for r in (r_on, r_off):
                if hasattr(r, "release"):
                    r.release()


@benchmark("effects")
def bench_shipped_gallery_effects(b: Bench) -> None:
    """Render time of shadows_gallery with its motion blur (pinwheel sub-frames, pellet
    capsules) and OIT (haze cloud) vs the same frame with both off (oit off: sorted)."""
    import render

    shots = {}
    for label, ov in (("on", []), ("off", ["render.motion_blur=false", "render.oit=false"])):
        shot = render.load("shadows_gallery", overrides=ov, device=b.device)
        for _ in range(2):  # frame 2: the README image's frame
            shot.simulator.step_frame()
        shots[label] = shot
    rs = shots["on"].render_settings
    w, h = (96, 54) if b.smoke else rs.resolution
    for rname, make in _renderers(b, w, h).items():
        r = make(rs.samples)
        t_on = b.time(lambda r=r: r.render(shots["on"].frame()))
        t_off = b.time(lambda r=r: r.render(shots["off"].frame()))
        b.add("shipped shadows_gallery motion blur + oit" + ("" if rname == "software"
                                                             else f" ({rname})"),
              n=f"{w}x{h}", timing=t_on, work=1.0, unit="frames/s",
              baseline="same frame, motion_blur and oit off", baseline_timing=t_off)
        if hasattr(r, "release"):
            r.release()
