"""The GL renderer beside a PyVista (VTK) window in one process.

Its own module: the window terminates the EGL display every context of ours lives on,
which would take the module-scoped contexts of other test modules with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from render.gl import GLRenderer

W, H = 64, 48


def test_a_pyvista_window_opening_and_closing_leaves_gl_renderers_drawing():
    """Found by the GL error check: a VTK EGL window terminates the EGL display it shares
    with our contexts (one per device) when it opens and when it closes, and a renderer
    made before then drew empty frames (GL_INVALID_OPERATION on a context that no longer
    existed). A renderer that owns its context now makes a new one; one given a context
    says it's gone. The cyclic collector also waits while our context is current, so a
    closed window's GL teardown never runs in it."""
    import gc

    import render
    from render.gl import GLContextLost
    from render.preview import Preview

    gc.collect()
    shot = render.load("demo", device="cpu", frames=0)
    fr = shot.frame()
    own = GLRenderer(W, H)
    lent_ctx = GLRenderer(W, H)  # the context another renderer is lent
    lent = GLRenderer(W, H, ctx=lent_ctx.ctx)
    want = own.render(fr)
    np.testing.assert_array_equal(lent.render(fr), want)
    p = Preview(shot, off_screen=True, window_size=(W, H))
    p.run(1)
    np.testing.assert_array_equal(own.render(fr), want)  # while the window is open
    with pytest.raises(GLContextLost, match="PyVista"):
        lent.render(fr)
    with pytest.raises(GLContextLost, match="no longer exists"):
        GLRenderer(W, H, ctx=lent_ctx.ctx)
    p.close()
    del p  # its VTK objects are garbage now, in reference cycles
    threshold = gc.get_threshold()
    gc.set_threshold(1, 1, 1)  # any allocation may collect them
    try:
        got = own.render(fr)
        with own._current():
            paused = not gc.isenabled()
    finally:
        gc.set_threshold(*threshold)
    np.testing.assert_array_equal(got, want)
    assert paused and gc.isenabled()
    for r in (own, lent, lent_ctx):
        r.release()  # a renderer whose context is gone releases without error
