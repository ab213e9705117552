"""USD export of a run: one stage, time-sampled as frames arrive, saved atomically.

Frames are copied to the host on the caller's thread (the only sync) and written into the
stage on a worker thread, so the simulation keeps going while USD serializes. Arrays go
through ``Vt.*Array.FromNumpy``; nothing loops over particles in Python.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path

import numpy as np

from ..frame import Frame
from ..io import atomic_path


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as exc:  # pragma: no cover - usd-core is a dependency
        raise ImportError("USD export needs the 'usd-core' package: pip install usd-core") from exc
    return Gf, Sdf, Usd, UsdGeom, Vt


def point_set_arrays(ps) -> dict[str, np.ndarray]:
    """Host arrays of a point set, compacted to live particles (ids keep identity)."""
    s = slice(ps.start, ps.start + ps.size)
    pos = ps.positions.numpy()[s]
    keep = np.ones(pos.shape[0], bool) if ps.alive is None else ps.alive.numpy()[s] != 0
    ids = (np.arange(ps.start, ps.start + ps.size) if ps.ids is None else ps.ids.numpy()[s])
    out = {
        "points": pos[keep].astype(np.float32),
        "ids": ids[keep].astype(np.int64),
        "widths": (2.0 * ps.radii.numpy()[s][keep]).astype(np.float32),
        "colors": ps.colors.numpy()[s][keep].astype(np.float32),
    }
    if ps.velocities is not None:
        out["velocities"] = ps.velocities.numpy()[s][keep].astype(np.float32)
    if ps.opacity is not None:
        out["opacity"] = ps.opacity.numpy()[s][keep].astype(np.float32)
    for name, arr in ps.attributes.items():
        out[f"attr:{name}"] = arr.numpy()[s][keep].astype(np.float32)
    return out


class UsdWriter:
    """Writes Frames into a USD stage as time samples (time code = frame index).

    Args:
        path: Output ``.usdc`` or ``.usda`` file.
        fps: Frames per second (timeCodesPerSecond and framesPerSecond).
        resume: Open the existing file at ``path`` and keep adding samples.
    """

    def __init__(self, path: str | os.PathLike, fps: float, *, resume: bool = False):
        Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
        self.path = Path(path)
        self.fps = float(fps)
        if resume and self.path.exists():
            self.stage = Usd.Stage.Open(str(self.path))
        else:
            self.stage = Usd.Stage.CreateInMemory()
            UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.y)
            UsdGeom.SetStageMetersPerUnit(self.stage, 1.0)
            self.stage.SetTimeCodesPerSecond(self.fps)
            self.stage.SetFramesPerSecond(self.fps)
            world = UsdGeom.Xform.Define(self.stage, "/World")
            self.stage.SetDefaultPrim(world.GetPrim())
            self.stage.SetStartTimeCode(0)
            self.stage.SetEndTimeCode(0)
        self._end = int(self.stage.GetEndTimeCode())
        self._q: queue.Queue = queue.Queue(maxsize=4)
        self._error: BaseException | None = None
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._work, name="kinema-usd-writer", daemon=True)
        self._t.start()

    # -- host side ---------------------------------------------------------------------
    def write(self, frame: Frame) -> None:
        """Queue one frame (host copies are taken now; the stage is written on the worker)."""
        if self._error is not None:
            raise self._error
        payload = {"index": frame.index,
                   "points": [(ps.name, point_set_arrays(ps)) for ps in frame.points]}
        self._q.put(payload)

    def flush(self) -> None:
        """Wait until every queued frame is in the stage."""
        self._q.join()
        if self._error is not None:
            raise self._error

    def save(self) -> Path:
        """Flush and write the stage to ``path`` atomically."""
        self.flush()
        with self._lock, atomic_path(self.path) as tmp:
            self.stage.GetRootLayer().Export(str(tmp))
        return self.path

    def close(self) -> Path:
        path = self.save()
        self._q.put(None)
        self._t.join()
        return path

    # -- worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                if self._error is None:
                    with self._lock:
                        self._write_payload(item)
            except BaseException as exc:
                self._error = exc
            finally:
                self._q.task_done()

    def _write_payload(self, item: dict) -> None:
        Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
        t = Usd.TimeCode(item["index"])
        for name, a in item["points"]:
            path = f"/World/{name}"
            pts = UsdGeom.Points(self.stage.GetPrimAtPath(path))
            if not pts:
                pts = UsdGeom.Points.Define(self.stage, path)
                UsdGeom.PrimvarsAPI(pts).CreatePrimvar(
                    "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
            p = a["points"]
            pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
            pts.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(a["ids"]), t)
            pts.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(a["widths"]), t)
            if "velocities" in a:
                pts.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(a["velocities"]), t)
            pv = UsdGeom.PrimvarsAPI(pts)
            pv.GetPrimvar("displayColor").Set(Vt.Vec3fArray.FromNumpy(a["colors"]), t)
            if "opacity" in a:
                op = pv.GetPrimvar("displayOpacity") or pv.CreatePrimvar(
                    "displayOpacity", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
                op.Set(Vt.FloatArray.FromNumpy(a["opacity"]), t)
            for key, arr in a.items():
                if key.startswith("attr:"):
                    pname = key[5:]
                    prim_var = pv.GetPrimvar(pname) or pv.CreatePrimvar(
                        pname, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
                    prim_var.Set(Vt.FloatArray.FromNumpy(arr), t)
            if p.shape[0]:
                r = a["widths"].max() * 0.5
                lo, hi = p.min(0) - r, p.max(0) + r
            else:
                lo = hi = np.zeros(3, np.float32)
            pts.GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)), t)
        if item["index"] > self._end:
            self._end = item["index"]
            self.stage.SetEndTimeCode(self._end)
