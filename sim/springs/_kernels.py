"""Warp kernels of the spring-mass solvers and the wave surface.

Springs are stored as a per-particle table (built once on the host): particle i has
``count[i]`` entries at ``base[i] + k * stride`` (CSR: base = row start, stride 1; ELL on
CUDA: base = i, stride = n, so a warp's threads read consecutive words), each holding
``code = (j << GROUP_BITS) | group`` (the other end and the spring group whose stiffness /
damping apply) and the rest length. Every
particle *gathers* its own springs in a fixed order, so there are no float atomics: the same
bits on every run, and the two ends of a spring get exactly opposite forces (momentum is
conserved to the bit). Each spring is evaluated twice (once per end), which costs
arithmetic, not memory.

The semi-implicit step is one fused kernel: springs + gravity/drag/wind + integration +
colliders + divergence guard, one pass over memory per substep.

The implicit step is Baraff & Witkin (1998): one linearized backward-Euler solve
(M - h C - h^2 K) dv = h (f0 + h K v0) per step by preconditioned conjugate gradients
(block-Jacobi), matrix-free: the spring Jacobians are rebuilt from x0 inside the mat-vec.
CG runs a fixed number of iterations with its scalars on the device, so a step has no
host sync and a frame is one CUDA graph. The dot products reduce per block (tile_sum) and
add one float atomic per block: bitwise deterministic on the CPU (serial), on CUDA equal up
to the order of those block sums (relative ~1e-7 per iteration).
"""

import warp as wp

from sim.core._kernels import (
    ColliderParams,
    ForceParams,
    GuardParams,
    advance_time,
    box_gap,
    collider_restitution,
    contact_step,
    guard_check,
    local_force,
    passive_step,
    sphere_gap,
)

GROUP_BITS = 4
GROUP_MASK = 15
REDUCE_BLOCK = 256

# bits of the ``flags`` kernel argument: which optional per-particle terms a model has
FLAG_DRAG = 1  # drag / wind present: evaluate local_force (else gravity only)
FLAG_COLLIDE = 2  # colliders present: run collide()


def require_serial_cpu(device, kernel_name: str) -> None:
    """Guard of the kernels whose result relies on CPU threads running serially in index
    order (``scatter_springs``, ``STEP_SERIAL``): never launch them on CUDA."""
    if device.is_cuda:
        raise RuntimeError(f"{kernel_name} relies on serial CPU thread order and must not run "
                           f"on {device}; CUDA uses the gather kernels")


# -- spring forces --------------------------------------------------------------------------
@wp.func
def spring_pair_force(d: wp.vec3, dv: wp.vec3, rest_len: float, kc: wp.vec2):
    """Force on end i of a spring with d = x_j - x_i, dv = v_j - v_i [N]:
    [k (l - L) + c dv.u] u  written as  d [k (1 - L/l) + c (dv.d) / l^2]  (no normalized
    direction: one reciprocal square root instead of a length, a divide and a scale).
    Zero for coincident ends."""
    inv = 1.0 / wp.sqrt(wp.max(wp.dot(d, d), 1.0e-30))
    return d * (kc[0] * (1.0 - rest_len * inv) + kc[1] * wp.dot(dv, d) * inv * inv)


@wp.func
def spring_gather(
    i: int,
    xi: wp.vec3,
    vi: wp.vec3,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
):
    """Sum of the spring + dashpot forces on particle i [N]."""
    f = wp.vec3(0.0)
    for k_ in range(count[i]):
        e = base[i] + k_ * stride
        code = codes[e]
        j = code >> GROUP_BITS
        f = f + spring_pair_force(x[j] - xi, v[j] - vi, rest[e], group_kc[code & GROUP_MASK])
    return f


@wp.kernel
def accumulate_springs(
    # Model:
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    # State in:
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    # Out (accumulated):
    forces: wp.array[wp.vec3],
):
    i = wp.tid()
    forces[i] = forces[i] + spring_gather(i, x[i], v[i], base, count, stride, codes, rest,
                                          group_kc, x, v)


@wp.kernel
def scatter_springs(
    # Model (one entry per spring):
    ends: wp.array[wp.vec2i],
    rest: wp.array[float],
    group: wp.array[wp.int32],
    group_kc: wp.array[wp.vec2],
    # State in:
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    # Out (accumulated):
    forces: wp.array[wp.vec3],
):
    """One thread per spring, atomics into both ends: the CPU path. CPU kernels run
    serially, so the summation order (spring order) and the bits are fixed; CUDA uses the
    gather kernels instead (atomics there would make the order racy)."""
    s = wp.tid()
    ij = ends[s]
    i = ij[0]
    j = ij[1]
    f = spring_pair_force(x[j] - x[i], v[j] - v[i], rest[s], group_kc[group[s]])
    wp.atomic_add(forces, i, f)
    wp.atomic_sub(forces, j, f)


@wp.func
def spring_half_energy(i: int, base: wp.array[wp.int32], count: wp.array[wp.int32],
                       stride: int, codes: wp.array[wp.int32], rest: wp.array[float],
                       group_kc: wp.array[wp.vec2], x: wp.array[wp.vec3]):
    """Particle i's share of its springs' elastic energy: half of k (l - L)^2 / 2 each (every
    spring is seen from both ends)."""
    e_sum = float(0.0)
    for k_ in range(count[i]):
        e = base[i] + k_ * stride
        code = codes[e]
        dl = wp.length(x[code >> GROUP_BITS] - x[i]) - rest[e]
        e_sum += 0.25 * group_kc[code & GROUP_MASK][0] * dl * dl
    return e_sum


@wp.kernel
def spring_energy(
    # Model:
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    # State in:
    x: wp.array[wp.vec3],
    # Out:
    energy: wp.array[wp.float64],
):
    i = wp.tid()
    wp.atomic_add(energy, 0, wp.float64(spring_half_energy(i, base, count, stride, codes, rest,
                                                           group_kc, x)))


