"""The engine's one normals module: face normals and smooth vertex normals in Warp.

Face normals come from the cross product of two triangle edges, n = (p1 - p0) x (p2 - p0)
(counter-clockwise triangles face the viewer). Smooth vertex normals average the normals
of the faces around a vertex, as the lecture notes describe for Gouraud shading::

    n = (n1 + n2 + ... + nk) / |n1 + n2 + ... + nk|

Every frame only kernels run. The vertex -> triangle adjacency is built once on the host
(NumPy) as a CSR table, so each vertex *gathers* its faces in a fixed order: no float
atomics, the same bits on every run and every device (up to the compiler's FMA
contraction on CUDA, ~1 ulp).

Each CSR entry stores the two other corners of the face in winding order starting after
the vertex, so (b - v) x (c - v) is that face's cross product (a cyclic rotation of the
corners gives the same vector) and a vertex reads only its own neighbourhood.

Examples:
    >>> import numpy as np, warp as wp
    >>> from sim.springs.normals import VertexNormals
    >>> pts = wp.array(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), dtype=wp.vec3)
    >>> vn = VertexNormals(np.array([0, 1, 2]), 3, device="cpu")
    >>> out = wp.zeros(3, dtype=wp.vec3, device="cpu")
    >>> _ = vn.compute(pts, out)
    >>> out.numpy()[0].tolist()
    [0.0, 0.0, 1.0]
"""

from __future__ import annotations

import enum

import numpy as np
import warp as wp

__all__ = ["NormalWeighting", "VertexNormals", "face_normals", "vertex_normals",
           "vertex_triangle_csr"]


class NormalWeighting(enum.IntEnum):
    """How face normals are combined at a vertex."""

    UNIFORM = 0  # mean of unit face normals (the lecture notes' formula)
    AREA = 1  # sum of unnormalized cross products: larger faces weigh more


# -- kernels ------------------------------------------------------------------------------
@wp.func
def _unit_or_zero(n: wp.vec3):
    ln = wp.length(n)
    if ln > 0.0:
        return n / ln
    return wp.vec3(0.0)


@wp.kernel
def _face_normals_kernel(
    # In:
    points: wp.array[wp.vec3],
    indices: wp.array[wp.int32],
    normalize: int,
    # Out:
    normals_out: wp.array[wp.vec3],
):
    t = wp.tid()
    p0 = points[indices[3 * t + 0]]
    p1 = points[indices[3 * t + 1]]
    p2 = points[indices[3 * t + 2]]
    n = wp.cross(p1 - p0, p2 - p0)
    if normalize != 0:
        n = _unit_or_zero(n)
    normals_out[t] = n


@wp.kernel
def _vertex_normals_kernel(
    # Model (adjacency, built once):
    offsets: wp.array[wp.int32],  # (V + 1,) CSR row starts
    corners: wp.array[wp.vec2i],  # (nnz,) the face's other two corners in winding order
    weighting: int,
    # In:
    points: wp.array[wp.vec3],
    # Out:
    normals_out: wp.array[wp.vec3],
):
    v = wp.tid()
    p = points[v]
    acc = wp.vec3(0.0)
    for e in range(offsets[v], offsets[v + 1]):
        bc = corners[e]
        n = wp.cross(points[bc[0]] - p, points[bc[1]] - p)
        if weighting == 0:
            n = _unit_or_zero(n)
        acc = acc + n
    normals_out[v] = _unit_or_zero(acc)


# -- host side ----------------------------------------------------------------------------
def _as_triangles(indices) -> np.ndarray:
    if isinstance(indices, wp.array):
        indices = indices.numpy()
    tri = np.asarray(indices)
    if tri.size % 3 != 0:
        raise ValueError(f"triangle indices: {tri.size} values is not a multiple of 3")
    return tri.reshape(-1, 3).astype(np.int64)


