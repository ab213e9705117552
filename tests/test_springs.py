"""Spring-mass physics against analytic solutions: two-mass period and damping, hanging
chain equilibrium, the large-step solver past the explicit limit, colliders, kinematic
animation, builders' topology and the wave surface's dispersion."""

import math

import numpy as np
import pytest
import warp as wp

import sim


def two_mass(m1=1.0, m2=3.0, k=100.0, c=0.0, stretch=0.2):
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles([[0.0, 0.0, 0.0], [1.0 + stretch, 0.0, 0.0]], masses=[m1, m2])
    sim.springs_of(b).add([0], [1], stiffness=k, damping=c, rest_length=1.0)
    return b.finalize("cpu")


def record(model, solver_name, fps, substeps, frames, probe, **opts):
    s = sim.Simulator(model, sim.make_solver(solver_name, model, **opts), fps=fps,
                      substeps=substeps)
    out = []
    for _ in range(frames):
        s.step_frame()
        out.append(probe(s.state.particle_x.numpy()))
    return np.asarray(out), s


def zero_crossing_period(t, y):
    """Mean period from upward zero crossings (linear interpolation)."""
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    assert len(tc) >= 3, "fewer than 3 oscillations recorded"
    return float(np.mean(np.diff(tc)))


def test_two_mass_period_semi_implicit():
    m1, m2, k = 1.0, 3.0, 100.0
    mu = m1 * m2 / (m1 + m2)
    model = two_mass(m1, m2, k)
    fps, sub = 200, 5
    d, s = record(model, "springs", fps, sub, 400, lambda x: x[1, 0] - x[0, 0] - 1.0)
    t = np.arange(1, 401) / fps
    period = zero_crossing_period(t, d)
    assert period == pytest.approx(2 * math.pi * math.sqrt(mu / k), rel=2e-3)
    # momentum stays zero to rounding: equal and opposite forces (gather, not atomics)
    v = s.state.particle_v.numpy()
    assert abs(m1 * v[0, 0] + m2 * v[1, 0]) < 1e-5
    assert abs(d).max() == pytest.approx(0.2, rel=1e-2)  # undamped: amplitude kept


def test_two_mass_damping_decay():
    m1, m2, k, zeta = 1.0, 3.0, 100.0, 0.05
    mu = m1 * m2 / (m1 + m2)
    c = 2 * zeta * math.sqrt(k * mu)
    model = two_mass(m1, m2, k, c)
    fps, sub = 500, 4
    d, _ = record(model, "springs", fps, sub, 1000, lambda x: x[1, 0] - x[0, 0] - 1.0)
    t = np.arange(1, 1001) / fps
    wn = math.sqrt(k / mu)
    wd = wn * math.sqrt(1 - zeta * zeta)
    assert zero_crossing_period(t, d) == pytest.approx(2 * math.pi / wd, rel=3e-3)
    # envelope: log of the positive peaks falls with slope -zeta * wn
    pk = np.flatnonzero((d[1:-1] > d[:-2]) & (d[1:-1] >= d[2:]) & (d[1:-1] > 0)) + 1
    slope = np.polyfit(t[pk], np.log(d[pk]), 1)[0]
    assert -slope == pytest.approx(zeta * wn, rel=3e-2)


def hanging_chain(n=8, mass=0.8, k=200.0, c=1.0, length=1.0, drag=0.5):
    b = sim.ModelBuilder(gravity=(0.0, -9.81, 0.0))
    b.add_drag(linear=drag)
    body = sim.add_rope(b, (0.0, 2.0, 0.0), (0.0, 2.0 - length, 0.0), n - 1, mass=mass,
                        stiffness=k, damping=c, pin=(0,))
    return b.finalize("cpu"), body


def chain_extension_error(x, n, mass, k, length):
    """Max relative error of each spring's extension vs (weight below) / k."""
    seg = length / (n - 1)
    m = mass / (n - 1)  # the mass is the free particles'; the pinned top is not counted
    ext = -np.diff(x[:, 1]) - seg
    below = (n - 1 - np.arange(n - 1)) * m * 9.81
    return float(np.max(np.abs(ext - below / k) / (below / k)))


def test_hanging_chain_equilibrium_semi_implicit():
    n, mass, k = 8, 0.8, 200.0
    model, body = hanging_chain(n, mass, k)
    assert model.stable_dt() > 1.0 / (60 * 20)
    x, s = record(model, "springs", 60, 20, 240, lambda x: x)
    assert chain_extension_error(x[-1], n, mass, k, 1.0) < 5e-3
    assert np.abs(x[-1][:, 0]).max() < 1e-6  # stays on its vertical line


@pytest.mark.parametrize("segments, pin", [(1, (0,)), (5, (0,)), (5, (0, -1)), (4, ())])
def test_rope_mass_is_the_mass_that_moves(segments, pin):
    """``mass`` is the total of the free particles (pinned ones are not counted): the
    model's masses sum to it, and a rope hung from its top stretches each segment by the
    weight below it over k, with the free particles sharing ``mass`` evenly (a one-segment
    rope of mass 1 kg with one pin moves 1 kg: extension m g / k, was half of it)."""
    m, k = 1.0, 400.0
    b = sim.ModelBuilder(gravity=(0.0, -9.81, 0.0))
    b.add_drag(linear=0.5)
    body = sim.add_rope(b, (0.0, 2.0, 0.0), (0.0, 1.0, 0.0), segments, mass=m, stiffness=k,
                        damping=0.5, pin=pin)
    model = b.finalize("cpu")
    w = model.particle_mass.numpy().astype(np.float64)
    free = segments + 1 - len(pin)
    assert w.sum() == pytest.approx(m, rel=1e-6)
    assert np.allclose(w[w > 0], m / free) and np.count_nonzero(w) == free
    assert list(body.pinned) == sorted(p % (segments + 1) for p in pin)
    if pin != (0,):
        return
    s = sim.Simulator(model, sim.make_solver("springs_implicit", model, cg_iterations=40),
                      fps=30, substeps=4)
    s.run(150)
    y = s.state.particle_x.numpy()[:, 1].astype(np.float64)
    ext = -np.diff(y) - 1.0 / segments
    below = (segments - np.arange(segments)) * (m / free) * 9.81
    np.testing.assert_allclose(ext, below / k, rtol=2e-3)


