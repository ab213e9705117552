"""USD export (pxr is imported when a writer is created or a stage validated)."""

from ._convert import roughness_from_shininess
from .validate import ValidationReport, validate
from .writer import UsdWriter, point_set_arrays

__all__ = ["UsdWriter", "ValidationReport", "point_set_arrays", "roughness_from_shininess",
           "validate"]
