"""The particle core on CUDA: same results as the CPU, with CUDA graphs (marked gpu)."""

from __future__ import annotations

import numpy as np
import pytest

import sim


def _run(device, integrator, use_graph=None):
    rng = np.random.default_rng(5)
    b = sim.ModelBuilder()
    b.add_particles(rng.random((4096, 3)) * 2 + [0, 0.5, 0], velocities=rng.normal(size=(4096, 3)),
                    masses=rng.uniform(0.5, 2.0, 4096), radii=0.02)
    b.add_drag(linear=0.05, quadratic=0.01)
    b.add_ground(restitution=0.5, friction=0.3)
    b.add_sphere_collider((0.5, 0.5, 0.5), 0.3)
    model = b.finalize(device)
    s = sim.Simulator(model, sim.SolverParticles(model, integrator=integrator), fps=30,
                      substeps=5, use_graph=use_graph)
    s.run(20)
    return s


@pytest.mark.gpu
@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "velocity_verlet", "rk4"])
def test_cuda_matches_cpu(cuda_device, integrator):
    cpu = _run("cpu", integrator)
    gpu = _run(cuda_device, integrator)
    assert gpu.use_graph and gpu._graphs  # the frame's substeps ran as a CUDA graph
    # no atomics in the particle step: differences are only FMA contraction / rounding
    np.testing.assert_allclose(gpu.state.particle_x.numpy(), cpu.state.particle_x.numpy(),
                               atol=2e-4)
    assert gpu.state.time_value() == pytest.approx(cpu.state.time_value())


@pytest.mark.gpu
def test_cuda_graph_equals_plain_launches(cuda_device):
    a = _run(cuda_device, "semi_implicit_euler", use_graph=True)
    b = _run(cuda_device, "semi_implicit_euler", use_graph=False)
    np.testing.assert_array_equal(a.state.particle_x.numpy(), b.state.particle_x.numpy())