@wp.kernel
def state_energy(
    # Model:
    mass: wp.array[float],
    gravity: wp.vec3,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    # State in:
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    alive: wp.array[wp.int32],
    slot: int,
    # Out:
    energy: wp.array[wp.float64],
):
    """Kinetic + uniform-gravity + elastic energy of one state into ``energy[slot]`` (the
    implicit solver's step acceptance test); each particle adds its own terms and half of
    each of its springs."""
    i = wp.tid()
    if alive[i] == 0:
        return
    m = mass[i]
    vi = v[i]
    e_sum = 0.5 * m * wp.dot(vi, vi) - m * wp.dot(gravity, x[i])
    e_sum += spring_half_energy(i, base, count, stride, codes, rest, group_kc, x)
    wp.atomic_add(energy, slot, wp.float64(e_sum))


@wp.kernel
def step_semi_implicit(
    # Model:
    mass: wp.array[float],
    inv_mass: wp.array[float],
    radius: wp.array[float],
    params: ForceParams,
    colliders: ColliderParams,
    guard: GuardParams,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    # State in:
    x_in: wp.array[wp.vec3],
    v_in: wp.array[wp.vec3],
    f_other: wp.array[wp.vec3],
    has_other: int,
    alive: wp.array[wp.int32],
    time_in: wp.array[wp.float64],
    dt: float,
    substep: int,
    flags: int,
    offset: int,
    # State out:
    x_out: wp.array[wp.vec3],
    v_out: wp.array[wp.vec3],
    time_out: wp.array[wp.float64],
):
    """Springs + local forces + semi-implicit Euler + colliders + guard, fused. Optional
    terms are skipped by ``flags``; the guard's full check runs only when a cheap test
    (NaN-safe: comparisons with NaN are false) sees a problem.

    ``has_other``: 0 = springs gathered here and nothing else; 1 = also add f_other;
    2 = f_other already holds every coupled force (the CPU scatter path): add it and clear
    it for the next step. Thread t steps particle ``offset + t`` (a launch may cover a
    range: the free particles of an ``auto_substeps`` model take one step of their own)."""
    advance_time(wp.tid(), time_in, time_out, dt)
    tid = wp.tid() + offset
    x = x_in[tid]
    v = v_in[tid]
    w = inv_mass[tid]
    fo = wp.vec3(0.0)
    if has_other != 0:
        fo = f_other[tid]
        if has_other == 2:
            f_other[tid] = wp.vec3(0.0)
    passive, x_passive = passive_step(alive[tid], w, x, v, dt)
    if passive != 0:  # dead, or kinematic following its own (animated) velocity
        x_out[tid] = x_passive
        v_out[tid] = v
        return
    f = fo
    if has_other != 2:
        f = f + spring_gather(tid, x, v, base, count, stride, codes, rest, group_kc, x_in, v_in)
    # The epilogue stays written out in both fused step kernels instead of calling the
    # core's finish_particle, which skips no collide() call without colliders. (When this
    # was measured, finish_particle also ran the full guard check on every particle; the
    # core's guard now has the same NaN-safe one-compare fast path, so re-measure before
    # switching.) Measured (CPU, this machine, 96^2 cloth + ground + sphere, median of 9):
    # finish_particle made the step 15% slower (serial 0.62 vs 0.54 ms, gather 0.93 vs
    # 0.85 ms); the extra time is the unconditional guard check, not the struct copy (the
    # same with collide() + guard_check() inlined).
    a = params.gravity + f * w
    if flags & FLAG_DRAG != 0:
        a = (local_force(v, mass[tid], params) + f) * w
    v_new = v + a * dt
    x_new = x + v_new * dt
    if flags & FLAG_COLLIDE != 0:
        x_new, v_new = contact_step(x, v_new, dt, radius[tid], colliders, -1, 1)
    ms = guard.max_speed
    if not (wp.length_sq(v_new) <= ms * ms):  # NaN-safe; x stays finite while v does
        guard_check(tid, x_new, v_new, substep, guard)
    x_out[tid] = x_new
    v_out[tid] = v_new


def _make_step_serial(has_drag: bool, has_colliders: bool):
    @wp.kernel
    def step_semi_implicit_serial(
        # Model:
        mass: wp.array[float],
        inv_mass: wp.array[float],
        radius: wp.array[float],
        params: ForceParams,
        colliders: ColliderParams,
        guard: GuardParams,
        up_offsets: wp.array[wp.int32],  # CSR of the springs to higher-index partners only
        up_codes: wp.array[wp.int32],
        up_rest: wp.array[float],
        group_kc: wp.array[wp.vec2],
        # State in:
        x_in: wp.array[wp.vec3],
        v_in: wp.array[wp.vec3],
        alive: wp.array[wp.int32],
        time_in: wp.array[wp.float64],
        dt: float,
        substep: int,
        flags: int,
        offset: int,  # thread t steps particle offset + t (as step_semi_implicit)
        # Scratch (in / out): forces carried forward to higher particles; zero between steps,
        # and may hold other coupled forces accumulated before this launch
        f_acc: wp.array[wp.vec3],
        # State out:
        x_out: wp.array[wp.vec3],
        v_out: wp.array[wp.vec3],
        time_out: wp.array[wp.float64],
    ):
        """The CPU path of the fused step: one pass, each spring evaluated once.

        CPU kernels run their threads serially in index order, so when thread i runs, every
        spring (j, i) with j < i has already added its force to f_acc[i]; thread i adds its own
        springs (i, j > i) to both ends and then integrates particle i. Never launched on CUDA
        (there the gather kernel, which needs no ordering, is used). Specialized at import
        for the four (drag, colliders) combinations so absent terms cost nothing."""
        advance_time(wp.tid(), time_in, time_out, dt)
        tid = wp.tid() + offset
        x = x_in[tid]
        v = v_in[tid]
        fs = f_acc[tid]
        f_acc[tid] = wp.vec3(0.0)
        for e in range(up_offsets[tid], up_offsets[tid + 1]):
            code = up_codes[e]
            j = code >> GROUP_BITS
            fe = spring_pair_force(x_in[j] - x, v_in[j] - v, up_rest[e],
                                   group_kc[code & GROUP_MASK])
            fs = fs + fe
            f_acc[j] = f_acc[j] - fe
        w = inv_mass[tid]
        passive, x_passive = passive_step(alive[tid], w, x, v, dt)
        if passive != 0:
            x_out[tid] = x_passive
            v_out[tid] = v
            return
        a = params.gravity + fs * w
        if wp.static(has_drag):
            a = (local_force(v, mass[tid], params) + fs) * w
        v_new = v + a * dt
        x_new = x + v_new * dt
        if wp.static(has_colliders):
            x_new, v_new = contact_step(x, v_new, dt, radius[tid], colliders, -1, 1)
        # (not finish_particle: see step_semi_implicit)
        # NaN-safe (comparisons with NaN are false); x stays finite while v does
        ms = guard.max_speed
        if not (wp.length_sq(v_new) <= ms * ms):
            guard_check(tid, x_new, v_new, substep, guard)
        x_out[tid] = x_new
        v_out[tid] = v_new

    return step_semi_implicit_serial


