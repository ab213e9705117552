"""Bad scene files and bad --set values: exit code 2 and a message naming file and key."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

import render
from render.cli import main

BASE = """
version = 1
[sim]
frames = 1
substeps = 1
[[particles]]
shape = "box"
count = 4
[render]
resolution = [16, 16]
"""


def _write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


BAD_FILES = [
    # (scene text, key path expected in the message, words expected)
    ("version = 1\n[sim]\nfps = 'fast'\n", "sim.fps", "number"),
    ("version = 1\n[sim]\nsubsteps = 0\n", "sim.substeps", "greater than or equal to 1"),
    ("version = 1\n[sim]\nfrobnicate = 3\n", "sim.frobnicate", "unknown key"),
    ("version = 1\nwhatever = 3\n", "whatever", "unknown key"),
    ("[sim]\nfps = 30\n", "version", "version = 1"),
    ("version = 7\n", "version", "unsupported version"),
    ("version = 1\n[sim\nfps = 30\n", None, "malformed TOML"),
    ("version = 1\n[[particles]]\nshape = 'file'\nfile = 'nope.npy'\n", "particles[0].file",
     "not found"),
    ("version = 1\n[[particles]]\ncount = 3\n[[particles]]\nradius = -1.0\n",
     "particles[1].radius", "greater than 0"),
    ("version = 1\n[[particles]]\nmaterial = 'glass'\n", "particles[0].material",
     "unknown material"),
    ("version = 1\n[[colliders]]\ntype = 'cone'\n", "colliders[0].type", "ground"),
    ("version = 1\n[camera]\nfov = 200\n", "camera.fov", "less than 179"),
    ("version = 1\n[sim]\nsolver = 'warp_drive'\n", "sim.solver", "unknown solver"),
    ("version = 1\n[sim]\ngravity = [0, -9.8]\n", "sim.gravity", ""),
]


@pytest.mark.parametrize("text,key,words", BAD_FILES)
def test_bad_scene_files_exit_2_with_key_path(tmp_path, capsys, text, key, words):
    path = _write(tmp_path, text)
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--device", "cpu", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(path) in err
    if key:
        assert f": {key}" in err, err
    assert words in err, err
    assert not (tmp_path / "out" / "manifest.json").exists()  # no half-written outputs


BAD_SETS = [
    ("sim.frames=-1", "sim.frames", "greater than or equal to 0"),
    ("sim.fps=abc", "sim.fps", "number"),
    ("sim.bogus=1", "sim.bogus", "unknown key"),
    ("particles[3].count=1", "particles[3].count", "no entry [3]"),
    ("particles[0].count=[1,2]", "particles[0].count", "integer"),
    ("render.resolution=[0,10]", "render.resolution", "1..16384"),
    ("sim.frames", "sim.frames", "key.path=value"),
    ("sim.gravity=[nan, 0.0, 0.0]", "sim.gravity", "finite number"),
    ("forces.drag_linear=inf", "forces.drag_linear", "finite number"),
]


@pytest.mark.parametrize("override,key,words", BAD_SETS)
def test_bad_set_overrides_exit_2(tmp_path, capsys, override, key, words):
    path = _write(tmp_path, BASE)
    code = main(["validate", str(path), "--set", override])
    err = capsys.readouterr().err
    assert code == 2, err
    assert key in err and words in err, err


def test_valid_scene_and_overrides_apply(tmp_path):
    path = _write(tmp_path, BASE)
    shot = render.load(path, overrides=["particles[0].count=9", "sim.substeps=3",
                                        "render.background=[1.0, 0.0, 0.0]"], device="cpu")
    assert shot.model.particle_count == 9
    assert shot.simulator.substeps == 3
    assert shot.look.background == (1.0, 0.0, 0.0)


def test_points_file_asset_resolves_relative_to_scene(tmp_path):
    pts = np.array([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0], [1.0, 2.0, 0.5]])
    (tmp_path / "assets").mkdir()
    np.save(tmp_path / "assets" / "cloud.npy", pts)
    path = _write(tmp_path, "version = 1\n[[particles]]\nshape = 'file'\nfile = 'assets/cloud.npy'\n")
    shot = render.load(path, device="cpu")
    np.testing.assert_allclose(shot.model.particle_x0.numpy(), pts, atol=1e-7)


def test_unreadable_points_file_names_key(tmp_path):
    (tmp_path / "bad.csv").write_text("1,2\n3,4\n")
    path = _write(tmp_path, "version = 1\n[[particles]]\nshape = 'file'\nfile = 'bad.csv'\n")
    with pytest.raises(render.SceneError) as exc:
        render.load(path, device="cpu")
    assert exc.value.key == "particles[0].file" and "(N, 3)" in str(exc.value)


def test_every_shipped_scene_validates(capsys):
    names = list(render.shipped_scenes())
    assert "demo" in names
    assert main(["validate", *names]) == 0, capsys.readouterr().err


def test_unknown_scene_name(capsys):
    assert main(["validate", "no_such_scene"]) == 2
    assert "no such scene" in capsys.readouterr().err


def test_scene_reference_docs_are_current():
    # docs/scene_reference.md is generated: regenerate with `kinema schema > docs/scene_reference.md`
    from pathlib import Path

    from render.cli import schema_markdown

    doc = Path(__file__).resolve().parents[1] / "docs" / "scene_reference.md"
    text = schema_markdown()
    assert doc.read_text() == text + "\n"
    for key in ("[[particles]]", "[[cloth]]", "[[pairs]]", "[[emitters]]", "[[materials]]"):
        assert f"`{key}`" in text