def test_rope_mass_from_a_scene_file(tmp_path):
    """The [[rope]] key means the same: one segment, one pin, mass = 1 kg moves 1 kg."""
    import render

    scene = tmp_path / "rope.toml"
    scene.write_text('version = 1\nname = "rope"\n[sim]\nsolver = "springs_implicit"\n'
                     '[[rope]]\nstart = [0.0, 2.0, 0.0]\nend = [1.0, 2.0, 0.0]\n'
                     'segments = 1\nmass = 1.0\n')
    shot = render.load(str(scene), device="cpu")
    w = shot.simulator.model.particle_mass.numpy()
    assert sorted(w.tolist()) == [0.0, 1.0]


def exact_explicit_limit(model):
    """2 / omega_max from the eigenvalues of M^-1/2 K M^-1/2 of the springs linearized at
    the initial positions (free particles only): the true semi-implicit Euler limit of an
    undamped system (NumPy oracle)."""
    sp = sim.find_springs(model)
    x = model.particle_x0.numpy().astype(np.float64)
    w = model.particle_inv_mass.numpy().astype(np.float64)
    n = len(x)
    K = np.zeros((3 * n, 3 * n))
    for (i, j), k, L in zip(sp.spring_indices, sp.stiffness, sp.rest_length, strict=True):
        d = x[j] - x[i]
        l = np.linalg.norm(d)
        u = d / l
        blk = k * (np.outer(u, u) + max(0.0, 1 - L / l) * (np.eye(3) - np.outer(u, u)))
        for a, b, sgn in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            K[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sgn * blk
    free = np.repeat(w > 0, 3)
    sw = np.sqrt(np.repeat(w, 3))[free]
    lam = np.linalg.eigvalsh(sw[:, None] * K[np.ix_(free, free)] * sw[None, :]).max()
    return 2.0 / math.sqrt(lam)


def test_large_step_solver_past_explicit_limit():
    # a stiff chain: the step is 10x its explicit bound 2/omega_max
    n, mass, k = 8, 0.8, 2.0e4
    model, _ = hanging_chain(n, mass, k, c=0.0, drag=0.0)
    bound = exact_explicit_limit(model)
    assert model.stable_dt() <= bound * (1 + 1e-6)  # the guard's bound is conservative
    fps = 30.0
    dt = 10.0 * bound
    substeps = max(1, round(1.0 / (fps * dt)))
    fps = 1.0 / (substeps * dt)  # exactly 10x past the bound
    # the reference diverges, and the guard says why and what to do
    ref = sim.Simulator(model, sim.make_solver("springs", model), fps=fps, substeps=substeps)
    with pytest.raises(sim.SimulationDiverged, match="explicit bound"):
        ref.run(200)
    # the implicit solver is stable and finds the exact static equilibrium
    x, s = record(model, "springs_implicit", fps, substeps, 150, lambda x: x, cg_iterations=40)
    assert np.all(np.isfinite(x))
    assert chain_extension_error(x[-1], n, mass, k, 1.0) < 1e-2
    assert np.abs(s.state.particle_v.numpy()).max() < 1e-3


def test_large_step_solver_keeps_the_two_mass_period():
    """Two bodies A, B of mass M joined by a soft spring k_s; each carries a satellite of
    mass m on a stiff spring k_h (the system's stiffest mode). At a step 10x past the
    explicit bound the satellite mode is unresolved (and damped), while the two-body mode
    must keep its analytic period 2 pi sqrt(mu / k_s), mu = (M + m) / 2, and oscillate with
    little loss: an over-damped or velocity-clamped solver fails."""
    M, m, ks, kh = 1.0, 0.05, 40.0, 1.0e6
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_particles([[-0.2, 0, 0], [0.5, 0, 0], [1.7, 0, 0], [2.2, 0, 0]],  # sA, A, B, sB
                    masses=[m, M, M, m])
    sp = sim.springs_of(b)
    sp.add([1], [2], stiffness=ks, rest_length=1.0)  # stretched by 0.2
    sp.add([0, 2], [1, 3], stiffness=kh)
    model = b.finalize("cpu")
    dt = 10.0 * exact_explicit_limit(model)
    assert model.stable_dt() <= dt / 10.0 * (1 + 1e-6)
    mu = (M + m) / 2
    period = 2 * math.pi * math.sqrt(mu / ks)
    assert period / dt > 40  # the soft mode is resolved, the stiff one is not
    steps = int(4 * period / dt)
    ref = sim.Simulator(model, sim.make_solver("springs", model), fps=1.0 / dt, substeps=1)
    with pytest.raises(sim.SimulationDiverged):
        ref.run(steps)
    d, _ = record(model, "springs_implicit", 1.0 / dt, 1, steps,
                  lambda x: x[2, 0] - x[1, 0] - 1.0, cg_iterations=40)
    t = dt * np.arange(1, steps + 1)
    assert zero_crossing_period(t, d) == pytest.approx(period, rel=1e-2)
    # backward Euler keeps (1 + (w dt)^2)^(-1/2) of the amplitude per step
    w = 2 * math.pi / period
    kept = (1 + (w * dt) ** 2) ** (-0.5 * period / dt)
    last = np.abs(d[t > 3 * period]).max()
    first = np.abs(d[t < period]).max()
    assert last / first == pytest.approx(kept ** 3, rel=0.1)
    assert last / first > 0.5


def test_implicit_matches_reference_at_small_steps():
    model = two_mass(stretch=0.1)
    a, _ = record(model, "springs", 400, 4, 120, lambda x: x.copy())
    b, _ = record(model, "springs_implicit", 400, 4, 120, lambda x: x.copy(), cg_iterations=8)
    np.testing.assert_allclose(a, b, atol=3e-3)


def test_cpu_single_pass_matches_gather_path():
    """The CPU single-pass step (each spring once, serial order) and the gather step that
    CUDA runs (each particle sums its springs) agree to float rounding; gather conserves
    momentum to the bit (opposite forces are computed from negated differences)."""
    def run(serial, layout=None):
        b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        sim.add_cloth_grid(b, corner=(0, 0, 0), edge_u=(1, 0, 0), edge_v=(0, 0.3, 1),
                           resolution=(7, 6), mass=0.5, stiffness=40.0, damping=0.05,
                           velocity=(0.0, 0.0, 0.0))
        sim.springs_of(b).layout = layout
        model = b.finalize("cpu")
        s = sim.Simulator(model, sim.make_solver("springs", model, serial_cpu=serial), fps=30,
                          substeps=10)
        x = s.state.particle_x.numpy()
        x[0] += (0.05, 0.1, 0.0)  # a kick: waves through the cloth
        s.state.particle_x.assign(x)
        s.run(20)
        return s.state.particle_x.numpy(), s.state.particle_v.numpy()

    (xa, va), (xb, vb) = run(True), run(False)
    np.testing.assert_allclose(xa, xb, atol=1e-5)
    np.testing.assert_allclose(va, vb, atol=3e-4)  # measured 3e-5 (|v| ~ 0.3 m/s)
    xe, _ = run(False, "ell")  # the CUDA table layout gives the same bits as CSR
    assert np.array_equal(xe, xb)
    assert np.abs(xa - run(True)[0]).max() == 0.0  # deterministic
    assert np.abs(vb.sum(0)).max() < 1e-5  # momentum stays zero


def test_implicit_stored_and_rebuilt_hessian_agree():
    """The CPU mat-vec from stored Hessian blocks and the CUDA one that rebuilds them from
    x solve the same system (both run here on the CPU)."""
    def run(store, layout=None):
        b = sim.ModelBuilder()
        sim.add_cloth_grid(b, corner=(0, 1, 0), edge_u=(1, 0, 0), edge_v=(0, 0, 1),
                           resolution=(6, 6), mass=0.2, stiffness=2e3, damping=0.1,
                           pinned=[(0, 0), (-1, 0)])
        sim.springs_of(b).layout = layout
        model = b.finalize("cpu")
        s = sim.Simulator(model, sim.make_solver("springs_implicit", model, cg_iterations=15,
                                                 store_hessian=store), fps=30, substeps=1)
        s.run(15)
        return s.state.particle_x.numpy()

    ref = run(False)
    np.testing.assert_allclose(run(True), ref, atol=1e-4)  # rounding order, 15 frames
    assert np.array_equal(run(False, "ell"), ref)  # the CUDA path's table layout


def test_cloth_drapes_on_sphere_without_penetration():
    b = sim.ModelBuilder()
    body = sim.add_cloth_grid(b, corner=(-0.6, 1.0, -0.6), edge_u=(1.2, 0, 0), edge_v=(0, 0, 1.2),
                              resolution=(9, 9), mass=0.2, stiffness=400.0, bend_stiffness=10.0,
                              damping=0.2)
    b.add_sphere_collider((0.0, 0.5, 0.0), 0.3, restitution=0.0, friction=0.5)
    b.add_ground(restitution=0.0, friction=0.5)
    model = b.finalize("cpu")
    s = sim.Simulator(model, sim.make_solver("springs_implicit", model, cg_iterations=20),
                      fps=30, substeps=2)
    s.run(45)
    x = s.state.particle_x.numpy()
    r = np.linalg.norm(x - [0.0, 0.5, 0.0], axis=1)
    assert r.min() >= 0.3 + 0.01 - 1e-4  # sphere radius + particle radius
    assert x[:, 1].min() >= 0.01 - 1e-4
    centre = x[4 * 9 + 4]
    assert centre[1] == pytest.approx(0.81, abs=0.02)  # resting on top of the sphere
    assert x[0, 1] < 0.6  # the corners fell past the sphere's top
    assert len(body.visual.indices) == 2 * 8 * 8


def _cloth_on_sphere():
    b = sim.ModelBuilder()
    sim.add_cloth_grid(b, corner=(-0.6, 1.0, -0.6), edge_u=(1.2, 0, 0), edge_v=(0, 0, 1.2),
                       resolution=(9, 9), mass=0.2, stiffness=400.0, bend_stiffness=10.0,
                       damping=0.2)
    b.add_sphere_collider((0.0, 0.5, 0.0), 0.3, restitution=0.0, friction=0.5)
    b.add_ground(restitution=0.0, friction=0.5)
    return b.finalize("cpu")


def _drop_energies(solver, fps, seconds, **opts):
    """Total energy (kinetic + gravity + springs) after every frame of a passive cloth
    dropped on a sphere, one solver step per frame; and the final simulator."""
    model = _cloth_on_sphere()
    s = sim.Simulator(model, sim.make_solver(solver, model, **opts), fps=fps, substeps=1)
    e = [s.diagnostics()["energy"]]
    for _ in range(int(round(seconds * fps))):
        s.step_frame()
        e.append(s.diagnostics()["energy"])
    return np.asarray(e), s


IMPLICIT = {"cg_iterations": 20}
SEMI = {"auto_substeps": True}


@pytest.mark.parametrize("solver, fps, opts", [
    ("springs_implicit", 240, IMPLICIT), ("springs_implicit", 60, IMPLICIT),
    ("springs_implicit", 10, IMPLICIT), ("springs", 240, SEMI), ("springs", 10, SEMI),
])
def test_cloth_dropped_on_a_sphere_never_gains_energy(solver, fps, opts):
    """Issue 14: a passive cloth (no sources of energy) landing on a static sphere loses
    energy at every step the solver accepts: the energy never rises more than 0.1 % of its
    initial value above its lowest value so far (projecting penetrating particles after
    the step gained 15x at 1/60 and 1500x at 1/10). Contacts hold: nothing inside the
    sphere or the ground."""
    e, s = _drop_energies(solver, fps, 1.5, **opts)
    rise = e[1:] - np.minimum.accumulate(e[:-1])
    assert rise.max() <= 1e-3 * e[0], (rise.max() / e[0], int(rise.argmax()))
    assert e.max() <= e[0] * (1 + 1e-3)
    assert e[-1] < 0.8 * e[0]  # it fell onto the sphere (and the test measured a drop)
    x = s.state.particle_x.numpy()
    assert np.linalg.norm(x - [0.0, 0.5, 0.0], axis=1).min() >= 0.31 - 1e-4
    assert x[:, 1].min() >= 0.01 - 1e-4


def test_large_step_drape_rests_near_the_converged_small_step_one():
    """Issue 14: at 1/60 the implicit solver's cloth comes to rest on the sphere within
    5 % of the rest energy of a converged small-step run (semi-implicit Euler below its
    explicit bound, an independent integrator with its own contact model)."""
    e_big, s_big = _drop_energies("springs_implicit", 60, 4.0, cg_iterations=20)
    e_ref, s_ref = _drop_energies("springs", 240, 4.0, auto_substeps=True)
    assert s_ref.solver.inner_steps(1 / 240) >= 6  # the reference really is small-step
    assert e_big[-1] == pytest.approx(e_ref[-1], rel=0.05)
    for s in (s_big, s_ref):
        x = s.state.particle_x.numpy()
        assert x[4 * 9 + 4, 1] == pytest.approx(0.81, abs=0.02)  # on top of the sphere
        assert s.diagnostics()["kinetic"] < 1e-2 * e_ref[-1]  # (nearly) at rest


def _drape(overrides, seconds):
    """The shipped cloth_drape scene at 16x16 (its 40x40 at this size): energies after every
    frame and the simulator."""
    import render

    shot = render.load("cloth_drape", overrides=["cloth[0].resolution=[16,16]", *overrides],
                       device="cpu")
    s = shot.simulator
    e = [s.diagnostics()["energy"]]
    for _ in range(int(round(seconds * s.fps))):
        s.step_frame()
        e.append(s.diagnostics()["energy"])
    return np.asarray(e), s


def test_cloth_drape_at_a_tenth_of_a_second_checks_its_energy():
    """Issue 14: the shipped drape taken in 1/10 s steps. A fixed number of Newton
    iterations does not converge there (the implicit step without the check rises 0.7 %
    here, 28 % at 40x40, and rests tangled); the energy-checked step splits a step whose
    total energy rose, so the energy never rises and the drape rests where a converged
    small-step run of an independent integrator (semi-implicit Euler below its explicit
    bound, with its own contact model) rests."""
    e, s = _drape(["sim.fps=10", "sim.substeps=1"], 3.0)
    assert s.solver.adaptive and s.solver.halvings > 0  # the check engaged
    assert s.solver.steps_unresolved == 0
    rise = e[1:] - np.minimum.accumulate(e[:-1])
    assert rise.max() <= 1e-3 * e[0] and e.max() <= e[0] * (1 + 1e-3)
    e_ref, s_ref = _drape(["sim.fps=240", "sim.substeps=1", "sim.solver=springs",
                           "spring_solver.auto_substeps=true",
                           "spring_solver.cg_iterations=40"], 3.0)  # (the default: unused)
    assert s_ref.solver.inner_steps(1 / 240) >= 6  # the reference really is small-step
    assert e[-1] == pytest.approx(e_ref[-1], rel=0.05)
    x = s.state.particle_x.numpy()
    assert np.linalg.norm(x - [0.0, 0.6, 0.0], axis=1).min() >= 0.512 - 1e-4
    assert x[:, 1].min() >= 0.012 - 1e-4


def test_energy_checked_steps_resume_exactly(tmp_path):
    """The step-size level the energy check remembers goes into checkpoints: 20 frames
    straight equal 15 frames, a checkpoint, a fresh simulator and 5 more."""
    import render

    over = ["cloth[0].resolution=[12,12]", "sim.fps=10", "sim.substeps=1"]
    a = render.load("cloth_drape", overrides=over, device="cpu").simulator
    a.run(20)
    b = render.load("cloth_drape", overrides=over, device="cpu").simulator
    b.run(15)
    assert b.solver.state_dict()["level"] > 0  # the resume point is inside a split phase
    b.save_checkpoint(tmp_path / "c.npz")
    c = render.load("cloth_drape", overrides=over, device="cpu").simulator
    c.load_checkpoint(tmp_path / "c.npz")
    c.run(5)
    assert a.solver.halvings > b.solver.halvings  # and splits follow it
    assert np.array_equal(c.state.particle_x.numpy(), a.state.particle_x.numpy())


def test_energy_check_is_only_for_passive_models():
    """A driven pin or wind feeds energy in: such models take the plain step by default
    (the check would reject honest steps); the option can be set either way."""
    def model(driven, wind=False):
        b = sim.ModelBuilder()
        body = sim.add_cloth_grid(b, corner=(0, 2, 0), edge_u=(1, 0, 0), edge_v=(0, -1, 0),
                                  resolution=(4, 4), mass=0.1, stiffness=20.0,
                                  pin_edge="v_min")
        if driven:
            sim.add_kinematic_driver(b, body.pinned, sim.Oscillation(amplitude=(0.3, 0, 0),
                                                                     frequency=0.5))
        if wind:
            b.add_drag(linear=0.1)
            b.set_wind((3.0, 0.0, 0.0))
        b.add_ground()
        return b.finalize("cpu")

    assert sim.make_solver("springs_implicit", model(False)).adaptive
    assert not sim.make_solver("springs_implicit", model(True)).adaptive
    assert not sim.make_solver("springs_implicit", model(False, wind=True)).adaptive
    assert sim.make_solver("springs_implicit", model(True), adaptive=True).adaptive
    # the checked step reads back every step: no CUDA graph can hold it
    m = model(False)
    checked = sim.make_solver("springs_implicit", m)
    assert not checked.graph_capturable
    with pytest.raises(ValueError, match="adaptive=False"):
        sim.Simulator(m, checked, fps=30, use_graph=True)
    plain = sim.make_solver("springs_implicit", m, adaptive=False)
    assert plain.graph_capturable and sim.Simulator(m, plain, fps=30, use_graph=True).use_graph


def test_auto_substeps_leave_free_particles_at_the_scene_step():
    """auto_substeps splits steps for the springs' sake; particles in no spring (a cloud, an
    emitter's pool) keep the scene's step: a free particle before and one after the cloth
    follow semi-implicit Euler at dt = frame / substeps exactly (x_n = x0 + v0 t +
    g dt^2 n (n + 1) / 2), and the cloth moves bit for bit as without them."""
    def build(free):
        b = sim.ModelBuilder()
        if free:
            b.add_particle((5.0, 10.0, 0.0), vel=(1.0, 2.0, 0.0), mass=0.1)
        sim.add_cloth_grid(b, corner=(0, 2, 0), edge_u=(1, 0, 0), edge_v=(0, 0, 1),
                           resolution=(6, 6), mass=0.2, stiffness=5e3, damping=0.1,
                           pin_edge="v_min")
        if free:
            b.add_particle((-5.0, 10.0, 0.0), vel=(0.0, 0.0, 3.0), mass=0.1)
        model = b.finalize("cpu")
        s = sim.Simulator(model, sim.make_solver("springs", model, auto_substeps=True),
                          fps=30, substeps=2)
        assert s.solver.inner_steps(s.dt) > 4  # the springs do take smaller steps
        s.run(3)
        return s

    with_free, alone = build(True), build(False)
    x = with_free.state.particle_x.numpy()
    assert np.array_equal(x[1:-1], alone.state.particle_x.numpy())
    dt, n = 1 / 60, 6
    drop = -9.81 * dt * dt * n * (n + 1) / 2
    np.testing.assert_allclose(x[0], [5.0 + 1.0 * n * dt, 10.0 + 2.0 * n * dt + drop, 0.0],
                               rtol=0, atol=2e-6)
    np.testing.assert_allclose(x[-1], [-5.0, 10.0 + drop, 3.0 * n * dt], rtol=0, atol=2e-6)
    assert with_free.state.time.numpy()[0] == pytest.approx(3 / 30, abs=1e-7)  # float32 dt


def test_friction_holds_cloth_on_a_slope_box():
    def slide(friction):
        b = sim.ModelBuilder(gravity=(3.0, -9.81, 0.0))  # tilted gravity = a slope
        sim.add_cloth_grid(b, corner=(-0.2, 0.02, -0.2), edge_u=(0.4, 0, 0), edge_v=(0, 0, 0.4),
                           resolution=(4, 4), mass=0.1, stiffness=300.0, damping=0.1)
        b.add_box_collider((-5, -1, -5), (5, 0.0, 5), restitution=0.0, friction=friction)
        model = b.finalize("cpu")
        s = sim.Simulator(model, sim.make_solver("springs", model), fps=60, substeps=8)
        s.run(30)
        return s.state.particle_x.numpy()[:, 0].mean()

    assert slide(0.0) == pytest.approx(0.5 * 3.0 * 0.5**2, rel=2e-2)  # frictionless: a t^2 / 2
    assert abs(slide(1.0)) < 0.02  # mu g > 3 m/s^2: static


def test_kinematic_rail_is_followed():
    b = sim.ModelBuilder()
    body = sim.add_cloth_grid(b, corner=(0, 2, 0), edge_u=(1, 0, 0), edge_v=(0, -1, 0),
                              resolution=(5, 4), mass=0.1, stiffness=20.0, bend_stiffness=1.0,
                              pin_edge="v_min")
    motion = sim.Oscillation(amplitude=(0.3, 0.0, 0.0), frequency=0.5)
    sim.add_kinematic_driver(b, body.pinned, motion)
    model = b.finalize("cpu")
    x0 = model.particle_x0.numpy()[body.pinned]
    s = sim.Simulator(model, sim.make_solver("springs_implicit", model), fps=30, substeps=2)
    for f in range(1, 16):
        s.step_frame()
        x = s.state.particle_x.numpy()[body.pinned]
        np.testing.assert_allclose(x, x0 + motion(f / 30.0), atol=1e-5)
    assert np.all(s.state.particle_x.numpy()[~np.isin(np.arange(20), body.pinned), 1] < 2.0)


def test_lattice_and_mesh_topology():
    b = sim.ModelBuilder()
    body = sim.add_soft_lattice(b, lower=(0, 0, 0), size=(1, 1, 1), resolution=(3, 4, 5))
    nx, ny, nz = 3, 4, 5
    edges = (nx - 1) * ny * nz + nx * (ny - 1) * nz + nx * ny * (nz - 1)
    faces = 2 * ((nx - 1) * (ny - 1) * nz + (nx - 1) * ny * (nz - 1) + nx * (ny - 1) * (nz - 1))
    assert len(body.springs["edge"]) == edges
    assert len(body.springs["diagonal"]) == faces + 4 * (nx - 1) * (ny - 1) * (nz - 1)
    # the surface faces outward: every face normal points away from the centre
    model = b.finalize("cpu")
    x = model.particle_x0.numpy()
    tri = body.visual.indices
    n = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    assert np.all(np.sum(n * (x[tri].mean(1) - x.mean(0)), 1) > 0)
    # a closed mesh: E = V + F - 2 springs
    from tests.test_normals import uv_sphere

    pts, tris = uv_sphere(1.0, 6, 8)
    b2 = sim.ModelBuilder()
    mb = sim.add_mesh_springs(b2, pts, tris, bend_stiffness=10.0)
    assert len(mb.springs["edge"]) == len(pts) + len(tris) - 2
    assert len(mb.springs["bend"]) == len(mb.springs["edge"])  # one per interior edge


def test_stable_dt_and_energy():
    model = two_mass(1.0, 1.0, 100.0, stretch=0.3)
    s = sim.find_springs(model)
    assert s.stable_dt(model) == pytest.approx(2 / math.sqrt(100 / 0.5), rel=1e-6)
    assert s.energy(model, model.state()) == pytest.approx(0.5 * 100 * 0.09, rel=1e-5)
    with pytest.raises(ValueError, match="two different"):
        sim.springs_of(sim.ModelBuilder()).add([1], [1], stiffness=1.0)


def test_energy_conserved_by_semi_implicit():
    model = two_mass(1.0, 2.0, 50.0, stretch=0.2)
    sm = sim.Simulator(model, sim.make_solver("springs", model), fps=100, substeps=10)
    e0 = sm.diagnostics()["energy"]
    es = []
    for _ in range(100):
        sm.step_frame()
        es.append(sm.diagnostics()["energy"])
    # symplectic Euler: the energy error is bounded by O(omega dt) and does not drift
    wdt = math.sqrt(50.0 / (2.0 / 3.0)) * 1e-3
    err = np.abs(np.asarray(es) - e0) / e0
    assert err.max() < wdt
    assert err[-30:].max() < 1.2 * err[:30].max()


def _wave_mode_probe(resolution, damping, frames, fps=60):
    """Start the (1, 0) mode of the reflecting square, cos(pi i / (N - 1)) along x (an exact
    eigenvector of the discrete Laplacian with walls through the edge vertices, eigenvalue
    (2 - 2 cos(pi / (N - 1))) / dx^2), and record the height of the first vertex."""
    b = sim.ModelBuilder()
    body = sim.add_wave_surface(b, size=(1.0, 1.0), resolution=resolution, speed=1.0,
                                damping=damping, drop_rate=0.0)
    model = b.finalize("cpu")
    ctl = body.controller
    N = ctl.cols
    s = sim.Simulator(model, sim.make_solver("springs", model), fps=fps, substeps=1)
    x = s.state.particle_x.numpy()
    mode = 0.01 * np.cos(np.pi * np.arange(N) / (N - 1))
    x[:, 1] = np.tile(mode, ctl.rows)
    s.state.particle_x.assign(wp.array(x, dtype=wp.vec3))
    probe = []
    for _ in range(frames):
        s.step_frame()
        probe.append(s.state.particle_x.numpy()[0, 1])
    return ctl, np.arange(1, frames + 1) / fps, np.asarray(probe)


@pytest.mark.parametrize("damping", [0.0, 0.4])
def test_wave_standing_mode_period(damping):
    """The discrete (1, 0) mode's period; with damping gamma its amplitude decays as
    exp(-gamma t / 2)."""
    ctl, t, probe = _wave_mode_probe(17, damping, 600)
    N, dx = ctl.cols, ctl.spacing
    w = ctl.speed * math.sqrt(2 - 2 * math.cos(math.pi / (N - 1))) / dx
    period = zero_crossing_period(t, probe)
    assert period == pytest.approx(2 * math.pi / w * (1 + (damping / (2 * w)) ** 2) ** 0.5,
                                   rel=2e-3)
    a = np.abs(probe)
    pk = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])) + 1
    slope = np.polyfit(t[pk], np.log(a[pk]), 1)[0]  # the envelope: -gamma / 2
    assert slope == pytest.approx(-damping / 2, rel=0.05, abs=0.005)