# index: FLAG_DRAG | FLAG_COLLIDE bits
STEP_SERIAL = [_make_step_serial(bool(f & FLAG_DRAG), bool(f & FLAG_COLLIDE)) for f in range(4)]


# -- implicit Euler (Baraff-Witkin) with conjugate gradients ------------------------------------
@wp.func
def spring_entry_blocks(
    xi: wp.vec3,
    e: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    x: wp.array[wp.vec3],
    h: float,
):
    """The stencil term of spring table entry e of particle i (at xi), shared by the
    implicit solver's setup and mat-vec: the other end j, the unit direction u, the length
    l, s = max(0, 1 - L/l) and H = h^2 K + h C = c_uu u u^T + c_i I with
    K = k (u u^T + s (I - u u^T)) (the compressive part dropped: H stays positive
    semi-definite), C = c u u^T, so c_uu = h^2 k (1 - s) + h c, c_i = h^2 k s.
    Coincident ends give u = 0 and s = c_uu = c_i = 0 (no force, no stiffness)."""
    code = codes[e]
    j = code >> GROUP_BITS
    kc = group_kc[code & GROUP_MASK]
    d = x[j] - xi
    l = wp.length(d)
    u = wp.vec3(0.0)
    s = float(0.0)
    c_uu = float(0.0)
    c_i = float(0.0)
    if l > 0.0:
        u = d * (1.0 / l)
        s = wp.max(0.0, 1.0 - rest[e] / l)
        a = h * h * kc[0]
        c_uu = a * (1.0 - s) + h * kc[1]
        c_i = a * s
    return j, kc, u, l, s, c_uu, c_i


@wp.func
def drag_diag(v: wp.vec3, params: ForceParams):
    """Positive diagonal of -d(drag)/dv (isotropic approximation of the quadratic part)."""
    return params.drag_linear + params.drag_quadratic * wp.length(v - params.wind)


@wp.func
def block_reduce_add(val: float, out: wp.array[float], slot: int):
    s = wp.tile_sum(wp.tile(val))
    wp.tile_atomic_add(out, s, offset=(slot,))


# Contacts of the implicit solver: a particle in contact carries one constraint (the
# collider its step runs deepest into) as a filter S of the CG (Baraff & Witkin 1998, sec.
# 5.3): mode 1 (sliding) fixes its normal velocity to -gap/h, so it lands on the surface's
# tangent plane; mode 2 (sticking) fixes its whole velocity to that. Neighbours see the
# constraint inside the same solve, so a contact never displaces a particle behind the
# springs' back. The first Newton iteration predicts the set from the step of the
# particle's own (uncoupled) forces; each later one revises it from the nonlinear
# residual: a held contact whose impulse pulls is released, a sticking one outside the
# friction cone slides, and a free particle whose step would now run into a collider is
# held. A particle is held at most CONTACT_HOLDS times a step (mode: kind + 2 (holds - 1)
# while held, -releases after a release), then stays free for the step, so the set
# settles instead of chattering. bw_finish applies what remains
# (friction of sliding contacts, restitution, any other collider) to the velocity the
# particle leaves with, or as a speculative contact for particles the solve did not hold.
CONTACT_HOLDS = 4
CONTACT_NONE = 0
CONTACT_SLIDE = 1
CONTACT_STICK = 2


@wp.func
def contact_kind(mode: int):
    """CONTACT_NONE (not held), CONTACT_SLIDE or CONTACT_STICK of a contact mode."""
    if mode <= CONTACT_NONE:
        return CONTACT_NONE
    if mode % 2 == 1:
        return CONTACT_SLIDE
    return CONTACT_STICK


@wp.func
def deepest_contact(x: wp.vec3, v: wp.vec3, h: float, radius: float,
                    colliders: ColliderParams):
    """The collider that a step of velocity v from x would run deepest into:
    (gap after the step, gap now, outward normal, collider id); no contact when the first
    is >= 0. Gaps and ids are the ones :func:`contact_step` uses (same functions)."""
    best = float(0.0)
    gap_b = float(0.0)
    n_b = wp.vec3(0.0)
    id_b = int(-1)
    if colliders.ground != 0:
        gap = x[1] - (colliders.ground_height + radius)
        pred = gap + h * v[1]
        if pred < best:
            best = pred
            gap_b = gap
            n_b = wp.vec3(0.0, 1.0, 0.0)
            id_b = 0
    for s in range(colliders.sphere_count):
        gap, n = sphere_gap(x, colliders.sphere_center[s], colliders.sphere_radius[s] + radius)
        pred = gap + h * wp.dot(n, v)
        if pred < best:
            best = pred
            gap_b = gap
            n_b = n
            id_b = 1 + s
    for b in range(colliders.box_count):
        pad = wp.vec3(radius)
        gap, n = box_gap(x, colliders.box_lower[b] - pad, colliders.box_upper[b] + pad)
        pred = gap + h * wp.dot(n, v)
        if pred < best:
            best = pred
            gap_b = gap
            n_b = n
            id_b = 1 + colliders.sphere_count + b
    return best, gap_b, n_b, id_b


