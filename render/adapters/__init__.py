"""Adapters from engine objects to Frame drawables.

The engine describes what exists (a particle group, a cloth, a scene graph); frontends
decide how it looks. Each domain registers a converter for its engine objects with
:func:`drawables_for.register` in a module of this package (``render/adapters/<domain>.py``);
every module here is imported by :func:`load_adapters`, so domains never edit each other's
files. A converter returns a list of drawables (``MeshDrawable``, ``PointSetDrawable``,
``LineSetDrawable``) or a ``SceneGraphRef``, aliasing the state's arrays where it can.
"""

from __future__ import annotations

import importlib
import pkgutil
from functools import singledispatch
from typing import Any


@singledispatch
def drawables_for(obj: Any, model, state, ctx) -> list:
    """Drawables of one engine object at the current ``state``.

    Args:
        obj: The engine object (from the scene's ``visuals``).
        model: The engine model.
        state: The current state (arrays to alias).
        ctx: A :class:`render.scene.DrawContext` (materials, per-object caches).
    """
    raise TypeError(f"no frontend adapter for {type(obj).__name__}; register one with "
                    f"render.adapters.drawables_for.register")


_loaded = False


def load_adapters() -> None:
    global _loaded
    if _loaded:
        return
    for info in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{info.name}")
    _loaded = True
