"""Kinema engine: everything that computes motion, in Warp kernels.

``import sim`` never imports the frontend (render, pxr, moderngl, pyvista).

Examples:
    >>> import sim
    >>> b = sim.ModelBuilder()
    >>> _ = b.add_particle((0.0, 2.0, 0.0), vel=(1.0, 0.0, 0.0))
    >>> s = sim.Simulator(b.finalize("cpu"), fps=30, substeps=4)
    >>> s.run(3)
    >>> round(s.time, 4)
    0.1
"""

import warp as wp

from . import core, pairs, procedural, springs
from .core import *  # noqa: F403
from .pairs import *  # noqa: F403
from .procedural import *  # noqa: F403
from .springs import *  # noqa: F403

__version__ = "0.1.0"

__all__ = [*core.__all__, *pairs.__all__, *springs.__all__, *procedural.__all__, "init"]


def init(*, quiet: bool = True) -> None:
    """Initialize Warp once (idempotent); without the banner and per-module logs by default."""
    if quiet:
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    wp.init()