@wp.func
def classify_contact(v_free: wp.vec3, n: wp.vec3, gap: float, h: float, mu: float):
    """Contact mode of a particle whose unconstrained velocity would be v_free: none when
    the step keeps the gap open, sticking when friction with the impulse that stops its
    approach (mu (limit - v_n), per unit mass) can cancel its tangential velocity (Coulomb's
    cone, since the same mass divides both), else sliding."""
    limit = -gap / h
    vn = wp.dot(v_free, n)
    if vn >= limit:
        return CONTACT_NONE
    if wp.length(v_free - n * vn) <= mu * (limit - vn):
        return CONTACT_STICK
    return CONTACT_SLIDE


@wp.func
def contact_filter(q: wp.vec3, n: wp.vec3, mode: int):
    """S q: the part of q the constraint leaves free."""
    kind = contact_kind(mode)
    if kind == CONTACT_STICK:
        return wp.vec3(0.0)
    if kind == CONTACT_SLIDE:
        return q - n * wp.dot(n, q)
    return q


@wp.func
def constrained_dv(dv: wp.vec3, v0: wp.vec3, n: wp.vec3, gap: float, h: float, mode: int):
    """dv with its constrained part set: v1 . n = -gap / h (sliding) or v1 = -n gap / h."""
    limit = -gap / h
    kind = contact_kind(mode)
    if kind == CONTACT_STICK:
        return n * limit - v0
    if kind == CONTACT_SLIDE:
        return dv + n * (limit - wp.dot(n, v0 + dv))
    return dv


@wp.kernel
def bw_setup(
    # Model:
    mass: wp.array[float],
    inv_mass: wp.array[float],
    params: ForceParams,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    n: int,
    radius: wp.array[float],
    colliders: ColliderParams,
    # State in:
    x0: wp.array[wp.vec3],
    v0: wp.array[wp.vec3],
    f_other: wp.array[wp.vec3],
    has_other: int,
    alive: wp.array[wp.int32],
    h: float,
    # Linearization point (the first iteration: x0, v0 and dv_g = 0):
    xg: wp.array[wp.vec3],
    vg: wp.array[wp.vec3],
    dv_g: wp.array[wp.vec3],
    first: int,
    contacts: int,  # 0: no colliders; 1: predict the contact set; 2: revise it
    store_hess: int,
    # Out:
    delta: wp.array[wp.vec3],
    r: wp.array[wp.vec3],
    p: wp.array[wp.vec3],
    pinv: wp.array[wp.mat33],
    rz: wp.array[float],
    hess: wp.array[wp.vec4],
    b_out: wp.array[wp.vec3],
    # In / out (contacts = 2 reads them):
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
):
    """One Newton iteration's linear system A delta = b at the point v_g = v0 + dv_g,
    x_g = x0 + h v_g: the right-hand side, the block-Jacobi preconditioner and the CG start.

    The first iteration is Baraff-Witkin's step: b = h (f0 + h K v0) with everything at
    (x0, v0). Later ones take the backward-Euler residual b = h f(x_g, v_g) - M dv_g, so
    the iterations converge to the nonlinear step (a single linearized step lets a cloth
    kink freely where a contact stops it: a spring at rest length has no transverse
    stiffness, and the nonlinear spring then stores k d^4 / 8 l^2 the step never saw).

    Without ``contacts`` the start is delta = 0 (r = b, p = P b). With them, delta starts at
    the constrained values and ``bw_residual`` sets r and p after a mat-vec of the start.
    Contacts are (normal, (mode, gap at x0 [m], collider id)). With ``store_hess`` each
    spring end's H = b I + g g^T is kept as (g, b) for :func:`bw_matvec_stored` (the CPU
    path: no square root per entry and iteration)."""
    i = wp.tid()
    val = float(0.0)
    if i < n:
        w = inv_mass[i]
        b = wp.vec3(0.0)
        P = wp.mat33(0.0)
        d0 = wp.vec3(0.0)
        cn = wp.vec3(0.0)
        cg = wp.vec3(0.0)
        if contacts == 2:
            cn = con_n[i]
            cg = con_g[i]
        if w != 0.0 and alive[i] != 0:
            xi = xg[i]
            vi = vg[i]
            f = local_force(vi, mass[i], params)
            if has_other != 0:
                f = f + f_other[i]
            f_own = f
            kv = wp.vec3(0.0)
            D = wp.identity(n=3, dtype=float) * (mass[i] + h * drag_diag(vi, params))
            for k_ in range(count[i]):
                e = base[i] + k_ * stride
                j, kc, u, l, s, c_uu, c_i = spring_entry_blocks(xi, e, codes, rest, group_kc,
                                                                xg, h)
                # the spring + dashpot force, and h K (v_j - v_i) (stiffness part)
                dvj = vg[j] - vi
                udv = wp.dot(u, dvj)
                f = f + u * (kc[0] * (l - rest[e]) + kc[1] * udv)
                kv = kv + (u * (udv * (1.0 - s)) + dvj * s) * (h * kc[0])
                D = D + wp.outer(u, u) * c_uu + wp.identity(n=3, dtype=float) * c_i
                if store_hess != 0:
                    g = u * wp.sqrt(c_uu)
                    hess[e] = wp.vec4(g[0], g[1], g[2], c_i)
            if first != 0:
                b = (f + kv) * h
            else:
                b = f * h - dv_g[i] * mass[i]
            P = wp.inverse(D)
            if contacts == 1:
                # the own forces only: an explicit spring force at a large step would
                # predict contacts (and fix velocities) the solve then has to undo
                v_pred = vi + f_own * (h * w)
                pred, gap, nn, cid = deepest_contact(x0[i], v_pred, h, radius[i], colliders)
                if pred < 0.0:
                    rest_e, mu = collider_restitution(colliders, cid)
                    mode = classify_contact(v_pred, nn, gap, h, mu)
                    cn = nn
                    cg = wp.vec3(float(mode), gap, float(cid))
                    d0 = constrained_dv(d0, v0[i], cn, gap, h, mode)
            elif contacts == 2:
                dvi = dv_g[i]
                mode = int(cg[0])
                if mode > CONTACT_NONE:
                    # the constraint impulse (I - S)(M dv_g - h f) holding the particle: a
                    # contact may only push (a pulling one would do work on the cloth) and
                    # stick inside the friction cone
                    lam = contact_filter(b, cn, mode) - b
                    lam_n = wp.dot(lam, cn)
                    rest_e, mu = collider_restitution(colliders, int(cg[2]))
                    if lam_n < 0.0:
                        mode = -((mode + 1) / 2)  # -(holds so far)
                        cn = wp.vec3(0.0)
                    elif contact_kind(mode) == CONTACT_STICK:
                        if wp.length(lam - cn * lam_n) > mu * lam_n:
                            mode = mode - 1  # the sliding kind of the same hold
                    cg = wp.vec3(float(mode), cg[1], cg[2])
                elif mode > -CONTACT_HOLDS:
                    pred, gap, nn, cid = deepest_contact(x0[i], vi, h, radius[i], colliders)
                    if pred < 0.0:
                        rest_e, mu = collider_restitution(colliders, cid)
                        mode = classify_contact(vi, nn, gap, h, mu) - 2 * mode
                        cn = nn
                        cg = wp.vec3(float(mode), gap, float(cid))
                d0 = constrained_dv(dvi, v0[i], cn, cg[1], h, mode) - dvi
        delta[i] = d0
        pinv[i] = P
        b_out[i] = b
        con_n[i] = cn
        con_g[i] = cg
        if contacts == 0:
            z = P * b
            r[i] = b
            p[i] = z
            val = wp.dot(b, z)
    if contacts == 0:
        block_reduce_add(val, rz, 0)


