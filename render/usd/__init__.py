"""USD export (pxr is imported when a writer is created)."""

from .writer import UsdWriter

__all__ = ["UsdWriter"]
