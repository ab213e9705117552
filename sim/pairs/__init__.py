"""Kinema engine: pair forces (gravitation, Coulomb, Lennard-Jones, user pair laws) and the
engine's one neighbour-query module (:class:`NeighborGrid`). Public names are in __all__."""

from .neighbors import NeighborGrid

__all__: list[str] = ["NeighborGrid"]
