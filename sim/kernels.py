"""Warp kernels of the voxel-beam model. Free functions over flat arrays; sheets are the first launch dimension.

Voxel state per sheet b and voxel v: displacement from the rest lattice (m), orientation (unit quaternion),
linear and angular velocity (in the relaxation's scaled time). Every bond is an Euler-Bernoulli beam between
two voxel centres with Voxelyze's stiffness terms (N/m, N, N m); see ``bond_forces``.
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


@wp.kernel
def bond_forces(
    disp: wp.array2d(dtype=wp.vec3d),
    rot: wp.array2d(dtype=wp.quat),
    bond_neg: wp.array(dtype=wp.int32),
    bond_pos: wp.array(dtype=wp.int32),
    bond_axis: wp.array(dtype=wp.int32),
    bond_modulus: wp.array2d(dtype=float),
    growth: wp.array2d(dtype=float),
    actuation: wp.array(dtype=float),
    voxel_size: float,
    divergence_strain: float,
    done: wp.array(dtype=wp.int32),
    f_neg: wp.array2d(dtype=wp.vec3),
    m_neg: wp.array2d(dtype=wp.vec3),
    m_pos: wp.array2d(dtype=wp.vec3),
    overstrained: wp.array(dtype=wp.int32),
):
    """Beam force and moments of every bond, in world axes.

    The beam is read in the bond's mid frame: the low-end voxel's orientation turned by half of the high
    end's rotation relative to it, so that both ends are treated alike (mirror images give mirror
    images). In that frame, with the bond axis on local x, d is the high end's offset and the two ends
    are turned by -t/2 and +t/2. With E the bond's series modulus and L the nominal voxel size, the
    stiffness terms are Voxelyze's: axial E L^2 / L_rest (the rest length follows both voxels' current
    sizes), shear b1 = E L, coupling b2 = E L^2 / 2, bending b3 = E L^3 / 6, torsion a2 = E L^3 / 12
    (Poisson's ratio 0). For small turns this equals Voxelyze's small-angle beam read in the low end's
    frame. The high end gets the opposite force. Voxelyze's two end moments do not balance the force
    couple once the bond is stretched or sheared, which makes a free body spin; the imbalance is split
    evenly between the two ends so that every bond conserves linear and angular momentum exactly.
    """
    b, k = wp.tid()
    if done[b] != 0:
        return
    n = bond_neg[k]
    p = bond_pos[k]
    axis = bond_axis[k]
    size = voxel_size
    qn = rot[b, n]
    turn = quat_to_rotvec(wp.quat_inverse(qn) * rot[b, p])
    mid = qn * rotvec_to_quat(0.5 * turn)
    # Displacements are kept in float64 so that neighbour differences stay exact to well below a micrometre.
    offset = axis_vector(axis) * size + wp.vec3(disp[b, p] - disp[b, n])
    d = to_bond_frame(wp.quat_rotate_inv(mid, offset), axis)
    t = to_bond_frame(turn, axis)

    rest = size * (1.0 + 0.5 * (growth[b, n] + growth[b, p]) * actuation[b])
    strain = d[0] / rest - 1.0
    if not (wp.abs(strain) < divergence_strain):
        overstrained[b] = 1

    e = bond_modulus[b, k]
    b1 = e * size
    b2 = 0.5 * e * size * size
    half_b3 = e * size * size * size / 12.0
    a2 = e * size * size * size / 12.0
    force = wp.vec3(e * size * size * strain, b1 * d[1], b1 * d[2])
    moment_n = wp.vec3(a2 * t[0], -b2 * d[2] + half_b3 * t[1], b2 * d[1] + half_b3 * t[2])
    moment_p = wp.vec3(-a2 * t[0], -b2 * d[2] - half_b3 * t[1], b2 * d[1] - half_b3 * t[2])
    imbalance = moment_n + moment_p - wp.cross(d, force)
    moment_n = moment_n - 0.5 * imbalance
    moment_p = moment_p - 0.5 * imbalance

    f_neg[b, k] = wp.quat_rotate(mid, from_bond_frame(force, axis))
    m_neg[b, k] = wp.quat_rotate(mid, from_bond_frame(moment_n, axis))
    m_pos[b, k] = wp.quat_rotate(mid, from_bond_frame(moment_p, axis))


@wp.kernel
def gather_forces(
    voxel_bond: wp.array2d(dtype=wp.int32),
    voxel_side: wp.array2d(dtype=wp.int32),
    f_neg: wp.array2d(dtype=wp.vec3),
    m_neg: wp.array2d(dtype=wp.vec3),
    m_pos: wp.array2d(dtype=wp.vec3),
    done: wp.array(dtype=wp.int32),
    force: wp.array2d(dtype=wp.vec3),
    moment: wp.array2d(dtype=wp.vec3),
):
    """Sum each voxel's bond forces in a fixed slot order: no atomics, the same result on every run."""
    b, v = wp.tid()
    if done[b] != 0:
        return
    f = wp.vec3()
    m = wp.vec3()
    for s in range(6):
        k = voxel_bond[v, s]
        if k >= 0:
            if voxel_side[v, s] == 0:
                f = f + f_neg[b, k]
                m = m + m_neg[b, k]
            else:
                f = f - f_neg[b, k]
                m = m + m_pos[b, k]
    force[b, v] = f
    moment[b, v] = m


@wp.kernel
def partial_sums(
    force: wp.array2d(dtype=wp.vec3),
    moment: wp.array2d(dtype=wp.vec3),
    vel: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
    mass: wp.array2d(dtype=float),
    inertia: wp.array2d(dtype=float),
    voxel_size: float,
    voxel_count: int,
    chunks: int,
    done: wp.array(dtype=wp.int32),
    power: wp.array2d(dtype=float),
    kinetic: wp.array2d(dtype=float),
    drive: wp.array2d(dtype=float),
    residual: wp.array2d(dtype=float),
):
    """Per-sheet sums over a fixed strided chunk of voxels (deterministic two-level reduction).

    power = F.v + M.w, kinetic = m v^2 + J w^2, drive = F^2/m + M^2/J, and residual = the largest
    |F|/(m L) or |M|/J: with the stiffness-scaled masses this is the step each voxel would take alone.
    """
    b, r = wp.tid()
    if done[b] != 0:
        return
    p = float(0.0)
    ke = float(0.0)
    dr = float(0.0)
    res = float(0.0)
    for v in range(r, voxel_count, chunks):
        f = force[b, v]
        m = moment[b, v]
        u = vel[b, v]
        w = omega[b, v]
        mv = mass[b, v]
        jv = inertia[b, v]
        p += wp.dot(f, u) + wp.dot(m, w)
        ke += mv * wp.dot(u, u) + jv * wp.dot(w, w)
        dr += wp.dot(f, f) / mv + wp.dot(m, m) / jv
        res = wp.max(res, wp.max(wp.length(f) / (mv * voxel_size), wp.length(m) / jv))
    power[b, r] = p
    kinetic[b, r] = ke
    drive[b, r] = dr
    residual[b, r] = res


@wp.kernel
def fire_control(
    power: wp.array2d(dtype=float),
    kinetic: wp.array2d(dtype=float),
    drive: wp.array2d(dtype=float),
    residual_parts: wp.array2d(dtype=float),
    overstrained: wp.array(dtype=wp.int32),
    chunks: int,
    ramp_steps: int,
    max_steps: int,
    tolerance: float,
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
    mix: wp.array(dtype=float),
    quench: wp.array(dtype=wp.int32),
    steps: wp.array(dtype=wp.int32),
    actuation: wp.array(dtype=float),
    residual: wp.array(dtype=float),
    done: wp.array(dtype=wp.int32),
    converged: wp.array(dtype=wp.int32),
    diverged: wp.array(dtype=wp.int32),
):
    """One sheet's relaxation bookkeeping: settle and divergence tests, then the FIRE dt/alpha update."""
    b = wp.tid()
    if done[b] != 0:
        return
    p = float(0.0)
    ke = float(0.0)
    dr = float(0.0)
    res = float(0.0)
    for r in range(chunks):
        p += power[b, r]
        ke += kinetic[b, r]
        dr += drive[b, r]
        res = wp.max(res, residual_parts[b, r])
    if overstrained[b] != 0 or not (wp.isfinite(p) and wp.isfinite(ke) and wp.isfinite(dr) and wp.isfinite(res)):
        diverged[b] = 1
        done[b] = 1
        return
    residual[b] = res
    step = steps[b]
    if step >= ramp_steps and res < tolerance:
        converged[b] = 1
        done[b] = 1
        return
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
    done: wp.array(dtype=wp.int32),
    disp: wp.array2d(dtype=wp.vec3d),
    rot: wp.array2d(dtype=wp.quat),
    vel: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
):
    """Semi-implicit Euler step with FIRE's velocity mixing (or plain viscous damping when alpha = mix = 0).

    The mixing steers v towards M^-1 F in the mass metric, so it never creates linear or angular momentum.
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
    if quench[b] != 0:
        u = wp.vec3()
        w = wp.vec3()
    else:
        u = (1.0 - a) * u + (c * im) * f
        w = (1.0 - a) * w + (c * ij) * m
    u = (u + (h * im) * f) * (1.0 - damping)
    w = (w + (h * ij) * m) * (1.0 - damping)
    vel[b, v] = u
    omega[b, v] = w
    disp[b, v] = disp[b, v] + wp.vec3d(h * u)
    rot[b, v] = wp.normalize(rotvec_to_quat(w * h) * rot[b, v])
