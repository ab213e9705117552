"""Spring-mass meshes: ropes, cloth, soft lattices, wave surfaces, and the engine's normals
module (face and smooth vertex normals used by every renderer)."""

from .normals import NormalWeighting, VertexNormals, face_normals, vertex_normals, vertex_triangle_csr

__all__ = [
    "NormalWeighting",
    "VertexNormals",
    "face_normals",
    "vertex_normals",
    "vertex_triangle_csr",
]
