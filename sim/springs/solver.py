"""Spring-mass solvers: fused semi-implicit Euler (the reference) and Baraff-Witkin
implicit Euler with conjugate gradients (stable at large steps for stiff springs).

Both take the model's :class:`~sim.springs.Springs` into their own kernels and evaluate any
other coupled force of the model (pairs, ...) into ``state.particle_f`` first. Every step is
a fixed list of launches with no host sync: a frame is one CUDA graph.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import warp as wp

from sim.core import _kernels as CK
from sim.core.solver import Integrator, Solver, SolverParticles, _carry, register_solver
from sim.core.state import State

from . import _kernels as K
from .springs import Springs, find_springs


def _scratch_like(model, like, scratch=None):
    """A state of the model's size for intermediate steps (``scratch``, or new), sharing
    ``like``'s per-particle data that steps do not write (alive, age, colour, extras)."""
    s = scratch
    if s is None:
        s = State()
        d = model.device
        n = model.particle_count
        s.particle_x = wp.zeros(n, dtype=wp.vec3, device=d)
        s.particle_v = wp.zeros(n, dtype=wp.vec3, device=d)
        s.particle_f = wp.zeros(n, dtype=wp.vec3, device=d)
        s.time = wp.zeros(1, dtype=wp.float64, device=d)
    s.particle_alive, s.particle_age, s.particle_color = (
        like.particle_alive, like.particle_age, like.particle_color)
    s.extra = like.extra
    return s


def _empty_springs(model) -> Springs:
    s = Springs()
    s.finalize(model)
    return s


class _Recorded(list):
    """A step's recorded calls, plus the (launch, argument index) pairs that take the
    substep number (set before each replay, so one recording serves every substep)."""

    def __init__(self) -> None:
        super().__init__()
        self.substep_args: list = []


class _SpringSolverBase(Solver):
    """Finds the model's springs and replays each step's launches from recorded
    ``wp.Launch`` objects: packing ~20 kernel arguments in Python costs more than a small
    CPU kernel, and a step with given (states, dt) always launches the same list (the
    substep number, which only the divergence guard reports, is patched into the recorded
    launch). Other forces' ``apply`` stays a live call.

    The recordings are keyed by (state pair, dt): a Simulator ping-pongs two states (plus
    the scratch state of ``auto_substeps``), so a few keys serve any substep count. At most
    ``MAX_RECORDED`` are kept, least recently used evicted first (a caller varying dt
    does not grow the cache)."""

    MAX_RECORDED = 16

    def __init__(self, model) -> None:
        super().__init__(model)
        self.springs = find_springs(model) or _empty_springs(model)
        self.others = [f for f in model.forces if f is not self.springs]
        self._seqs: OrderedDict = OrderedDict()
        self.recordings = 0  # steps recorded so far (diagnostics, tests)
        drag = model.drag_linear != 0.0 or model.drag_quadratic != 0.0
        self.flags = ((K.FLAG_DRAG if drag else 0)
                      | (K.FLAG_COLLIDE if model.colliders_active else 0))

    @staticmethod
    def _key(state_in, state_out, dt: float) -> tuple:
        return (id(state_in), state_in.particle_x.ptr, id(state_out), state_out.particle_x.ptr,
                float(dt))

    def _replay(self, key, substep: int, build) -> None:
        seq = self._seqs.get(key)
        if seq is not None:
            self._seqs.move_to_end(key)
            for cmd, index in seq.substep_args:
                cmd.set_param_at_index_from_ctype(index, substep)
            for fn in seq:
                fn()
            return
        seq = _Recorded()
        build(seq)
        self.recordings += 1
        self._seqs[key] = seq
        while len(self._seqs) > self.MAX_RECORDED:
            self._seqs.popitem(last=False)

    def _launch(self, seq: list, kernel, dim: int, inputs, outputs=(), block_dim: int = 256):
        cmd = wp.launch(kernel, dim=dim, inputs=list(inputs), outputs=list(outputs),
                        device=self.model.device, block_dim=block_dim, record_cmd=True)
        cmd.launch()
        seq.append(cmd.launch)
        for index, arg in enumerate(kernel.adj.args):
            if arg.label == "substep":
                seq.substep_args.append((cmd, index))

    @staticmethod
    def _call(seq: list, fn) -> None:
        fn()
        seq.append(fn)

    def _eval_others(self, state) -> int:
        if not self.others:
            return 0
        m = self.model
        wp.launch(CK.clear_vec3, dim=m.particle_count, inputs=[state.particle_f], device=m.device)
        for f in self.others:
            f.apply(m, state, state.particle_f)
        return 1


