"""Warp kernels of the voxel-beam model. Free functions over flat arrays; sheets are the first launch dimension.

Voxel state per sheet b and voxel v: displacement from the rest lattice (m), orientation (unit quaternion),
linear and angular velocity (in the relaxation's scaled time). Every bond is an Euler-Bernoulli beam between
two voxel centres with Voxelyze's stiffness terms (N/m, N, N m); see ``beam``.
"""

import warp as wp

# The relaxation needs no gradients; skipping the adjoint code halves compile time.
wp.set_module_options({"enable_backward": False})


@wp.func
def to_bond_frame(v: wp.vec3, axis: int):
    # A cyclic permutation (a proper rotation) that puts the bond axis on local x.
    if axis == 0:
        return v
    if axis == 1:
        return wp.vec3(v[1], v[2], v[0])
    return wp.vec3(v[2], v[0], v[1])


@wp.func
def from_bond_frame(v: wp.vec3, axis: int):
    if axis == 0:
        return v
    if axis == 1:
        return wp.vec3(v[2], v[0], v[1])
    return wp.vec3(v[1], v[2], v[0])


@wp.func
def axis_vector(axis: int):
    if axis == 0:
        return wp.vec3(1.0, 0.0, 0.0)
    if axis == 1:
        return wp.vec3(0.0, 1.0, 0.0)
    return wp.vec3(0.0, 0.0, 1.0)


@wp.func
def quat_to_rotvec(q: wp.quat):
    v = wp.vec3(q[0], q[1], q[2])
    w = q[3]
    if w < 0.0:
        v = -v
        w = -w
    s = wp.length(v)
    if s < 1.0e-7:
        return v * (2.0 / w)
    return v * (2.0 * wp.atan2(s, w) / s)


@wp.func
def rotvec_to_quat(r: wp.vec3):
    angle = wp.length(r)
    if angle < 1.0e-12:
        return wp.quat_identity()
    return wp.quat_from_axis_angle(r / angle, angle)


@wp.func
def series_modulus(e_lo: float, e_hi: float):
    # Voxelyze's modulus of a bond between two materials: springs in series.
    return 2.0 * e_lo * e_hi / (e_lo + e_hi)


@wp.kernel
def voxel_masses(
    voxel_nbr: wp.array2d(dtype=wp.int32),
    modulus: wp.array2d(dtype=float),
    translation_row: float,
    rotation_row: float,
    mass: wp.array2d(dtype=float),
    inertia: wp.array2d(dtype=float),
):
    """Stiffness-scaled mass and inertia of each voxel: its bonds' summed E times a Gershgorin row bound."""
    b, v = wp.tid()
    total = float(0.0)
    for slot in range(6):
        other = voxel_nbr[v, slot]
        if other >= 0:
            total += series_modulus(modulus[b, v], modulus[b, other])
    mass[b, v] = total * translation_row
    inertia[b, v] = total * rotation_row


