"""Every script in examples/ runs with tiny sizes and gives a sensible result."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _main(name):
    spec = importlib.util.spec_from_file_location(f"kinema_example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def test_every_example_is_tested():
    tested = {"projectile", "custom_force", "render_frame"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_projectile_example_matches_parabola():
    assert _main("projectile")(["--device", "cpu", "--frames", "6"]) < 1e-4


def test_custom_force_example_conserves_energy_with_verlet():
    d = _main("custom_force")(["--device", "cpu", "--frames", "20"])
    e0 = 0.5 * 0.5**2 + 0.5 * 4 * np.pi**2 * 1.0  # kinetic + potential at t = 0
    assert abs(d["energy"] - e0) / e0 < 0.01


def test_render_frame_example_writes_png_and_usd(tmp_path):
    import render

    png = _main("render_frame")(["--device", "cpu", "--frames", "2", "--out", str(tmp_path)])
    img = render.read_image(png)
    assert img.shape == (180, 320, 4) and img[..., :3].std() > 3
    assert (tmp_path / "demo.usda").read_text().startswith("#usda")
