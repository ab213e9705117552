"""Software rasterizer in Warp kernels (the classic pipeline)."""

from .framebuffer import Framebuffer
from .rasterizer import Rasterizer

__all__ = ["Framebuffer", "Rasterizer"]