@wp.func
def beam(
    q_lo: wp.quat,
    q_hi: wp.quat,
    x_lo: wp.vec3d,
    x_hi: wp.vec3d,
    e_lo: float,
    e_hi: float,
    g_lo: float,
    g_hi: float,
    axis: int,
    size: float,
    actuation: float,
):
    """Beam force on the low end and the two end moments of one bond, in world axes; and its axial strain.

    The beam is read in the bond's mid frame: the low-end voxel's orientation turned by half of the high
    end's rotation relative to it, so that both ends are treated alike (mirror images give mirror
    images). In that frame, with the bond axis on local x, d is the high end's offset and the two ends
    are turned by -t/2 and +t/2. With E the series modulus of the two ends (Voxelyze's 2 E1 E2 / (E1 + E2))
    and L the nominal voxel size, the stiffness terms are Voxelyze's: axial E L^2 / L_rest (the rest length
    follows both voxels' current sizes, which grow by g * actuation), shear b1 = E L, coupling b2 = E L^2 / 2,
    bending b3 = E L^3 / 6, torsion a2 = E L^3 / 12 (Poisson's ratio 0). For small turns this equals
    Voxelyze's small-angle beam read in the low end's frame. The high end gets the opposite force.
    Voxelyze's two end moments do not balance the force couple once the bond is stretched or sheared, which
    makes a free body spin; the imbalance is split evenly between the two ends so that every bond conserves
    linear and angular momentum exactly.
    """
    rel = wp.quat_inverse(q_lo) * q_hi
    if rel[3] < 0.0:  # the same turn, the short way round
        rel = wp.quat(-rel[0], -rel[1], -rel[2], -rel[3])
    turn = quat_to_rotvec(rel)
    # Half of the turn without trigonometry: for a unit quaternion with w >= 0, normalize(q + 1) is its root.
    mid = q_lo * wp.normalize(wp.quat(rel[0], rel[1], rel[2], rel[3] + 1.0))
    frame = wp.quat_to_matrix(mid)  # one matrix serves the four rotations below
    # Displacements are kept in float64 so that neighbour differences stay exact to well below a micrometre.
    offset = axis_vector(axis) * size + wp.vec3(x_hi - x_lo)
    d = to_bond_frame(wp.transpose(frame) * offset, axis)
    t = to_bond_frame(turn, axis)

    rest = size * (1.0 + 0.5 * (g_lo + g_hi) * actuation)
    strain = d[0] / rest - 1.0
    e = series_modulus(e_lo, e_hi)
    b1 = e * size
    b2 = 0.5 * e * size * size
    half_b3 = e * size * size * size / 12.0
    a2 = e * size * size * size / 12.0
    force = wp.vec3(e * size * size * strain, b1 * d[1], b1 * d[2])
    moment_lo = wp.vec3(a2 * t[0], -b2 * d[2] + half_b3 * t[1], b2 * d[1] + half_b3 * t[2])
    moment_hi = wp.vec3(-a2 * t[0], -b2 * d[2] - half_b3 * t[1], b2 * d[1] - half_b3 * t[2])
    imbalance = moment_lo + moment_hi - wp.cross(d, force)
    moment_lo = moment_lo - 0.5 * imbalance
    moment_hi = moment_hi - 0.5 * imbalance
    return (
        frame * from_bond_frame(force, axis),
        frame * from_bond_frame(moment_lo, axis),
        frame * from_bond_frame(moment_hi, axis),
        strain,
    )


@wp.func
def voxel_terms(f: wp.vec3, m: wp.vec3, u: wp.vec3, w: wp.vec3, mv: float, jv: float, voxel_size: float,
                motion_weight: float):
    """One voxel's share of the sheet sums: power, kinetic, drive and its residual (see voxel_loads)."""
    power = wp.dot(f, u) + wp.dot(m, w)
    kinetic = mv * wp.dot(u, u) + jv * wp.dot(w, w)
    drive = wp.dot(f, f) / mv + wp.dot(m, m) / jv
    residual = wp.max(wp.length(f) / (mv * voxel_size), wp.length(m) / jv)
    residual = wp.max(residual, motion_weight * wp.max(wp.length(u) / voxel_size, wp.length(w)))
    return wp.vec4(power, kinetic, drive, residual)


