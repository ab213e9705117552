"""Adapters of the particle core: particle groups as point sets."""

from __future__ import annotations

import numpy as np

from sim.core.visuals import ColliderVisual, ParticleGroup

from ..frame import PointSetDrawable
from . import drawables_for


@drawables_for.register
def _(obj: ParticleGroup, model, state, ctx) -> list:
    return [
        PointSetDrawable(
            name=obj.name,
            positions=state.particle_x,
            radii=model.particle_radius,
            colors=state.particle_color,
            alive=state.particle_alive,
            velocities=state.particle_v,
            attributes={"age": state.particle_age, **{
                k: model.attributes[k] for k in obj.attributes if k in model.attributes}},
            material=obj.material or "particles",
            start=obj.start,
            count=obj.count,
        )
    ]


GROUND_SIZE = 100.0  # [m] edge of the drawn ground square (the collider is infinite)


def collider_mesh(obj: ColliderVisual):
    """The primitive mesh (host arrays) of a collider, in world space."""
    from .. import primitives as P

    if obj.type == "ground":
        return P.plane(GROUND_SIZE, subdivisions=16, y=float(obj.height))
    if obj.type == "sphere":
        m = np.eye(4)
        m[:3, 3] = obj.center
        return P.sphere(float(obj.radius), segments=48, rings=24).transformed(m)
    if obj.type == "box":
        return P.box(obj.lower, obj.upper)
    raise ValueError(f"collider {obj.name}: unknown type {obj.type!r} (ground, sphere, box)")


@drawables_for.register
def _(obj: ColliderVisual, model, state, ctx) -> list:
    # static: built and uploaded once per shot, then reused every frame
    key = f"collider_mesh:{obj.name}"
    cache = ctx.cache if ctx is not None else {}
    if key not in cache:
        from ..primitives import mesh_drawable

        cache[key] = mesh_drawable(obj.name, collider_mesh(obj), device=model.device,
                                   material=obj.material or "default")
    return [cache[key]]
