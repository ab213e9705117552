"""Shipped primitive meshes and mesh-file loading, as plain NumPy arrays.

Every generator returns a :class:`MeshData` (``points`` (N, 3) float32 [m], ``normals``
(N, 3) float32 unit, ``uvs`` (N, 2) float32, ``indices`` (3 T,) int32, triangles wound
counter-clockwise seen from outside, the OpenGL front-face convention). Curved surfaces get
analytic normals: the normalised gradient of their implicit form f(p) = 0 (sphere
|p|^2 - r^2, torus (sqrt(x^2 + z^2) - R)^2 + y^2 - r^2, cylinder x^2 + z^2 - r^2, cone
x^2 + z^2 - (r (h - y) / h)^2), never averaged face normals. Y is up.

:func:`mesh_drawable` puts one on a Warp device as a :class:`render.frame.MeshDrawable`;
:func:`read_mesh` reads a mesh file (anything ``pyvista.read`` understands) into the same
arrays.

Examples:
    >>> from render import primitives
    >>> m = primitives.sphere(0.5, segments=16, rings=8)
    >>> m.points.shape[1], m.indices.dtype.name
    (3, 'int32')
    >>> bool(abs(np.linalg.norm(m.normals, axis=1) - 1).max() < 1e-5)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MeshData", "sphere", "cube", "box", "cylinder", "cone", "plane", "torus",
           "read_mesh", "mesh_drawable", "merge", "PRIMITIVES"]


@dataclass
class MeshData:
    """A triangle mesh on the host.

    Attributes:
        points: [m], (N, 3) float32.
        normals: Unit vertex normals, (N, 3) float32.
        uvs: Texture coordinates in [0, 1], (N, 2) float32.
        indices: Triangle vertex indices, (3 T,) int32, counter-clockwise from outside.
    """

    points: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    indices: np.ndarray

    @property
    def triangle_count(self) -> int:
        return self.indices.size // 3

    def transformed(self, m: np.ndarray) -> "MeshData":
        """The mesh under the 4x4 affine ``m`` (normals by the inverse transpose)."""
        m = np.asarray(m, np.float64)
        p = self.points @ m[:3, :3].T + m[:3, 3]
        n = self.normals @ np.linalg.inv(m[:3, :3])  # (M^-T n) as row vectors
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        idx = self.indices
        if np.linalg.det(m[:3, :3]) < 0:  # a mirror flips the winding
            idx = idx.reshape(-1, 3)[:, ::-1].ravel()
        return _pack(p, n, self.uvs, idx)


def _pack(points, normals, uvs, indices) -> MeshData:
    return MeshData(np.ascontiguousarray(points, np.float32),
                    np.ascontiguousarray(normals, np.float32),
                    np.ascontiguousarray(uvs, np.float32),
                    np.ascontiguousarray(np.asarray(indices).ravel(), np.int32))


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-20)


def _grid_indices(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of an (nv+1) x (nu+1) vertex grid (row-major, u fastest)."""
    j, i = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    a = j * (nu + 1) + i
    b, c, d = a + 1, a + nu + 1, a + nu + 2
    return np.stack([a, c, b, b, c, d], axis=-1).reshape(-1, 3)


def _orient(points, normals, tris) -> np.ndarray:
    """Drop zero-area triangles and wind the rest so their geometric normal agrees with
    the (analytic) vertex normals: counter-clockwise seen from outside."""
    a, b, c = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    g = np.cross(b - a, c - a)
    area2 = np.linalg.norm(g, axis=1)
    keep = area2 > 1e-12 * max(1.0, float(np.abs(points).max()) ** 2)
    nsum = normals[tris[:, 0]] + normals[tris[:, 1]] + normals[tris[:, 2]]
    flip = np.einsum("ij,ij->i", g, nsum) < 0
    tris = np.where(flip[:, None], tris[:, ::-1], tris)
    return tris[keep]


def _surface(points, normals, uvs, nu, nv) -> MeshData:
    tris = _orient(points, normals, _grid_indices(nu, nv))
    return _pack(points, normals, uvs, tris)


def merge(*meshes: MeshData) -> MeshData:
    """Concatenate meshes (indices offset)."""
    off, idx = 0, []
    for m in meshes:
        idx.append(m.indices.astype(np.int64) + off)
        off += m.points.shape[0]
    return _pack(np.concatenate([m.points for m in meshes]),
                 np.concatenate([m.normals for m in meshes]),
                 np.concatenate([m.uvs for m in meshes]), np.concatenate(idx))


def _uv_grid(nu, nv):
    u = np.linspace(0.0, 1.0, nu + 1)
    v = np.linspace(0.0, 1.0, nv + 1)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    return uu.ravel(), vv.ravel()


