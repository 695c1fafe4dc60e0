"""Compiled kernels of :mod:`lmpcil.vehicle.multibody` (numba): the multi-body right-hand
side and the adaptive Dormand-Prince 5(4) integrator.

The parameter vector ``q`` is laid out as :data:`lmpcil.vehicle.multibody.PARAMETER_NAMES`
(CommonRoad's parameter names); the state ``z`` is CommonRoad's 29-state multi-body state
followed by the speed controller's integrator.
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


@njit(cache=True, error_model="numpy")
def rhs(z, u_steer, q, f, w):
    # w: scratch of 18 (wheel forces x, y, z, suspension forces, joint forces)
    m = q[0]
    m_s = q[1]
    m_uf = q[2]
    m_ur = q[3]
    a = q[4]
    b = q[5]
    I_z = q[6]
    I_Phi_s = q[7]
    I_y_s = q[8]
    I_xz_s = q[9]
    I_uf = q[10]
    I_ur = q[11]
    I_y_w = q[12]
    K_zt = q[13]
    R_w = q[14]
    T_f = q[15]
    T_r = q[16]
    h_s = q[17]
    h_raf = q[18]
    h_rar = q[19]
    K_sf = q[20]
    K_sdf = q[21]
    K_sr = q[22]
    K_sdr = q[23]
    K_tsf = q[24]
    K_tsr = q[25]
    K_ras = q[26]
    K_rad = q[27]
    K_lt = q[28]
    D_f = q[29]
    D_r = q[30]
    E_f = q[31]
    E_r = q[32]
    T_sb = q[33]
    T_se = q[34]
    steer_min = q[35]
    steer_max = q[36]
    steer_v_min = q[37]
    steer_v_max = q[38]
    long_v_min = q[39]
    long_v_max = q[40]
    long_v_switch = q[41]
    long_a_max = q[42]
    p_hx1 = q[43]
    p_vx1 = q[44]
    p_dx1 = q[45]
    p_dx3 = q[46]
    p_cx1 = q[47]
    p_ex1 = q[48]
    p_kx1 = q[49]
    p_hy1 = q[50]
    p_hy3 = q[51]
    p_vy1 = q[52]
    p_vy3 = q[53]
    p_dy1 = q[54]
    p_dy3 = q[55]
    p_cy1 = q[56]
    p_ey1 = q[57]
    p_ky1 = q[58]
    r_hx1 = q[59]
    r_bx1 = q[60]
    r_bx2 = q[61]
    r_cx1 = q[62]
    r_ex1 = q[63]
    r_hy1 = q[64]
    r_by1 = q[65]
    r_by2 = q[66]
    r_by3 = q[67]
    r_cy1 = q[68]
    r_ey1 = q[69]
    r_vy1 = q[70]
    r_vy3 = q[71]
    r_vy4 = q[72]
    r_vy5 = q[73]
    r_vy6 = q[74]
    v_set = q[75]
    k_p = q[76]
    k_i = q[77]
    a_y_ext = q[78]
    g = 9.81
    delta = z[2]
    vx = z[3]
    r = z[5]
    phi = z[6]
    dphi = z[7]
    theta = z[8]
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
    # Inputs through CommonRoad's limits.
    if (delta <= steer_min and u_steer <= 0.0) or (delta >= steer_max and u_steer >= 0.0):
        sv = 0.0
    elif u_steer <= steer_v_min:
        sv = steer_v_min
    elif u_steer >= steer_v_max:
        sv = steer_v_max
    else:
        sv = u_steer
    acc = k_p * (v_set - vx) + k_i * z[29]
    top = long_a_max * long_v_switch / vx if vx > long_v_switch else long_a_max
    if (vx <= long_v_min and acc <= 0.0) or (vx >= long_v_max and acc >= 0.0):
        acc = 0.0
    elif acc <= -long_a_max:
        acc = -long_a_max
    elif acc >= top:
        acc = top
    cd = math.cos(delta)
    sd = math.sin(delta)
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    fx = w[0:4]
    fy = w[4:8]
    fz = w[8:12]
    fs = w[12:16]
    for c in range(4):
        front = c < 2
        side = 1.0 if c % 2 == 0 else -1.0
        if front:
            ax_roll = z[13]
            ax_droll = z[14]
            ax_z = z[16]
            ax_dz = z[17]
            track = T_f
            lever = a
            kspring = K_sf
            kdamp = K_sdf
            ktors = K_tsf
            load = m_s * g * b / (2.0 * (a + b))
        else:
            ax_roll = z[18]
            ax_droll = z[19]
            ax_z = z[21]
            ax_dz = z[22]
            track = T_r
            lever = -b
            kspring = K_sr
            kdamp = K_sdr
            ktors = K_tsr
            load = m_s * g * a / (2.0 * (a + b))
        half = 0.5 * track * side
        # Vertical tire force from the unsprung mass's heave and roll.
        fz[c] = (ax_z + R_w * (math.cos(ax_roll) - 1.0) - half * math.sin(ax_roll)) * K_zt
        # Wheel-centre speed along the wheel, slip ratio and slip angle.
        if front:
            uw = (vx + half * r) * cd + (vy + a * r) * sd
        else:
            uw = vx + half * r
        if uw < 0.0:
            uw = 0.0
        kappa = 1.0 - R_w * z[23 + c] / uw
        alpha = math.atan((vy + lever * r - ax_droll * (R_w - ax_z)) / (vx + half * r))
        if front:
            alpha -= delta
        # Suspension travel and its rate, camber.
        zsus = (h_s - R_w + ax_z - zs) / cphi - h_s + R_w + lever * theta + half * (phi - ax_roll)
        dzsus = ax_dz - dzs + lever * dtheta + half * (dphi - ax_droll)
        if front:
            gamma = phi + side * (D_f * zsus + E_f * zsus * zsus)
        else:
            gamma = phi + side * (D_r * zsus + E_r * zsus * zsus)
        fs[c] = load - zsus * kspring - dzsus * kdamp + side * (phi - ax_roll) * ktors / track
        # Pure-slip magic formulas (longitudinal: CommonRoad's sign convention, its vertical
        # shift inside the sine).
        kx = -kappa + p_hx1
        mux = p_dx1 * (1.0 - p_dx3 * gamma * gamma)
        dx = mux * fz[c]
        bx = fz[c] * p_kx1 / (p_cx1 * dx)
        f0x = dx * math.sin(
            p_cx1 * math.atan(bx * kx - p_ex1 * (bx * kx - math.atan(bx * kx))) + fz[c] * p_vx1
        )
        sg = _sgn(gamma)
        ay = alpha + sg * (p_hy1 + p_hy3 * abs(gamma))
        muy = p_dy1 * (1.0 - p_dy3 * gamma * gamma)
        dy = muy * fz[c]
        by = fz[c] * p_ky1 / (p_cy1 * dy)
        f0y = dy * math.sin(
            p_cy1 * math.atan(by * ay - p_ey1 * (by * ay - math.atan(by * ay)))
        ) + sg * fz[c] * (p_vy1 + p_vy3 * abs(gamma))
        # Combined-slip weighting.
        bxa = r_bx1 * _cos_atan(r_bx2 * kappa)
        ax0 = bxa * r_hx1
        axs = bxa * (alpha + r_hx1)
        fx[c] = (
            f0x
            / math.cos(r_cx1 * math.atan(ax0 - r_ex1 * (ax0 - math.atan(ax0))))
            * math.cos(r_cx1 * math.atan(axs - r_ex1 * (axs - math.atan(axs))))
        )
        byk = r_by1 * _cos_atan(r_by2 * (alpha - r_by3))
        ky0 = byk * r_hy1
        kys = byk * (kappa + r_hy1)
        dvy = muy * fz[c] * (r_vy1 + r_vy3 * gamma) * _cos_atan(r_vy4 * alpha)
        fy[c] = f0y / math.cos(r_cy1 * math.atan(ky0 - r_ey1 * (ky0 - math.atan(ky0)))) * math.cos(
            r_cy1 * math.atan(kys - r_ey1 * (kys - math.atan(kys)))
        ) + dvy * math.sin(r_vy5 * math.atan(r_vy6 * kappa))
    # Compliant lateral joints between the sprung and unsprung masses (front, rear).
    fra = w[16:18]
    for ax in range(2):
        if ax == 0:
            roll, droll, hz, dhz, dyj, rc, lever = z[13], z[14], z[16], z[17], z[27], h_raf, a
            vyu = z[15]
        else:
            roll, droll, hz, dhz, dyj, rc, lever = z[18], z[19], z[21], z[22], z[28], h_rar, -b
            vyu = z[20]
        dz_ax = h_s - R_w + hz - zs
        dphi_ax = phi - roll
        pos = dz_ax * sphi - dyj * cphi - (rc - R_w) * math.sin(dphi_ax)
        vel = (
            (dz_ax * cphi + dyj * sphi) * dphi
            + (dhz - dzs) * sphi
            - (vy + lever * r - vyu) * cphi
            - (rc - R_w) * math.cos(dphi_ax) * (dphi - droll)
        )
        fra[ax] = pos * K_ras + vel * K_rad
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
        lat_f * a
        + (fy[1] - fy[0]) * 0.5 * T_f * sd
        + (fx[0] - fx[1]) * 0.5 * T_f * cd
        + (fx[2] - fx[3]) * 0.5 * T_r
        - fy_r * b
    )
    sum_y = (fra[0] + fra[1]) * cphi + (fs_f + fs_r) * sphi
    sum_l = (
        0.5 * T_f * (fs[0] - fs[1])
        + 0.5 * T_r * (fs[2] - fs[3])
        - fra[0] / cphi * (h_s - zs - R_w + z[16] - (h_raf - R_w) * math.cos(z[13]))
        - fra[1] / cphi * (h_s - zs - R_w + z[21] - (h_rar - R_w) * math.cos(z[18]))
    )
    sum_z = (fs_f + fs_r) * cphi - (fra[0] + fra[1]) * sphi
    sum_m = a * fs_f - b * fs_r + (long_f + fx_r) * (h_s - zs)
    beta = math.atan(vy / vx)
    speed = math.sqrt(vx * vx + vy * vy)
    f[0] = math.cos(beta + z[4]) * speed
    f[1] = math.sin(beta + z[4]) * speed
    f[2] = sv
    f[3] = sum_x / m + r * vy
    f[4] = r
    f[5] = (sum_n + I_xz_s / I_Phi_s * sum_l) / (I_z - I_xz_s * I_xz_s / I_Phi_s)
    f[6] = dphi
    f[7] = (I_xz_s / I_z * sum_n + sum_l) / (I_Phi_s - I_xz_s * I_xz_s / I_z)
    f[8] = dtheta
    f[9] = sum_m / I_y_s
    f[10] = sum_y / m_s - r * vx + a_y_ext
    f[11] = dzs
    f[12] = g - sum_z / m_s
    for ax in range(2):
        o = 13 + 5 * ax
        roll = z[o]
        hz = z[o + 3]
        cr = math.cos(roll)
        sr = math.sin(roll)
        tw = T_f if ax == 0 else T_r
        rc = h_raf if ax == 0 else h_rar
        inertia = I_uf if ax == 0 else I_ur
        mass = m_uf if ax == 0 else m_ur
        lo = 2 * ax
        ro = 2 * ax + 1
        lat = lat_f if ax == 0 else fy_r
        l_u = (
            0.5 * tw * (fs[ro] - fs[lo])
            - fra[ax] * (rc - R_w)
            + fz[lo] * (R_w * sr + 0.5 * tw * cr - K_lt * fy[lo])
            - fz[ro] * (-R_w * sr + 0.5 * tw * cr + K_lt * fy[ro])
            - lat * (R_w - hz)
        )
        f[o] = z[o + 1]
        f[o + 1] = l_u / inertia
        f[o + 2] = (lat - fra[ax] * cphi - (fs[lo] + fs[ro]) * sphi) / mass - r * vx + a_y_ext
        f[o + 3] = z[o + 4]
        f[o + 4] = g - (fz[lo] + fz[ro] + fra[ax] * sphi - (fs[lo] + fs[ro]) * cphi) / mass
    torque = m * R_w * acc
    t_brake = torque if acc <= 0.0 else 0.0
    t_engine = torque if acc > 0.0 else 0.0
    for c in range(4):
        if c < 2:
            drive = 0.5 * T_sb * t_brake + 0.5 * T_se * t_engine
        else:
            drive = 0.5 * (1.0 - T_sb) * t_brake + 0.5 * (1.0 - T_se) * t_engine
        f[23 + c] = 0.0 if z[23 + c] < 0.0 else (-R_w * fx[c] + drive) / I_y_w
    f[27] = vy + a * r - z[15]
    f[28] = vy - b * r - z[20]
    f[29] = v_set - vx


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
