"""Adapters of procedural animation: emitters as point sets (size, opacity, stable ids),
terrain as a mesh, the scene graph as instanced prototype meshes plus a SceneGraphRef
(hierarchy and symbol table for USD), the car's path as a line set, and lights that
follow nodes as posed copies of the look's lights (``Light`` objects, which replace the
same-named light in that one Frame's list)."""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from sim.procedural.boids import BirdsVisual
from sim.procedural.emitters import Emitter
from sim.procedural.scenegraph import SceneGraph
from sim.procedural.schema import PathVisual
from sim.procedural.terrain import Terrain

from .. import primitives
from ..frame import LightKind, LineSetDrawable, MeshMotion, PointSetDrawable, SceneGraphRef
from . import drawables_for

# unit prototypes of the symbol table: the graph's scale gives them their size
_SHAPES = {
    "cylinder": lambda: primitives.cylinder(1.0, 1.0, segments=16),
    "cube": lambda: primitives.cube(1.0),
    "sphere": lambda: primitives.sphere(1.0, segments=16, rings=8),
    "cone": lambda: primitives.cone(1.0, 1.0, segments=16),
}


@drawables_for.register
def _(obj: Emitter, model, state, ctx) -> list:
    ex = state.extra
    return [PointSetDrawable(
        name=obj.name,
        positions=state.particle_x,
        radii=ex["particle_size"],
        colors=state.particle_color,
        opacity=ex["particle_opacity"],
        alive=state.particle_alive,
        ids=ex["particle_id"],
        velocities=state.particle_v,
        attributes={"age": state.particle_age, "lifetime": ex["particle_lifetime"]},
        material=getattr(obj, "material", None) or "particles",
        start=obj.start,
        count=obj.capacity,
    )]


@drawables_for.register
def _(obj: BirdsVisual, model, state, ctx) -> list:
    key = f"procedural.birds.{id(obj)}"
    mesh = ctx.cache.get(key)
    if mesh is None:
        mesh = primitives.mesh_drawable(obj.name, primitives.cone(1.0, 1.0, segments=6),
                                        device=model.device, material=obj.material or "default")
        mesh.instances = wp.zeros(obj.flock.count, dtype=wp.mat44, device=model.device)
        ctx.cache[key] = mesh
        ctx.cache[key + ".prev"] = [wp.zeros_like(mesh.instances), None]
    # motion blur: the matrices of the last frame drawn, when it was one interval ago
    prev = ctx.cache[key + ".prev"]
    blur = getattr(ctx.shot, "settings", None) is not None and ctx.shot.settings.motion_blur
    if blur:
        wp.copy(prev[0], mesh.instances)  # the last frame's, before this frame's update
    obj.matrices(model, state, mesh.instances)
    t, dt = ctx.shot.simulator.time, 1.0 / ctx.shot.fps
    mesh.motion = None
    if blur and prev[1] is not None and abs(t - prev[1] - dt) <= 1e-6 * max(1.0, abs(t)):
        mesh.motion = MeshMotion(instances_prev=prev[0], dt=dt)
    prev[1] = t
    return [mesh]


@drawables_for.register
def _(obj: Terrain, model, state, ctx) -> list:
    key = f"procedural.terrain.{id(obj)}"
    mesh = ctx.cache.get(key)
    if mesh is None:
        pts, idx, nrm = obj.mesh(device=model.device)
        uv = np.zeros((len(pts), 2), np.float32)
        data = primitives.MeshData(pts, nrm.astype(np.float32), uv, idx)
        mesh = primitives.mesh_drawable(obj.name, data, device=model.device,
                                        material=obj.material or "default")
        ctx.cache[key] = mesh
    return [mesh]


@drawables_for.register
def _(obj: PathVisual, model, state, ctx) -> list:
    key = f"procedural.path.{id(obj)}"
    lines = ctx.cache.get(key)
    if lines is None:
        s = np.linspace(0.0, obj.path.length, 257 if obj.path.closed else 256)
        pts = obj.path.position(s).astype(np.float32) + np.array([0, 0.03, 0], np.float32)
        idx = np.stack([np.arange(len(pts) - 1), np.arange(1, len(pts))], 1).ravel()
        lines = LineSetDrawable(obj.name, wp.array(pts, dtype=wp.vec3, device=model.device),
                                wp.array(idx.astype(np.int32), dtype=wp.int32, device=model.device),
                                color=obj.color)
        ctx.cache[key] = lines
    return [lines]