@wp.kernel
def bw_matvec(
    # Model:
    mass: wp.array[float],
    inv_mass: wp.array[float],
    params: ForceParams,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    n: int,
    # State in:
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    h: float,
    p: wp.array[wp.vec3],
    k: int,
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    filtered: int,
    # Out:
    q: wp.array[wp.vec3],
    pq: wp.array[float],
):
    """q = A p with A = M + h D_drag + sum_springs H (p_i - p_j), filtered by the contact
    constraints (q = S A p) when ``filtered``; pq[k] += p . q."""
    i = wp.tid()
    val = float(0.0)
    if i < n:
        qi = wp.vec3(0.0)
        if inv_mass[i] != 0.0:
            xi = x[i]
            pi = p[i]
            qi = pi * (mass[i] + h * drag_diag(v[i], params))
            for k_ in range(count[i]):
                e = base[i] + k_ * stride
                j, kc, u, l, s, c_uu, c_i = spring_entry_blocks(xi, e, codes, rest, group_kc, x, h)
                y = pi - p[j]
                qi = qi + u * (c_uu * wp.dot(u, y)) + y * c_i
            if filtered != 0:
                qi = contact_filter(qi, con_n[i], int(con_g[i][0]))
            val = wp.dot(pi, qi)
        q[i] = qi
    block_reduce_add(val, pq, k)


@wp.kernel
def bw_matvec_stored(
    # Model:
    mass: wp.array[float],
    inv_mass: wp.array[float],
    params: ForceParams,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    hess: wp.array[wp.vec4],
    n: int,
    # State in:
    v: wp.array[wp.vec3],
    h: float,
    p: wp.array[wp.vec3],
    k: int,
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    filtered: int,
    # Out:
    q: wp.array[wp.vec3],
    pq: wp.array[float],
):
    """:func:`bw_matvec` from the (g, b) blocks stored by :func:`bw_setup`."""
    i = wp.tid()
    val = float(0.0)
    if i < n:
        qi = wp.vec3(0.0)
        if inv_mass[i] != 0.0:
            pi = p[i]
            qi = pi * (mass[i] + h * drag_diag(v[i], params))
            for k_ in range(count[i]):
                e = base[i] + k_ * stride
                gb = hess[e]
                g = wp.vec3(gb[0], gb[1], gb[2])
                y = pi - p[codes[e] >> GROUP_BITS]
                qi = qi + y * gb[3] + g * wp.dot(g, y)
            if filtered != 0:
                qi = contact_filter(qi, con_n[i], int(con_g[i][0]))
            val = wp.dot(pi, qi)
        q[i] = qi
    block_reduce_add(val, pq, k)


@wp.kernel
def bw_update(
    n: int,
    pinv: wp.array[wp.mat33],
    k: int,
    rz: wp.array[float],
    pq: wp.array[float],
    p: wp.array[wp.vec3],
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    # In / out:
    q: wp.array[wp.vec3],  # in: A p; out: z = S P r (the new preconditioned residual)
    dv: wp.array[wp.vec3],
    r: wp.array[wp.vec3],
    rz_next: wp.array[float],
):
    i = wp.tid()
    val = float(0.0)
    if i < n:
        den = pq[k]
        alpha = float(0.0)
        if den > 0.0:
            alpha = rz[k] / den
        dv[i] = dv[i] + p[i] * alpha
        ri = r[i] - q[i] * alpha
        r[i] = ri
        z = contact_filter(pinv[i] * ri, con_n[i], int(con_g[i][0]))
        q[i] = z
        val = wp.dot(ri, z)
    block_reduce_add(val, rz_next, k + 1)


