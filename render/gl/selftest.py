"""GL renderer self-test for the GPU machine: which geometry path was taken, and does it
match the copy fallback and the software rasterizer?

    python -m render.gl.selftest --device cuda        # prints one JSON object

:func:`interop_check` renders the same particle + mesh Frame with CUDA-GL interop allowed
and with it switched off, on one GL context, and reports the path, the GL implementation,
both frame rates, whether the two images are identical and the agreement with the software
rasterizer (PSNR, fraction of pixels within 4/255).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp


def _frame(n: int, device):
    from render import primitives
    from render.frame import Camera, Frame, Light, LightKind, Material, PointSetDrawable

    rng = np.random.default_rng(0)
    pos = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
    pos[:, 1] += 0.8
    pts = PointSetDrawable("p", wp.array(pos, dtype=wp.vec3, device=device),
                           wp.full(n, 0.5 / max(n, 1) ** (1 / 3), dtype=wp.float32, device=device),
                           wp.array(rng.uniform(0.2, 1, (n, 3)).astype(np.float32),
                                    dtype=wp.vec3, device=device))
    ball = primitives.mesh_drawable("ball", primitives.sphere(0.4), device=device, material="m")
    ground = primitives.mesh_drawable("ground", primitives.plane(4.0), device=device,
                                      material="m", with_normals=False)
    lights = [Light(kind=LightKind.AMBIENT, ambient=(0.1, 0.1, 0.1)),
              Light(kind=LightKind.POINT, attenuation=(1.0, 0.05, 0.01))]
    return Frame(0, 0.0, Camera(), lights, {"particles": Material("particles"),
                                            "m": Material("m", kd=(0.4, 0.6, 0.3))},
                 meshes=[ground, ball], points=[pts], device=wp.get_device(device))


def _fps(fn, repeat: int = 5) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return repeat / (time.perf_counter() - t0)


def interop_check(device="cuda", *, n: int = 100_000, width: int = 640, height: int = 360,
                  samples: int = 1) -> dict:
    """Render one Frame with and without CUDA-GL interop; returns a report dict."""
    from render.raster import Rasterizer

    from .renderer import GLRenderer

    device = wp.get_device(device)
    frame = _frame(n, device)
    auto = GLRenderer(width, height, samples=samples, interop="auto")
    copy = GLRenderer(width, height, samples=samples, interop="off", ctx=auto.ctx)
    img_auto = auto.render(frame)
    report = auto.geometry_path()
    img_copy = copy.render(frame)
    soft = Rasterizer(width, height, samples=samples).render(frame)
    d = soft[..., :3].astype(np.float64) - img_auto[..., :3]
    mse = float(np.mean(d ** 2))
    out = {
        "device": str(device),
        "gl": auto.ctx.info.get("GL_RENDERER", "?"),
        "geometry_path": report["path"],
        "interop_errors": report["errors"],
        "identical_to_copy_path": bool(np.array_equal(img_auto, img_copy)),
        "psnr_vs_software_db": float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse),
        "within_4_of_255": float(np.mean(np.abs(d).max(axis=-1) <= 4)),
        "fps_interop_allowed": _fps(lambda: auto.render(frame)),
        "fps_copy": _fps(lambda: copy.render(frame)),
        "fps_software": _fps(lambda: Rasterizer(width, height, samples=samples).render(frame)),
        "particles": n, "resolution": f"{width}x{height}x{samples}",
    }
    auto.release()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    ap.add_argument("--particles", type=int, default=100_000)
    ap.add_argument("--resolution", default="640x360")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.resolution.split("x"))
    print(json.dumps(interop_check(args.device, n=args.particles, width=w, height=h), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
