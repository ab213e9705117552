"""Interactive PyVista preview of a shot, or playback of a written USD stage.

``kinema preview scene.toml`` opens a window and plays the simulation live;
``kinema preview out/demo/demo.usdc`` plays a written stage (any USD with Points,
PointInstancer, Mesh and Xform prims); ``--off-screen --frames N --out DIR`` writes
``DIR/<name>.gif`` (or ``.mp4``) instead, so it runs headless (VTK's EGL build) and in tests.

One actor per point set and one per mesh symbol: a mesh with K instances is one merged
PolyData whose points are rewritten in place each frame (``M_k p`` for the full instance
matrices), so a flock of 2,000 birds is one actor, not 2,000. A readout shows the frame,
the simulated time and the frames/s drawn; a slider (and the arrow keys) scrubs back through
the frames already shown, kept on the host within ``--history-mb``.

Keys (also shown in the window):

==========  ==========================================
space       pause / play
n           step one frame (while paused)
Left/Right  frame back / forward through the history (pauses)
b           reset to frame 0
1           toggle particles
2           toggle meshes
x           toggle wireframe
k           screenshot (PNG into the output folder)
q           quit (VTK's own keys still work: mouse orbit, r resets the camera)
==========  ==========================================
"""

from __future__ import annotations

from ._display import HINT, NoDisplayError, display_problem, require_display
from ._history import History, Snapshot, capture, linear_to_srgb8
from ._sources import LiveSource, replay_frames_on_cpu
from ._usd import USD_SUFFIXES, UsdPlaybackError, UsdSource, is_usd_path
from ._window import (
                      DEFAULT_HISTORY_MB,
                      DEFAULT_MAX_TRIANGLES,
                      KEYS,
                      POINT_STYLES,
                      Preview,
                      PreviewStats,
                      open_source,
                      preview,
                      resident_memory_bytes,
)

__all__ = ["Preview", "PreviewStats", "preview", "open_source", "KEYS", "POINT_STYLES",
           "DEFAULT_HISTORY_MB", "DEFAULT_MAX_TRIANGLES", "History", "Snapshot", "capture",
           "LiveSource", "replay_frames_on_cpu", "UsdSource", "UsdPlaybackError",
           "USD_SUFFIXES", "is_usd_path",
           "NoDisplayError", "display_problem", "require_display", "HINT",
           "linear_to_srgb8", "resident_memory_bytes"]