@wp.kernel
def bw_direction(
    k: int,
    rz: wp.array[float],
    z: wp.array[wp.vec3],
    # In / out:
    p: wp.array[wp.vec3],
):
    i = wp.tid()
    den = rz[k]
    beta = float(0.0)
    if den > 0.0:
        beta = rz[k + 1] / den
    p[i] = z[i] + p[i] * beta


# step lengths the line search tries on the free part of a Newton update (0 keeps only the
# constrained part: the contacts' targets always hold)
LINE_SEARCH_COUNT = 5


@wp.func
def line_search_step(c: int):
    """Candidate c of the line search: 0, 1/8, 1/4, 1/2, 1."""
    if c == 0:
        return float(0.0)
    return wp.pow(2.0, float(c - (LINE_SEARCH_COUNT - 1)))


@wp.func
def accepted_step(phi: wp.array[wp.float64], line_search: int):
    """The step length whose incremental potential is lowest (the longest among equals);
    1 without a line search."""
    if line_search == 0:
        return float(1.0)
    best = int(LINE_SEARCH_COUNT - 1)
    for c in range(LINE_SEARCH_COUNT - 1):
        if phi[c] < phi[best]:
            best = c
    return line_search_step(best)


@wp.func
def scaled_update(d: wp.vec3, n: wp.vec3, mode: int, alpha: float):
    """(I - S) d + alpha S d: the constrained part of a Newton update in full, the free
    part scaled by the line search's step."""
    free = contact_filter(d, n, mode)
    return d - free + free * alpha


@wp.kernel
def bw_guess(
    x0: wp.array[wp.vec3],
    v0: wp.array[wp.vec3],
    h: float,
    delta: wp.array[wp.vec3],
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    phi: wp.array[wp.float64],
    line_search: int,
    # In / out:
    dv: wp.array[wp.vec3],
    # Out:
    xg: wp.array[wp.vec3],
    vg: wp.array[wp.vec3],
):
    """Take the Newton update: dv += delta (its free part scaled by the line search),
    v_g = v0 + dv, x_g = x0 + h v_g (kinematic particles: where their own motion takes
    them)."""
    i = wp.tid()
    alpha = accepted_step(phi, line_search)
    d = dv[i] + scaled_update(delta[i], con_n[i], int(con_g[i][0]), alpha)
    dv[i] = d
    vi = v0[i] + d
    vg[i] = vi
    xg[i] = x0[i] + vi * h


@wp.func
def trial_point(i: int, xg: wp.array[wp.vec3], vg: wp.array[wp.vec3],
                delta: wp.array[wp.vec3], con_n: wp.array[wp.vec3], con_g: wp.array[wp.vec3],
                h: float, alpha: float, first: int):
    """Particle i's velocity change from v_g and position after the scaled update (x_g is
    x0 + h v_g, except in the first iteration, where it is x0)."""
    d = scaled_update(delta[i], con_n[i], int(con_g[i][0]), alpha)
    x = xg[i] + d * h
    if first != 0:
        x = x + vg[i] * h
    return d, x


@wp.kernel
def bw_line_search(
    # Model:
    mass: wp.array[float],
    inv_mass: wp.array[float],
    params: ForceParams,
    base: wp.array[wp.int32],
    count: wp.array[wp.int32],
    stride: int,
    codes: wp.array[wp.int32],
    rest: wp.array[float],
    group_kc: wp.array[wp.vec2],
    n: int,
    # State in:
    f_other: wp.array[wp.vec3],
    has_other: int,
    alive: wp.array[wp.int32],
    h: float,
    # The Newton point and update:
    xg: wp.array[wp.vec3],
    vg: wp.array[wp.vec3],
    dv: wp.array[wp.vec3],
    delta: wp.array[wp.vec3],
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    first: int,  # the first iteration linearizes at x_g = x0: its step starts at x0 + h v0
    # Out (accumulated):
    phi: wp.array[wp.float64],
):
    """The backward-Euler incremental potential at each step length of the line search:
    phi(dv) = 1/2 dv^T M dv + U(x0 + h (v0 + dv)) + h R(v0 + dv), with U the springs,
    gravity and the other (explicit) coupled forces, R the drag's and the dashpots'
    dissipation (dashpot directions frozen at x_g). Its stationary point is the
    backward-Euler step, and a Newton update that raises it is shortened: what keeps the
    iterations from running away where the linearization is poor (a cloth wrapping a
    sphere at a large step). Each spring is counted half by each end."""
    i = wp.tid()
    acc = wp.vector(length=LINE_SEARCH_COUNT, dtype=wp.float64)
    if i < n and alive[i] != 0:
        m = mass[i]
        w = inv_mass[i]
        fo = wp.vec3(0.0)
        if has_other != 0:
            fo = f_other[i]
        for c in range(LINE_SEARCH_COUNT):
            alpha = line_search_step(c)
            di, xi = trial_point(i, xg, vg, delta, con_n, con_g, h, alpha, first)
            e = float(0.0)
            vi = vg[i] + di
            if w != 0.0:
                dvi = dv[i] + di
                rel = vi - params.wind
                sp = wp.length(rel)
                e = 0.5 * m * wp.dot(dvi, dvi) - wp.dot(params.gravity * m + fo, xi)
                e += h * (0.5 * params.drag_linear * sp * sp
                          + params.drag_quadratic * sp * sp * sp / 3.0)
            for k_ in range(count[i]):
                ent = base[i] + k_ * stride
                code = codes[ent]
                j = code >> GROUP_BITS
                kc = group_kc[code & GROUP_MASK]
                dj, xj = trial_point(j, xg, vg, delta, con_n, con_g, h, alpha, first)
                dl = wp.length(xj - xi) - rest[ent]
                u = wp.normalize(xg[j] - xg[i])
                rv = wp.dot(u, vg[j] + dj - vi)
                e += 0.25 * kc[0] * dl * dl + 0.25 * h * kc[1] * rv * rv
            acc[c] = wp.float64(e)
    for c in range(LINE_SEARCH_COUNT):
        t = wp.tile_sum(wp.tile(acc[c]))
        wp.tile_atomic_add(phi, t, offset=(c,))