def sphere(radius: float = 1.0, *, segments: int = 32, rings: int = 16) -> MeshData:
    """UV sphere centred at the origin; normals = grad(|p|^2 - r^2) / |.| = p / r.

    ``uvs``: u = longitude / 2 pi, v = polar angle / pi (0 at the north pole, +y).
    """
    if radius <= 0 or segments < 3 or rings < 2:
        raise ValueError("sphere needs radius > 0, segments >= 3, rings >= 2")
    u, v = _uv_grid(segments, rings)
    phi, theta = 2 * np.pi * u, np.pi * v
    p = radius * np.stack([np.sin(theta) * np.cos(phi), np.cos(theta),
                           -np.sin(theta) * np.sin(phi)], axis=1)
    n = _unit(2.0 * p)  # gradient of the implicit form
    return _surface(p, n, np.stack([u, v], 1), segments, rings)


def torus(major: float = 1.0, minor: float = 0.3, *, segments: int = 48,
          sides: int = 16) -> MeshData:
    """Torus around the y axis; normal = grad((sqrt(x^2+z^2) - R)^2 + y^2 - r^2)."""
    if not (0 < minor < major) or segments < 3 or sides < 3:
        raise ValueError("torus needs 0 < minor < major, segments >= 3, sides >= 3")
    u, v = _uv_grid(segments, sides)
    phi, th = 2 * np.pi * u, 2 * np.pi * v
    rho = major + minor * np.cos(th)
    p = np.stack([rho * np.cos(phi), minor * np.sin(th), -rho * np.sin(phi)], axis=1)
    q = np.hypot(p[:, 0], p[:, 2])
    s = 2.0 * (q - major) / np.maximum(q, 1e-20)
    grad = np.stack([s * p[:, 0], 2.0 * p[:, 1], s * p[:, 2]], axis=1)
    return _surface(p, _unit(grad), np.stack([u, v], 1), segments, sides)


def _disk(radius, y, up: bool, segments) -> MeshData:
    """A flat cap: a triangle fan around the centre, facing +y (up) or -y."""
    ang = 2 * np.pi * np.arange(segments + 1) / segments
    ring = np.stack([radius * np.cos(ang), np.full_like(ang, y), -radius * np.sin(ang)], 1)
    p = np.vstack([[0.0, y, 0.0], ring])
    n = np.tile([0.0, 1.0 if up else -1.0, 0.0], (p.shape[0], 1))
    uv = np.vstack([[0.5, 0.5], np.stack([0.5 + 0.5 * np.cos(ang), 0.5 + 0.5 * np.sin(ang)], 1)])
    k = np.arange(segments)
    tris = np.stack([np.zeros_like(k), k + 1, k + 2], 1)
    return _pack(p, n, uv, _orient(p, n, tris))


def cylinder(radius: float = 0.5, height: float = 1.0, *, segments: int = 32,
             caps: bool = True) -> MeshData:
    """Cylinder along y from -h/2 to h/2; side normal = grad(x^2 + z^2 - r^2)."""
    if radius <= 0 or height <= 0 or segments < 3:
        raise ValueError("cylinder needs radius > 0, height > 0, segments >= 3")
    u, v = _uv_grid(segments, 1)
    phi = 2 * np.pi * u
    p = np.stack([radius * np.cos(phi), height * (0.5 - v), -radius * np.sin(phi)], 1)
    n = _unit(np.stack([2 * p[:, 0], np.zeros_like(u), 2 * p[:, 2]], 1))
    side = _surface(p, n, np.stack([u, v], 1), segments, 1)
    if not caps:
        return side
    return merge(side, _disk(radius, 0.5 * height, True, segments),
                 _disk(radius, -0.5 * height, False, segments))


def cone(radius: float = 0.5, height: float = 1.0, *, segments: int = 32,
         cap: bool = True) -> MeshData:
    """Cone along y, base at -h/2, apex at +h/2; side normal = grad(x^2 + z^2 - k^2 (h/2 - y)^2)
    with k = r / h. The apex ring is duplicated per segment (its normal is undefined)."""
    if radius <= 0 or height <= 0 or segments < 3:
        raise ValueError("cone needs radius > 0, height > 0, segments >= 3")
    u, v = _uv_grid(segments, 1)
    phi = 2 * np.pi * (u - 0.5 / segments * (1 - v))  # apex i: middle of segment i-1
    rr = radius * v  # v = 0 at the apex, 1 at the base
    p = np.stack([rr * np.cos(phi), height * (0.5 - v), -rr * np.sin(phi)], 1)
    k = radius / height
    # gradient of x^2 + z^2 - k^2 (h/2 - y)^2, written with the direction (cos, sin) so the
    # apex (where the gradient vanishes) still gets the limit normal of its segment
    cph, sph = np.cos(phi), -np.sin(phi)
    n = _unit(np.stack([cph, np.full_like(u, k), sph], 1))
    side = _surface(p, n, np.stack([u, v], 1), segments, 1)
    return merge(side, _disk(radius, -0.5 * height, False, segments)) if cap else side