class SolverSprings(_SpringSolverBase):
    """Semi-implicit (symplectic) Euler with substeps: springs, gravity, drag, wind,
    integration, colliders and the divergence guard in one fused kernel per substep.

    Stable for dt below ``Springs.stable_dt`` (about 2/omega_max). Other integrators of the
    core (explicit Euler, velocity Verlet, RK4) run through :class:`SolverParticles` with the
    springs as an ordinary coupled force.

    Args:
        model: The model.
        integrator: ``semi_implicit_euler`` (fused) or another core integrator name.
        auto_substeps: Split every step into the fewest equal fused steps below
            ``safety * Springs.stable_dt`` (host arithmetic, decided once per dt: still one
            CUDA graph per frame), so a scene is stable without tuning ``[sim].substeps``.
        safety: Fraction of the explicit bound used by ``auto_substeps``.
        serial_cpu: On the CPU use the single-pass kernel that relies on serial thread
            order (each spring evaluated once); False runs the device-agnostic gather kernel
            (the CUDA path) on the CPU as well.
    """

    def __init__(self, model, *, integrator: Integrator | str = Integrator.SEMI_IMPLICIT_EULER,
                 auto_substeps: bool = False, safety: float = 0.9,
                 serial_cpu: bool = True) -> None:
        super().__init__(model)
        self.serial_cpu = bool(serial_cpu)
        try:
            self.integrator = Integrator.parse(integrator)
        except ValueError as exc:
            raise ValueError(f"sim.integrator: {exc}") from None
        if auto_substeps and self.integrator != Integrator.SEMI_IMPLICIT_EULER:
            raise ValueError(
                "spring_solver.auto_substeps splits the fused semi-implicit Euler step only; "
                f"sim.integrator = '{self.integrator.name.lower()}' runs the core integrator "
                "(set [sim] substeps instead)")
        self._fallback = None
        if self.integrator != Integrator.SEMI_IMPLICIT_EULER:
            self._fallback = SolverParticles(model, integrator=self.integrator)
            self._fallback.guard = self.guard
        bound = model.stable_dt()
        self.max_dt = safety * bound if (auto_substeps and bound) else None
        self._scratch = None
        self._f = None
        # auto_substeps: particles outside the index range of the spring particles (a
        # cloud, an emitter's pool) are coupled to nothing (no other coupled force), so
        # they take the scene's step once instead of every inner step: the inner steps
        # cover the springs' range only
        m_n = model.particle_count
        self.spring_range = (0, m_n)
        idx = self.springs.spring_indices if self.springs.spring_count else None
        if self.max_dt is not None and idx is not None and idx.size and not self.others:
            self.spring_range = (int(idx.min()), min(m_n, int(idx.max()) + 1))

    def inner_steps(self, dt: float) -> int:
        """Fused steps one ``step(dt)`` takes (> 1 only with ``auto_substeps``)."""
        return 1 if self.max_dt is None else max(1, math.ceil(dt / self.max_dt))

    def step(self, state_in, state_out, dt: float, *, substep: int = 0) -> None:
        if self._fallback is not None:
            self._fallback.step(state_in, state_out, dt, substep=substep)
            return
        m = self.model
        if m.particle_count == 0:
            wp.copy(state_out.time, state_in.time)
            return
        n = self.inner_steps(dt)
        if n == 1:
            self._step(state_in, state_out, dt, substep)
        else:
            lo, hi = self.spring_range
            # the free particles first: one step each (the time is then the chain's)
            for a, b in ((0, lo), (hi, m.particle_count)):
                if b > a:
                    self._step(state_in, state_out, dt, substep, a, b)
            a = self._scratch_state(state_in)
            src = state_in
            for k in range(n):
                dst = state_out if (n - 1 - k) % 2 == 0 else a
                self._step(src, dst, dt / n, substep, lo, hi)
                src = dst
        state_out.forces_valid = False
        _carry(state_in, state_out)

    def _scratch_state(self, like):
        self._scratch = _scratch_like(self.model, like, self._scratch)
        return self._scratch

    def _step(self, state_in, state_out, dt: float, substep: int, lo: int = 0,
              hi: int | None = None) -> None:
        hi = self.model.particle_count if hi is None else hi
        self._replay((*self._key(state_in, state_out, dt), lo, hi), int(substep),
                     lambda seq: self._build_step(seq, state_in, state_out, dt, substep, lo, hi))

    def _build_step(self, seq, state_in, state_out, dt: float, substep: int, lo: int,
                    hi: int) -> None:
        """The fused step of particles [lo, hi) (all of them but with auto_substeps)."""
        m = self.model
        sp = self.springs
        f_other = state_in.particle_f
        if m.device.is_cuda or sp.spring_count == 0 or not self.serial_cpu:
            has_other = 1 if self.others else 0
            if has_other:
                self._call(seq, lambda: self._eval_others(state_in))
        else:
            # CPU: one serial pass, each spring evaluated once (see step_semi_implicit_serial)
            if self._f is None:
                self._f = wp.zeros(m.particle_count, dtype=wp.vec3, device=m.device)
            f_acc = self._f
            if self.others:
                def others(fo=f_acc):
                    for f in self.others:
                        f.apply(m, state_in, fo)
                self._call(seq, others)
            K.require_serial_cpu(m.device, "step_semi_implicit_serial")
            self._launch(
                seq, K.STEP_SERIAL[self.flags], hi - lo,
                [m.particle_mass, m.particle_inv_mass, m.particle_radius, m.force_params,
                 m.collider_params, self.guard.params, sp.up_offsets, sp.up_codes, sp.up_rest,
                 sp.group_kc, state_in.particle_x, state_in.particle_v,
                 state_in.particle_alive, state_in.time, float(dt), int(substep),
                 self.flags, lo, f_acc],
                [state_out.particle_x, state_out.particle_v, state_out.time])
            return
        self._launch(
            seq, K.step_semi_implicit, hi - lo,
            [m.particle_mass, m.particle_inv_mass, m.particle_radius, m.force_params,
             m.collider_params, self.guard.params, *sp.kernel_args(),
             state_in.particle_x, state_in.particle_v, f_other, has_other,
             state_in.particle_alive, state_in.time, float(dt), int(substep), self.flags, lo],
            [state_out.particle_x, state_out.particle_v, state_out.time])


