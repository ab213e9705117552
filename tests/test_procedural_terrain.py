"""Fractal terrain: determinism, power-spectrum slope vs Hurst, mesh, height-field collider."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.procedural import HeightFieldCollider, Terrain, diamond_square, fbm, power_spectrum_slope

FBM = dict(octaves=10, base_frequency=1.0 / 128.0)


def test_same_seed_same_heights(device):
    a = fbm(65, 65, hurst=0.7, seed=4, device=device)
    b = fbm(65, 65, hurst=0.7, seed=4, device=device)
    c = fbm(65, 65, hurst=0.7, seed=5, device=device)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05
    d1 = diamond_square(6, hurst=0.7, seed=4)
    np.testing.assert_array_equal(d1, diamond_square(6, hurst=0.7, seed=4))
    assert not np.array_equal(d1, diamond_square(6, hurst=0.7, seed=5))


@pytest.mark.parametrize("hurst", [0.3, 0.8])
def test_fbm_power_spectrum_slope_matches_hurst(device, hurst):
    """P(k) ~ k^-(2H + 2) for a 2-D fBm surface; measured between 1/50 and 1/4 cycles per
    sample, averaged over 3 seeds. Tolerance 0.25 (octave noise is not exactly
    self-similar; the measured spread between seeds is ~0.1)."""
    slopes = [power_spectrum_slope(fbm(256, 256, hurst=hurst, seed=s, device=device, **FBM),
                                   k_range=(0.02, 0.25)) for s in range(3)]
    assert np.mean(slopes) == pytest.approx(-(2 * hurst + 2), abs=0.25)


def test_rougher_terrain_has_flatter_spectrum_and_diamond_square_too(device):
    smooth = power_spectrum_slope(diamond_square(8, hurst=0.9, seed=1), k_range=(0.02, 0.25))
    rough = power_spectrum_slope(diamond_square(8, hurst=0.2, seed=1), k_range=(0.02, 0.25))
    assert smooth == pytest.approx(-3.8, abs=0.5) and rough == pytest.approx(-2.4, abs=0.5)
    assert smooth < rough - 0.8


def test_mesh_has_unit_upward_normals_and_ccw_triangles(device):
    h = diamond_square(4, hurst=0.8, amplitude=0.5, seed=2)
    t = Terrain.centered(h, 8.0, height=1.0)
    pts, idx, nrm = t.mesh(device=device)
    assert pts.shape == (17 * 17, 3) and idx.size == 16 * 16 * 6
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    assert np.all(nrm[:, 1] > 0)
    tri = idx.reshape(-1, 3)
    face = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    assert np.all(face[:, 1] > 0)  # counter-clockwise seen from above
    np.testing.assert_allclose(pts[:, 1], h.ravel() + 1.0, atol=1e-6)


def test_height_kernel_matches_numpy_bilinear(device):
    import warp as wp

    from sim.procedural import _kernels as K

    t = Terrain.centered(diamond_square(5, seed=3), (10.0, 6.0), height=-0.5)
    rng = np.random.default_rng(0)
    xz = np.stack([rng.uniform(-6, 6, 300), rng.uniform(-4, 4, 300)], 1).astype(np.float32)
    out = wp.zeros(300, dtype=wp.float32, device=device)
    xz_wp = wp.array(xz, dtype=wp.vec2, device=device)
    wp.launch(K.heightfield_sample, dim=300, inputs=[t.params(device), xz_wp], outputs=[out],
              device=device)
    np.testing.assert_allclose(out.numpy(), t.height(xz[:, 0], xz[:, 1]), atol=1e-4)


def test_height_field_collider_keeps_particles_above_the_terrain(device):
    h = diamond_square(5, hurst=0.6, amplitude=0.6, seed=7)
    terr = Terrain.centered(h, 6.0)
    b = sim.ModelBuilder()
    rng = np.random.default_rng(1)
    x = np.stack([rng.uniform(-2.5, 2.5, 200), rng.uniform(1.5, 3.0, 200),
                  rng.uniform(-2.5, 2.5, 200)], 1)
    b.add_particles(x, radii=0.02, masses=0.1)
    b.add_force(HeightFieldCollider(terr, restitution=0.2, friction=0.6))
    s = sim.Simulator(b.finalize(device), fps=30, substeps=8)
    s.run(45)
    p = s.state.particle_x.numpy()
    ground = terr.height(p[:, 0], p[:, 2])
    # the projection runs before each substep's move: one substep of fall is the slack
    assert np.all(p[:, 1] >= ground + 0.02 - 0.03)
    assert np.median(p[:, 1] - ground) < 0.1  # they landed (not still falling)