@wp.kernel(enable_backward=False, module="unique")  # alone in its module: only it launches BLOCK wide
def voxel_loads(
    disp: wp.array2d(dtype=wp.vec3d),
    rot: wp.array2d(dtype=wp.quat),
    vel: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
    voxel_nbr: wp.array2d(dtype=wp.int32),
    modulus: wp.array2d(dtype=float),
    growth: wp.array2d(dtype=float),
    mass: wp.array2d(dtype=float),
    inertia: wp.array2d(dtype=float),
    actuation: wp.array(dtype=float),
    voxel_size: float,
    voxel_count: int,
    divergence_strain: float,
    motion_weight: float,
    done: wp.array(dtype=wp.int32),
    force: wp.array2d(dtype=wp.vec3),
    moment: wp.array2d(dtype=wp.vec3),
    sums: wp.array2d(dtype=wp.vec4),
    overstrained: wp.array(dtype=wp.int32),
):
    """Each voxel's net force and moment from its (up to six) beams, and its block's share of the sheet sums (CUDA).

    Launched over (B, V rounded up to whole blocks), one thread per voxel. Every bond is evaluated by both of
    its voxels through the same call with the same arguments, so the two ends get exactly opposite forces:
    no per-bond scratch and no atomics, and the result does not depend on the launch. Each block then
    reduces, in a fixed tree, power = F.v + M.w, kinetic = m v^2 + J w^2, drive = F^2/m + M^2/J and the
    residual = the largest |F|/(m L) or |M|/J (with the stiffness-scaled masses, the step each voxel would
    take alone) or, scaled by motion_weight, |v|/L or |w| (how far it moves in unit time), into
    sums[b, block]; fire_control adds the blocks up in order. The CPU runs bond_loads and voxel_sums
    instead, which give the same numbers.
    """
    b, v = wp.tid()
    if done[b] != 0:  # the same for a whole block: blocks never straddle two sheets
        return
    terms = wp.vec4()
    if v < voxel_count:
        a = actuation[b]
        f = wp.vec3()
        m = wp.vec3()
        for slot in range(6):
            other = voxel_nbr[v, slot]
            if other >= 0:
                lo = v
                hi = other
                if slot % 2 == 0:  # the neighbour lies on the low side
                    lo = other
                    hi = v
                pull, m_lo, m_hi, strain = beam(
                    rot[b, lo], rot[b, hi], disp[b, lo], disp[b, hi], modulus[b, lo], modulus[b, hi],
                    growth[b, lo], growth[b, hi], slot / 2, voxel_size, a)
                if not (wp.abs(strain) < divergence_strain):
                    overstrained[b] = 1
                if slot % 2 == 0:
                    f = f - pull
                    m = m + m_hi
                else:
                    f = f + pull
                    m = m + m_lo
        force[b, v] = f
        moment[b, v] = m
        terms = voxel_terms(f, m, vel[b, v], omega[b, v], mass[b, v], inertia[b, v], voxel_size, motion_weight)
    block = wp.block_dim()
    total = wp.tile_sum(wp.tile(wp.vec3(terms[0], terms[1], terms[2]), preserve_type=True))
    largest = wp.tile_max(wp.tile(terms[3]))
    if v % block == 0:
        t = total[0]
        sums[b, v / block] = wp.vec4(t[0], t[1], t[2], largest[0])


@wp.kernel
def bond_loads(
    disp: wp.array2d(dtype=wp.vec3d),
    rot: wp.array2d(dtype=wp.quat),
    voxel_nbr: wp.array2d(dtype=wp.int32),
    modulus: wp.array2d(dtype=float),
    growth: wp.array2d(dtype=float),
    actuation: wp.array(dtype=float),
    voxel_size: float,
    divergence_strain: float,
    done: wp.array(dtype=wp.int32),
    pull: wp.array3d(dtype=wp.vec3),
    moment_lo: wp.array3d(dtype=wp.vec3),
    moment_hi: wp.array3d(dtype=wp.vec3),
    overstrained: wp.array(dtype=wp.int32),
):
    """The beam of every bond once (CPU): the bond from voxel v along +axis into [b, v, axis].

    Launched over (B, V). On the CPU a thread is a loop iteration, so evaluating each beam once instead of
    from both ends (as voxel_loads does on CUDA, where threads are free and scratch costs bandwidth) halves
    the beams. The arguments are voxel_loads' to the bit.
    """
    b, v = wp.tid()
    if done[b] != 0:
        return
    a = actuation[b]
    for axis in range(3):
        other = voxel_nbr[v, 2 * axis + 1]
        if other >= 0:
            p, m_lo, m_hi, strain = beam(
                rot[b, v], rot[b, other], disp[b, v], disp[b, other], modulus[b, v], modulus[b, other],
                growth[b, v], growth[b, other], axis, voxel_size, a)
            if not (wp.abs(strain) < divergence_strain):
                overstrained[b] = 1
            pull[b, v, axis] = p
            moment_lo[b, v, axis] = m_lo
            moment_hi[b, v, axis] = m_hi


