"""Simulation state: the per-step, double-buffered part of a simulation."""

from __future__ import annotations

import numpy as np
import warp as wp


class State:
    """Time-varying particle data, one instance per buffer (solvers read one, write another).

    A ``State`` is a plain bag of device arrays. Solvers never keep references to it between
    steps, so two states can be swapped by tuple assignment::

        state_0, state_1 = state_1, state_0

    Attributes:
        particle_x: Positions [m], shape (particle_count,), ``wp.vec3``.
        particle_v: Velocities [m/s], shape (particle_count,), ``wp.vec3``.
        particle_f: Accumulated coupled forces [N], shape (particle_count,), ``wp.vec3``.
            Written by force objects (springs, pairs, ...) before integration.
        particle_alive: 1 where the particle slot is live, 0 where it is free,
            shape (particle_count,), ``wp.int32``. Dead particles are neither integrated
            nor drawn; emitters recycle their slots.
        particle_age: Time since birth [s], shape (particle_count,), ``wp.float32``.
        particle_color: Linear RGB color, shape (particle_count,), ``wp.vec3``. Starts as the
            model's colors; emitters animate it over a particle's life.
        time: Simulated time at this state [s], shape (1,), ``wp.float64``. On the device so a
            captured CUDA graph of substeps advances it without a host round trip.
        forces_valid: Host flag, True when ``particle_f`` holds the coupled forces at
            ``particle_x`` (velocity Verlet reuses them instead of evaluating twice).
        extra: Arrays owned by components that must be double-buffered or checkpointed
            with the state (keys chosen by the component, values ``wp.array``).
    """

    ARRAY_FIELDS = (
        "particle_x",
        "particle_v",
        "particle_f",
        "particle_alive",
        "particle_age",
        "particle_color",
        "time",
    )

    def __init__(self) -> None:
        self.particle_x: wp.array | None = None
        self.particle_v: wp.array | None = None
        self.particle_f: wp.array | None = None
        self.particle_alive: wp.array | None = None
        self.particle_age: wp.array | None = None
        self.particle_color: wp.array | None = None
        self.time: wp.array | None = None
        self.forces_valid: bool = False
        self.extra: dict[str, wp.array] = {}

    @property
    def particle_count(self) -> int:
        return 0 if self.particle_x is None else self.particle_x.shape[0]

    def arrays(self) -> dict[str, wp.array]:
        """All device arrays of this state by name (core fields, then ``extra.<key>``)."""
        out = {name: getattr(self, name) for name in self.ARRAY_FIELDS}
        out.update({f"extra.{k}": v for k, v in self.extra.items()})
        return {k: v for k, v in out.items() if v is not None}

    def assign(self, other: State) -> None:
        """Copy every array of ``other`` into this state (same shapes, no reallocation)."""
        src = other.arrays()
        for name, dst in self.arrays().items():
            wp.copy(dst, src[name])
        self.forces_valid = other.forces_valid

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Host copies of all arrays (checkpoints and tests; synchronizes the device)."""
        return {k: v.numpy().copy() for k, v in self.arrays().items()}

    def load_numpy(self, data: dict[str, np.ndarray], *, forces_valid: bool = False) -> None:
        """Overwrite the arrays in place from host data written by :meth:`to_numpy`."""
        for name, dst in self.arrays().items():
            if name not in data:
                raise KeyError(f"state data has no array '{name}'")
            src = np.asarray(data[name])
            if src.shape[0] != dst.shape[0]:
                raise ValueError(f"state array '{name}': {src.shape[0]} rows, expected {dst.shape[0]}")
            dst.assign(wp.array(src, dtype=dst.dtype, device=dst.device))
        self.forces_valid = forces_valid

    def time_value(self) -> float:
        """Simulated time as a host float (synchronizes the device)."""
        return float(self.time.numpy()[0])
