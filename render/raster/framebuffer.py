"""Framebuffer: linear RGBA color, window-space depth and a per-pixel visibility key, at the
supersampled resolution; ``resolve`` box-filters to the output size and encodes sRGB."""

from __future__ import annotations

import numpy as np
import warp as wp

DEPTH_CLEAR = 1.0
# visibility keys: (depth bits << 32) | primitive id; the smallest key is the nearest
KEY_CLEAR = wp.constant(wp.int64(0x7FFFFFFFFFFFFFFF))

wp.set_module_options({"enable_backward": False})  # no gradients: half the compile time


@wp.kernel
def clear_buffers(
    background: wp.vec4,
    color: wp.array2d[wp.vec4],
    depth: wp.array2d[float],
    key: wp.array2d[wp.int64],
):
    y, x = wp.tid()
    color[y, x] = background
    depth[y, x] = 1.0
    key[y, x] = KEY_CLEAR


@wp.func
def linear_to_srgb(c: float):
    c = wp.clamp(c, 0.0, 1.0)
    if c <= 0.0031308:
        return 12.92 * c
    return 1.055 * wp.pow(c, 1.0 / 2.4) - 0.055


@wp.kernel
def resolve_srgb(
    color: wp.array2d[wp.vec4],
    samples: int,
    out: wp.array3d[wp.uint8],
):
    """Average each samples x samples block (SSAA box filter), encode sRGB, write RGBA8."""
    y, x = wp.tid()
    acc = wp.vec4(0.0)
    for j in range(samples):
        for i in range(samples):
            acc = acc + color[y * samples + j, x * samples + i]
    acc = acc / float(samples * samples)
    for c in range(3):
        out[y, x, c] = wp.uint8(wp.int32(linear_to_srgb(acc[c]) * 255.0 + 0.5))
    out[y, x, 3] = wp.uint8(wp.int32(wp.clamp(acc[3], 0.0, 1.0) * 255.0 + 0.5))


@wp.kernel
def resolve_linear(color: wp.array2d[wp.vec4], samples: int, out: wp.array2d[wp.vec4]):
    """Average each samples x samples block, keep linear floats (for tests and GL compares)."""
    y, x = wp.tid()
    acc = wp.vec4(0.0)
    for j in range(samples):
        for i in range(samples):
            acc = acc + color[y * samples + j, x * samples + i]
    out[y, x] = acc / float(samples * samples)


class Framebuffer:
    """Buffers at ``width*samples`` x ``height*samples``; ``samples`` is the SSAA factor.

    Attributes:
        color: Linear RGBA, ``wp.array2d(vec4)``, row 0 on top.
        depth: Window-space depth in [0, 1] (1 = far), ``wp.array2d(float32)``.
        key: Visibility keys of the point stage, ``wp.array2d(int64)``.
    """

    def __init__(self, width: int, height: int, *, samples: int = 1, device=None):
        if width < 1 or height < 1 or samples < 1:
            raise ValueError("framebuffer needs width, height, samples >= 1")
        self.width, self.height, self.samples = int(width), int(height), int(samples)
        self.device = wp.get_device(device)
        sw, sh = self.width * self.samples, self.height * self.samples
        self.color = wp.zeros((sh, sw), dtype=wp.vec4, device=self.device)
        self.depth = wp.zeros((sh, sw), dtype=wp.float32, device=self.device)
        self.key = wp.zeros((sh, sw), dtype=wp.int64, device=self.device)
        self._rgba8 = wp.zeros((self.height, self.width, 4), dtype=wp.uint8, device=self.device)
        self._linear = None
        self._scratch: dict[str, wp.array] = {}

    def scratch(self, name: str, n: int, dtype) -> wp.array:
        """A device array of at least ``n`` elements kept between frames (grown by 1.5x,
        never shrunk): per-frame stage buffers and placeholders for unused optional inputs
        without an allocation per frame. Contents are whatever the last user left."""
        a = self._scratch.get(name)
        n = max(int(n), 1)
        if a is None or a.shape[0] < n or a.dtype != dtype:
            cap = max(n, int(1.5 * a.shape[0]) if a is not None else n)
            a = self._scratch[name] = wp.zeros(cap, dtype=dtype, device=self.device)
        return a

    @property
    def sample_width(self) -> int:
        return self.width * self.samples

    @property
    def sample_height(self) -> int:
        return self.height * self.samples

    def clear(self, background=(0.0, 0.0, 0.0), alpha: float = 1.0) -> None:
        wp.launch(clear_buffers, dim=(self.sample_height, self.sample_width),
                  inputs=[wp.vec4(*background, alpha)],
                  outputs=[self.color, self.depth, self.key], device=self.device)

    def resolve(self) -> wp.array:
        """sRGB RGBA8 image on the device, shape (height, width, 4)."""
        wp.launch(resolve_srgb, dim=(self.height, self.width), inputs=[self.color, self.samples],
                  outputs=[self._rgba8], device=self.device)
        return self._rgba8

    def resolve_linear(self) -> np.ndarray:
        """Linear float RGBA (height, width, 4) on the host (a fresh array, never a view)."""
        if self._linear is None:
            self._linear = wp.zeros((self.height, self.width), dtype=wp.vec4, device=self.device)
        wp.launch(resolve_linear, dim=(self.height, self.width), inputs=[self.color, self.samples],
                  outputs=[self._linear], device=self.device)
        return self._linear.numpy().copy()