@wp.kernel
def voxel_sums(
    pull: wp.array3d(dtype=wp.vec3),
    moment_lo: wp.array3d(dtype=wp.vec3),
    moment_hi: wp.array3d(dtype=wp.vec3),
    vel: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
    voxel_nbr: wp.array2d(dtype=wp.int32),
    mass: wp.array2d(dtype=float),
    inertia: wp.array2d(dtype=float),
    voxel_size: float,
    motion_weight: float,
    done: wp.array(dtype=wp.int32),
    force: wp.array2d(dtype=wp.vec3),
    moment: wp.array2d(dtype=wp.vec3),
    sums: wp.array2d(dtype=wp.vec4),
):
    """Each voxel's net force and moment from bond_loads' beams, added in voxel_loads' order (CPU).

    Launched over (B, V). Each voxel writes its own entry of sums: Warp's CPU tiles are one thread wide, and
    their one shared arena would keep two threads from stepping two shards at once.
    """
    b, v = wp.tid()
    if done[b] != 0:
        return
    f = wp.vec3()
    m = wp.vec3()
    for slot in range(6):
        other = voxel_nbr[v, slot]
        if other >= 0:
            if slot % 2 == 0:  # the neighbour lies on the low side: this voxel is the bond's high end
                f = f - pull[b, other, slot / 2]
                m = m + moment_hi[b, other, slot / 2]
            else:
                f = f + pull[b, v, slot / 2]
                m = m + moment_lo[b, v, slot / 2]
    force[b, v] = f
    moment[b, v] = m
    sums[b, v] = voxel_terms(f, m, vel[b, v], omega[b, v], mass[b, v], inertia[b, v], voxel_size, motion_weight)


def _fire_control_kernel(blocks: bool):
    """The per-sheet control kernel; as for the force kernel, the CPU version has no tiles."""

    def fire_control(
        sums: wp.array2d(dtype=wp.vec4),
        overstrained: wp.array(dtype=wp.int32),
        ramp_steps: int,
        max_steps: int,
        tolerance: float,
        settle_steps: int,
        dt_max: float,
        dt_min: float,
        alpha_start: float,
        alpha_decay: float,
        dt_grow: float,
        dt_shrink: float,
        delay_steps: int,
        use_fire: int,
        dt: wp.array(dtype=float),
        alpha: wp.array(dtype=float),
        positive_steps: wp.array(dtype=wp.int32),
        calm_steps: wp.array(dtype=wp.int32),
        mix: wp.array(dtype=float),
        quench: wp.array(dtype=wp.int32),
        steps: wp.array(dtype=wp.int32),
        actuation: wp.array(dtype=float),
        residual: wp.array(dtype=float),
        done: wp.array(dtype=wp.int32),
        converged: wp.array(dtype=wp.int32),
        diverged: wp.array(dtype=wp.int32),
    ):
        """One sheet's relaxation bookkeeping: settle and divergence tests, then the FIRE dt/alpha update.

        Launched tiled, one block per sheet: each lane adds up a fixed strided share of the sheet's block sums,
        the lanes are reduced in a fixed tree, and the first lane does the rest.
        """
        b, lane = wp.tid()
        if done[b] != 0:
            return
        p = float(0.0)
        ke = float(0.0)
        dr = float(0.0)
        res = float(0.0)
        for r in range(lane, sums.shape[1], wp.block_dim()):
            part = sums[b, r]
            p += part[0]
            ke += part[1]
            dr += part[2]
            res = wp.max(res, part[3])
        if wp.static(blocks):
            total = wp.tile_sum(wp.tile(wp.vec3(p, ke, dr), preserve_type=True))[0]
            p = total[0]
            ke = total[1]
            dr = total[2]
            res = wp.tile_max(wp.tile(res))[0]
        if lane != 0:
            return
        if overstrained[b] != 0 or not (wp.isfinite(p) and wp.isfinite(ke) and wp.isfinite(dr) and wp.isfinite(res)):
            diverged[b] = 1
            done[b] = 1
            return
        residual[b] = res
        step = steps[b]
        if step >= ramp_steps and res < tolerance:
            calm_steps[b] = calm_steps[b] + 1
            if calm_steps[b] >= settle_steps:
                converged[b] = 1
                done[b] = 1
                return
        else:
            calm_steps[b] = 0
        if step >= max_steps:
            done[b] = 1
            return

        if use_fire != 0:
            if p > 0.0:
                positive_steps[b] = positive_steps[b] + 1
                if positive_steps[b] > delay_steps:
                    dt[b] = wp.min(dt[b] * dt_grow, dt_max)
                    alpha[b] = alpha[b] * alpha_decay
                quench[b] = 0
            else:
                positive_steps[b] = 0
                dt[b] = wp.max(dt[b] * dt_shrink, dt_min)
                alpha[b] = alpha_start
                quench[b] = 1
            if dr > 0.0:
                mix[b] = alpha[b] * wp.sqrt(ke / dr)
            else:
                mix[b] = 0.0

        step += 1
        steps[b] = step
        ramp = wp.min(float(step) / float(ramp_steps), 1.0)
        actuation[b] = 0.5 - 0.5 * wp.cos(3.14159265358979 * ramp)

    return wp.kernel(fire_control, enable_backward=False, module="unique")


