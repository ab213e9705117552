"""Software rasterizer in Warp kernels (the classic pipeline).

Stages (``_pipeline.py``): transform_vertices -> clip_triangles -> cull_backface /
setup_triangles -> bin_triangles -> rasterize_tiles (+ ``_visibility.py``) ->
shade_fragments -> blend_fragments; lines in ``lines.py``, particles in ``points.py``,
2-D raster utilities in ``raster2d.py``. See docs/rasterizer.md.
"""

from . import raster2d
from .framebuffer import Framebuffer
from .lines import LineClip, LineRaster, clip_segments_2d, rasterize_segment
from .rasterizer import Rasterizer
from .triangles import DepthFunc, HiddenSurface, TrianglePipeline, clip_triangles_homogeneous

__all__ = ["DepthFunc", "Framebuffer", "HiddenSurface", "LineClip", "LineRaster", "Rasterizer",
           "TrianglePipeline", "clip_segments_2d", "clip_triangles_homogeneous", "raster2d",
           "rasterize_segment"]
