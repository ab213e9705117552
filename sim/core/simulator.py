"""Frame driver: fixed substeps per frame, CUDA graphs, divergence guard, checkpoints."""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import warp as wp

from .model import Model
from .solver import Solver, SolverParticles


class SimulationDiverged(RuntimeError):
    """Raised when a particle turns NaN/Inf or exceeds the speed limit.

    Attributes:
        frame: Frame being computed (1-based: the frame whose substeps failed).
        substep: Substep within that frame (0-based).
        particle: Lowest particle index that went bad.
        what: "NaN/Inf" or "speed above max_speed".
    """

    def __init__(self, message: str, *, frame: int, substep: int, particle: int, what: str):
        super().__init__(message)
        self.frame, self.substep, self.particle, self.what = frame, substep, particle, what


@wp.kernel
def _guard_reset(flags: wp.array[wp.int64]):
    flags[0] = wp.int64(0x7FFFFFFFFFFFFFFF)


@wp.kernel
def _diagnostics(
    mass: wp.array[float],
    gravity: wp.vec3,
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    alive: wp.array[wp.int32],
    out: wp.array[wp.float64],  # [kinetic, gravity potential, p (3), alive count, L (3)]
):
    i = wp.tid()
    if alive[i] == 0:
        return
    m = mass[i]
    vi = v[i]
    li = wp.cross(x[i], vi) * m  # angular momentum about the origin
    wp.atomic_add(out, 0, wp.float64(0.5 * m * wp.dot(vi, vi)))
    wp.atomic_add(out, 1, wp.float64(-m * wp.dot(gravity, x[i])))
    wp.atomic_add(out, 2, wp.float64(m * vi[0]))
    wp.atomic_add(out, 3, wp.float64(m * vi[1]))
    wp.atomic_add(out, 4, wp.float64(m * vi[2]))
    wp.atomic_add(out, 5, wp.float64(1.0))
    wp.atomic_add(out, 6, wp.float64(li[0]))
    wp.atomic_add(out, 7, wp.float64(li[1]))
    wp.atomic_add(out, 8, wp.float64(li[2]))


@wp.kernel
def _independent_forces(
    mass: wp.array[float],
    gravity: wp.vec3,
    drag_linear: float,
    drag_quadratic: float,
    wind: wp.vec3,
    v: wp.array[wp.vec3],
    alive: wp.array[wp.int32],
    forces: wp.array[wp.vec3],  # in: coupled forces; out: total (0 on kinematic / dead)
):
    i = wp.tid()
    m = mass[i]
    if alive[i] == 0 or m == 0.0:
        forces[i] = wp.vec3(0.0)
        return
    rel = v[i] - wind
    forces[i] = forces[i] + gravity * m - rel * (drag_linear + drag_quadratic * wp.length(rel))


def energy_term(force) -> str:
    """Column name of a coupled force's potential in the diagnostics: its ``energy_term``
    attribute, else its class name in snake case (``LennardJones`` -> ``lennard_jones``)."""
    term = getattr(force, "energy_term", None)
    if term:
        return str(term)
    name = type(force).__name__
    return "".join(("_" + c.lower()) if c.isupper() and k else c.lower()
                   for k, c in enumerate(name))


