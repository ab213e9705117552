"""Exact resume (issue 21 item 3): a run killed with SIGKILL at a random time leaves no
corrupt file, and ``--resume`` then reproduces the uninterrupted run bit for bit (PNG bytes,
stats.csv bytes, the video's decoded frames, the composed USD stage and its clip files).
Ctrl-C (SIGINT) stops at a frame boundary: ``manifest.json``'s ``frames_written`` equals the
PNGs on disk and no ``.tmp-*`` is left.

A handful of kills run by default; ``--slow`` adds the issue's 20.
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import render

FRAMES = 12
ARGS = ["run", "demo", "--device", "cpu", "--quiet", "--frames", str(FRAMES),
        "--resolution", "48x32", "--set", "particles[0].count=200", "--checkpoint-every", "2",
        "--stats-csv", "--video", "mp4"]


def _start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "render.cli", *ARGS, "--out", str(out),
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(p: subprocess.Popen, timeout: float = 900) -> tuple[int, str]:
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run, and how long its frames took (from the scene being loaded,
    when frames/ appears, to the exit): kill times are drawn inside that span."""
    out = tmp_path_factory.mktemp("kill") / "ref"
    p = _start(out)
    _wait_for_frames(p, out)
    t0 = time.monotonic()
    rc, err = _finish(p)
    assert rc == 0, err[-2000:]
    return out, time.monotonic() - t0


def _wait_for_frames(p: subprocess.Popen, out: Path) -> None:
    """Past start-up (imports, Warp, pxr): the scene is loaded when frames/ appears."""
    deadline = time.monotonic() + 600
    while not (out / "frames").exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)


def _usd_files(out: Path) -> list[Path]:
    """The root layer and its value-clip layers (render/usd/_clips.py), under their final
    names: a kill mid-export leaves the writer's ``.tmp-*`` file, which is no output (the
    next run removes it; _assert_same_as checks that none is left)."""
    clips = out / "demo_clips"
    return [out / "demo.usdc"] + (sorted(p for p in clips.iterdir()
                                         if not p.name.startswith(".tmp-"))
                                  if clips.is_dir() else [])


