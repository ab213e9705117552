"""Run under xvfb-run by tests/test_preview_window.py: real preview windows, results as JSON.

1. ``forest`` for 24 frames: frames shown, draws and renders of the window.
2. The q key (through VTK's interactor style) ends a session early.
3. A live source whose step needs the GIL 20 times (1 ms sleeps) beside the window: the
   seconds per simulated frame (~0.02 when the window's loop leaves the GIL free; VTK's
   own event loop holds it between callbacks, and each wait then lasts up to a tick).
"""

from __future__ import annotations

import json
import sys
import time

import render
from render.preview import LiveSource, Preview


class _GilHungrySource(LiveSource):
    def step(self) -> bool:
        for _ in range(20):
            time.sleep(0.001)  # releases and re-takes the GIL
        return super().step()


def main() -> int:
    out = {}
    p = Preview(render.load("forest", device="cpu"), window_size=(160, 90))
    st = p.show_window(frames=24)
    out["play"] = dict(frames=st.frames, draws=st.draws, renders=st.renders,
                       seconds=st.wall_time)
    p.close()

    p = Preview(render.load("forest", device="cpu"), window_size=(160, 90))
    tick = p._tick

    def tick_then_q(*args):
        tick(*args)
        if p.cursor == 5:
            iren = p.plotter.iren.interactor
            iren.SetKeyEventInformation(0, 0, "q", 0, "q")
            iren.InvokeEvent("KeyPressEvent")
            iren.InvokeEvent("CharEvent")

    p._tick = tick_then_q
    st = p.show_window(frames=100)
    out["q"] = dict(frames=st.frames, cursor=p.cursor)
    p.close()

    shot = render.load("demo", overrides=["particles[0].count=100", "sim.substeps=1",
                                          "cloth[0].resolution=[4,4]"], device="cpu")
    p = Preview(_GilHungrySource(shot), window_size=(160, 90), realtime=False)
    st = p.show_window(frames=12)
    out["gil"] = dict(frames=st.frames, seconds_per_sim_frame=st.sim_time / st.sim_frames)
    p.close()
    print("PROBE " + json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
