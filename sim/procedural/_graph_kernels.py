"""Warp kernels of the scene graph: local T.R.S matrices, world matrices level by level,
and the gather of instance matrices for the symbol-instance table."""

import warp as wp


@wp.func
def trs_matrix(t: wp.vec3, q: wp.quat, s: wp.vec3):
    """M = T * R * S as a 4x4 (column vectors): column j of R scaled by s[j]."""
    r = wp.quat_to_matrix(q)
    return wp.mat44(
        r[0, 0] * s[0], r[0, 1] * s[1], r[0, 2] * s[2], t[0],
        r[1, 0] * s[0], r[1, 1] * s[1], r[1, 2] * s[2], t[1],
        r[2, 0] * s[0], r[2, 1] * s[1], r[2, 2] * s[2], t[2],
        0.0, 0.0, 0.0, 1.0,
    )


@wp.kernel
def local_matrices(
    # Model:
    translate: wp.array[wp.vec3],
    orient: wp.array[wp.quat],
    scale: wp.array[wp.vec3],
    # Out:
    local_out: wp.array[wp.mat44],
):
    i = wp.tid()
    local_out[i] = trs_matrix(translate[i], wp.normalize(orient[i]), scale[i])


@wp.kernel
def world_level(
    # Model:
    order: wp.array[wp.int32],  # node indices sorted by depth
    level_start: int,  # first entry of this level in ``order``
    parent: wp.array[wp.int32],
    local_in: wp.array[wp.mat44],
    # In/out (parents were written by the previous level's launch):
    world: wp.array[wp.mat44],
):
    """W_i = W_parent(i) * L_i for every node i of one depth level."""
    i = order[level_start + wp.tid()]
    p = parent[i]
    if p < 0:
        world[i] = local_in[i]
    else:
        world[i] = world[p] * local_in[i]


@wp.kernel
def gather_matrices(
    src: wp.array[wp.mat44],
    index: wp.array[wp.int32],
    dst: wp.array[wp.mat44],
):
    k = wp.tid()
    dst[k] = src[index[k]]


@wp.kernel
def heading_matrices(
    start: int,
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    alive: wp.array[wp.int32],
    length: float,  # [m] along the velocity
    width: float,  # [m] across
    height: float,  # [m] up
    out: wp.array[wp.mat44],
):
    """Instance matrices that turn a unit prototype (+y axis) along each agent's velocity
    (a bird, a fish): columns (right, forward, up) scaled by (width, length, height); dead
    agents get a zero matrix (collapsed, not drawn)."""
    k = wp.tid()
    i = start + k
    if alive[i] == 0:
        out[k] = wp.mat44(0.0)
        return
    f = v[i]
    if wp.length(f) < 1.0e-9:
        f = wp.vec3(1.0, 0.0, 0.0)
    f = wp.normalize(f)
    r = wp.cross(f, wp.vec3(0.0, 1.0, 0.0))
    if wp.length(r) < 1.0e-6:
        r = wp.vec3(1.0, 0.0, 0.0)
    r = wp.normalize(r)
    u = wp.cross(r, f)
    p = x[i]
    out[k] = wp.mat44(
        r[0] * width, f[0] * length, u[0] * height, p[0],
        r[1] * width, f[1] * length, u[1] * height, p[1],
        r[2] * width, f[2] * length, u[2] * height, p[2],
        0.0, 0.0, 0.0, 1.0,
    )
