"""Off-screen OpenGL contexts (standalone EGL: no window, no X server)."""

from __future__ import annotations

import ctypes
import os

INSTALL_HINT = (
    "install Mesa's EGL driver (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri "
    "libegl-mesa0) or an NVIDIA driver with EGL (libEGL_nvidia.so), and the Python package "
    "'moderngl' (pip install moderngl)"
)


class GLUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created; the message names what is missing."""


class GLContextLost(GLUnavailable):
    """The OpenGL context a renderer was given no longer exists (another library in this
    process terminated the EGL display it lives on)."""


class GLErrorWarning(RuntimeWarning):
    """The driver reported a GL error while a frame was drawn: a draw call was dropped and
    the image may lack parts of the frame (a renderer bug; the test suite makes it an
    error)."""


def create_context(*, backend: str | None = None, device_index: int = 0):
    """A standalone moderngl context, OpenGL >= 3.3 core.

    Args:
        backend: moderngl/glcontext backend ("egl" by default; ``KINEMA_GL_BACKEND`` overrides;
            None-like "default" uses the platform's window-system backend).
        device_index: EGL device to open (the GPU index on multi-GPU hosts).

    Raises:
        GLUnavailable: moderngl is not installed, libEGL cannot be loaded or no context of
            version 3.3 can be made; the message says what to install.

    The context's ``gc_mode`` is "context_gc": objects Python drops are freed by the next
    frame a :class:`render.gl.GLRenderer` draws in it (or ``ctx.gc()`` with it current).
    """
    try:
        import moderngl
    except ImportError as exc:
        raise GLUnavailable(f"the GL renderer needs the Python package 'moderngl' "
                            f"(pip install moderngl): {exc}") from exc
    backend = backend or os.environ.get("KINEMA_GL_BACKEND", "egl")
    kwargs = {"require": 330}
    if backend != "default":
        kwargs["backend"] = backend
        if backend == "egl":
            kwargs["device_index"] = int(device_index)
    try:
        ctx = moderngl.create_standalone_context(**kwargs)
    except Exception as exc:  # glcontext raises plain Exceptions with the loader's message
        raise GLUnavailable(f"could not create an off-screen OpenGL 3.3 context "
                            f"(backend '{backend}'): {exc}; {INSTALL_HINT}") from exc
    # Objects Python drops queue on their own context (a GLRenderer frees them with it
    # current, each frame). moderngl's default ("auto") deletes them in whatever context
    # is current, and object ids repeat across contexts: a renderer's buffers vanished
    # when another context's renderers were collected while it drew.
    ctx.gc_mode = "context_gc"
    # the EGL handle (current now: glcontext makes a new context current), so a renderer
    # can tell when entering the context no longer makes it current (GLContextLost)
    ctx.extra = {"egl_context": egl_current_context()}
    return ctx


def egl_handle(ctx) -> int:
    """The EGL context handle :func:`create_context` recorded for ``ctx`` (0: none)."""
    extra = getattr(ctx, "extra", None)
    return int(extra.get("egl_context", 0)) if isinstance(extra, dict) else 0


_egl_get_current = None


def egl_current_context() -> int:
    """The calling thread's current EGL context handle (``eglGetCurrentContext``), 0 for
    none or where libEGL is not loaded (a GLX or WGL context)."""
    global _egl_get_current
    if _egl_get_current is None:
        fn = False
        for name in ("libEGL.so.1", "libEGL.so"):  # the library glcontext loaded
            try:
                fn = ctypes.CDLL(name).eglGetCurrentContext
            except (OSError, AttributeError):
                continue
            fn.restype, fn.argtypes = ctypes.c_void_p, []
            break
        _egl_get_current = fn
    return (_egl_get_current() or 0) if _egl_get_current else 0
