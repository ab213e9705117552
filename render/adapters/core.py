"""Adapters of the particle core: particle groups as point sets."""

from __future__ import annotations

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


@drawables_for.register
def _(obj: ColliderVisual, model, state, ctx) -> list:
    # Collider shapes become meshes once the primitive meshes exist (rasterizer issue);
    # until then colliders act but are not drawn.
    return []
