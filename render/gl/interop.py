"""Geometry upload from Warp arrays to GL buffers.

On CUDA, :class:`GeometryBuffer` registers the GL buffer with CUDA
(``wp.RegisteredGLBuffer``) and copies device to device: the geometry never visits the host.
Where interop is unavailable (CPU arrays, a GL context on another GPU, Mesa, no CUDA-GL
support in the driver) it falls back to a host copy (``array.numpy()`` then
``buffer.write``). :func:`interop_report` says which path a renderer took.
"""

from __future__ import annotations

import numpy as np
import warp as wp

INTEROP = "cuda-gl-interop"
COPY = "host-copy"


class GeometryBuffer:
    """One GL vertex buffer fed from a Warp array of ``dtype`` elements.

    Args:
        ctx: moderngl context.
        dtype: Warp element type (``wp.vec3``, ``wp.float32``, ``wp.int32``...).
        interop: "auto" (try CUDA-GL interop for CUDA arrays), "off" (always copy).
    """

    def __init__(self, ctx, dtype, *, interop: str = "auto"):
        self.ctx, self.dtype, self.interop = ctx, dtype, interop
        self.itemsize = wp.types.type_size_in_bytes(dtype)
        self.buffer = ctx.buffer(reserve=max(self.itemsize, 16), dynamic=True)
        self.capacity = 0
        self._registered = None  # wp.RegisteredGLBuffer or None
        self._registered_device = None
        self.path: str | None = None  # last upload path: INTEROP or COPY
        self.error: str | None = None  # why interop was not used

    def _reserve(self, n: int) -> None:
        if n > self.capacity:
            self.capacity = max(n, 2 * self.capacity)
            self.buffer.orphan(self.capacity * self.itemsize)
            self._registered = None  # registration refers to the old storage

    def _register(self, device):
        if self._registered is not None and self._registered_device == device:
            return self._registered
        try:
            self._registered = wp.RegisteredGLBuffer(
                self.buffer.glo, device, flags=wp.RegisteredGLBuffer.WRITE_DISCARD,
                fallback_to_copy=False)
            self._registered_device = device
        except Exception as exc:  # no interop on this platform: remember why, copy instead
            self._registered = False
            self._registered_device = device
            self.error = str(exc)
        return self._registered

    def upload(self, src: wp.array, *, start: int = 0, count: int | None = None) -> int:
        """Write ``src[start:start+count]`` to the buffer; returns the element count."""
        n = src.shape[0] - start if count is None else int(count)
        self._reserve(n)
        if n <= 0:
            return 0
        if src.device.is_cuda and self.interop == "auto":
            reg = self._register(src.device)
            if reg:
                dst = reg.map(dtype=src.dtype, shape=(self.capacity,))
                wp.copy(dst, src, dest_offset=0, src_offset=start, count=n)
                # unmap orders GL after CUDA work on *its* stream; Warp's stream may be
                # another one, so wait for the copy (once per buffer and frame, not per step)
                wp.synchronize_stream(wp.get_stream(src.device))
                reg.unmap()
                self.path = INTEROP
                return n
        host = src.numpy()[start:start + n] if (start or n != src.shape[0]) else src.numpy()
        self.buffer.write(np.ascontiguousarray(host).tobytes())
        self.path = COPY
        return n

    def release(self) -> None:
        """Unregister from CUDA first, then free the GL buffer."""
        self._registered = None
        self.buffer.release()

    def write_host(self, data: np.ndarray) -> int:
        """Write host data (small per-frame arrays such as instance matrices)."""
        data = np.ascontiguousarray(data)
        n = data.nbytes // self.itemsize
        self._reserve(n)
        if n:
            self.buffer.write(data.tobytes())
        return n


def interop_report(buffers) -> dict:
    """{"path": INTEROP | COPY | "mixed" | None, "errors": [...]} over ``buffers``."""
    paths = {b.path for b in buffers if b.path is not None}
    errors = sorted({b.error for b in buffers if b.error})
    path = None if not paths else (paths.pop() if len(paths) == 1 else "mixed")
    return {"path": path, "errors": errors}
