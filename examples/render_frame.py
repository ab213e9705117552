"""Load a shipped scene, register a per-frame callback, render a frame to a NumPy array,
write it as PNG and export the run as USD — the Python API end to end.

    python examples/render_frame.py --device cpu --frames 5 --out out/example
"""

from __future__ import annotations

import argparse
from pathlib import Path

import render


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("out/example"))
    args = ap.parse_args(argv)

    shot = render.load(args.scene, device=args.device, frames=args.frames,
                       overrides=["particles[0].count=2000"] if args.scene == "demo" else [])
    heights = []
    shot.simulator.callbacks.append(
        lambda s: heights.append(float(s.state.particle_x.numpy()[:, 1].mean())))
    usd = render.usd.UsdWriter(args.out / f"{shot.name}.usda", shot.fps)
    usd.write(shot.frame())
    shot.simulator.run(args.frames)  # the callback runs after every frame
    frame = shot.frame()
    usd.write(frame)
    usd.close()

    image = render.Rasterizer(320, 180, samples=2).render(frame)  # (180, 320, 4) uint8
    png = render.write_png(args.out / "last_frame.png", image)
    print(f"mean height per frame: {', '.join(f'{h:.3f}' for h in heights)} m")
    print(f"wrote {png} {image.shape} and {usd.path}")
    return png


if __name__ == "__main__":
    main()