@wp.kernel
def bw_residual(
    n: int,
    pinv: wp.array[wp.mat33],
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    b: wp.array[wp.vec3],
    q: wp.array[wp.vec3],  # A delta (unfiltered)
    slot: int,
    # Out:
    r: wp.array[wp.vec3],
    p: wp.array[wp.vec3],
    rz: wp.array[float],
):
    """Start the filtered CG at the current delta: r = S (b - A delta), p = S P r."""
    i = wp.tid()
    val = float(0.0)
    if i < n:
        mode = int(con_g[i][0])
        ri = contact_filter(b[i] - q[i], con_n[i], mode)
        z = contact_filter(pinv[i] * ri, con_n[i], mode)
        r[i] = ri
        p[i] = z
        val = wp.dot(ri, z)
    block_reduce_add(val, rz, slot)


@wp.kernel
def bw_finish(
    # Model:
    inv_mass: wp.array[float],
    radius: wp.array[float],
    colliders: ColliderParams,
    guard: GuardParams,
    # State in:
    x_in: wp.array[wp.vec3],
    v_in: wp.array[wp.vec3],
    dv: wp.array[wp.vec3],
    delta: wp.array[wp.vec3],
    phi: wp.array[wp.float64],
    line_search: int,
    alive: wp.array[wp.int32],
    time_in: wp.array[wp.float64],
    h: float,
    substep: int,
    contacts: int,
    b: wp.array[wp.vec3],
    q: wp.array[wp.vec3],  # A delta (unfiltered), with contacts
    con_n: wp.array[wp.vec3],
    con_g: wp.array[wp.vec3],
    # State out:
    x_out: wp.array[wp.vec3],
    v_out: wp.array[wp.vec3],
    time_out: wp.array[wp.float64],
):
    """v1 = v0 + dv + delta (the last update as the line search accepted it),
    x1 = x0 + h v1, then the contacts and the guard.

    A particle the solve held moves as solved; the velocity it leaves with gets the
    contact's restitution and, sliding, Coulomb friction with the constraint's normal
    impulse lambda = n . (A delta - b) (a velocity change only, so it can only take energy
    out). Every other collider (and every collider for particles the solve did not hold)
    acts as a speculative contact (:func:`contact_step`)."""
    tid = wp.tid()
    advance_time(tid, time_in, time_out, h)
    x = x_in[tid]
    v = v_in[tid]
    w = inv_mass[tid]
    passive, x_passive = passive_step(alive[tid], w, x, v, h)
    if passive != 0:
        x_out[tid] = x_passive
        v_out[tid] = v
        return
    cg = con_g[tid]
    mode = int(cg[0])
    v_new = v + dv[tid] + scaled_update(delta[tid], con_n[tid], mode,
                                        accepted_step(phi, line_search))
    x_new = x + v_new * h
    if contacts != 0:
        cid = int(-1)
        if mode > CONTACT_NONE:
            cid = int(cg[2])
        x_new, v_new = contact_step(x, v_new, h, radius[tid], colliders, cid, 0)
        if mode > CONTACT_NONE:
            # the held contact moved the particle as solved; it leaves with the normal
            # velocity -e v0.n (no push-out velocity) and, sliding, Coulomb friction with
            # the constraint's normal impulse (a velocity change only: never a position
            # change the springs did not see, so it can only take energy out)
            n = con_n[tid]
            rest_e, mu = collider_restitution(colliders, cid)
            lam_n = wp.max(wp.dot(n, q[tid] - b[tid]), 0.0) * w
            vt = v_new - n * wp.dot(n, v_new)
            vt_len = wp.length(vt)
            if contact_kind(mode) == CONTACT_SLIDE and vt_len > 0.0:
                vt = vt * wp.max(0.0, 1.0 - mu * lam_n / vt_len)
            v_new = vt + n * wp.max(0.0, -rest_e * wp.dot(n, v))
    guard_check(tid, x_new, v_new, substep, guard)
    x_out[tid] = x_new
    v_out[tid] = v_new


# -- kinematic animation ----------------------------------------------------------------------
@wp.kernel
def drive_kinematic(
    indices: wp.array[wp.int32],
    base: wp.array[wp.vec3],
    offset_end: wp.vec3,  # target offset at the end of the frame [m]
    frame_dt: float,
    # State (in / out):
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
):
    """Give animated kinematic particles the velocity that lands them on their target at the
    end of the frame (the integrators move mass-0 particles with x += v dt)."""
    t = wp.tid()
    i = indices[t]
    v[i] = (base[t] + offset_end - x[i]) / frame_dt


# -- waves: damped wave equation on a height field --------------------------------------------
@wp.func
def mirror_index(i: int, n: int):
    """Index i of a row of n vertices reflected about its end vertices (-1 -> 1, n -> n - 2;
    a row of one vertex is its own mirror)."""
    if n == 1:
        return 0
    if i < 0:
        return -i
    if i > n - 1:
        return 2 * (n - 1) - i
    return i


