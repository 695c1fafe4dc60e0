"""Compiled kernels of :mod:`lmpcil.vehicle.multibody` (numba): the multi-body right-hand
side and the adaptive Dormand-Prince 5(4) integrator.

The parameters ``q`` are a :class:`lmpcil.vehicle.multibody.MBParameters`, the named tuple
whose fields are :data:`~lmpcil.vehicle.multibody.PARAMETER_NAMES` (CommonRoad's parameter
names), read by name (``q.K_zt``): the layout is that one list, nothing here repeats it. The
state ``z`` is CommonRoad's 29-state multi-body state followed by the speed controller's
integrator.
"""

# ruff: noqa: N806, E501

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def _sgn(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@njit(cache=True, error_model="numpy")
def _cos_atan(v):
    # cos(atan(v)), exactly (atan's range is (-pi/2, pi/2), where the cosine is positive)
    return 1.0 / math.sqrt(1.0 + v * v)


_G = 9.81  # [m/s^2], as CommonRoad's


@njit(cache=True, error_model="numpy")
def _inputs(z, u_steer, q):
    """The steering rate and the speed controller's acceleration through CommonRoad's limits."""
    delta = z[2]
    vx = z[3]
    if (delta <= q.steer_min and u_steer <= 0.0) or (delta >= q.steer_max and u_steer >= 0.0):
        sv = 0.0
    elif u_steer <= q.steer_v_min:
        sv = q.steer_v_min
    elif u_steer >= q.steer_v_max:
        sv = q.steer_v_max
    else:
        sv = u_steer
    acc = q.k_p * (q.v_set - vx) + q.k_i * z[29]
    top = q.long_a_max * q.long_v_switch / vx if vx > q.long_v_switch else q.long_a_max
    if (vx <= q.long_v_min and acc <= 0.0) or (vx >= q.long_v_max and acc >= 0.0):
        acc = 0.0
    elif acc <= -q.long_a_max:
        acc = -q.long_a_max
    elif acc >= top:
        acc = top
    return sv, acc


@njit(cache=True, error_model="numpy")
def _tire(kappa, alpha, gamma, fzc, q):
    """A tire's longitudinal and lateral forces from its slip ratio, slip angle, camber and
    load: CommonRoad's magic formulas, pure slip weighted for combined slip."""
    # Pure-slip magic formulas (longitudinal: CommonRoad's sign convention, its vertical
    # shift inside the sine).
    kx = -kappa + q.p_hx1
    mux = q.p_dx1 * (1.0 - q.p_dx3 * gamma * gamma)
    dx = mux * fzc
    bx = fzc * q.p_kx1 / (q.p_cx1 * dx)
    f0x = dx * math.sin(
        q.p_cx1 * math.atan(bx * kx - q.p_ex1 * (bx * kx - math.atan(bx * kx))) + fzc * q.p_vx1
    )
    sg = _sgn(gamma)
    ay = alpha + sg * (q.p_hy1 + q.p_hy3 * abs(gamma))
    muy = q.p_dy1 * (1.0 - q.p_dy3 * gamma * gamma)
    dy = muy * fzc
    by = fzc * q.p_ky1 / (q.p_cy1 * dy)
    f0y = dy * math.sin(
        q.p_cy1 * math.atan(by * ay - q.p_ey1 * (by * ay - math.atan(by * ay)))
    ) + sg * fzc * (q.p_vy1 + q.p_vy3 * abs(gamma))
    # Combined-slip weighting.
    bxa = q.r_bx1 * _cos_atan(q.r_bx2 * kappa)
    ax0 = bxa * q.r_hx1
    axs = bxa * (alpha + q.r_hx1)
    fxc = (
        f0x
        / math.cos(q.r_cx1 * math.atan(ax0 - q.r_ex1 * (ax0 - math.atan(ax0))))
        * math.cos(q.r_cx1 * math.atan(axs - q.r_ex1 * (axs - math.atan(axs))))
    )
    byk = q.r_by1 * _cos_atan(q.r_by2 * (alpha - q.r_by3))
    ky0 = byk * q.r_hy1
    kys = byk * (kappa + q.r_hy1)
    dvy = muy * fzc * (q.r_vy1 + q.r_vy3 * gamma) * _cos_atan(q.r_vy4 * alpha)
    fyc = f0y / math.cos(q.r_cy1 * math.atan(ky0 - q.r_ey1 * (ky0 - math.atan(ky0)))) * math.cos(
        q.r_cy1 * math.atan(kys - q.r_ey1 * (kys - math.atan(kys)))
    ) + dvy * math.sin(q.r_vy5 * math.atan(q.r_vy6 * kappa))
    return fxc, fyc


@njit(cache=True, error_model="numpy")
def _corner(c, z, q, cd, sd, cphi, fx, fy, fz, fs):
    """Wheel corner ``c`` (front left, front right, rear left, rear right): its vertical tire
    force ``fz[c]``, suspension force ``fs[c]`` and tire forces ``fx[c]``, ``fy[c]``."""
    delta, vx, r, phi, dphi, theta, dtheta = z[2], z[3], z[5], z[6], z[7], z[8], z[9]
    vy, zs, dzs = z[10], z[11], z[12]
    front = c < 2
    side = 1.0 if c % 2 == 0 else -1.0
    if front:
        ax_roll = z[13]
        ax_droll = z[14]
        ax_z = z[16]
        ax_dz = z[17]
        track = q.T_f
        lever = q.a
        kspring = q.K_sf
        kdamp = q.K_sdf
        ktors = q.K_tsf
        load = q.m_s * _G * q.b / (2.0 * (q.a + q.b))
    else:
        ax_roll = z[18]
        ax_droll = z[19]
        ax_z = z[21]
        ax_dz = z[22]
        track = q.T_r
        lever = -q.b
        kspring = q.K_sr
        kdamp = q.K_sdr
        ktors = q.K_tsr
        load = q.m_s * _G * q.a / (2.0 * (q.a + q.b))
    half = 0.5 * track * side
    # Vertical tire force from the unsprung mass's heave and roll.
    fz[c] = (ax_z + q.R_w * (math.cos(ax_roll) - 1.0) - half * math.sin(ax_roll)) * q.K_zt
    # Wheel-centre speed along the wheel, slip ratio and slip angle.
    if front:
        uw = (vx + half * r) * cd + (vy + q.a * r) * sd
    else:
        uw = vx + half * r
    if uw < 0.0:
        uw = 0.0
    kappa = 1.0 - q.R_w * z[23 + c] / uw
    alpha = math.atan((vy + lever * r - ax_droll * (q.R_w - ax_z)) / (vx + half * r))
    if front:
        alpha -= delta
    # Suspension travel and its rate, camber.
    zsus = (
        (q.h_s - q.R_w + ax_z - zs) / cphi - q.h_s + q.R_w + lever * theta + half * (phi - ax_roll)
    )
    dzsus = ax_dz - dzs + lever * dtheta + half * (dphi - ax_droll)
    if front:
        gamma = phi + side * (q.D_f * zsus + q.E_f * zsus * zsus)
    else:
        gamma = phi + side * (q.D_r * zsus + q.E_r * zsus * zsus)
    fs[c] = load - zsus * kspring - dzsus * kdamp + side * (phi - ax_roll) * ktors / track
    fx[c], fy[c] = _tire(kappa, alpha, gamma, fz[c], q)


@njit(cache=True, error_model="numpy")
def _joints(z, q, cphi, sphi, fra):
    """The forces ``fra`` of the compliant lateral joints between the sprung and the unsprung
    masses (front, rear)."""
    r, phi, dphi, vy, zs, dzs = z[5], z[6], z[7], z[10], z[11], z[12]
    for ax in range(2):
        if ax == 0:
            roll, droll, hz, dhz, dyj, rc, lever = z[13], z[14], z[16], z[17], z[27], q.h_raf, q.a
            vyu = z[15]
        else:
            roll, droll, hz, dhz, dyj, rc, lever = z[18], z[19], z[21], z[22], z[28], q.h_rar, -q.b
            vyu = z[20]
        dz_ax = q.h_s - q.R_w + hz - zs
        dphi_ax = phi - roll
        pos = dz_ax * sphi - dyj * cphi - (rc - q.R_w) * math.sin(dphi_ax)
        vel = (
            (dz_ax * cphi + dyj * sphi) * dphi
            + (dhz - dzs) * sphi
            - (vy + lever * r - vyu) * cphi
            - (rc - q.R_w) * math.cos(dphi_ax) * (dphi - droll)
        )
        fra[ax] = pos * q.K_ras + vel * q.K_rad


@njit(cache=True, error_model="numpy")
def _wheel_spin(z, q, acc, fx, f):
    """The wheels' spin accelerations ``f[23:27]``: brake and drive torques of the speed
    controller's ``acc`` split between the axles, against the longitudinal tire forces."""
    torque = q.m * q.R_w * acc
    t_brake = torque if acc <= 0.0 else 0.0
    t_engine = torque if acc > 0.0 else 0.0
    for c in range(4):
        if c < 2:
            drive = 0.5 * q.T_sb * t_brake + 0.5 * q.T_se * t_engine
        else:
            drive = 0.5 * (1.0 - q.T_sb) * t_brake + 0.5 * (1.0 - q.T_se) * t_engine
        f[23 + c] = 0.0 if z[23 + c] < 0.0 else (-q.R_w * fx[c] + drive) / q.I_y_w


@njit(cache=True, error_model="numpy")
def rhs(z, u_steer, q, f, w):
    # w: scratch of 18 (wheel forces x, y, z, suspension forces, joint forces)
    delta = z[2]
    vx = z[3]
    r = z[5]
    phi = z[6]
    dphi = z[7]
    dtheta = z[9]
    vy = z[10]
    zs = z[11]
    dzs = z[12]
    if abs(vx) < 0.1:
        # Below 0.1 m/s CommonRoad switches to a kinematic model; a car at the 50 km/h this
        # plant is built for never gets there, so the car is reported as failed instead.
        for i in range(30):
            f[i] = np.nan
        return
    sv, acc = _inputs(z, u_steer, q)
    cd = math.cos(delta)
    sd = math.sin(delta)
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    fx = w[0:4]
    fy = w[4:8]
    fz = w[8:12]
    fs = w[12:16]
    for c in range(4):
        _corner(c, z, q, cd, sd, cphi, fx, fy, fz, fs)
    # Compliant lateral joints between the sprung and unsprung masses (front, rear).
    fra = w[16:18]
    _joints(z, q, cphi, sphi, fra)
    fx_f = fx[0] + fx[1]
    fy_f = fy[0] + fy[1]
    fx_r = fx[2] + fx[3]
    fy_r = fy[2] + fy[3]
    fs_f = fs[0] + fs[1]
    fs_r = fs[2] + fs[3]
    long_f = fx_f * cd - fy_f * sd
    lat_f = fy_f * cd + fx_f * sd
    sum_x = fx_r + long_f
    sum_n = (
        lat_f * q.a
        + (fy[1] - fy[0]) * 0.5 * q.T_f * sd
        + (fx[0] - fx[1]) * 0.5 * q.T_f * cd
        + (fx[2] - fx[3]) * 0.5 * q.T_r
        - fy_r * q.b
    )
    sum_y = (fra[0] + fra[1]) * cphi + (fs_f + fs_r) * sphi
    sum_l = (
        0.5 * q.T_f * (fs[0] - fs[1])
        + 0.5 * q.T_r * (fs[2] - fs[3])
        - fra[0] / cphi * (q.h_s - zs - q.R_w + z[16] - (q.h_raf - q.R_w) * math.cos(z[13]))
        - fra[1] / cphi * (q.h_s - zs - q.R_w + z[21] - (q.h_rar - q.R_w) * math.cos(z[18]))
    )
    sum_z = (fs_f + fs_r) * cphi - (fra[0] + fra[1]) * sphi
    sum_m = q.a * fs_f - q.b * fs_r + (long_f + fx_r) * (q.h_s - zs)
    beta = math.atan(vy / vx)
    speed = math.sqrt(vx * vx + vy * vy)
    f[0] = math.cos(beta + z[4]) * speed
    f[1] = math.sin(beta + z[4]) * speed
    f[2] = sv
    f[3] = sum_x / q.m + r * vy
    f[4] = r
    f[5] = (sum_n + q.I_xz_s / q.I_Phi_s * sum_l) / (q.I_z - q.I_xz_s * q.I_xz_s / q.I_Phi_s)
    f[6] = dphi
    f[7] = (q.I_xz_s / q.I_z * sum_n + sum_l) / (q.I_Phi_s - q.I_xz_s * q.I_xz_s / q.I_z)
    f[8] = dtheta
    f[9] = sum_m / q.I_y_s
    f[10] = sum_y / q.m_s - r * vx + q.a_y_ext
    f[11] = dzs
    f[12] = _G - sum_z / q.m_s
    for ax in range(2):
        o = 13 + 5 * ax
        roll = z[o]
        hz = z[o + 3]
        cr = math.cos(roll)
        sr = math.sin(roll)
        tw = q.T_f if ax == 0 else q.T_r
        rc = q.h_raf if ax == 0 else q.h_rar
        inertia = q.I_uf if ax == 0 else q.I_ur
        mass = q.m_uf if ax == 0 else q.m_ur
        lo = 2 * ax
        ro = 2 * ax + 1
        lat = lat_f if ax == 0 else fy_r
        l_u = (
            0.5 * tw * (fs[ro] - fs[lo])
            - fra[ax] * (rc - q.R_w)
            + fz[lo] * (q.R_w * sr + 0.5 * tw * cr - q.K_lt * fy[lo])
            - fz[ro] * (-q.R_w * sr + 0.5 * tw * cr + q.K_lt * fy[ro])
            - lat * (q.R_w - hz)
        )
        f[o] = z[o + 1]
        f[o + 1] = l_u / inertia
        f[o + 2] = (lat - fra[ax] * cphi - (fs[lo] + fs[ro]) * sphi) / mass - r * vx + q.a_y_ext
        f[o + 3] = z[o + 4]
        f[o + 4] = _G - (fz[lo] + fz[ro] + fra[ax] * sphi - (fs[lo] + fs[ro]) * cphi) / mass
    _wheel_spin(z, q, acc, fx, f)
    f[27] = vy + q.a * r - z[15]
    f[28] = vy - q.b * r - z[20]
    f[29] = q.v_set - vx


# Dormand-Prince 5(4) (Dormand & Prince 1980): nodes, stages and the error weights.
_C = np.array([0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0])
_A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
        [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
        [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
        [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
        [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
    ]
)
_E = np.array(
    [
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ]
)


@njit(cache=True, error_model="numpy")
def integrate(z, u_steer, q, span, rtol, atol, h, max_steps):
    """Advance ``z`` in place over ``span`` seconds; returns (status, next step, steps).

    status 0: done; 1: too many steps; 2: non-finite state or step too small."""
    n = z.shape[0]
    k = np.empty((7, n))
    y = np.empty(n)
    w = np.empty(18)
    rhs(z, u_steer, q, k[0], w)
    t = 0.0
    steps = 0
    while t < span:
        if steps >= max_steps:
            return 1, h, steps
        last = t + h >= span
        hh = span - t if last else h
        for s in range(1, 7):
            for i in range(n):
                acc = z[i]
                for j in range(s):
                    acc += hh * _A[s, j] * k[j, i]
                y[i] = acc
            rhs(y, u_steer, q, k[s], w)
        # y now holds the fifth-order solution (the last stage is evaluated at it: FSAL).
        err = 0.0
        for i in range(n):
            e = 0.0
            for j in range(7):
                e += _E[j] * k[j, i]
            sc = atol + rtol * max(abs(z[i]), abs(y[i]))
            err += (hh * e / sc) ** 2
        err = math.sqrt(err / n)
        steps += 1
        if not math.isfinite(err):
            if hh < 1e-13:
                return 2, h, steps
            h = 0.25 * hh
            continue
        if err <= 1.0:
            t = span if last else t + hh
            for i in range(n):
                z[i] = y[i]
            for i in range(n):
                k[0, i] = k[6, i]
            fac = 5.0 if err == 0.0 else min(5.0, 0.9 * err**-0.2)
            if not last:
                h = hh * fac
            elif fac > 1.0:
                h = max(h, hh * fac)
        else:
            h = hh * max(0.2, 0.9 * err**-0.2)
            if h < 1e-13:
                return 2, h, steps
    return 0, h, steps


@njit(cache=True, error_model="numpy")
def step_batch(zb, ub, active, q, span, rtol, atol, hb, max_steps, status, steps):
    for b in range(zb.shape[0]):
        if not active[b]:
            continue
        st, hn, ns = integrate(zb[b], ub[b], q, span, rtol, atol, hb[b], max_steps)
        status[b] = st
        steps[b] = ns
        hb[b] = hn
        if st != 0:
            active[b] = False


@njit(cache=True, error_model="numpy")
def rhs_batch(zb, ub, q, out):
    w = np.empty(18)
    for b in range(zb.shape[0]):
        rhs(zb[b], ub[b], q, out[b], w)
