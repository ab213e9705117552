"""``[[rope]] line_width``: the width [px] a rope's line is drawn with, from the scene file
to the pixels of both renderers.

Reference: a straight antialiased line of width w covers, in any pixel column away from
its ends, exactly w pixels' worth of area (the capsule's cross-section is w tall), so a
white line on black sums to w per column in linear colour. The rope here is fully pinned
(it cannot sag) and seen through an orthographic camera. A one-segment rope checks the
width in both renderers; a polyline rope checks that its joints add no coverage (both
renderers, with and without MSAA)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import render
from render.gl import GLRenderer, create_context
from render.raster import Rasterizer
from render.scene import SceneError, parse_scene

W, H = 64, 48

SCENE = """version = 1
[camera]
eye = [0.0, 0.0, 5.0]
target = [0.0, 0.0, 0.0]
projection = "orthographic"
ortho_height = 2.4

[[rope]]
start = [-1.0, 0.013, 0.0]
end = [1.0, 0.013, 0.0]
{segments}
radius = 0.0001
color = [0.0, 0.0, 0.0]
line_color = [1.0, 1.0, 1.0]
{width}

[render]
background = [0.0, 0.0, 0.0]
"""


@pytest.fixture(scope="module")
def gl_ctx():
    return create_context()


def rope_frame(tmp_path, width_line: str, segments: int = 1):
    path = tmp_path / "rope.toml"
    pins = ", ".join(str(i) for i in range(segments + 1))
    path.write_text(SCENE.format(width=width_line,
                                 segments=f"segments = {segments}\npin = [{pins}]"))
    shot = render.load(path, device="cpu")
    return shot.frame()


def column_sums(img: np.ndarray) -> np.ndarray:
    """Linear coverage summed down the columns between the rope's ends (x in -0.8..0.8 m
    maps to pixels 14..49 at 64 px for 3.2 m of view width; the ends, with their bead
    particles, lie at pixels 12 and 52)."""
    return img[:, 14:50, :3].mean(-1).sum(0)


@pytest.mark.parametrize("line, width", [("line_width = 5.0", 5.0), ("", 2.0),
                                         ("line_width = 9.5", 9.5)])
def test_rope_line_covers_its_width_in_every_column(tmp_path, gl_ctx, line, width):
    frame = rope_frame(tmp_path, line)
    assert [ls.width for ls in frame.lines] == [width]
    sw = Rasterizer(W, H).draw(frame).resolve_linear()
    gl = GLRenderer(W, H, ctx=gl_ctx).render_linear(frame)
    for name, img in (("software", sw), ("gl", gl)):
        sums = column_sums(img)
        assert np.allclose(sums, width, rtol=0.01), (name, width, sums.round(3))


@pytest.mark.parametrize("antialias", ["", "msaa"])
def test_rope_polyline_joints_add_no_coverage(tmp_path, gl_ctx, antialias):
    """Only the segment covering a pixel most is laid over it (software: per pixel; GL: a
    MAX-coverage pass first), so a joint counts once. GL measured 5.32 px in the two
    columns at each joint while its MAX pass drew nothing (its two samplers shared unit 0:
    GL_INVALID_OPERATION, now a GLErrorWarning, which the suite makes an error)."""
    frame = rope_frame(tmp_path, "line_width = 5.0", segments=4)  # joints at pixels 22, 32, 42
    frame.points = []  # the beads at the joints are points of at least one pixel
    if antialias:
        frame.settings = dataclasses.replace(frame.settings, antialias=antialias)
    sw = Rasterizer(W, H).draw(frame).resolve_linear()
    gl = GLRenderer(W, H, ctx=gl_ctx).render_linear(frame)
    for name, img in (("software", sw), ("gl", gl)):
        sums = column_sums(img)
        assert np.allclose(sums, 5.0, rtol=0.01), (name, antialias, sums.round(3))


def test_rope_line_width_below_one_pixel_is_refused(tmp_path):
    path = tmp_path / "rope.toml"
    path.write_text(SCENE.format(width="line_width = 0.5", segments=""))
    with pytest.raises(SceneError, match=r"rope\[0\]\.line_width"):
        parse_scene(path)