def test_wave_walls_through_the_edge_vertices():
    """At the default resolution 64 the lowest mode of a 1 m basin has the continuous
    period 2 L / c = 2 s within 0.3 % (walls half a cell outside the edge vertices gave
    -1.6 % in frequency), and the discrete one within 0.05 %."""
    ctl, t, probe = _wave_mode_probe(64, 0.0, 480)
    L = (ctl.cols - 1) * ctl.spacing
    assert L == pytest.approx(1.0)
    period = zero_crossing_period(t, probe)
    assert period == pytest.approx(2 * L / ctl.speed, rel=3e-3)
    N, dx = ctl.cols, ctl.spacing
    w = ctl.speed * math.sqrt(2 - 2 * math.cos(math.pi / (N - 1))) / dx
    assert period == pytest.approx(2 * math.pi / w, rel=5e-4)


def test_wave_drops_are_seeded_and_damped():
    def run(seed):
        b = sim.ModelBuilder()
        sim.add_wave_surface(b, size=(1.0, 1.0), resolution=12, drop_rate=30.0, damping=1.0,
                             seed=seed)
        model = b.finalize("cpu")
        s = sim.Simulator(model, fps=30, substeps=1)
        s.run(10)
        return s.state.particle_x.numpy()[:, 1]

    a, b_, c = run(1), run(1), run(2)
    assert np.array_equal(a, b_) and not np.array_equal(a, c)
    assert np.abs(a).max() > 1e-4