def _flat_usd(out: Path) -> str:
    """The composed stage (clip values included) as text; reading it parses every layer, so a
    corrupt crate file raises here. Instancing off first: Flatten numbers prototypes in no
    fixed order."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(out / "demo.usdc"))
    stage.SetEditTarget(stage.GetSessionLayer())
    for prim in list(stage.Traverse()):
        if prim.IsInstanceable():
            prim.SetInstanceable(False)
    text = stage.Flatten().ExportToString()
    del stage
    return "\n".join(line for line in text.splitlines() if "doc = " not in line)


def _temp_files(out: Path) -> list[Path]:
    return [p for p in out.rglob(".tmp-*")]


def _assert_nothing_corrupt(out: Path) -> None:
    """Every file under its final name is complete: PNGs decode, checkpoints load, the
    manifest and stats parse, a video decodes."""
    for f in sorted((out / "frames").glob("frame_*.png")) if (out / "frames").exists() else []:
        img = render.read_image(f)
        assert img.shape[:2] == (32, 48), f
    for f in sorted((out / "checkpoints").glob("frame_*.npz")) if (
            out / "checkpoints").exists() else []:
        with np.load(f) as z:
            info = json.loads(bytes(z["info"]).decode())
            assert info["frame"] == int(f.stem.split("_")[1]) and "state/particle_x" in z.files
    if (out / "manifest.json").exists():
        json.loads((out / "manifest.json").read_text())
    if (out / "stats.csv").exists():
        with open(out / "stats.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert [int(r["frame"]) for r in rows] == list(range(len(rows)))
    if (out / "demo.mp4").exists():
        assert len(render.read_image(out / "demo.mp4")) >= 1
    if (out / "demo.usdc").exists():
        from pxr import Sdf

        for f in _usd_files(out):
            assert Sdf.Layer.OpenAsAnonymous(str(f)) is not None, f
        assert "def Xform \"World\"" in _flat_usd(out)


def _assert_same_as(ref: Path, out: Path) -> None:
    names = sorted(p.name for p in (ref / "frames").glob("*.png"))
    assert names == sorted(p.name for p in (out / "frames").glob("*.png"))
    assert len(names) == FRAMES + 1
    for n in names:
        assert (ref / "frames" / n).read_bytes() == (out / "frames" / n).read_bytes(), n
    assert (ref / "stats.csv").read_bytes() == (out / "stats.csv").read_bytes()
    va, vb = render.read_image(ref / "demo.mp4"), render.read_image(out / "demo.mp4")
    assert va.shape == vb.shape and va.shape[0] == FRAMES + 1
    np.testing.assert_array_equal(va, vb)
    assert [f.name for f in _usd_files(ref)] == [f.name for f in _usd_files(out)]
    assert _flat_usd(ref) == _flat_usd(out)
    m = json.loads((out / "manifest.json").read_text())
    assert m["exit_code"] == 0 and m["frames_written"] == FRAMES + 1
    assert not _temp_files(out)


def _kill_and_resume(reference, tmp_path, seed: int) -> str:
    ref, wall = reference
    rng = np.random.default_rng(seed)
    out = tmp_path / f"k{seed}"
    p = _start(out)
    _wait_for_frames(p, out)
    time.sleep(float(rng.uniform(0.0, 0.9)) * wall)
    p.send_signal(signal.SIGKILL)
    _finish(p)
    _assert_nothing_corrupt(out)
    resumable = any((out / "checkpoints").glob("frame_*.npz"))
    rc, err = _finish(_start(out, *(["--resume"] if resumable else [])))
    assert rc == 0, err[-2000:]
    _assert_same_as(ref, out)
    return "resumed" if resumable else "restarted"


@pytest.mark.parametrize("seed", range(3))
def test_sigkill_then_resume_is_bit_exact(reference, tmp_path, seed):
    _kill_and_resume(reference, tmp_path, seed)


@pytest.mark.slow
def test_twenty_sigkills_then_resume_are_bit_exact(reference, tmp_path):
    outcomes, failed = [], []
    for s in range(20):  # all 20 run, so the count of exact resumes is k/20
        try:
            outcomes.append(_kill_and_resume(reference, tmp_path, 100 + s))
        except AssertionError as exc:
            failed.append((100 + s, str(exc)[:300]))
    print(f"kill -9 then resume bit-exact (PNG, stats, video, USD): {len(outcomes)}/20, "
          f"{outcomes.count('resumed')} resumed from a checkpoint")
    assert not failed, failed
    assert outcomes.count("resumed") >= 10, outcomes  # most kills land after a checkpoint


@pytest.mark.parametrize("seed", range(2))
def test_ctrl_c_leaves_manifest_equal_to_frames_on_disk(reference, tmp_path, seed):
    ref, wall = reference
    rng = np.random.default_rng(50 + seed)
    out = tmp_path / f"c{seed}"
    p = _start(out)
    _wait_for_frames(p, out)  # then a random moment in the frames
    time.sleep(float(rng.uniform(0.0, 0.6)) * wall)
    p.send_signal(signal.SIGINT)
    rc, err = _finish(p)
    assert "Traceback" not in err, err[-2000:]
    m = json.loads((out / "manifest.json").read_text())
    pngs = sorted((out / "frames").glob("frame_*.png"))
    assert m["frames_written"] == len(pngs)
    assert [f.name for f in pngs] == [f"frame_{i:04d}.png" for i in range(len(pngs))]
    assert m["written"]["frames"] in (None, [0, len(pngs) - 1])
    assert len(render.read_image(out / "demo.mp4")) == len(pngs)
    if m["exit_code"] == 130:
        assert rc == 130
    else:  # the signal came after the last frame (while the interpreter shut down)
        assert m["exit_code"] == 0 and len(pngs) == FRAMES + 1 and rc in (0, 130)
    assert not _temp_files(out), _temp_files(out)
    with open(out / "stats.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(pngs)
    # and a resume from there finishes the shot exactly
    rc, err = _finish(_start(out, "--resume"))
    assert rc == 0, err[-2000:]
    _assert_same_as(ref, out)


def test_two_runs_started_together_on_one_out_cannot_interleave(reference, tmp_path):
    """Both load the scene at the same time; one takes the folder's lock, the other exits 2
    naming the holder's pid, and the folder ends up exactly as one uninterrupted run."""
    out = tmp_path / "locked"
    runs = [_start(out), _start(out)]
    results = [_finish(p) for p in runs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 2], [(rc, err[-1000:]) for rc, err in results]
    ranked = sorted(zip(runs, results, strict=True), key=lambda t: t[1][0])
    winner, loser_err = ranked[0][0], ranked[1][1][1]
    assert "in use by another kinema run" in loser_err and f"pid {winner.pid}" in loser_err
    _assert_same_as(reference[0], out)  # the refused run touched nothing
