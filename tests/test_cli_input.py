"""The command line under bad input and as users drive it (issue 13 items 2, 4-9; issue 21
items 4, 5, 7): exit 2 with a short message naming file and key, never a traceback; one
output folder describes one run; --resume extends a finished run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import render
from render.cli import main, schema_markdown

KINEMA = str(Path(sys.executable).parent / "kinema")

TINY = """
version = 1
[sim]
frames = 4
substeps = 2
seed = 3
gravity = [0.0, -9.81, 0.0]
[[particles]]
shape = "box"
count = 12
velocity_jitter = 1.0
[[colliders]]
type = "ground"
[render]
resolution = [24, 16]
"""


def _scene(tmp_path, text=TINY, name="tiny.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def _run(capsys, *argv) -> tuple[int, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse: exit 2 with its usage line
        code = exc.code
    return code, capsys.readouterr().err


# -- issue 13 item 2: `kinema bench --smoke` as the README writes it ----------------------
def test_bench_passes_its_options_through(tmp_path, capsys):
    out = tmp_path / "b.json"
    code, err = _run(capsys, "bench", "--smoke", "--only", "peaks", "--device", "cpu",
                     "--json", str(out))
    assert code == 0, err
    rows = json.loads(out.read_text())["rows"]
    assert rows and all(r["group"] == "peaks" for r in rows)


# -- item 4: a closed stdout ----------------------------------------------------------------
def test_schema_into_a_closed_pipe_ends_quietly():
    proc = subprocess.Popen([KINEMA, "schema"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader (`head`) is gone before the first write
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


# -- item 5 and issue 21 item 7: bad numbers on the command line ---------------------------
@pytest.mark.parametrize("args,words", [
    (["--frames", "-3"], "--frames: must be in 0.."),
    (["--start", "-1"], "--start: must be in 0.."),
    (["--frames", "two"], "--frames: expected a whole number"),
    (["--fps", "0"], "--fps: must be a finite number"),
    (["--fps", "nan"], "--fps: must be a finite number"),
    (["--fps=-inf"], "--fps: must be a finite number"),
    (["--fps", "1001"], "--fps: must be a finite number in (0, 1000]"),
    (["--frames", "1000001"], "--frames: must be in 0..1000000"),
    (["--seed", "-1"], "--seed: must be in 0..2147483647"),
    (["--seed", "99999999999999999999"], "--seed: must be in"),
    (["--checkpoint-every", "-2"], "--checkpoint-every: must be in 0.."),
    (["--start", "5", "--frames", "2"], "first frame to write (5) is past the last frame"),
])
def test_bad_run_arguments_exit_2(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    code, err = _run(capsys, "run", str(_scene(tmp_path)), "--out", str(out), "--device", "cpu",
                     "--quiet", *args)
    assert code == 2, err
    assert words in err, err
    assert "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())  # nothing written


# -- item 6: one output folder describes one run ------------------------------------------
def test_second_run_with_fewer_frames_leaves_no_stale_outputs(tmp_path, capsys):
    scene, out = _scene(tmp_path), tmp_path / "out"
    base = ["run", str(scene), "--out", str(out), "--device", "cpu", "--quiet", "--video", "gif",
            "--stats-csv"]
    assert _run(capsys, *base, "--frames", "5", "--checkpoint-every", "2")[0] == 0
    (out / "notes.txt").write_text("mine")  # not the runner's: stays
    assert len(list((out / "frames").glob("*.png"))) == 6
    assert _run(capsys, *base, "--frames", "2", "--video", "mp4")[0] == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        "frame_0000.png", "frame_0001.png", "frame_0002.png"]
    assert not list((out / "checkpoints").glob("*.npz"))  # the first run's are gone too
    assert not (out / "tiny.gif").exists() and (out / "tiny.mp4").exists()
    assert (out / "notes.txt").read_text() == "mine"
    rows = (out / "stats.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3
    assert json.loads((out / "manifest.json").read_text())["frames_written"] == 3


# -- item 7: --resume extends a finished run -------------------------------------------------
def _usd_values(path: Path, frames: int) -> dict:
    """Every attribute's value at every frame (how many samples hold a constant value is
    the resume-exactness work's, issue 21 item 3)."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        for a in prim.GetAttributes():
            out[str(a.GetPath())] = [str(a.Get(float(t))) for t in range(frames + 1)]
    return out