def test_wave_drops_at_a_high_rate_all_land():
    """Many more drops per frame than internal steps: with no damping, no source and
    reflecting borders the 5-point Laplacian sums to zero, so sum(u) after a frame is minus
    the sum of every drop's Gaussian impulse (NumPy oracle from the controller's own seeded
    drops). Dropping the drops beyond one per step would miss most of it."""
    b = sim.ModelBuilder()
    body = sim.add_wave_surface(b, size=(1.0, 1.0), resolution=16, speed=0.5, damping=0.0,
                                drop_rate=3000.0, drop_strength=0.2, drop_radius=0.08, seed=4)
    model = b.finalize("cpu")
    ctl = body.controller
    s = sim.Simulator(model, fps=30, substeps=1)
    drops = np.asarray(ctl._drops(0, s.frame_dt))
    steps = max(1, math.ceil(s.frame_dt / ctl.max_dt))
    assert len(drops) > 20 * steps  # the regime the old one-drop-per-step code capped
    s.step_frame()
    u = s.state.extra[ctl.key].numpy().astype(np.float64)
    iz, ix = np.divmod(np.arange(ctl.rows * ctl.cols), ctl.cols)
    r = ctl.drop_radius / ctl.spacing
    g = np.exp(-((ix[None] - drops[:, :1]) ** 2 + (iz[None] - drops[:, 1:2]) ** 2) / r ** 2)
    expected = -(drops[:, 2:3] * g).sum()
    assert u.sum() == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("solver, opts", [("springs", {}), ("springs", {"serial_cpu": False}),
                                           ("springs_implicit", {"cg_iterations": 2})])
