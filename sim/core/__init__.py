"""Particle engine core: Model / State / Solver / Simulator."""

from . import schema as _schema  # noqa: F401  (registers the core scene sections)
from .model import (
    BoxCollider,
    Controller,
    Force,
    GroundCollider,
    Model,
    ModelBuilder,
    SphereCollider,
)
from .simulator import SimulationDiverged, Simulator
from .solver import (
    DivergenceGuard,
    Integrator,
    Solver,
    SolverParticles,
    make_solver,
    register_solver,
    solver_names,
)
from .state import State
from .visuals import ColliderVisual, ParticleGroup

__all__ = [
    "BoxCollider",
    "ColliderVisual",
    "Controller",
    "DivergenceGuard",
    "Force",
    "GroundCollider",
    "Integrator",
    "Model",
    "ModelBuilder",
    "ParticleGroup",
    "SimulationDiverged",
    "Simulator",
    "Solver",
    "SolverParticles",
    "SphereCollider",
    "State",
    "make_solver",
    "register_solver",
    "solver_names",
]
