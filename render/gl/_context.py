"""Off-screen OpenGL contexts (standalone EGL: no window, no X server)."""

from __future__ import annotations

import os

INSTALL_HINT = (
    "install Mesa's EGL driver (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri "
    "libegl-mesa0) or an NVIDIA driver with EGL (libEGL_nvidia.so), and the Python package "
    "'moderngl' (pip install moderngl)"
)


class GLUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created; the message names what is missing."""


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
        return moderngl.create_standalone_context(**kwargs)
    except Exception as exc:  # glcontext raises plain Exceptions with the loader's message
        raise GLUnavailable(f"could not create an off-screen OpenGL 3.3 context "
                            f"(backend '{backend}'): {exc}; {INSTALL_HINT}") from exc
