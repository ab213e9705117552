"""Scene section ``[[primitives]]``: shipped primitive meshes and mesh files placed in a shot.

Example::

    [[primitives]]
    shape = "sphere"          # sphere, cube, box, cylinder, cone, plane, torus, file
    radius = 0.5
    position = [0.0, 0.5, 0.0]
    rotation = [0.0, 30.0, 0.0]   # XYZ Euler angles [degrees]
    scale = 1.0
    material = "red"

    [[primitives]]
    shape = "file"
    file = "assets/bunny.obj"     # read with pyvista.read, relative to the scene file
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from sim.schema import BuildContext, BuildError, register_section, Section, Vec3

from ..adapters import drawables_for


class PrimitiveSection(Section):
    name: str | None = None
    shape: Literal["sphere", "cube", "box", "cylinder", "cone", "plane", "torus", "file"]
    file: str | None = Field(None, description="mesh file (shape = 'file'), read by PyVista")
    radius: float = Field(0.5, gt=0, description="sphere / cylinder / cone radius [m]")
    height: float = Field(1.0, gt=0, description="cylinder / cone height [m]")
    size: float = Field(1.0, gt=0, description="cube edge / plane edge [m]")
    lower: Vec3 = (-0.5, -0.5, -0.5)
    upper: Vec3 = (0.5, 0.5, 0.5)
    major: float = Field(0.5, gt=0, description="torus ring radius [m]")
    minor: float = Field(0.2, gt=0, description="torus tube radius [m]")
    segments: int = Field(32, ge=3, le=4096, description="subdivisions around")
    rings: int = Field(16, ge=2, le=4096, description="sphere rings / torus sides")
    subdivisions: int = Field(1, ge=1, le=2048, description="plane / box subdivisions per edge")
    position: Vec3 = (0.0, 0.0, 0.0)
    rotation: Vec3 = Field((0.0, 0.0, 0.0), description="XYZ Euler angles [degrees]")
    scale: float | Vec3 = 1.0
    material: str | None = None
    analytic_normals: bool = Field(
        True, description="false: drop the shape's normals, the renderer averages face normals")


@dataclass
class PrimitiveVisual:
    """A static mesh to draw (host arrays; uploaded once by the adapter)."""

    name: str
    mesh: object  # render.primitives.MeshData
    world: np.ndarray
    material: str | None
    analytic_normals: bool = True


def trs_matrix(position, rotation_deg, scale) -> np.ndarray:
    """M = T R S with R = Rz Ry Rx (XYZ Euler angles in degrees)."""
    ax, ay, az = (math.radians(a) for a in rotation_deg)
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), \
        math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    s = np.broadcast_to(np.asarray(scale, np.float64), (3,))
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx @ np.diag(s)
    m[:3, 3] = position
    return m


def _build(items: list[PrimitiveSection], ctx: BuildContext) -> None:
    from .. import primitives as P

    for i, it in enumerate(items):
        key = f"primitives[{i}]"
        ctx.check_material(f"{key}.material", it.material)
        if it.shape == "file":
            if not it.file:
                raise BuildError(f"{key}.file", "shape 'file' needs a mesh file path", None)
            path = ctx.resolve_asset(f"{key}.file", it.file)
            try:
                mesh = P.read_mesh(path)
            except Exception as exc:  # pyvista raises many types for unreadable files
                raise BuildError(f"{key}.file", f"cannot read mesh: {exc}", it.file) from None
        else:
            try:
                mesh = {
                    "sphere": lambda: P.sphere(it.radius, segments=it.segments, rings=it.rings),
                    "cube": lambda: P.cube(it.size, subdivisions=it.subdivisions),
                    "box": lambda: P.box(it.lower, it.upper, subdivisions=it.subdivisions),
                    "cylinder": lambda: P.cylinder(it.radius, it.height, segments=it.segments),
                    "cone": lambda: P.cone(it.radius, it.height, segments=it.segments),
                    "plane": lambda: P.plane(it.size, subdivisions=it.subdivisions),
                    "torus": lambda: P.torus(it.major, it.minor, segments=it.segments,
                                             sides=it.rings),
                }[it.shape]()
            except ValueError as exc:
                raise BuildError(key, str(exc), it.shape) from None
        world = trs_matrix(it.position, it.rotation, it.scale)
        ctx.visuals.append(PrimitiveVisual(it.name or f"{it.shape}_{i}", mesh,
                                           world.astype(np.float32), it.material,
                                           it.analytic_normals))


register_section("primitives", PrimitiveSection, many=True, build=_build, order=50,
                 doc="primitive meshes (sphere, cube, box, cylinder, cone, plane, torus) and "
                     "mesh files, placed by position / rotation / scale")


@drawables_for.register
def _(obj: PrimitiveVisual, model, state, ctx) -> list:
    key = f"primitive_mesh:{obj.name}:{id(obj)}"
    cache = ctx.cache if ctx is not None else {}
    if key not in cache:
        from ..primitives import mesh_drawable

        cache[key] = mesh_drawable(obj.name, obj.mesh, device=model.device,
                                   material=obj.material or "default", world=obj.world,
                                   with_normals=obj.analytic_normals)
    return [cache[key]]
