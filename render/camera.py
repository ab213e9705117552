"""Camera matrices: look-at view, perspective / orthographic projection, viewport.

Matrices are row-major NumPy float arrays acting on column vectors (p' = M p), in the
OpenGL conventions: view space looks down -z, clip space is [-w, w] on every axis, NDC depth
-1 at the near plane, +1 at the far plane; window y grows downwards (row 0 on top).
"""

from __future__ import annotations

import numpy as np

from .frame import Camera


def look_at(eye, target, up) -> np.ndarray:
    """World-to-view matrix of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    f = target - eye
    norm = np.linalg.norm(f)
    if norm == 0:
        raise ValueError("camera eye and target coincide")
    f /= norm
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:
        raise ValueError("camera up is parallel to the view direction")
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (fov_y in radians)."""
    if not (0 < near < far):
        raise ValueError("need 0 < near < far")
    t = 1.0 / np.tan(0.5 * fov_y)
    m = np.zeros((4, 4))
    m[0, 0] = t / aspect
    m[1, 1] = t
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def orthographic(height: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL orthographic projection of a view volume ``height`` tall."""
    h = 0.5 * height
    w = h * aspect
    m = np.eye(4)
    m[0, 0] = 1.0 / w
    m[1, 1] = 1.0 / h
    m[2, 2] = -2.0 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    return m


def viewport(width: int, height: int) -> np.ndarray:
    """NDC to window coordinates: x in [0, W], y in [0, H] with y down, depth in [0, 1]."""
    m = np.eye(4)
    m[0, 0], m[0, 3] = 0.5 * width, 0.5 * width
    m[1, 1], m[1, 3] = -0.5 * height, 0.5 * height
    m[2, 2], m[2, 3] = 0.5, 0.5
    return m


def normal_matrix(model_view: np.ndarray) -> np.ndarray:
    """Inverse transpose of the upper 3x3: transforms normals under non-uniform scale."""
    return np.linalg.inv(model_view[:3, :3]).T


def camera_matrices(cam: Camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(view, projection) of ``cam`` for a ``width`` x ``height`` image."""
    view = look_at(cam.eye, cam.target, cam.up)
    aspect = width / height
    if cam.projection == "orthographic":
        proj = orthographic(cam.ortho_height, aspect, cam.near, cam.far)
    else:
        proj = perspective(cam.fov_y, aspect, cam.near, cam.far)
    return view, proj
