"""What the preview plays: a live simulation (a Shot) or a written USD stage.

A source has ``name``, ``fps``, ``frames`` (its frame count, or the scene's default),
``first`` / ``last`` frame index, ``seekable``, ``camera_animated``, ``resolution`` and
``frame()`` / ``step()`` / ``reset()``; seekable sources also ``seek(index)`` and
``frame_at(index)``. A live source can only go forward (the preview keeps the frames it
has shown in its history for scrubbing back).
"""

from __future__ import annotations


def replay_frames_on_cpu(simulator) -> bool:
    """Have a CPU :class:`sim.Simulator` replay each frame's substeps as a Warp CPU graph.

    ``Simulator`` captures a frame's substeps as a graph on CUDA only; Warp (>= 1.13) also
    records CPU launches into a graph that ``wp.capture_launch`` replays in C++, so the
    Python cost of each launch (~25 us here, ~184 launches per ``demo`` frame) is paid once.
    The same kernels run on the same buffers in the same order: the positions are the same
    bits as ``kinema run`` (``tests/test_preview.py`` checks every shipped scene). Every
    engine step is graph-capturable by design (it is one CUDA graph on GPU), except a
    solver that says ``graph_capturable = False``.

    Returns True when the simulator now replays graphs (False: not a CPU Simulator, a
    solver that synchronizes inside its steps, or already on).
    """
    import warp as wp

    import sim

    if type(simulator) is not sim.Simulator or simulator.use_graph:
        return False
    if not getattr(simulator.solver, "graph_capturable", True):
        return False  # it reads back inside its steps (the energy-checked implicit step)
    if simulator.model.device.is_cuda or not hasattr(wp, "capture_launch"):
        return False
    simulator.use_graph = True
    return True


class LiveSource:
    """A :class:`render.scene.Shot` (or any object with ``frame()`` and
    ``simulator.step_frame()``) simulated as it plays.

    Args:
        shot: The shot.
        cpu_graph: On the CPU, replay each frame's substeps as a Warp graph
            (:func:`replay_frames_on_cpu`: same results, less launch overhead).
    """

    seekable = False
    first = 0
    last = None

    def __init__(self, shot, *, cpu_graph: bool = True):
        self.shot = shot
        self.cpu_graph = bool(cpu_graph)
        if self.cpu_graph:
            replay_frames_on_cpu(getattr(shot, "simulator", None))

    @property
    def name(self) -> str:
        return self.shot.name

    @property
    def fps(self) -> float:
        return float(self.shot.fps)

    @property
    def frames(self) -> int | None:
        return getattr(self.shot, "frames", None)

    @property
    def index(self) -> int:
        return int(getattr(self.shot.simulator, "frame", 0))

    @property
    def camera_animated(self) -> bool:
        extras = getattr(self.shot, "extras", None) or {}
        return callable(extras.get("camera_override"))

    @property
    def resolution(self) -> tuple[int, int]:
        return tuple(self.shot.render_settings.resolution)

    @property
    def device(self):
        model = getattr(self.shot, "model", None)
        return getattr(model, "device", None)

    def frame(self):
        return self.shot.frame()

    def step(self) -> bool:
        self.shot.simulator.step_frame()
        return True

    def reset(self) -> None:
        """Reload the scene (same file, overrides, device) at its frame 0."""
        from ..scene import Shot

        old = self.shot
        if not isinstance(old, Shot):
            raise RuntimeError(f"cannot reset {type(old).__name__}: not a loaded scene")
        self.shot = Shot(old.path, old.scene, device=old.model.device, frames=old.frames)
        if self.cpu_graph:
            replay_frames_on_cpu(self.shot.simulator)


def as_source(obj, *, cpu_graph: bool = True):
    """``obj`` itself when it is a source, else a :class:`LiveSource` around a Shot."""
    if hasattr(obj, "seekable") and hasattr(obj, "step"):
        return obj
    return LiveSource(obj, cpu_graph=cpu_graph)