def plane(size: float | tuple[float, float] = 1.0, *, subdivisions: int = 1,
          y: float = 0.0) -> MeshData:
    """Square (or sx x sz rectangle) in the xz plane at height ``y``, facing +y."""
    sx, sz = (size, size) if np.isscalar(size) else size
    if sx <= 0 or sz <= 0 or subdivisions < 1:
        raise ValueError("plane needs positive size and subdivisions >= 1")
    s = int(subdivisions)
    u, v = _uv_grid(s, s)
    p = np.stack([sx * (u - 0.5), np.full_like(u, y), sz * (0.5 - v)], 1)
    n = np.tile([0.0, 1.0, 0.0], (p.shape[0], 1))
    return _surface(p, n, np.stack([u, v], 1), s, s)


def box(lower=(-0.5, -0.5, -0.5), upper=(0.5, 0.5, 0.5), *, subdivisions: int = 1) -> MeshData:
    """Axis-aligned box: six faces with their own vertices (flat normals, uvs per face)."""
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if np.any(hi <= lo):
        raise ValueError("box needs upper > lower on every axis")
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    faces = []
    s = int(subdivisions)
    u, v = _uv_grid(s, s)
    a, b = 2 * u - 1, 1 - 2 * v
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            t1, t2 = (axis + 1) % 3, (axis + 2) % 3
            p = np.zeros((u.size, 3))
            p[:, axis] = sign
            p[:, t1], p[:, t2] = a, b
            p = c + p * h
            nn = np.tile(n, (u.size, 1))
            faces.append(_surface(p, nn, np.stack([u, v], 1), s, s))
    return merge(*faces)


def cube(size: float = 1.0, *, subdivisions: int = 1) -> MeshData:
    """Cube of edge ``size`` centred at the origin."""
    h = 0.5 * size
    return box((-h, -h, -h), (h, h, h), subdivisions=subdivisions)


PRIMITIVES = {"sphere": sphere, "cube": cube, "box": box, "cylinder": cylinder, "cone": cone,
              "plane": plane, "torus": torus}


def read_mesh(path) -> MeshData:
    """Read a mesh file with PyVista (OBJ, STL, PLY, VTK, glTF...) into :class:`MeshData`.

    Polygons are triangulated; normals come from the file when it has point normals,
    else from PyVista's area-weighted vertex normals; uvs from the active texture
    coordinates or zeros.
    """
    try:
        import pyvista as pv
    except ImportError as e:  # pragma: no cover - pyvista is a declared dependency
        raise ImportError("reading mesh files needs pyvista (pip install pyvista)") from e
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"mesh file not found: {p}")
    data = pv.read(str(p))
    if isinstance(data, pv.MultiBlock):
        data = data.combine()
    surf = data.extract_surface(algorithm=None) if not isinstance(data, pv.PolyData) else data
    surf = surf.triangulate()
    if surf.n_cells == 0:
        raise ValueError(f"{p}: no polygons in the mesh file")
    faces = surf.faces.reshape(-1, 4)
    if np.any(faces[:, 0] != 3):
        raise ValueError(f"{p}: triangulation left non-triangle faces")
    pts = np.asarray(surf.points, np.float64)
    normals = surf.point_data.get("Normals")
    if normals is None:
        normals = surf.compute_normals(cell_normals=False, point_normals=True,
                                       split_vertices=False, consistent_normals=False,
                                       auto_orient_normals=False)["Normals"]
    uvs = surf.active_texture_coordinates
    if uvs is None:
        uvs = np.zeros((pts.shape[0], 2))
    return _pack(pts, _unit(np.asarray(normals, np.float64)), uvs, faces[:, 1:])


def mesh_drawable(name: str, mesh: MeshData, *, device=None, material: str = "default",
                  world: np.ndarray | None = None, colors: np.ndarray | None = None,
                  instances: np.ndarray | None = None, with_normals: bool = True,
                  node: str | None = None):
    """Upload ``mesh`` to ``device`` as a :class:`render.frame.MeshDrawable`.

    Args:
        with_normals: False leaves ``normals=None`` so the renderer derives them.
        instances: Optional (K, 4, 4) per-instance world matrices.
    """
    import warp as wp

    from .frame import MeshDrawable

    def up(a, dtype):
        return None if a is None else wp.array(np.ascontiguousarray(a, np.float32),
                                               dtype=dtype, device=device)

    return MeshDrawable(
        name=name,
        points=up(mesh.points, wp.vec3),
        indices=wp.array(mesh.indices.astype(np.int32), dtype=wp.int32, device=device),
        normals=up(mesh.normals, wp.vec3) if with_normals else None,
        uvs=up(mesh.uvs, wp.vec2),
        colors=up(colors, wp.vec3),
        world=np.eye(4, dtype=np.float32) if world is None else np.asarray(world, np.float32),
        instances=up(instances, wp.mat44),
        material=material,
        node=node,
    )
