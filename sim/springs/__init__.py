"""Spring-mass meshes: ropes, cloth, soft lattices, springs from any triangle mesh, wave
surfaces, their solvers (``springs``: fused semi-implicit Euler; ``springs_implicit``:
Baraff-Witkin implicit Euler with conjugate gradients) and the engine's normals module
(face and smooth vertex normals used by every renderer)."""

from .aero import ClothAir, add_cloth_air
from .builders import (
    KinematicDriver,
    LinearMotion,
    Oscillation,
    SpringBody,
    add_cloth_grid,
    add_kinematic_driver,
    add_mesh_springs,
    add_rope,
    add_soft_lattice,
    grid_triangles,
    mesh_edges,
)
from .normals import (
    NormalWeighting,
    VertexNormals,
    face_normals,
    vertex_normals,
    vertex_triangle_csr,
)
from .repulsion import SelfRepulsion, add_self_repulsion
from .solver import SolverImplicitSprings, SolverSprings
from .springs import Springs, find_springs, springs_of
from .visuals import SpringLines, SpringMesh
from .waves import WaveSurface, add_wave_surface

__all__ = [
    "ClothAir",
    "KinematicDriver",
    "LinearMotion",
    "NormalWeighting",
    "Oscillation",
    "SelfRepulsion",
    "SolverImplicitSprings",
    "SolverSprings",
    "SpringBody",
    "SpringLines",
    "SpringMesh",
    "Springs",
    "VertexNormals",
    "WaveSurface",
    "add_cloth_air",
    "add_cloth_grid",
    "add_kinematic_driver",
    "add_mesh_springs",
    "add_rope",
    "add_self_repulsion",
    "add_soft_lattice",
    "add_wave_surface",
    "face_normals",
    "find_springs",
    "grid_triangles",
    "mesh_edges",
    "springs_of",
    "vertex_normals",
    "vertex_triangle_csr",
]
