"""Procedural animation: particle emitters, boids, L-systems, fractal terrain, and a
scene graph of T.R.S nodes with keyframed and procedural channels (see docs/procedural.md).
"""

from . import schema as _schema  # noqa: F401  (registers the procedural scene sections)
from .animation import CarRig, Channel, CurvePath, LookAt, slerp
from .boids import Boids, BoidsConfig, order_parameter
from .emitters import Emitter, EmitterConfig, PoolOverflowWarning
from .lsystem import Leaf, LSystem, Segment, add_to_graph, turtle
from .scenegraph import (
    CameraNode,
    Prototype,
    SceneGraph,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_mul,
    quat_to_matrix,
    random_tree,
    trs_matrix,
)
from .terrain import HeightFieldCollider, Terrain, diamond_square, fbm, power_spectrum_slope

__all__ = [
    "Boids",
    "BoidsConfig",
    "CameraNode",
    "CarRig",
    "Channel",
    "CurvePath",
    "Emitter",
    "EmitterConfig",
    "HeightFieldCollider",
    "LSystem",
    "Leaf",
    "LookAt",
    "PoolOverflowWarning",
    "Prototype",
    "SceneGraph",
    "Segment",
    "Terrain",
    "add_to_graph",
    "diamond_square",
    "fbm",
    "order_parameter",
    "power_spectrum_slope",
    "quat_from_axis_angle",
    "quat_from_matrix",
    "quat_mul",
    "quat_to_matrix",
    "random_tree",
    "slerp",
    "trs_matrix",
    "turtle",
]