def test_recorded_steps_serve_many_substeps_and_report_the_substep(solver, opts):
    """41 substeps (odd: the buffers alternate between frames) are recorded once per state
    pair, not once per substep, and replays stay recorded across frames; the substep the
    guard reports is still the real one. Two particles fall side by side on a slack spring
    (no x motion): v_y after global substep k is g dt (k + 1), so max_speed = 77.5 g dt
    is first exceeded at k = 77 = frame 2, substep 36."""
    g, fps, sub = 10.0, 30.0, 41
    dt = 1.0 / (fps * sub)
    b = sim.ModelBuilder(gravity=(0.0, -g, 0.0))
    b.max_speed = 77.5 * g * dt
    b.add_particles([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]], masses=1.0)
    sim.springs_of(b).add([0], [1], stiffness=10.0)
    model = b.finalize("cpu")
    s = sim.Simulator(model, sim.make_solver(solver, model, **opts), fps=fps, substeps=sub)
    s.step_frame()
    assert s.solver.recordings == 2 and len(s.solver._seqs) == 2
    with pytest.raises(sim.SimulationDiverged) as exc:
        s.step_frame()
    e = exc.value
    assert (e.frame, e.substep, e.what) == (2, 77 - sub, "speed above max_speed")
    assert s.solver.recordings == 2  # frame 2 only replayed


