"""Initial conditions for pair-force scenes: the Plummer sphere in virial equilibrium.

Host-side NumPy (runs once per scene build), seeded by the caller's generator.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plummer_sphere", "virial_ratio"]


def plummer_sphere(n: int, rng: np.random.Generator, *, total_mass: float = 1.0,
                   scale_radius: float = 1.0, G: float = 1.0, max_radius: float = 10.0):
    """Positions and velocities of an isotropic Plummer sphere (Aarseth, Henon & Wielen 1974).

    Density rho(r) ~ (1 + r^2/a^2)^(-5/2); velocities drawn from the self-consistent
    distribution function (von Neumann rejection on q^2 (1 - q^2)^(7/2)), so the sphere is
    in virial equilibrium: 2K / |W| = 1 up to sampling noise (~1/sqrt(n)). The centre of
    mass and its velocity are moved to the origin.

    Args:
        n: Number of bodies (equal masses total_mass / n).
        rng: The random generator (use the scene's ``ctx.rng``).
        total_mass: M [kg].
        scale_radius: Plummer radius a [m].
        G: Gravitational constant of the scene.
        max_radius: Truncation radius in units of a (removes rare far outliers).

    Returns:
        (x, v): (n, 3) float64 arrays [m], [m/s].

    Examples:
        >>> import numpy as np
        >>> from sim.pairs import plummer_sphere
        >>> x, v = plummer_sphere(1000, np.random.default_rng(0))
        >>> x.shape, bool(abs(x.mean(0)).max() < 1e-12)
        ((1000, 3), True)
    """
    if n < 1:
        raise ValueError("plummer_sphere needs n >= 1")
    # radii from the inverted cumulative mass M(r)/M = r^3 / (1 + r^2)^(3/2), truncated
    mmax = max_radius**3 / (1.0 + max_radius**2) ** 1.5
    u = rng.uniform(0.0, mmax, n)
    r = 1.0 / np.sqrt(u ** (-2.0 / 3.0) - 1.0)
    x = _isotropic(n, rng) * r[:, None]
    # speed as a fraction q of the local escape speed sqrt(2) (1 + r^2)^(-1/4)
    q = np.empty(n)
    todo = np.arange(n)
    while todo.size:
        a = rng.uniform(0.0, 1.0, todo.size)
        b = rng.uniform(0.0, 0.1, todo.size)
        ok = b < a * a * (1.0 - a * a) ** 3.5
        q[todo[ok]] = a[ok]
        todo = todo[~ok]
    speed = q * np.sqrt(2.0) * (1.0 + r * r) ** -0.25
    v = _isotropic(n, rng) * speed[:, None]
    # N-body units (G = M = a = 1) to the requested ones
    x *= scale_radius
    v *= np.sqrt(G * total_mass / scale_radius)
    x -= x.mean(0)
    v -= v.mean(0)
    return x, v


def _isotropic(n: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def virial_ratio(x, v, m, *, G: float = 1.0, softening: float = 0.0) -> float:
    """2K / |W| of a self-gravitating system (exact pair sum in NumPy; small n only)."""
    x = np.asarray(x, np.float64)
    v = np.asarray(v, np.float64)
    m = np.broadcast_to(np.asarray(m, np.float64), (x.shape[0],))
    k = 0.5 * float((m * (v * v).sum(1)).sum())
    d = x[:, None, :] - x[None, :, :]
    r = np.sqrt((d * d).sum(-1) + softening**2)
    iu = np.triu_indices(x.shape[0], 1)
    w = -G * float((m[:, None] * m[None, :])[iu].dot(1.0 / r[iu]))
    return 2.0 * k / abs(w)