class Simulator:
    """Advances a model frame by frame with ``substeps`` solver steps per frame.

    On CUDA the substeps of a frame are captured once as a CUDA graph and replayed; on the
    CPU they are plain launches. The divergence guard is checked after every frame (one
    8-byte copy); a bad frame raises :class:`SimulationDiverged`. :attr:`frame` then still
    counts the frames completed, while :attr:`state` holds the failed frame's result (it is
    not rolled back: keeping a copy of every frame would cost a full state copy per frame);
    everything written before the failure is valid.

    Args:
        model: The finalized model.
        solver: A solver for ``model`` (default: semi-implicit Euler particles).
        fps: Frames per second of the shot.
        substeps: Solver steps per frame (dt = 1 / (fps * substeps)).
        use_graph: Capture CUDA graphs (default: on when the device is CUDA).

    Examples:
        >>> import sim
        >>> b = sim.ModelBuilder()
        >>> _ = b.add_particle((0.0, 1.0, 0.0))
        >>> s = sim.Simulator(b.finalize("cpu"), fps=30, substeps=4)
        >>> s.step_frame()
        >>> s.frame
        1
    """

    def __init__(
        self,
        model: Model,
        solver: Solver | None = None,
        *,
        fps: float = 30.0,
        substeps: int = 4,
        use_graph: bool | None = None,
    ) -> None:
        if fps <= 0 or substeps < 1:
            raise ValueError("fps must be > 0 and substeps >= 1")
        self.model = model
        self.solver = solver if solver is not None else SolverParticles(model)
        self.fps = float(fps)
        self.substeps = int(substeps)
        self.frame_dt = 1.0 / self.fps
        self.dt = self.frame_dt / self.substeps
        self.state = model.state()
        self._next = model.state(share_with=self.state)
        self.frame = 0
        self.steps_taken = 0  # solver steps executed by this object (resume tests count it)
        self.callbacks: list[Callable[[Simulator], None]] = []
        # a solver that reads back from the device inside a step (the energy-checked
        # implicit step) cannot be captured: it says so with graph_capturable = False
        capturable = bool(getattr(self.solver, "graph_capturable", True))
        if use_graph and not capturable:
            raise ValueError(f"use_graph: {type(self.solver).__name__} synchronizes inside "
                             "its steps (energy-checked steps) and cannot be captured as a "
                             "CUDA graph; pass adaptive=False to the solver to capture it")
        self.use_graph = (model.device.is_cuda and capturable) if use_graph is None \
            else bool(use_graph)
        self._graphs: dict[int, object] = {}
        self._diag = wp.zeros(9, dtype=wp.float64, device=model.device)
        self._forces_out: wp.array | None = None  # particle_forces() scratch, on first use

    # -- stepping ----------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time at the current frame [s] (host arithmetic, no sync)."""
        return self.frame * self.frame_dt

    def _substeps(self) -> None:
        wp.launch(_guard_reset, dim=1, inputs=[self.solver.guard.flags], device=self.model.device)
        for k in range(self.substeps):
            self.solver.step(self.state, self._next, self.dt, substep=k)
            self.state, self._next = self._next, self.state

    def step_frame(self) -> None:
        """Advance one frame; raises :class:`SimulationDiverged` if the guard fires."""
        model = self.model
        for c in model.controllers:
            c.pre_frame(model, self.state, self.time, self.frame_dt)
        if self.use_graph:
            # graphs bake buffer pointers: with an odd substep count the buffers alternate,
            # so keep one graph per parity of the buffer that holds the current state
            key = id(self.state.particle_x)
            graph = self._graphs.get(key)
            if graph is None:
                with wp.ScopedCapture(device=model.device) as cap:
                    self._substeps()
                self._graphs[key] = cap.graph
                # capture does not run the work: restore the pre-frame buffer order
                if self.substeps % 2 == 1:
                    self.state, self._next = self._next, self.state
                wp.capture_launch(cap.graph)
                if self.substeps % 2 == 1:
                    self.state, self._next = self._next, self.state
            else:
                wp.capture_launch(graph)
                if self.substeps % 2 == 1:
                    self.state, self._next = self._next, self.state
        else:
            self._substeps()
        self.steps_taken += self.substeps
        problem = self.solver.guard.read()
        if problem is not None:
            # the frame's result is bad; the previous frame is no longer in the buffers,
            # so report and stop (outputs written so far are valid)
            self._raise_diverged(*problem)
        self.frame += 1
        for c in model.controllers:
            post = getattr(c, "post_frame", None)
            if post is not None:
                post(model, self.state, self.time)
        self.state.forces_valid = self.state.forces_valid and not model.controllers
        for cb in self.callbacks:
            cb(self)

    def run(self, frames: int) -> None:
        for _ in range(frames):
            self.step_frame()

    def _raise_diverged(self, substep: int, particle: int, what: str) -> None:
        frame = self.frame + 1
        msg = (f"simulation diverged at frame {frame}, substep {substep} "
               f"(particle {particle}): {what}. dt = {self.dt:.3g} s")
        bound = self.model.stable_dt()
        if bound is not None:
            need = math.ceil(self.frame_dt / (0.9 * bound))
            msg += (f"; the stiffest force is stable for dt < {bound:.3g} s (explicit bound), "
                    f"so raise [sim].substeps to at least {need} or pick a solver stable at "
                    f"large steps")
        else:
            msg += "; reduce dt (raise [sim].substeps) or soften the strongest force"
        if what.startswith("speed"):
            msg += f" (max_speed = {self.model.max_speed:g} m/s)"
        raise SimulationDiverged(msg, frame=frame, substep=substep, particle=particle, what=what)

    # -- diagnostics -------------------------------------------------------------------
    def diagnostics(self) -> dict[str, float]:
        """Energies [J], momenta and the live particle count of the current frame.

        Keys: ``kinetic``, ``potential`` (the sum of the terms), ``energy``, one
        ``potential_<term>`` per potential (``gravity`` for uniform gravity, then one per
        coupled force with an ``energy`` method, named by :func:`energy_term`: ``spring``,
        ``trap``, ``gravitation``, ``coulomb``, ``lennard_jones``, ...; forces of one kind
        are summed), linear momentum ``momentum_x/y/z`` [kg m/s] and angular momentum about
        the origin ``angular_momentum_x/y/z`` [kg m^2/s] of the live particles.
        """
        m = self.model
        self._diag.zero_()
        if m.particle_count:
            wp.launch(_diagnostics, dim=m.particle_count,
                      inputs=[m.particle_mass, wp.vec3(*m.gravity), self.state.particle_x,
                              self.state.particle_v, self.state.particle_alive],
                      outputs=[self._diag], device=m.device)
        ke, pe, px, py, pz, count, lx, ly, lz = (float(x) for x in self._diag.numpy())
        terms = {"potential_gravity": pe}
        for f in m.forces:
            energy = getattr(f, "energy", None)
            if energy is not None:
                key = f"potential_{energy_term(f)}"
                terms[key] = terms.get(key, 0.0) + float(energy(m, self.state))
        pe = sum(terms.values())
        return {"frame": self.frame, "time": self.time, "kinetic": ke, "potential": pe,
                "energy": ke + pe, **terms, "momentum_x": px, "momentum_y": py,
                "momentum_z": pz, "angular_momentum_x": lx, "angular_momentum_y": ly,
                "angular_momentum_z": lz, "particles": int(count)}

    def particle_forces(self) -> wp.array:
        """Total force [N] on every particle at the current state: the coupled forces plus
        gravity and drag (colliders act by impulses and are not included); 0 on kinematic
        and dead particles. A (particle_count,) ``wp.vec3`` scratch array, overwritten by
        the next call (no host sync)."""
        m = self.model
        out = self._forces_out
        if out is None:
            out = self._forces_out = wp.zeros(m.particle_count, dtype=wp.vec3, device=m.device)
        out.zero_()
        for f in m.forces:
            f.apply(m, self.state, out)
        if m.particle_count:
            wp.launch(_independent_forces, dim=m.particle_count,
                      inputs=[m.particle_mass, wp.vec3(*m.gravity), float(m.drag_linear),
                              float(m.drag_quadratic), wp.vec3(*m.wind), self.state.particle_v,
                              self.state.particle_alive], outputs=[out], device=m.device)
        return out

    # -- checkpoints -------------------------------------------------------------------
    def save_checkpoint(self, path: str | os.PathLike, *, meta: dict | None = None) -> Path:
        """Write the full state atomically (temp file in the same folder, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = {f"state/{k}": v for k, v in self.state.to_numpy().items()}
        ctl = {}
        for i, c in enumerate(self.model.controllers):
            sd = getattr(c, "state_dict", None)
            if sd is not None:
                ctl[str(i)] = sd()
        solver_sd = getattr(self.solver, "state_dict", None)
        info = {"frame": self.frame, "fps": self.fps, "substeps": self.substeps,
                "forces_valid": self.state.forces_valid, "controllers": ctl,
                "solver": solver_sd() if solver_sd is not None else {},
                "particle_count": self.model.particle_count, "meta": meta or {}}
        data["info"] = np.frombuffer(json.dumps(info).encode(), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez(buf, **data)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(buf.getvalue())
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    def load_checkpoint(self, path: str | os.PathLike) -> dict:
        """Restore a checkpoint written by :meth:`save_checkpoint`; returns its info."""
        path = Path(path)
        try:
            with np.load(path) as z:
                info = json.loads(bytes(z["info"]).decode())
                arrays = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise ValueError(f"{path}: not a Kinema checkpoint ({exc})") from exc
        if info["particle_count"] != self.model.particle_count:
            raise ValueError(f"{path}: checkpoint has {info['particle_count']} particles, "
                             f"the scene has {self.model.particle_count}")
        if info["substeps"] != self.substeps or abs(info["fps"] - self.fps) > 1e-9:
            raise ValueError(f"{path}: checkpoint was written with fps={info['fps']}, "
                             f"substeps={info['substeps']}; the scene has fps={self.fps}, "
                             f"substeps={self.substeps}")
        try:
            self.state.load_numpy(arrays, forces_valid=bool(info["forces_valid"]))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path}: checkpoint does not match the scene's state: {exc}") from exc
        for i, c in enumerate(self.model.controllers):
            d = info["controllers"].get(str(i))
            if d is not None:
                c.load_state_dict(d)
        if info.get("solver") and hasattr(self.solver, "load_state_dict"):
            self.solver.load_state_dict(info["solver"])
        self.frame = int(info["frame"])
        return info