def test_serial_cpu_kernels_refuse_cuda():
    """scatter_springs and the single-pass step rely on serial CPU thread order: their
    launch sites check the device (a stand-in CUDA device here; no GPU on this machine)."""
    from types import SimpleNamespace

    from sim.springs import _kernels as K

    K.require_serial_cpu(wp.get_device("cpu"), "scatter_springs")
    with pytest.raises(RuntimeError, match="serial CPU thread order"):
        K.require_serial_cpu(SimpleNamespace(is_cuda=True), "scatter_springs")


@pytest.mark.gpu
def test_cuda_matches_cpu(cuda_device):
    """The CUDA gather path (one graph per frame) against the CPU single-pass path: same
    physics up to float rounding order (a cloth swinging from two pins, 30 frames: < 1 mm)."""
    def run(dev, solver):
        b = sim.ModelBuilder()
        sim.add_cloth_grid(b, corner=(-0.5, 1.0, 0.5), edge_u=(1, 0, 0), edge_v=(0, 0, -1),
                           resolution=(12, 12), mass=0.5, stiffness=50.0, bend_stiffness=2.0,
                           damping=0.05, pinned=[(0, 0), (-1, 0)])
        model = b.finalize(dev)
        assert model.stable_dt() > 1.0 / 600
        s = sim.Simulator(model, sim.make_solver(solver, model), fps=30, substeps=20)
        s.run(30)
        return s.state.particle_x.numpy()

    for solver in ("springs", "springs_implicit"):
        np.testing.assert_allclose(run(cuda_device, solver), run("cpu", solver), atol=1e-3)


