"""moderngl (GLSL) renderer and its off-screen contexts (issue: hardware path).

``import render.gl`` is cheap; moderngl is imported when a context is made.
"""

from ._context import GLContextLost, GLErrorWarning, GLUnavailable, create_context
from .interop import COPY, INTEROP, GeometryBuffer, interop_report
from .renderer import (
                       BLEND_EQUATIONS,
                       BLEND_FACTORS,
                       BlendState,
                       GLRenderer,
                       gl_blend,
                       vertex_normals,
)

__all__ = ["GLRenderer", "GLUnavailable", "GLContextLost", "GLErrorWarning", "create_context",
           "gl_blend", "BlendState", "BLEND_FACTORS", "BLEND_EQUATIONS", "GeometryBuffer",
           "interop_report", "INTEROP", "COPY", "vertex_normals"]
