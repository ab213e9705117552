"""Adapters of the spring-mass domain: cloth / lattice / wave surfaces as deforming meshes
whose points alias ``state.particle_x`` and whose smooth normals come from the engine's
normals module every frame; ropes and chains as line sets plus their particles."""

from __future__ import annotations

import numpy as np
import warp as wp

from sim.springs.normals import VertexNormals
from sim.springs.visuals import SpringLines, SpringMesh

from ..frame import LineSetDrawable, MeshDrawable, MeshMotion, PointSetDrawable
from . import drawables_for


def _mesh_cache(obj: SpringMesh, model, ctx) -> dict:
    key = f"springs.mesh.{obj.name}.{obj.start}"
    entry = ctx.cache.get(key)
    if entry is None:
        d = model.device
        vn = VertexNormals(obj.indices, obj.count, device=d)
        entry = {
            "normals_op": vn,
            "normals": vn.allocate(),
            "indices": wp.array(np.ascontiguousarray(obj.indices, np.int32).reshape(-1),
                                dtype=wp.int32, device=d),
            "uvs": None if obj.uvs is None else wp.array(obj.uvs, dtype=wp.vec2, device=d),
        }
        ctx.cache[key] = entry
    return entry


@drawables_for.register
def _(obj: SpringMesh, model, state, ctx) -> list:
    c = _mesh_cache(obj, model, ctx)
    points = state.particle_x[obj.start:obj.start + obj.count]  # a view: no copy
    c["normals_op"].compute(points, c["normals"])
    return [MeshDrawable(name=obj.name, points=points, indices=c["indices"],
                         normals=c["normals"], uvs=c["uvs"],
                         colors=state.particle_color[obj.start:obj.start + obj.count],
                         material=obj.material or "default", deforming=True,
                         motion=MeshMotion(velocities=state.particle_v[obj.start:obj.start
                                                                       + obj.count]))]


@drawables_for.register
def _(obj: SpringLines, model, state, ctx) -> list:
    key = f"springs.lines.{obj.name}.{obj.start}"
    idx = ctx.cache.get(key)
    if idx is None:
        idx = wp.array(np.ascontiguousarray(obj.segments, np.int32).reshape(-1), dtype=wp.int32,
                       device=model.device)
        ctx.cache[key] = idx
    end = obj.start + obj.count
    out: list = [LineSetDrawable(name=obj.name, points=state.particle_x[obj.start:end],
                                 indices=idx, color=obj.color, width=obj.width)]
    if obj.draw_particles:
        out.append(PointSetDrawable(
            name=f"{obj.name}_particles", positions=state.particle_x, radii=model.particle_radius,
            colors=state.particle_color, alive=state.particle_alive, velocities=state.particle_v,
            material=obj.material or "particles", start=obj.start, count=obj.count))
    return out