@pytest.mark.parametrize("repel", [False, True])
def test_self_repulsion_stops_cloth_passing_through_cloth(repel):
    b = sim.ModelBuilder()
    # lower sheet: a fixed 11 x 11 grid (spacing 0.05); upper: 6 x 6 (spacing 0.08) falling
    lower = sim.add_cloth_grid(b, corner=(0, 1.0, 0.5), edge_u=(0.5, 0, 0), edge_v=(0, 0, -0.5),
                               resolution=(11, 11), mass=0.1, stiffness=50.0, damping=0.01,
                               pinned=[(i, j) for i in range(11) for j in range(11)])
    upper = sim.add_cloth_grid(b, corner=(0.05, 1.05, 0.45), edge_u=(0.4, 0, 0),
                               edge_v=(0, 0, -0.4), resolution=(6, 6), mass=0.1, stiffness=50.0,
                               damping=0.01)
    if repel:
        sim.add_self_repulsion(b, [lower, upper], thickness=0.06, stiffness=50.0, damping=0.1)
    model = b.finalize("cpu")
    s = sim.Simulator(model, sim.make_solver("springs", model, auto_substeps=True), fps=30,
                      substeps=1)
    s.run(20)
    y = s.state.particle_x.numpy()[upper.particles.start:upper.particles.stop, 1]
    if repel:
        assert y.min() > 1.0 + 0.03  # resting on the lower sheet, at least half the thickness
    else:
        assert y.max() < 1.0  # fell straight through


