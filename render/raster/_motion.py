"""Motion blur of meshes by accumulation (``[render] motion_blur``, ``motion_samples``).

A mesh with a :class:`render.frame.MeshMotion` (per-vertex velocities, or the previous
frame's instance matrices) is drawn at the ``motion_samples`` sub-frame times of
:meth:`render.frame.RenderSettings.motion_times` (stratified over the open shutter, centred
on the frame time) and the images are averaged. Static meshes are drawn once, by the
regular opaque pass, before this one; each sub-frame draws only the moving meshes into a
framebuffer of their own (the regular pipeline, or the multisample pass under
``antialias = "msaa"``) whose colour starts as the static image, and
:func:`accumulate_subframe` keeps, per sample, the moving surface where it lies in front
of the static one (the ``less`` z-buffer between the two passes) or else the static
colour. The depth left for lines, particles and blended surfaces is the nearest over the
static pass and every sub-frame. Shadow maps stay at the frame time; blended meshes are
not blurred (drawn at the frame time by the blend pass).

Cost: the moving meshes' triangles S times, plus two passes over the samples per
sub-frame; a frame with no moving mesh takes the regular path only (bit for bit the image
without motion blur). The GL twin is ``render/gl/renderer.py`` (``_draw_moving_meshes``).
"""

from __future__ import annotations

import dataclasses

import warp as wp

wp.set_module_options({"enable_backward": False})  # no gradients: half the compile time


@wp.kernel
def pose_vertices(
    # Mesh:
    points: wp.array[wp.vec3],
    velocities: wp.array[wp.vec3],
    tau: float,  # [s] sub-frame time relative to the frame
    # Out:
    points_out: wp.array[wp.vec3],
):
    """p(tau) = p + tau v (model space)."""
    i = wp.tid()
    points_out[i] = points[i] + tau * velocities[i]


@wp.func
def column_slerp(c: wp.vec3, c_prev: wp.vec3, f: float):
    """The column at f (``MeshMotion``): its direction by spherical linear interpolation
    from c_prev (f = -1) through c (f = 0), the angle linear in f; its length linear."""
    lc = wp.length(c)
    lp = wp.length(c_prev)
    length = lc + f * (lc - lp)
    if lc == 0.0 or lp == 0.0:
        return c + f * (c - c_prev)
    a = c / lc
    b = c_prev / lp
    omega = wp.acos(wp.clamp(wp.dot(a, b), -1.0, 1.0))
    d = a + f * (a - b)
    if omega > 1.0e-4:
        d = (wp.sin((1.0 + f) * omega) * a - wp.sin(f * omega) * b) / wp.sin(omega)
    return wp.normalize(d) * length


@wp.kernel
def pose_instances(
    # Mesh:
    instances: wp.array[wp.mat44],
    instances_prev: wp.array[wp.mat44],
    f: float,  # tau / dt
    # Out:
    instances_out: wp.array[wp.mat44],
):
    """The instance matrix at f = tau / dt: columns of the 3x3 block by slerp, the
    translation by linear interpolation (``MeshMotion``)."""
    i = wp.tid()
    m = instances[i]
    p = instances_prev[i]
    out = m
    for j in range(3):
        c = column_slerp(wp.vec3(m[0, j], m[1, j], m[2, j]), wp.vec3(p[0, j], p[1, j], p[2, j]),
                         f)
        out[0, j] = c[0]
        out[1, j] = c[1]
        out[2, j] = c[2]
    for r in range(3):
        out[r, 3] = m[r, 3] + f * (m[r, 3] - p[r, 3])
    instances_out[i] = out


@wp.kernel
def accumulate_subframe(
    # The static pass:
    color: wp.array2d[wp.vec4],
    depth: wp.array2d[float],
    # This sub-frame's moving meshes (colour started as the static image):
    moving_color: wp.array2d[wp.vec4],
    moving_depth: wp.array2d[float],
    # Accumulators (in/out):
    acc: wp.array2d[wp.vec4],
    acc_depth: wp.array2d[float],
):
    y, x = wp.tid()
    zm = moving_depth[y, x]
    if zm < depth[y, x]:
        acc[y, x] = acc[y, x] + moving_color[y, x]
        acc_depth[y, x] = wp.min(acc_depth[y, x], zm)
    else:
        acc[y, x] = acc[y, x] + color[y, x]


@wp.kernel
def resolve_subframes(
    acc: wp.array2d[wp.vec4],
    acc_depth: wp.array2d[float],
    weight: float,  # 1 / sub-frames
    # Out:
    color: wp.array2d[wp.vec4],
    depth: wp.array2d[float],
):
    y, x = wp.tid()
    color[y, x] = acc[y, x] * weight
    depth[y, x] = acc_depth[y, x]