fire_control_blocks = _fire_control_kernel(True)
fire_control_voxels = _fire_control_kernel(False)


@wp.kernel
def integrate(
    force: wp.array2d(dtype=wp.vec3),
    moment: wp.array2d(dtype=wp.vec3),
    mass: wp.array2d(dtype=float),
    inertia: wp.array2d(dtype=float),
    dt: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
    mix: wp.array(dtype=float),
    quench: wp.array(dtype=wp.int32),
    damping: float,
    backtrack: float,
    done: wp.array(dtype=wp.int32),
    disp: wp.array2d(dtype=wp.vec3d),
    rot: wp.array2d(dtype=wp.quat),
    vel: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
):
    """Semi-implicit Euler step with FIRE's velocity mixing (or plain viscous damping when alpha = mix = 0).

    The mixing steers v towards M^-1 F in the mass metric, so it never creates linear or angular momentum.
    On a FIRE restart the velocities are zeroed, after stepping back by ``backtrack`` * dt * v (FIRE 2.0
    takes back half a step, since the uphill move happened somewhere within the last one).
    """
    b, v = wp.tid()
    if done[b] != 0:
        return
    h = dt[b]
    a = alpha[b]
    c = mix[b]
    im = 1.0 / mass[b, v]
    ij = 1.0 / inertia[b, v]
    f = force[b, v]
    m = moment[b, v]
    u = vel[b, v]
    w = omega[b, v]
    x = disp[b, v]
    q = rot[b, v]
    if quench[b] != 0:
        if backtrack > 0.0:
            x = x - wp.vec3d((backtrack * h) * u)
            q = wp.normalize(rotvec_to_quat(w * (-backtrack * h)) * q)
        u = wp.vec3()
        w = wp.vec3()
    else:
        u = (1.0 - a) * u + (c * im) * f
        w = (1.0 - a) * w + (c * ij) * m
    u = (u + (h * im) * f) * (1.0 - damping)
    w = (w + (h * ij) * m) * (1.0 - damping)
    vel[b, v] = u
    omega[b, v] = w
    disp[b, v] = x + wp.vec3d(h * u)
    rot[b, v] = wp.normalize(rotvec_to_quat(w * h) * q)