def vertex_triangle_csr(indices, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """The vertex -> adjacent-face table (host, NumPy).

    Args:
        indices: Triangle indices, (T, 3) or flat (3T,), any integer dtype.
        vertex_count: Number of vertices V.

    Returns:
        ``offsets`` (V + 1,) int32 and ``corners`` (nnz, 2) int32: for vertex v, rows
        ``offsets[v]:offsets[v+1]`` hold, per adjacent face (in increasing face order),
        the face's two other corners in winding order starting after v.
    """
    tri = _as_triangles(indices)
    if tri.size and (tri.min() < 0 or tri.max() >= vertex_count):
        raise ValueError(f"triangle indices must lie in [0, {vertex_count}); "
                         f"got [{tri.min()}, {tri.max()}]")
    t = tri.shape[0]
    # one entry per (face, corner k): vertex tri[:, k], others tri[:, k+1], tri[:, k+2]
    vert = tri.T.reshape(-1)  # corner-major
    face = np.tile(np.arange(t), 3)
    b = np.roll(tri, -1, axis=1).T.reshape(-1)
    c = np.roll(tri, -2, axis=1).T.reshape(-1)
    order = np.lexsort((face, vert))  # by vertex, then face: a fixed summation order
    counts = np.bincount(vert, minlength=vertex_count)
    offsets = np.zeros(vertex_count + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    if offsets[-1] > np.iinfo(np.int32).max:
        raise ValueError("mesh too large for int32 adjacency offsets")
    corners = np.stack([b[order], c[order]], axis=1).astype(np.int32)
    return offsets.astype(np.int32), corners


def face_normals(points: wp.array, indices: wp.array, out: wp.array, *,
                 normalize: bool = True) -> wp.array:
    """Per-triangle normals n = (p1 - p0) x (p2 - p0), unit length unless ``normalize``
    is False (then |n| = twice the triangle's area). Launches one kernel, no sync.

    Args:
        points: Vertex positions, ``wp.array(vec3)``.
        indices: Flat triangle indices, ``wp.array(int32)`` of length 3T.
        out: ``wp.array(vec3)`` of length T (written).

    Returns:
        ``out``. Degenerate triangles get the zero vector.
    """
    t = indices.shape[0] // 3
    if out.shape[0] < t:
        raise ValueError(f"face_normals: out has {out.shape[0]} rows for {t} triangles")
    wp.launch(_face_normals_kernel, dim=t, inputs=[points, indices, 1 if normalize else 0],
              outputs=[out], device=points.device)
    return out


class VertexNormals:
    """Smooth vertex normals of one triangle topology, recomputed every frame by a kernel.

    Build it once per mesh (host work: the adjacency table), then call :meth:`compute`
    each frame with the current positions; it only launches a kernel (CUDA-graph safe).

    Args:
        indices: Triangle indices, (T, 3) or flat, NumPy or ``wp.array`` (read once).
        vertex_count: Number of vertices.
        device: Device of the adjacency arrays (the points' device).
        weighting: :class:`NormalWeighting` (default UNIFORM: the mean of unit face
            normals, as in the lecture notes; AREA weighs faces by their area).

    Vertices that belong to no triangle (or only to degenerate ones) get the zero vector.
    """

    def __init__(self, indices, vertex_count: int, *, device=None,
                 weighting: NormalWeighting | str = NormalWeighting.UNIFORM) -> None:
        if isinstance(weighting, str):
            weighting = NormalWeighting[weighting.upper()]
        self.weighting = NormalWeighting(weighting)
        self.vertex_count = int(vertex_count)
        if device is None and isinstance(indices, wp.array):
            device = indices.device
        self.device = wp.get_device(device)
        offsets, corners = vertex_triangle_csr(indices, self.vertex_count)
        self.triangle_count = _as_triangles(indices).shape[0]
        self.offsets = wp.array(offsets, dtype=wp.int32, device=self.device)
        self.corners = wp.array(corners.reshape(-1, 2), dtype=wp.vec2i, device=self.device)

    def compute(self, points: wp.array, out: wp.array) -> wp.array:
        """Write unit vertex normals of ``points`` into ``out`` (both ``wp.array(vec3)``
        of length vertex_count). One kernel launch; returns ``out``."""
        n = self.vertex_count
        if points.shape[0] < n or out.shape[0] < n:
            raise ValueError(f"VertexNormals: need {n} points/normals, got "
                             f"{points.shape[0]} / {out.shape[0]}")
        wp.launch(_vertex_normals_kernel, dim=n,
                  inputs=[self.offsets, self.corners, int(self.weighting), points],
                  outputs=[out], device=self.device)
        return out

    def allocate(self) -> wp.array:
        """A zeroed ``wp.array(vec3)`` of vertex_count rows on this object's device."""
        return wp.zeros(self.vertex_count, dtype=wp.vec3, device=self.device)


def vertex_normals(points: wp.array, indices, out: wp.array | None = None, *,
                   weighting: NormalWeighting | str = NormalWeighting.UNIFORM) -> wp.array:
    """One-off smooth vertex normals (builds the adjacency each call: host work and a
    sync). For meshes drawn every frame keep a :class:`VertexNormals` instead."""
    vn = VertexNormals(indices, points.shape[0], device=points.device, weighting=weighting)
    if out is None:
        out = vn.allocate()
    return vn.compute(points, out)
