"""Engine-side descriptions of what frontends should draw (no rendering code here)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ParticleGroup:
    """A contiguous block of particles drawn as one point set.

    Attributes:
        name: ASCII name (becomes the USD prim name and the drawable's name).
        start: First particle index.
        count: Number of particles.
        material: Material name in the look, or None for the default.
        attributes: Names of model/state arrays exported per point (``age``, ``charge``...).
    """

    name: str
    start: int
    count: int
    material: str | None = None
    attributes: tuple[str, ...] = ()


@dataclass
class ColliderVisual:
    """A static collider to draw (ground as a large plane, spheres, boxes)."""

    name: str
    type: str
    height: float
    center: tuple[float, float, float]
    radius: float
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    material: str | None = None