@pytest.mark.parametrize("angle_deg", [0.0, 50.0])
def test_cloth_air_pressure_on_a_plate(angle_deg):
    """A flat cloth at rest in a wind at angle a to its normal: the air pushes along the
    normal with 1/2 rho C A (w cos a)^2 in total (gusts off)."""
    w, rho, cf = 4.0, 1.2, 0.9
    a = math.radians(angle_deg)
    b = sim.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    body = sim.add_cloth_grid(b, corner=(0, 0, 0), edge_u=(0.8, 0, 0), edge_v=(0, 0.5, 0),
                              resolution=(9, 6), mass=0.1)
    air = sim.add_cloth_air(b, body, density=rho, coefficient=cf,
                            wind=(w * math.sin(a), 0.0, w * math.cos(a)))
    model = b.finalize("cpu")
    st = model.state()
    f = wp.zeros(model.particle_count, dtype=wp.vec3, device="cpu")
    air.apply(model, st, f)
    total = f.numpy().sum(0)
    expect = 0.5 * rho * cf * 0.8 * 0.5 * (w * math.cos(a)) ** 2  # normal = +z
    np.testing.assert_allclose(total, [0.0, 0.0, expect], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("integrator", ["velocity_verlet", "rk4"])
def test_core_integrators_with_springs(integrator):
    """Other core integrators run the springs as an ordinary coupled force (CPU: per-spring
    scatter) and keep the analytic two-mass period."""
    m1, m2, k = 1.0, 3.0, 100.0
    model = two_mass(m1, m2, k)
    d, _ = record(model, "springs", 200, 2, 300, lambda x: x[1, 0] - x[0, 0] - 1.0,
                  integrator=integrator)
    t = np.arange(1, 301) / 200
    assert zero_crossing_period(t, d) == pytest.approx(2 * math.pi * math.sqrt(0.75 / k), rel=2e-3)


def test_wave_moving_source_travels():
    """The source circles the centre: after 1 s the largest heights sit near its position
    (path radius 0.6 m, angle 1 rad)."""
    b = sim.ModelBuilder()
    sim.add_wave_surface(b, size=(2.0, 2.0), resolution=41, speed=1.0, damping=0.5,
                         drop_rate=0.0, source_amplitude=20.0, source_frequency=3.0,
                         source_path_radius=0.6, source_path_speed=1.0)
    model = b.finalize("cpu")
    s = sim.Simulator(model, fps=30, substeps=1)
    s.run(30)  # t = 1 s: the source is at angle 1 rad
    x = s.state.particle_x.numpy()
    h = np.abs(x[:, 1])
    top = x[np.argsort(h)[-10:]][:, [0, 2]].mean(0)
    assert np.linalg.norm(top - 0.6 * np.array([math.cos(1.0), math.sin(1.0)])) < 0.3
    assert h.max() > 1e-3


def test_implicit_contact_system_is_symmetric_positive_definite():
    """The filtered system the implicit solver's CG runs on while a cloth lies on a sphere
    (issue 14): S A S is symmetric and positive definite on the free subspace and the
    block-Jacobi preconditioner is SPD, checked in float64 on random vectors (CG is only
    correct on such a system; its slow convergence in contact is conditioning, not
    asymmetry)."""
    import warp as wp

    model = _cloth_on_sphere()
    s = sim.Simulator(model, sim.make_solver("springs_implicit", model, cg_iterations=20),
                      fps=60, substeps=1)
    for _ in range(22):  # the cloth wraps the sphere: 9 particles held by contacts
        s.step_frame()
    sv = s.solver
    mode = sv.con_g.numpy()[:, 0].astype(int)
    assert (mode > 0).sum() >= 5  # the cloth really is held by contacts
    cn = sv.con_n.numpy().astype(np.float64)
    kind = np.where(mode <= 0, 0, np.where(mode % 2 == 1, 1, 2))  # free, sliding, sticking

    def filt(v):
        v = v.copy()
        v[kind == 2] = 0.0
        sl = kind == 1
        v[sl] -= cn[sl] * (cn[sl] * v[sl]).sum(1, keepdims=True)
        return v

    def apply(v):
        src = wp.array(v.astype(np.float32), dtype=wp.vec3, device="cpu")
        sv._matvec([], sv.xg, sv.vg, 1 / 60, src, 0, 1, sv._pq_scratch)
        return sv.q.numpy().astype(np.float64)

    rng = np.random.default_rng(3)
    n = model.particle_count
    for _ in range(3):
        u, w = filt(rng.standard_normal((n, 3))), filt(rng.standard_normal((n, 3)))
        uaw, wau = (u * apply(w)).sum(), (w * apply(u)).sum()
        assert uaw == pytest.approx(wau, rel=1e-5)
        assert (u * apply(u)).sum() > 0.0
    p = sv.pinv.numpy().astype(np.float64)
    free = model.particle_inv_mass.numpy() > 0
    assert np.abs(p - p.transpose(0, 2, 1)).max() <= 1e-6 * np.abs(p).max()
    assert np.linalg.eigvalsh(p[free]).min() > 0.0