def moving_meshes(frame) -> list:
    """The opaque meshes of ``frame`` that motion blur draws at sub-frame times: with
    motion, with motion blur on and more than one sub-frame time."""
    if len(frame.settings.motion_times()) < 2:
        return []
    return [m for m in frame.meshes if m.motion is not None and m.motion.moving
            and frame.material(m.material).blend is None and m.indices.shape[0] >= 3
            and m.points.shape[0] > 0]


def without(frame, meshes: list):
    """``frame`` less ``meshes`` (a shallow copy; the arrays are shared)."""
    ids = {id(m) for m in meshes}
    return dataclasses.replace(frame, meshes=[m for m in frame.meshes if id(m) not in ids])


class MotionBlurMeshes:
    """The sub-frame pass of the moving meshes for one rasterizer."""

    def __init__(self):
        self.fb = None
        self.pipeline = None
        self.msaa = None
        self._posed: dict[str, wp.array] = {}

    def _buffers(self, fb, msaa: bool):
        from .framebuffer import Framebuffer
        from .triangles import TrianglePipeline

        if self.fb is None or self.fb.sample_width != fb.sample_width or \
                self.fb.sample_height != fb.sample_height or self.fb.device != fb.device:
            self.fb = Framebuffer(fb.sample_width, fb.sample_height, device=fb.device)
            self.pipeline = None
            self.msaa = None
            shape = (fb.sample_height, fb.sample_width)
            self.acc = wp.zeros(shape, dtype=wp.vec4, device=fb.device)
            self.acc_depth = wp.zeros(shape, dtype=float, device=fb.device)
        if msaa and self.msaa is None:
            from ._aa import MultisampleMeshes

            self.msaa = MultisampleMeshes()
        if not msaa and self.pipeline is None:
            self.pipeline = TrianglePipeline(fb.sample_width, fb.sample_height, fb.device)

    def _scratch(self, key: str, n: int, dtype, device) -> wp.array:
        a = self._posed.get(key)
        if a is None or a.shape[0] < n or a.dtype != dtype:
            a = self._posed[key] = wp.zeros(max(n, 1), dtype=dtype, device=device)
        return a[:n]

    def pose(self, mesh, tau: float, k: int):
        """A shallow copy of ``mesh`` at sub-frame time ``tau`` (posed arrays in scratch
        buffers owned by this pass, one set per mesh)."""
        mo, dev = mesh.motion, mesh.points.device
        changes = {}
        if mo.velocities is not None:
            pts = self._scratch(f"p{k}", mesh.points.shape[0], wp.vec3, dev)
            wp.launch(pose_vertices, dim=mesh.points.shape[0],
                      inputs=[mesh.points, mo.velocities, float(tau)], outputs=[pts], device=dev)
            changes["points"] = pts  # normals: the mesh's (frame time) or from these points
        if mo.instances_prev is not None and mesh.instances is not None and mo.dt > 0:
            n = mesh.instances.shape[0]
            inst = self._scratch(f"i{k}", n, wp.mat44, dev)
            wp.launch(pose_instances, dim=n,
                      inputs=[mesh.instances, mo.instances_prev, float(tau / mo.dt)],
                      outputs=[inst], device=dev)
            changes["instances"] = inst
        return dataclasses.replace(mesh, **changes)

    def run(self, frame, meshes: list, fb, *, view, proj, lights, depth_func, painter: bool,
            msaa: bool) -> None:
        """Draw ``meshes`` (the frame's moving ones) at every sub-frame time over the static
        image in ``fb`` and leave the average there (colour and nearest depth)."""
        times = frame.settings.motion_times()
        self._buffers(fb, msaa)
        mfb = self.fb
        self.acc.zero_()
        wp.copy(self.acc_depth, fb.depth)
        for tau in times:
            posed = dataclasses.replace(
                frame, meshes=[self.pose(m, tau, k) for k, m in enumerate(meshes)])
            mfb.clear((0.0, 0.0, 0.0))
            wp.copy(mfb.color, fb.color)  # the static image under the moving meshes
            if msaa:
                self.msaa.run(posed, mfb, view=view, proj=proj, lights=lights,
                              depth_func=depth_func, painter=painter)
            else:
                self.pipeline.run(posed, mfb, view=view, proj=proj, lights=lights,
                                  depth_func=depth_func, painter=painter, blend_pass=False)
            wp.launch(accumulate_subframe, dim=(fb.sample_height, fb.sample_width),
                      inputs=[fb.color, fb.depth, mfb.color, mfb.depth],
                      outputs=[self.acc, self.acc_depth], device=fb.device)
        wp.launch(resolve_subframes, dim=(fb.sample_height, fb.sample_width),
                  inputs=[self.acc, self.acc_depth, 1.0 / len(times)],
                  outputs=[fb.color, fb.depth], device=fb.device)

    def check_capacity(self, *, wait: bool) -> bool:
        short = self.pipeline is not None and self.pipeline.check_capacity(wait=wait)
        if self.msaa is not None and self.msaa.check_capacity(wait=wait):
            short = True
        return short


__all__ = ["MotionBlurMeshes", "moving_meshes", "without"]
