"""moderngl (GLSL) renderer and its off-screen contexts (issue: hardware path)."""

__all__: list[str] = []