class SolverImplicitSprings(_SpringSolverBase):
    """Implicit (backward) Euler after Baraff & Witkin (1998), for stiff springs at large
    steps.

    Each step solves the linearized system ``(M - h C - h^2 K) dv = h (f0 + h K v0)`` with
    ``cg_iterations`` of block-Jacobi preconditioned conjugate gradients (matrix-free: the
    spring Jacobians are rebuilt from x0 inside the mat-vec), then ``v1 = v0 + dv``,
    ``x1 = x0 + h v1`` and the colliders. The compressive part of a spring's geometric
    stiffness is dropped (Choi & Ko) to keep the system positive definite.

    With ``newton_iterations`` > 1 the later iterations solve for the nonlinear
    backward-Euler step (the residual at x0 + h v1), each update shortened by a line search
    on the incremental potential. Colliders are constraints inside the solve (see
    ``_kernels.py``, "Contacts of the implicit solver"): a particle in contact lands on the
    collider's tangent plane as part of the same solve its springs take part in, so a
    contact never moves a particle behind the springs' back (projecting after the step did,
    and fed the cloth energy: issue 14). The set of contacts is revised in every Newton
    iteration, which is why models with colliders default to several.

    Unconditionally stable for the springs; other coupled forces stay explicit. Backward
    Euler adds numerical damping: a mode of angular frequency omega loses a factor
    1/sqrt(1 + (omega h)^2) of amplitude per step, so modes with omega h << 1 keep their
    period and amplitude while the unresolved stiff ones are damped (what makes large steps
    safe). Static equilibria are exact (the fixed point of the step is f = 0).

    Args:
        model: The model.
        cg_iterations: CG iterations per Newton iteration (fixed, no convergence test on the
            host).
        newton_iterations: Newton iterations per step (default: 1 without colliders, the
            linearized step of Baraff & Witkin; ``CONTACT_NEWTON`` with them).
        store_hessian: Keep each spring end's Hessian block from the step's setup (default:
            on the CPU) instead of rebuilding it in every mat-vec (default on CUDA).
    """

    MAX_RECORDED = 64  # energy-checked steps use a few (state pair, dt) keys per level
    CONTACT_NEWTON = 6  # measured: fewer let a 1/10 s cloth drop gain up to 0.2 % energy

    def __init__(self, model, *, cg_iterations: int = 40, newton_iterations: int | None = None,
                 store_hessian: bool | None = None,
                 integrator: Integrator | str | None = None, adaptive: bool | None = None,
                 max_halvings: int = 4, energy_rtol: float = 1e-6) -> None:
        super().__init__(model)
        if integrator is not None:
            raise ValueError(
                f"sim.integrator = '{integrator}': solver 'springs_implicit' is its own "
                "integrator (backward Euler) and takes none; the core integrators run with "
                "solver 'springs' or 'particles'")
        if cg_iterations < 1:
            raise ValueError("cg_iterations must be >= 1")
        if newton_iterations is None:
            newton_iterations = self.CONTACT_NEWTON if model.colliders_active else 1
        if newton_iterations < 1:
            raise ValueError("newton_iterations must be >= 1")
        self.cg_iterations = int(cg_iterations)
        self.newton_iterations = int(newton_iterations)
        if adaptive is None:
            adaptive = model.colliders_active and self.is_passive(model)
        if max_halvings < 0:
            raise ValueError("max_halvings must be >= 0")
        self.adaptive = bool(adaptive)
        self.max_halvings = int(max_halvings)
        self.energy_rtol = float(energy_rtol)
        self.steps_taken = 0  # accepted (sub)steps of the energy-checked path
        self.halvings = 0  # steps rejected and split in two
        self.steps_unresolved = 0  # accepted at max_halvings with the energy still rising
        self._mids: list = []
        self._level = 0  # halvings the next energy-checked step starts at
        self._calm = 0
        self._deepest = 0
        x0 = model.particle_x0.numpy() if model.particle_count else np.zeros((1, 3))
        mass = float(model.particle_mass.numpy().sum()) if model.particle_count else 0.0
        extent = float(np.linalg.norm(x0.max(0) - x0.min(0))) if x0.size else 0.0
        # energy scale of the acceptance tolerance: lifting the whole mass by its extent
        self._energy_scale = mass * float(np.linalg.norm(model.gravity)) * extent
        n = model.particle_count
        d = model.device
        self._n_pad = -(-max(n, 1) // K.REDUCE_BLOCK) * K.REDUCE_BLOCK
        with wp.ScopedDevice(d):
            self.dv = wp.zeros(n, dtype=wp.vec3)
            self.r = wp.zeros(n, dtype=wp.vec3)
            self.p = wp.zeros(n, dtype=wp.vec3)
            self.q = wp.zeros(n, dtype=wp.vec3)
            self.pinv = wp.zeros(n, dtype=wp.mat33)
            self.rz = wp.zeros(self.cg_iterations + 1, dtype=wp.float32)
            self.pq = wp.zeros(self.cg_iterations, dtype=wp.float32)
            self.b = wp.zeros(n, dtype=wp.vec3)
            self.delta = wp.zeros(n, dtype=wp.vec3)  # the CG unknown: this iteration's dv
            self.xg = wp.zeros(n, dtype=wp.vec3)  # Newton point x0 + h (v0 + dv)
            self.vg = wp.zeros(n, dtype=wp.vec3)
            self.con_n = wp.zeros(n, dtype=wp.vec3)  # contact normal (0: none)
            self.con_g = wp.zeros(n, dtype=wp.vec3)  # (mode, gap [m], friction)
            self._pq_scratch = wp.zeros(1, dtype=wp.float32)
            self.phi = wp.zeros(K.LINE_SEARCH_COUNT, dtype=wp.float64)
            self._e = wp.zeros(1, dtype=wp.float64)
            # CPU: keep each spring end's Hessian block (16 B) instead of rebuilding it from
            # x in every iteration; CUDA rebuilds it (arithmetic is cheaper than bandwidth)
            self.store_hess = (not d.is_cuda) if store_hessian is None else bool(store_hessian)
            entries = self.springs.codes.shape[0] if self.store_hess else 0
            self.hess = wp.zeros(max(entries, 1), dtype=wp.vec4)

    def step(self, state_in, state_out, dt: float, *, substep: int = 0) -> None:
        m = self.model
        n = m.particle_count
        if n == 0:
            wp.copy(state_out.time, state_in.time)
            return
        if self.adaptive:
            self._controlled_step(state_in, state_out, float(dt), int(substep))
        else:
            self._step_once(state_in, state_out, float(dt), int(substep))
        state_out.forces_valid = False
        _carry(state_in, state_out)

    @property
    def graph_capturable(self) -> bool:
        """False with energy-checked steps: they read the energy back every step."""
        return not self.adaptive

    def _step_once(self, state_in, state_out, h: float, substep: int) -> None:
        self._replay(self._key(state_in, state_out, h), substep,
                     lambda seq: self._build_step(seq, state_in, state_out, h, substep))

    # -- energy-checked steps (passive models with colliders) ------------------------------
    @staticmethod
    def is_passive(model) -> bool:
        """No source of energy: no controllers (emitters, drivers, animation), no wind, and
        every coupled force besides the springs has an ``energy`` (is conservative)."""
        if model.controllers:
            return False
        if any(w != 0.0 for w in model.wind):
            return False
        springs = find_springs(model)
        return all(f is springs or hasattr(f, "energy") for f in model.forces)

    def energy(self, state) -> float:
        """Kinetic + gravity + elastic (+ other conservative forces') energy of ``state``
        [J], in float64 (synchronizes)."""
        m = self.model
        sp = self.springs
        self._e.zero_()
        wp.launch(K.state_energy, dim=m.particle_count,
                  inputs=[m.particle_mass, wp.vec3(*m.gravity), *sp.kernel_args(),
                          state.particle_x, state.particle_v, state.particle_alive, 0],
                  outputs=[self._e], device=m.device)
        e = float(self._e.numpy()[0])
        for f in self.others:
            e += float(f.energy(m, state))
        return e

    GROW_AFTER = 2  # calm steps (no split) before the controller tries a longer step again

    def _controlled_step(self, state_in, state_out, dt: float, substep: int) -> None:
        """``dt`` as 2^level energy-checked steps, ``level`` remembered between steps (the
        last step's finest accepted split; one level coarser after GROW_AFTER calm steps),
        so a hard phase pays for its rejected tries once, not at every step."""
        level = min(self._level, self.max_halvings)
        k = 1 << level
        self._deepest = level
        src, e = state_in, None
        for j in range(k):
            dst = state_out if j == k - 1 else self._mid_state(self.max_halvings + 1 + j % 2,
                                                               state_in)
            e = self._adaptive_step(src, dst, dt / k, substep, level, e)
            if dst is not state_out:
                _carry(state_in, dst)
            src = dst
        if self._deepest > level:
            self._level, self._calm = self._deepest, 0
        elif level > 0:
            self._calm += 1
            if self._calm >= self.GROW_AFTER:
                self._level, self._calm = level - 1, 0

    def state_dict(self) -> dict:
        """Host state that a resumed run needs to take the same steps (checkpoints)."""
        return {"level": self._level, "calm": self._calm}

    def load_state_dict(self, d: dict) -> None:
        self._level, self._calm = int(d.get("level", 0)), int(d.get("calm", 0))

    def _mid_state(self, depth: int, like):
        while len(self._mids) <= depth:
            self._mids.append(None)
        self._mids[depth] = _scratch_like(self.model, like, self._mids[depth])
        return self._mids[depth]

    def _adaptive_step(self, src, dst, h: float, substep: int, depth: int, e_src):
        """One step of ``h``, accepted when the total energy did not rise (a passive model
        can only lose energy; a rise is the Newton/contact iteration failing at this step
        size); else two steps of ``h / 2`` from ``src`` again, down to ``max_halvings``.
        Returns the energy of ``dst``."""
        if e_src is None:
            e_src = self.energy(src)
        self._step_once(src, dst, h, substep)
        e_dst = self.energy(dst)
        tol = self.energy_rtol * (abs(e_src) + self._energy_scale)
        if e_dst <= e_src + tol or depth >= self.max_halvings:
            self.steps_taken += 1
            if e_dst > e_src + tol:
                self.steps_unresolved += 1
            return e_dst
        self.halvings += 1
        self._deepest = max(self._deepest, depth + 1)
        mid = self._mid_state(depth, src)
        _carry(src, mid)
        e_mid = self._adaptive_step(src, mid, 0.5 * h, substep, depth + 1, e_src)
        return self._adaptive_step(mid, dst, 0.5 * h, substep, depth + 1, e_mid)

    def _build_step(self, seq, state_in, state_out, h: float, substep: int) -> None:
        self._build_head(seq, state_in, h)
        for _ in range(1, self.newton_iterations):
            self._build_iteration(seq, state_in, h)
        self._build_tail(seq, state_in, state_out, h, substep)

    def _build_head(self, seq, state_in, h: float) -> None:
        """The other forces, then the first Newton iteration (the linearized step at x0)."""
        if self.others:
            self._call(seq, lambda: self._eval_others(state_in))
        self._call(seq, self.rz.zero_)
        self._call(seq, self.pq.zero_)
        self._call(seq, self.dv.zero_)
        xs, vs = state_in.particle_x, state_in.particle_v
        self._solve(seq, xs, vs, True, 1 if self.model.colliders_active else 0, state_in, h)
        self._build_line_search(seq, state_in, h, xs, vs, True)

    def _build_iteration(self, seq, state_in, h: float) -> None:
        """A later Newton iteration: take the last update, solve at the new point."""
        m = self.model
        con = [self.con_n, self.con_g]
        line_search = 1 if self.newton_iterations > 1 else 0
        self._launch(seq, K.bw_guess, m.particle_count,
                     [state_in.particle_x, state_in.particle_v, h, self.delta, *con, self.phi,
                      line_search], [self.dv, self.xg, self.vg])
        self._call(seq, self.rz.zero_)
        self._call(seq, self.pq.zero_)
        self._solve(seq, self.xg, self.vg, False, 2 if m.colliders_active else 0, state_in, h)
        self._build_line_search(seq, state_in, h, self.xg, self.vg, False)

    def _build_line_search(self, seq, state_in, h: float, xg, vg, first: bool) -> None:
        if self.newton_iterations == 1:
            return
        m = self.model
        self._call(seq, self.phi.zero_)
        self._launch(seq, K.bw_line_search, self._n_pad,
                     [m.particle_mass, m.particle_inv_mass, m.force_params,
                      *self.springs.kernel_args(), m.particle_count, state_in.particle_f,
                      1 if self.others else 0, state_in.particle_alive, h, xg, vg,
                      self.dv, self.delta, self.con_n, self.con_g, 1 if first else 0],
                     [self.phi], block_dim=K.REDUCE_BLOCK)

    def _build_tail(self, seq, state_in, state_out, h: float, substep: int) -> None:
        """Finish with the last update: x1, v1, the contacts' forces, the guard."""
        m = self.model
        first = self.newton_iterations == 1
        xg, vg = (state_in.particle_x, state_in.particle_v) if first else (self.xg, self.vg)
        contacts = 1 if m.colliders_active else 0
        con = [self.con_n, self.con_g]
        if contacts:
            self._matvec(seq, xg, vg, h, self.delta, 0, 0, self._pq_scratch)  # A delta
        self._launch(seq, K.bw_finish, m.particle_count,
                     [m.particle_inv_mass, m.particle_radius, m.collider_params,
                      self.guard.params, state_in.particle_x, state_in.particle_v, self.dv,
                      self.delta, self.phi, 0 if first else 1, state_in.particle_alive,
                      state_in.time, h, int(substep), contacts, self.b, self.q, *con],
                     [state_out.particle_x, state_out.particle_v, state_out.time])

    def _matvec(self, seq, xg, vg, h, src, k, filtered, pq) -> None:
        m = self.model
        sp = self.springs
        con = [self.con_n, self.con_g]
        if self.store_hess:
            self._launch(seq, K.bw_matvec_stored, self._n_pad,
                         [m.particle_mass, m.particle_inv_mass, m.force_params, sp.base,
                          sp.count, sp.stride, sp.codes, self.hess, m.particle_count, vg, h,
                          src, k, *con, filtered], [self.q, pq], block_dim=K.REDUCE_BLOCK)
        else:
            self._launch(seq, K.bw_matvec, self._n_pad,
                         [m.particle_mass, m.particle_inv_mass, m.force_params,
                          *sp.kernel_args(), m.particle_count, xg, vg, h, src, k, *con,
                          filtered], [self.q, pq], block_dim=K.REDUCE_BLOCK)

    def _solve(self, seq, xg, vg, first: bool, contacts: int, state_in, h: float) -> None:
        """One Newton iteration: the system at (xg, vg), then cg_iterations of filtered
        PCG on delta."""
        m = self.model
        n = m.particle_count
        npad = self._n_pad
        con = [self.con_n, self.con_g]
        self._launch(seq, K.bw_setup, npad,
                     [m.particle_mass, m.particle_inv_mass, m.force_params,
                      *self.springs.kernel_args(), n, m.particle_radius, m.collider_params,
                      state_in.particle_x, state_in.particle_v, state_in.particle_f,
                      1 if self.others else 0, state_in.particle_alive, h, xg, vg, self.dv,
                      1 if first else 0, contacts, 1 if self.store_hess else 0],
                     [self.delta, self.r, self.p, self.pinv, self.rz, self.hess, self.b, *con],
                     block_dim=K.REDUCE_BLOCK)
        filtered = 1 if contacts else 0
        if contacts:
            # the start is not zero: r = S (b - A delta), p = S P r
            self._matvec(seq, xg, vg, h, self.delta, 0, 0, self._pq_scratch)
            self._launch(seq, K.bw_residual, npad, [n, self.pinv, *con, self.b, self.q, 0],
                         [self.r, self.p, self.rz], block_dim=K.REDUCE_BLOCK)
        iters = self.cg_iterations
        for k in range(iters):
            self._matvec(seq, xg, vg, h, self.p, k, filtered, self.pq)
            self._launch(seq, K.bw_update, npad,
                         [n, self.pinv, k, self.rz, self.pq, self.p, *con],
                         [self.q, self.delta, self.r, self.rz], block_dim=K.REDUCE_BLOCK)
            if k + 1 < iters:
                self._launch(seq, K.bw_direction, n, [k, self.rz, self.q], [self.p])

    def residual_history(self) -> np.ndarray:
        """r.z after each CG iteration of the last step (diagnostics; synchronizes)."""
        return self.rz.numpy().copy()


def _factory(name: str, cls, options: tuple[str, ...]):
    """A solver factory that rejects options the solver does not take (ValueError naming
    them: the loader reports it on ``sim.solver``) instead of dropping them silently."""

    def make(model, **kw):
        unknown = sorted(set(kw) - set(options))
        if unknown:
            raise ValueError(f"solver '{name}' takes no option {', '.join(map(repr, unknown))} "
                             f"(its options: {', '.join(options)})")
        return cls(model, **kw)

    return make


SPRINGS_OPTIONS = ("integrator", "auto_substeps", "safety", "serial_cpu")
SPRINGS_IMPLICIT_OPTIONS = ("cg_iterations", "newton_iterations", "store_hessian", "integrator",
                            "adaptive", "max_halvings", "energy_rtol")
register_solver("springs", _factory("springs", SolverSprings, SPRINGS_OPTIONS))
register_solver("springs_implicit",
                _factory("springs_implicit", SolverImplicitSprings, SPRINGS_IMPLICIT_OPTIONS))