def _prototype_meshes(g: SceneGraph, device, ctx) -> list:
    key = f"procedural.protos.{id(g)}"
    meshes = ctx.cache.get(key)
    if meshes is None:
        meshes = []
        for k, p in enumerate(g.prototypes):
            if p.shape == "mesh":
                data = primitives.MeshData(np.asarray(p.points, np.float32),
                                           np.zeros_like(np.asarray(p.points, np.float32)),
                                           np.zeros((len(p.points), 2), np.float32),
                                           np.asarray(p.indices, np.int32).ravel())
                m = primitives.mesh_drawable(p.name, data, device=device, with_normals=False,
                                             material=p.material or "default")
            else:
                m = primitives.mesh_drawable(p.name, _SHAPES[p.shape](), device=device,
                                             material=p.material or "default")
            m.instances = g.instance_world[k]  # aliases the graph's device array
            meshes.append(m)
        ctx.cache[key] = meshes
    return meshes


def _followed_lights(g: SceneGraph, ctx) -> list:
    """New ``Light`` objects for the lights named by nodes: each takes its node's world
    position and -z direction. The look's lights (shared by every Frame of the shot) are
    never touched; the loader puts the returned lights into this Frame's own list."""
    if not g.lights:
        return []
    out = []
    for light in ctx.shot.look.lights:
        node = g.lights.get(light.name)
        if node is None:
            continue
        w = g.world_of(node)
        kw = {"position": tuple(float(v) for v in w[:3, 3])}
        if light.kind in (LightKind.DIRECTIONAL, LightKind.SPOT):
            d = -w[:3, 2]
            kw["direction"] = tuple(float(v) for v in d / np.linalg.norm(d))
        out.append(dataclasses.replace(light, **kw))
    return out


class WorldMatrices:
    """``SceneGraphRef.world`` as a device snapshot: the (N, 4, 4) world matrices are
    copied device to device when the Frame is made (a launch, no host sync; the Frame owns
    the copy, so later steps never show through it) and read to the host only when a
    consumer converts it (``np.asarray``, the USD writer), once. Renderers that draw the
    instanced prototype meshes never touch it."""

    def __init__(self, matrices: wp.array) -> None:
        self.device_array = matrices
        self.shape = (matrices.shape[0], 4, 4)
        self._host: np.ndarray | None = None

    def __len__(self) -> int:
        return self.shape[0]

    def numpy(self) -> np.ndarray:
        if self._host is None:
            self._host = self.device_array.numpy().reshape(self.shape)
        return self._host

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = self.numpy()
        if dtype is not None and np.dtype(dtype) != a.dtype:
            return a.astype(dtype)
        return a.copy() if copy else a


def _world_snapshot(g: SceneGraph, ctx) -> WorldMatrices:
    """One device copy of the graph's world matrices per graph update (a static graph is
    copied once; an animated one once per frame)."""
    key = f"procedural.world.{id(g)}"
    hit = ctx.cache.get(key)
    if hit is None or hit[0] != g.version:
        hit = (g.version, WorldMatrices(wp.clone(g.world_wp)))
        ctx.cache[key] = hit
    return hit[1]


def _instance_motion(g: SceneGraph, meshes: list, ctx) -> None:
    """Motion blur: the instance matrices one frame interval before the frame, evaluated
    by the graph itself (its channels are functions of time), on the prototypes that move;
    none without motion blur (the two extra graph updates are skipped)."""
    settings = getattr(ctx.shot, "settings", None)
    if settings is None or not settings.motion_blur or not (g.channels or g.drivers):
        for m in meshes:
            m.motion = None
        return
    key = f"procedural.prev.{id(g)}"
    prev = ctx.cache.get(key)
    if prev is None:
        prev = ([wp.zeros_like(a) for a in g.instance_world], g.moving_prototypes())
        ctx.cache[key] = prev
    dt = 1.0 / ctx.shot.fps
    g.instance_world_at(g.time - dt, prev[0])
    for m, buf, moves in zip(meshes, prev[0], prev[1], strict=True):
        m.motion = MeshMotion(instances_prev=buf, dt=dt) if moves else None


@drawables_for.register
def _(obj: SceneGraph, model, state, ctx) -> list:
    meshes = _prototype_meshes(obj, model.device, ctx)
    _instance_motion(obj, meshes, ctx)
    ref = SceneGraphRef(
        names=list(obj.names),
        parents=obj.parent_np,
        translate=obj.translate.astype(np.float32),
        orient=obj.orient.astype(np.float32),
        scale=obj.scale.astype(np.float32),
        prototype=obj.prototype_np,
        prototypes=meshes,
        world=_world_snapshot(obj, ctx),
        animated=obj.animated,
    )
    return [ref, *[m for m in meshes if m.instances is not None and m.instances.shape[0] > 0],
            *_followed_lights(obj, ctx)]
