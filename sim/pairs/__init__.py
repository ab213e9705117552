"""Kinema engine: pair forces (gravitation, Coulomb, Lennard-Jones, screened Coulomb, user
``@wp.func`` laws), their evaluation methods (all-pairs oracle, shared-memory tiles,
hash-grid cutoff, Barnes-Hut tree), the harmonic trap, initial-condition samplers, and the
engine's one neighbour-query module (:class:`NeighborGrid`). Public names are in __all__.
"""

from .forces import (
    PAIR_METHODS,
    Coulomb,
    CustomPairForce,
    Gravitation,
    HarmonicTrap,
    LennardJones,
    PairForce,
    ScreenedCoulomb,
)
from .laws import PairLaw
from .neighbors import NeighborGrid
from .samplers import plummer_sphere, virial_ratio
from .tree import BarnesHutTree

__all__: list[str] = [
    "NeighborGrid",
    "PairLaw",
    "PairForce",
    "Gravitation",
    "Coulomb",
    "LennardJones",
    "ScreenedCoulomb",
    "CustomPairForce",
    "HarmonicTrap",
    "BarnesHutTree",
    "PAIR_METHODS",
    "plummer_sphere",
    "virial_ratio",
]