def test_resume_extends_a_finished_run_to_the_uninterrupted_one(tmp_path, capsys):
    scene = _scene(tmp_path)
    opts = ["--device", "cpu", "--quiet", "--video", "none", "--stats-csv",
            "--checkpoint-every", "2"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(capsys, "run", str(scene), "--out", str(a), "--frames", "4", *opts)[0] == 0
    code, err = _run(capsys, "run", str(scene), "--out", str(a), "--frames", "8", "--resume",
                     *opts)
    assert code == 0, err
    assert _run(capsys, "run", str(scene), "--out", str(b), "--frames", "8", *opts)[0] == 0
    names = sorted(p.name for p in (b / "frames").iterdir())
    assert names == sorted(p.name for p in (a / "frames").iterdir()) and len(names) == 9
    for n in names:
        assert (a / "frames" / n).read_bytes() == (b / "frames" / n).read_bytes(), n
    assert (a / "stats.csv").read_text() == (b / "stats.csv").read_text()
    assert _usd_values(a / "tiny.usdc", 8) == _usd_values(b / "tiny.usdc", 8)


def test_resume_refuses_real_mismatches_naming_the_cause(tmp_path, capsys):
    scene, out = _scene(tmp_path), tmp_path / "out"
    base = ["run", str(scene), "--out", str(out), "--device", "cpu", "--quiet", "--renderer",
            "none", "--no-usd", "--checkpoint-every", "2"]
    assert _run(capsys, *base, "--frames", "4")[0] == 0
    code, err = _run(capsys, *base, "--frames", "6", "--resume", "--seed", "4")
    assert code == 2 and "sim.seed 3 -> 4" in err, err
    code, err = _run(capsys, *base, "--frames", "6", "--resume", "--set", "sim.substeps=3")
    assert code == 2 and "substeps=3" in err, err
    code, err = _run(capsys, *base, "--frames", "6", "--resume", "--set",
                     "sim.gravity=[0.0, -9.0, 0.0]")
    assert code == 2 and "sim.gravity [0.0, -9.81, 0.0] -> [0.0, -9.0, 0.0]" in err, err
    code, err = _run(capsys, *base, "--frames", "3", "--resume")
    assert code == 2 and "last checkpoint is at frame 4, past --frames 3" in err, err
    assert _run(capsys, *base, "--frames", "6", "--resume")[0] == 0  # only --frames changed


# -- item 8: unknown keys get a hint ------------------------------------------------------------
def test_unknown_key_says_did_you_mean_and_lists_the_section(tmp_path, capsys):
    scene = _scene(tmp_path, "version = 1\n[sim]\nsubstep = 4\n")
    code, err = _run(capsys, "validate", str(scene))
    assert code == 2
    assert "sim.substep: unknown key; did you mean 'substeps'?" in err, err
    assert "Keys of 'sim': " in err and "fps" in err and "integrator" in err
    code, err = _run(capsys, "validate", str(_scene(tmp_path, TINY)), "--set",
                     "particles[0].radiuss=0.1")
    assert code == 2 and "did you mean 'radius'?" in err, err
    code, err = _run(capsys, "validate", str(_scene(tmp_path, "version = 1\n[camra]\n")))
    assert code == 2 and "did you mean 'camera'?" in err, err


# -- item 9: computed defaults in the reference ------------------------------------------------
def test_reference_shows_computed_defaults_not_required():
    from render.scene import discover_schemas
    from sim.schema import sections

    discover_schemas()
    text = schema_markdown()
    factory_fields = [(k, name) for k, spec in sections().items()
                      for name, f in spec.model.model_fields.items()
                      if f.default_factory is not None]
    assert len(factory_fields) >= 8
    section = None
    rows = {}
    for line in text.splitlines():
        if line.startswith("## `"):
            section = line.strip("#` []")
        elif line.startswith("| `") and section:
            cells = [c.strip() for c in line.strip("|").split(" | ")]
            rows[(section, cells[0].strip("`"))] = cells[2]
    for key, name in factory_fields:
        assert rows[(key, name)] != "required", (key, name)
    assert rows[("rope", "pin")] == "`[0]`"
    assert rows[("emitters", "bursts")] == "`[]`"
    assert rows[("sim", "fps")] != "required"


# -- issue 21 item 4: every output stays inside --out ------------------------------------------
@pytest.mark.parametrize("name", ["../../escaped", "/tmp/kinema_abs_escape", "a\\u0000b",
                                  "..", "sub/dir/x", "con sole\\n"])
def test_scene_name_cannot_write_outside_out(tmp_path, capsys, name):
    text = TINY.replace("version = 1", f'version = 1\nname = "{name}"')
    root = tmp_path / "root"
    root.mkdir()
    scene = _scene(root, text)
    out = root / "deep" / "out"
    before = set(Path("/tmp").glob("kinema_abs_escape*"))
    code, err = _run(capsys, "run", str(scene), "--out", str(out), "--device", "cpu", "--quiet",
                     "--frames", "1", "--video", "gif")
    assert code == 0, err
    new = {p for p in root.rglob("*") if p.is_file()} - {scene}
    assert new and all(out in p.parents for p in new), new
    assert set(Path("/tmp").glob("kinema_abs_escape*")) == before
    stems = {p.stem for p in out.iterdir() if p.suffix in (".usdc", ".gif")}
    assert len(stems) == 1 and all(c.isalnum() or c in "._-" for c in stems.pop())


# -- issue 21 item 5: messages never echo file contents ----------------------------------------
SECRET = "kinema-secret-3141"


@pytest.mark.parametrize("asset", ["secret.txt", "secret.csv", "secret.npy", "environ"])
def test_points_file_errors_do_not_echo_its_contents(tmp_path, capsys, monkeypatch, asset):
    if asset == "environ":
        path = "/proc/self/environ"
        secret = os.environ.get("PATH", "")[:20] or "PATH="
    else:
        path, secret = asset, SECRET
        (tmp_path / asset).write_text(f"root:x:0:0:{SECRET}:/root:/bin/bash\n{SECRET} 1 2\n")
    scene = _scene(tmp_path, f"version = 1\n[[particles]]\nshape = 'file'\nfile = '{path}'\n")
    code, err = _run(capsys, "validate", str(scene))
    assert code == 2 and "particles[0].file" in err, err
    assert secret not in err and "root:x" not in err, err
    assert len(err) < 400, err


def test_echoed_values_are_cut_to_a_short_prefix(tmp_path, capsys):
    scene = _scene(tmp_path, TINY)
    code, err = _run(capsys, "validate", str(scene), "--set", "sim.solver='" + "z" * 5000 + "'")
    assert code == 2 and "sim.solver" in err
    assert "z" * 61 not in err and len(err) < 700, len(err)
    code, err = _run(capsys, "validate", str(scene), "--set", "sim.gravity=[" + "1.0, " * 3000
                     + "1.0]")
    assert code == 2 and "sim.gravity" in err and len(err) < 700, len(err)


# -- issue 21 item 7: the minimal repros -------------------------------------------------------
REPROS = [
    # (scene text or bytes, --set values, key expected in the message, words expected)
    (b"version = 1\n[sim]\nfps = 30\xff\n", [], None, "not UTF-8 text (byte 0xff"),
    ("version = 1\nx = " + "[" * 1000 + "]" * 1000 + "\n", [], None, "nested too deeply"),
    ("version = 1\n[[particles]]\nshape = 'sphere'\nsphere_radius = 1.797e308\n", [],
     "particles[0].sphere_radius", "above 1e+18"),
    ("version = 1\n[[lattice]]\nresolution = [6, 6, 9223372036854775807]\n", [],
     "lattice[0].resolution", "32-bit integer range"),
    ("version = 1\n[[particles]]\nshape = 'lattice'\nspacing = 1e-6\n", [], None,
     "memory"),  # refused by the memory estimate (or, past it, the allocation)
    ("version = 1\n[[emitters]]\nmass = 3.5e38\n", [], "emitters[0].mass", "above 1e+18"),
    ("version = 1\n[[materials]]\nname = 'm'\nenvironment = 'sky_{}_{x}.png'\n"
     "[[particles]]\nmaterial = 'm'\n", [], "materials[0].environment", "no other braces"),
    ("version = 1\n[[materials]]\nname = 'm'\ntexture = '" + "t" * 300 + ".png'\n"
     "[[particles]]\nmaterial = 'm'\n", [], "materials[0].texture", "asset file"),
    (TINY, ["sim.gravity[0].x=1"], "sim.gravity[0].x", "is a value, not a table"),
    (TINY, ["sim.fps=true"], "sim.fps", "a boolean is not allowed here"),
    (TINY, ["particles[0].count=true"], "particles[0].count", "a boolean is not allowed"),
    (TINY, ["sim.gravity=[0, true, 0]"], "sim.gravity", "a boolean is not allowed"),
    ("version = true\n", [], "version", "unsupported version"),
    (TINY, ["sim.fps=" + "[" * 3000 + "]" * 3000], None, "nested too deeply"),
    ("version = 1\n[[particles]]\nshape = 'file'\nfile = '/dev/zero'\n", [], "particles[0].file",
     "regular file"),
]


@pytest.mark.parametrize("text,sets,key,words", REPROS)
def test_minimal_repros_exit_2_with_a_message(tmp_path, capsys, text, sets, key, words):
    scene = tmp_path / "s.toml"
    scene.write_bytes(text if isinstance(text, bytes) else textwrap.dedent(text).encode())
    code, err = _run(capsys, "validate", str(scene), *[a for s in sets for a in ("--set", s)])
    assert code == 2, err
    assert str(scene) in err and words in err, err
    if key:
        assert f": {key}" in err, err
    assert "Traceback" not in err and len(err) < 900


def test_nul_in_the_scene_name_is_sanitised(tmp_path, capsys):
    scene = _scene(tmp_path, TINY.replace("version = 1", 'version = 1\nname = "a\\u0000b"'))
    shot = render.load(scene, device="cpu")
    assert shot.name == "a_b"


@pytest.mark.parametrize("delay", [0.3, 1.0, 2.0, 3.5])
def test_ctrl_c_during_start_up_exits_130_without_traceback(tmp_path, delay):
    scene = _scene(tmp_path)
    # a run far longer than the delay (a warm kernel cache ran 400 frames within 3.5 s on
    # CI), so the Ctrl-C always lands while kinema is starting or simulating
    proc = subprocess.Popen([KINEMA, "run", str(scene), "--out", str(tmp_path / "o"), "--device",
                             "cpu", "--frames", "1000000", "--quiet", "--no-png"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(delay)
    assert proc.poll() is None, "the run ended before the Ctrl-C: the test no longer tests it"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err.decode()[-2000:]
    assert b"Traceback" not in err, err.decode()[-2000:]


# the console script's shutdown with one slow exit hook: the Ctrl-C lands while the
# interpreter shuts down (after the command finished), where Python resets SIGINT
_LATE = ("import atexit, sys, time\n"
         "from render import cli\n"
         "atexit.register(lambda: (print('shutting-down', flush=True), time.sleep(5)))\n"
         "sys.argv = ['kinema', 'scenes']\n"
         "cli.entry()\n")


@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_ctrl_c_during_interpreter_shutdown_exits_130(delay):
    proc = subprocess.Popen([sys.executable, "-c", _LATE], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stdout:  # the scene list, then the exit hook's line
        lines.append(line)
        if line.startswith("shutting-down"):
            break
    assert lines and lines[-1].startswith("shutting-down"), "".join(lines)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and "interrupted after the run finished" in err, err[-2000:]
    assert len(lines) > 2  # the command's own output came out whole before the hook
    assert time.monotonic() - t0 < 30  # the hook's sleep finished; no hang


def test_points_file_still_loads(tmp_path):
    # the guarded reader keeps reading good files (.npy and text)
    pts = np.array([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]])
    np.save(tmp_path / "p.npy", pts)
    np.savetxt(tmp_path / "p.txt", pts)
    for f in ("p.npy", "p.txt"):
        scene = _scene(tmp_path, f"version = 1\n[[particles]]\nshape = 'file'\nfile = '{f}'\n")
        shot = render.load(scene, device="cpu")
        np.testing.assert_allclose(shot.model.particle_x0.numpy(), pts, atol=1e-7)
