"""Fractal terrain: diamond-square midpoint displacement and fBm noise, a triangle mesh
with normals, and a height-field collider.

Roughness is set by the Hurst exponent H in (0, 1): displacement amplitudes shrink by
2^-H per halving of the scale (diamond-square) and octave gains are lacunarity^-H (fBm),
so the surface's 2-D power spectrum falls as k^-(2H + 2) (H near 1: smooth hills, near
0: rough crags).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import _kernels as K


def diamond_square(n: int, *, hurst: float = 0.8, amplitude: float = 1.0, seed: int = 0,
                   corners=None) -> np.ndarray:
    """Heights on a (2^n + 1)^2 grid by the diamond-square algorithm.

    Vectorized per level (NumPy over all squares / diamonds of one scale), so the Python
    loop runs n times. Random offsets at level l have standard deviation
    ``amplitude * 2^(-H l)``; the same seed gives the same heights.
    """
    if not 1 <= n <= 13:
        raise ValueError("diamond_square needs 1 <= n <= 13")
    rng = np.random.default_rng(seed)
    size = 2 ** n + 1
    h = np.zeros((size, size))
    c = rng.normal(scale=amplitude, size=4) if corners is None else np.asarray(corners, float)
    h[0, 0], h[0, -1], h[-1, 0], h[-1, -1] = c
    step = size - 1
    scale = amplitude
    while step > 1:
        half = step // 2
        scale *= 2.0 ** (-hurst)
        # diamond step: centers of squares = mean of 4 corners + noise
        a = h[0:-1:step, 0:-1:step]
        b = h[step::step, 0:-1:step]
        cc = h[0:-1:step, step::step]
        d = h[step::step, step::step]
        h[half::step, half::step] = 0.25 * (a + b + cc + d) + rng.normal(scale=scale, size=a.shape)
        # square step: edge midpoints = mean of the (up to 4) diamond neighbours + noise
        for (oi, oj) in ((half, 0), (0, half)):
            ii, jj = np.meshgrid(np.arange(oi, size, step), np.arange(oj, size, step),
                                 indexing="ij")
            acc = np.zeros(ii.shape)
            cnt = np.zeros(ii.shape)
            for di, dj in ((-half, 0), (half, 0), (0, -half), (0, half)):
                ni, nj = ii + di, jj + dj
                ok = (ni >= 0) & (ni < size) & (nj >= 0) & (nj < size)
                acc[ok] += h[ni[ok], nj[ok]]
                cnt[ok] += 1
            h[ii, jj] = acc / cnt + rng.normal(scale=scale, size=ii.shape)
        step = half
    return h


def fbm(nx: int, nz: int, *, spacing: float = 1.0, hurst: float = 0.8, octaves: int = 8,
        lacunarity: float = 2.0, base_frequency: float = 0.02, amplitude: float = 1.0,
        seed: int = 0, device=None) -> np.ndarray:
    """fBm heights (nx, nz) from Perlin noise octaves, computed by a Warp kernel."""
    if not 0.0 < hurst < 1.5:
        raise ValueError("hurst must be in (0, 1.5)")
    d = wp.get_device(device)
    out = wp.zeros((nx, nz), dtype=wp.float32, device=d)
    wp.launch(K.fbm_heights, dim=(nx, nz),
              inputs=[int(seed), int(octaves), float(hurst), float(lacunarity),
                      float(base_frequency), float(amplitude), float(spacing), float(spacing)],
              outputs=[out], device=d)
    return out.numpy().astype(np.float64)


def power_spectrum_slope(h: np.ndarray, *, spacing: float = 1.0, k_range=(0.05, 0.3)) -> float:
    """Least-squares slope of log(radially averaged |FFT|^2) vs log(k) over a band of
    spatial frequencies ``k_range`` in cycles per sample. fBm predicts -(2H + 2)."""
    h = np.asarray(h, np.float64)
    h = h - h.mean()
    win = np.outer(np.hanning(h.shape[0]), np.hanning(h.shape[1]))  # cut edge leakage
    P = np.abs(np.fft.fft2(h * win)) ** 2
    kx = np.fft.fftfreq(h.shape[0])
    kz = np.fft.fftfreq(h.shape[1])
    k = np.sqrt(kx[:, None] ** 2 + kz[None, :] ** 2)
    edges = np.geomspace(k_range[0], k_range[1], 16)
    ks, ps = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (k >= lo) & (k < hi)
        if m.any():
            ks.append(np.sqrt(lo * hi))
            ps.append(P[m].mean())
    return float(np.polyfit(np.log(ks), np.log(ps), 1)[0])


@dataclass
class Terrain:
    """A height field on a regular grid: heights[i, k] at (x0 + i dx, z0 + k dz).

    Attributes:
        heights: (nx, nz) float [m].
        origin: (x0, y0, z0): x, z of sample (0, 0) and a height offset [m].
        spacing: (dx, dz) [m].
        material: Material name for drawing.
    """

    heights: np.ndarray
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spacing: tuple[float, float] = (1.0, 1.0)
    material: str | None = None
    name: str = "terrain"

    @classmethod
    def centered(cls, heights, size: float | tuple[float, float], **kw) -> Terrain:
        """A terrain of extent ``size`` [m] centred on the origin."""
        h = np.asarray(heights, np.float64)
        sx, sz = (size, size) if np.isscalar(size) else size
        dx, dz = sx / (h.shape[0] - 1), sz / (h.shape[1] - 1)
        y0 = kw.pop("height", 0.0)
        return cls(h, (-0.5 * sx, y0, -0.5 * sz), (dx, dz), **kw)

    def height(self, x, z) -> np.ndarray:
        """Bilinear height [m] at world (x, z) (NumPy reference of the kernel)."""
        h = self.heights
        fx = np.clip((np.asarray(x) - self.origin[0]) / self.spacing[0], 0, h.shape[0] - 1 - 1e-4)
        fz = np.clip((np.asarray(z) - self.origin[2]) / self.spacing[1], 0, h.shape[1] - 1 - 1e-4)
        i, k = fx.astype(int), fz.astype(int)
        u, w = fx - i, fz - k
        return ((h[i, k] * (1 - u) + h[i + 1, k] * u) * (1 - w)
                + (h[i, k + 1] * (1 - u) + h[i + 1, k + 1] * u) * w) + self.origin[1]

    def mesh(self, *, device=None):
        """(points (N, 3) float32, indices (3 T,) int32, normals (N, 3) float32).

        Normals are the averaged face normals of the engine's normals module
        (``sim.springs.normals``), computed on ``device``."""
        nx, nz = self.heights.shape
        xs = self.origin[0] + self.spacing[0] * np.arange(nx)
        zs = self.origin[2] + self.spacing[1] * np.arange(nz)
        X, Z = np.meshgrid(xs, zs, indexing="ij")
        pts = np.stack([X, self.heights + self.origin[1], Z], -1).reshape(-1, 3).astype(np.float32)
        i, k = np.meshgrid(np.arange(nx - 1), np.arange(nz - 1), indexing="ij")
        a = (i * nz + k).ravel()
        b = a + nz  # (i + 1, k)
        c = a + 1  # (i, k + 1)
        d = b + 1
        # counter-clockwise seen from +y: (a, c, b) and (b, c, d)
        tri = np.stack([a, c, b, b, c, d], 1).reshape(-1).astype(np.int32)
        from sim.springs.normals import vertex_normals

        dev = wp.get_device(device)
        p_wp = wp.array(pts, dtype=wp.vec3, device=dev)
        nrm = vertex_normals(p_wp, tri).numpy()
        return pts, tri, nrm

    def params(self, device) -> K.HeightField:
        hf = K.HeightField()
        hf.heights = wp.array(self.heights.astype(np.float32), dtype=wp.float32, device=device)
        hf.origin = wp.vec3(*self.origin)
        hf.dx, hf.dz = float(self.spacing[0]), float(self.spacing[1])
        hf.nx, hf.nz = int(self.heights.shape[0]), int(self.heights.shape[1])
        return hf


class HeightFieldCollider:
    """A core Force that keeps particles above a :class:`Terrain`.

    It contributes no force: at the start of every substep it projects particles that are
    below the surface back onto it along the surface normal and applies the core's
    contact response (restitution and Coulomb friction, ``sim.core._kernels``), so the
    integrator then moves them from a valid state. Launch-only (graph-capturable).
    """

    velocity_dependent = True

    def __init__(self, terrain: Terrain, *, restitution: float = 0.3,
                 friction: float = 0.5) -> None:
        self.terrain = terrain
        self.restitution = float(restitution)
        self.friction = float(friction)

    def finalize(self, model) -> None:
        self.hf = self.terrain.params(model.device)

    def apply(self, model, state, forces) -> None:
        wp.launch(K.heightfield_project, dim=model.particle_count,
                  inputs=[self.hf, self.restitution, self.friction, model.particle_radius,
                          model.particle_inv_mass, state.particle_alive],
                  outputs=[state.particle_x, state.particle_v], device=model.device)