@wp.kernel
def wave_step(
    nx: int,
    nz: int,
    c2_dt_dx2: float,  # c^2 dt / dx^2 [1/s]
    damping: float,  # gamma [1/s]
    dt: float,
    rest_height: float,
    src_pos: wp.vec2,  # moving source (x, z) in grid units
    src_amp: float,  # forcing [m/s^2] at the source centre (0: off)
    src_radius: float,  # grid units
    drops: wp.array[wp.vec3],  # (x, z, strength [m/s]) impulses of the frame, by step
    drop_first: int,  # this step's drops: drops[drop_first:drop_end]
    drop_end: int,
    drop_radius: float,
    # State (in / out):
    x: wp.array[wp.vec3],  # the surface particles, row-major (z, x), offset start
    start: int,
    u: wp.array[float],  # vertical velocity [m/s]
    h_new: wp.array[float],  # scratch: the new heights
):
    """Semi-implicit (symplectic) step of h_tt = c^2 lap(h) - gamma h_t + sources, with
    reflecting (Neumann) borders. Heights are read from x and the result is staged in
    h_new (``wave_commit`` writes it back), so the stencil never reads updated values.

    The walls pass through the edge vertices: the ghost value beyond an edge is the
    mirror image of the vertex inside it (h_{-1} = h_1, a centred, second-order dh/dn = 0),
    so a grid of n vertices and spacing dx has the modes cos(pi k i / (n - 1)) of a basin
    (n - 1) dx wide. Reusing the edge value instead puts the wall half a cell outside the
    edge vertex and shifts every mode by about 1 / (n - 1)."""
    tid = wp.tid()
    ix = tid % nx
    iz = tid / nx
    hc = x[start + tid][1] - rest_height
    xl = mirror_index(ix - 1, nx)
    xr = mirror_index(ix + 1, nx)
    zd = mirror_index(iz - 1, nz)
    zu = mirror_index(iz + 1, nz)
    lap = (x[start + iz * nx + xl][1] + x[start + iz * nx + xr][1] + x[start + zd * nx + ix][1]
           + x[start + zu * nx + ix][1] - 4.0 * rest_height) - 4.0 * hc
    ui = u[tid] * (1.0 - damping * dt) + c2_dt_dx2 * lap
    p = wp.vec2(float(ix), float(iz))
    if src_amp != 0.0:
        r2 = wp.length_sq(p - src_pos) / (src_radius * src_radius)
        ui += src_amp * dt * wp.exp(-r2)
    for d in range(drop_first, drop_end):
        dp = drops[d]
        r2 = wp.length_sq(p - wp.vec2(dp[0], dp[1])) / (drop_radius * drop_radius)
        ui -= dp[2] * wp.exp(-r2)
    u[tid] = ui
    h_new[tid] = hc + ui * dt


@wp.kernel
def wave_commit(
    rest_height: float,
    h_new: wp.array[float],
    start: int,
    x: wp.array[wp.vec3],
):
    tid = wp.tid()
    p = x[start + tid]
    x[start + tid] = wp.vec3(p[0], rest_height + h_new[tid], p[2])


# -- self-repulsion through the engine's neighbour grid ---------------------------------------
@wp.kernel
def self_repulsion(
    # Model:
    grid: wp.uint64,
    member: wp.array[wp.int32],  # 1 for particles that take part
    thickness: float,  # [m] contact distance
    stiffness: float,  # [N/m]
    damping: float,  # [N s/m] on the approach speed
    # State in:
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    alive: wp.array[wp.int32],
    # Out (accumulated):
    forces: wp.array[wp.vec3],
):
    """Penalty force between member particles closer than ``thickness`` (cloth folding
    onto itself, bodies touching). Each particle gathers its own contacts in the grid's
    stable order: deterministic, no atomics."""
    i = wp.tid()
    if member[i] == 0 or alive[i] == 0:
        return
    xi = x[i]
    vi = v[i]
    f = wp.vec3(0.0)
    for j in wp.hash_grid_query(grid, xi, thickness):
        if j != i and member[j] != 0 and alive[j] != 0:
            d = xi - x[j]
            l2 = wp.length_sq(d)
            if l2 < thickness * thickness and l2 > 0.0:
                l = wp.sqrt(l2)
                n = d / l
                vn = wp.dot(vi - v[j], n)
                f = f + n * (stiffness * (thickness - l) - damping * wp.min(vn, 0.0))
    forces[i] = forces[i] + f


# -- cloth aerodynamics: pressure drag on the faces ---------------------------------------------
@wp.kernel
def cloth_air(
    # Model:
    offsets: wp.array[wp.int32],  # vertex -> adjacent-face CSR (sim.springs.normals)
    corners: wp.array[wp.vec2i],
    start: int,  # first particle of the mesh
    half_rho_c: float,  # 0.5 * air density [kg/m^3] * pressure coefficient
    wind: wp.vec3,  # mean air velocity [m/s]
    gust: wp.vec3,  # gust amplitude [m/s]
    gust_omega: float,  # [rad/s]
    # State in:
    time: wp.array[wp.float64],
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    # Out (accumulated):
    forces: wp.array[wp.vec3],
):
    """Each face feels F = -1/2 rho C A (v_rel . n) |v_rel . n| n (air pushing on the face
    along its normal; v_rel = face velocity - wind); a vertex takes a third of each of its
    faces' forces, gathered in the CSR order (no atomics). The wind gusts with
    sin(omega t) read from the device clock, so it runs inside CUDA graphs."""
    t = wp.tid()
    i = start + t
    tt = float(time[0])
    air = wind + gust * wp.sin(gust_omega * tt) + wp.vec3(gust[2], 0.0, -gust[0]) * (
        0.5 * wp.sin(1.7 * gust_omega * tt + 1.0))
    xi = x[i]
    vi = v[i]
    f = wp.vec3(0.0)
    for e in range(offsets[t], offsets[t + 1]):
        bc = corners[e]
        b = start + bc[0]
        c = start + bc[1]
        n2a = wp.cross(x[b] - xi, x[c] - xi)  # |n2a| = 2 A
        ln = wp.length(n2a)
        if ln > 0.0:
            n = n2a / ln
            vn = wp.dot((vi + v[b] + v[c]) * (1.0 / 3.0) - air, n)
            f = f - n * (half_rho_c * 0.5 * ln * vn * wp.abs(vn) / 3.0)
    forces[i] = forces[i] + f
