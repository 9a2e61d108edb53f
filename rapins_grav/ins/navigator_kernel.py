"""The RAPINS navigator's numba kernel: the per-step loop of the true platform and the navigation computer.

`navigate_steps` is the loop that `ins.rapins.navigate` runs (the equations are in that module's docstring): one
numba kernel, compiled once and cached on disk, so that no Python runs per step. Its helpers (`exp_so3`, the
rotation of a rotation vector; the 3 x 3 product; the ellipsoid's radii and normal gravity) are numba functions of
plain floats and arrays. `warm` compiles them all with a run's argument types (the Makefile's install step).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rapins_grav.ins import earth


def earth_constants() -> np.ndarray:
    """The Earth model's constants in the order `navigate_steps` reads them from its `consts` argument.

    Returns
    -------
    ndarray, shape (7,)
        Earth rate (rad/s), WGS84 semi-major axis (m), first eccentricity squared, normal gravity at the equator
        (m/s^2), Somigliana's constant, and the normal-gravity gradients above and below the sea surface (1/s^2).
    """
    return np.array([earth.OMEGA_EARTH, earth.A_WGS84, earth.E2_WGS84, earth.GAMMA_EQUATOR, earth._K_SOMIGLIANA,
                     earth.FREE_AIR_GRADIENT, earth.UNDERWATER_GRADIENT])


@njit(cache=True)
def exp_so3(vx, vy, vz, out):
    """Rotation matrix of a rotation vector by Rodrigues' formula (a series near zero), written in place.

    Parameters
    ----------
    vx, vy, vz : float
        The rotation vector, rad.
    out : np.ndarray (3, 3)
        Receives the matrix.
    """
    th2 = vx * vx + vy * vy + vz * vz
    if th2 < 1e-24:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    out[0, 0] = 1.0 - b * (vy * vy + vz * vz)
    out[1, 1] = 1.0 - b * (vx * vx + vz * vz)
    out[2, 2] = 1.0 - b * (vx * vx + vy * vy)
    out[0, 1] = -a * vz + b * vx * vy
    out[1, 0] = a * vz + b * vx * vy
    out[0, 2] = a * vy + b * vx * vz
    out[2, 0] = -a * vy + b * vx * vz
    out[1, 2] = -a * vx + b * vy * vz
    out[2, 1] = a * vx + b * vy * vz


@njit(cache=True)
def _matmul3(a, b, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True)
def _radii(lat, a, e2):
    s = math.sin(lat)
    w = math.sqrt(1.0 - e2 * s * s)
    return a * (1.0 - e2) / (w * w * w), a / w


@njit(cache=True)
def _gamma(lat, h, ge, ksom, e2, fa, uw):
    s2 = math.sin(lat) ** 2
    g0 = ge * (1.0 + ksom * s2) / math.sqrt(1.0 - e2 * s2)
    return g0 + uw * (-h) if h < 0.0 else g0 - fa * h


@njit(cache=True)
def navigate_steps(dt, f_n, w_in, head_rate, gyro_drift, gyro_scale, accel_bias, accel_scale, log_xy, depth_meas,
              c_pn0, state0, k1, k2, damping_on, az_gain, kv1, kv2, kv3, consts, out_state, out_cpn, out_extra):
    """Per-step loop. Arrays are (n, ...) at the navigator steps.

    f_n (n,3): true specific force in true ENU; w_in (n,3): true ENU-frame inertial rate; head_rate (n,): hull
    heading rate; log_xy (n,2): log reading along platform x, y; state0: lat, lon, h, vE, vN, vU, K of the computer.
    out_state (n,7): computed lat, lon, h, vE, vN, vU, K_C. out_cpn (n,3,3): C_p^n. out_extra (n,4): measured
    specific force in computed ENU (E, N, U) and the rate-gyro reading (rad/s).
    """
    omega, a_e, e2, ge, ksom, fa, uw = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5], consts[6]
    n = f_n.shape[0]
    cpn = c_pn0.copy()
    tmp = np.empty((3, 3))
    rot = np.empty((3, 3))
    lat, lon, h, ve, vn, vu, kc = state0[0], state0[1], state0[2], state0[3], state0[4], state0[5], state0[6]
    lat_prev, ve_prev, vn_prev, kc_prev = lat, ve, vn, kc
    d_e_prev = 0.0
    d_n_prev = 0.0
    first = True
    b_v = 0.0      # vertical-loop integrator: the estimate of the vertical accelerometer/gravity error, m/s^2
    for k in range(n):
        out_state[k, 0] = lat
        out_state[k, 1] = lon
        out_state[k, 2] = h
        out_state[k, 3] = ve
        out_state[k, 4] = vn
        out_state[k, 5] = vu
        out_state[k, 6] = kc
        for i in range(3):
            for j in range(3):
                out_cpn[k, i, j] = cpn[i, j]
        if k == n - 1:
            break
        r_m, r_n = _radii(lat, a_e, e2)
        rm = r_m + h
        rn = r_n + h
        ck, sk = math.cos(kc), math.sin(kc)
        # log velocity in the computed ENU frame (hull axes = platform axes x starboard, y forward)
        le = ck * log_xy[k, 0] + sk * log_xy[k, 1]
        ln = -sk * log_xy[k, 0] + ck * log_xy[k, 1]
        d_e = (ve - le) if damping_on else 0.0
        d_n = (vn - ln) if damping_on else 0.0
        if first:  # no previous step: extrapolate with zero slope; align the vertical loop (see below)
            lat_prev, ve_prev, vn_prev, kc_prev, d_e_prev, d_n_prev = lat, ve, vn, kc, d_e, d_n
            first = False
        # platform commands at the step midpoint (state extrapolated from the previous step: second order)
        lat_m = lat + 0.5 * (lat - lat_prev)
        ve_m = ve + 0.5 * (ve - ve_prev)
        vn_m = vn + 0.5 * (vn - vn_prev)
        d_e_m = d_e + 0.5 * (d_e - d_e_prev)
        d_n_m = d_n + 0.5 * (d_n - d_n_prev)
        k_m = kc + 0.5 * (kc - kc_prev)
        ckm, skm = math.cos(k_m), math.sin(k_m)
        w_ec = -vn_m / rm - k2 * d_n_m / rm
        w_nc = omega * math.cos(lat_m) + ve_m / rn + k2 * d_e_m / rn
        wx = ckm * w_ec - skm * w_nc
        wy = skm * w_ec + ckm * w_nc
        lat_prev, ve_prev, vn_prev, d_e_prev, d_n_prev, kc_prev = lat, ve, vn, d_e, d_n, kc
        # true ENU rate and heading rate at the step midpoint
        wie = 0.5 * (w_in[k, 0] + w_in[k + 1, 0])
        win = 0.5 * (w_in[k, 1] + w_in[k + 1, 1])
        wiu = 0.5 * (w_in[k, 2] + w_in[k + 1, 2])
        hr = 0.5 * (head_rate[k] + head_rate[k + 1])
        # actual platform rate in platform axes: torqued rate with scale-factor error plus drift; z imposed by hull
        wpx = wx * (1.0 + gyro_scale[0]) + gyro_drift[k, 0]
        wpy = wy * (1.0 + gyro_scale[1]) + gyro_drift[k, 1]
        wpz = cpn[0, 2] * wie + cpn[1, 2] * win + cpn[2, 2] * wiu - hr
        w_rate_gyro = wpz * (1.0 + gyro_scale[2]) + gyro_drift[k, 2]
        # propagate the true platform: C(k+1) = Exp(-w_in dt) C(k) Exp(w_ip dt)
        exp_so3(wpx * dt, wpy * dt, wpz * dt, rot)
        _matmul3(cpn, rot, tmp)
        exp_so3(-wie * dt, -win * dt, -wiu * dt, rot)
        # specific force increment in platform axes, trapezoid between the old and the new attitude
        fx0 = cpn[0, 0] * f_n[k, 0] + cpn[1, 0] * f_n[k, 1] + cpn[2, 0] * f_n[k, 2]
        fy0 = cpn[0, 1] * f_n[k, 0] + cpn[1, 1] * f_n[k, 1] + cpn[2, 1] * f_n[k, 2]
        fz0 = cpn[0, 2] * f_n[k, 0] + cpn[1, 2] * f_n[k, 1] + cpn[2, 2] * f_n[k, 2]
        _matmul3(rot, tmp, cpn)
        fx1 = cpn[0, 0] * f_n[k + 1, 0] + cpn[1, 0] * f_n[k + 1, 1] + cpn[2, 0] * f_n[k + 1, 2]
        fy1 = cpn[0, 1] * f_n[k + 1, 0] + cpn[1, 1] * f_n[k + 1, 1] + cpn[2, 1] * f_n[k + 1, 2]
        fz1 = cpn[0, 2] * f_n[k + 1, 0] + cpn[1, 2] * f_n[k + 1, 1] + cpn[2, 2] * f_n[k + 1, 2]
        dvx = 0.5 * (fx0 + fx1) * dt * (1.0 + accel_scale[0]) + accel_bias[k, 0] * dt
        dvy = 0.5 * (fy0 + fy1) * dt * (1.0 + accel_scale[1]) + accel_bias[k, 1] * dt
        dvz = 0.5 * (fz0 + fz1) * dt * (1.0 + accel_scale[2]) + accel_bias[k, 2] * dt
        # azimuth (eq. 6), with the optional gyrocompass-type loop
        # eq. (6) at the midpoint: the rate-gyro increment plus the computed up-rate Omega sin(lat) + V_E tan(lat)/R
        kdot = -w_rate_gyro + omega * math.sin(lat_m) + ve_m * math.tan(lat_m) / rn
        if damping_on and az_gain > 0.0:
            kdot += az_gain * (1.0 + k2) * d_n_m / (rm * omega * math.cos(lat_m))
        kmid = kc + 0.5 * dt * kdot
        cm, sm = math.cos(kmid), math.sin(kmid)
        dve = cm * dvx + sm * dvy
        dvn = -sm * dvx + cm * dvy
        out_extra[k, 0] = dve / dt
        out_extra[k, 1] = dvn / dt
        out_extra[k, 2] = dvz / dt
        out_extra[k, 3] = w_rate_gyro
        # velocity (eq. 3) with Coriolis/transport terms by predictor-corrector and the damping terms
        lam_dot = ve / (rn * math.cos(lat))
        phi_dot = vn / rm
        s2 = (2.0 * omega + lam_dot)
        cor_e = -vu * s2 * math.cos(lat) + vn * s2 * math.sin(lat)
        cor_n = -ve * s2 * math.sin(lat) - vu * phi_dot
        cor_u = ve * s2 * math.cos(lat) + vn * phi_dot
        g = _gamma(lat, h, ge, ksom, e2, fa, uw)
        dh = h - (-depth_meas[k])
        if k == 0:
            # vertical-channel alignment at the start: at constant depth the vertical specific force minus modelled
            # gravity is the vertical accelerometer error, so the loop integrator starts there (no start-up transient)
            b_v = dvz / dt + cor_u - g
        ve_p = ve + dve + dt * (cor_e - k1 * d_e)
        vn_p = vn + dvn + dt * (cor_n - k1 * d_n)
        vu_p = vu + dvz + dt * (cor_u - g - kv2 * dh - b_v)
        lam_dot_p = ve_p / (rn * math.cos(lat))
        s2p = (2.0 * omega + lam_dot_p)
        cor_e_p = -vu_p * s2p * math.cos(lat) + vn_p * s2p * math.sin(lat)
        cor_n_p = -ve_p * s2p * math.sin(lat) - vu_p * vn_p / rm
        cor_u_p = ve_p * s2p * math.cos(lat) + vn_p * vn_p / rm
        if damping_on:
            ck1, sk1 = math.cos(kc + dt * kdot), math.sin(kc + dt * kdot)
            le1 = ck1 * log_xy[k + 1, 0] + sk1 * log_xy[k + 1, 1]
            ln1 = -sk1 * log_xy[k + 1, 0] + ck1 * log_xy[k + 1, 1]
            d_e1 = ve_p - le1
            d_n1 = vn_p - ln1
        else:
            d_e1 = 0.0
            d_n1 = 0.0
        ve1 = ve + dve + 0.5 * dt * (cor_e + cor_e_p - k1 * (d_e + d_e1))
        vn1 = vn + dvn + 0.5 * dt * (cor_n + cor_n_p - k1 * (d_n + d_n1))
        vu1 = vu + dvz + 0.5 * dt * (cor_u + cor_u_p) - dt * (g + kv2 * dh + b_v)
        b_v += dt * kv3 * dh
        # position (eqs. 4, 5, trapezoid) and the vertical loop on the depth gauge
        lat1 = lat + 0.5 * dt * (vn + vn1) / rm
        lon += 0.5 * dt * (ve + ve1) / (rn * math.cos(0.5 * (lat + lat1)))
        h += 0.5 * dt * (vu + vu1) - dt * kv1 * dh
        lat = lat1
        ve, vn, vu = ve1, vn1, vu1
        kc += dt * kdot
    return 0


def warm() -> None:
    """Compile the navigator's kernels (or load them from numba's on-disk cache) with the argument types of a run.

    `ins.rapins.navigate` calls `exp_so3` (from Python) and `navigate_steps` with float64 C arrays, Python floats
    and a bool; this calls them the same way on a few steps, so that the first run after installation does not
    pay the compilation (seconds). The Makefile's install step runs it; it is idempotent and fast once cached.
    """
    n = 4
    rot = np.empty((3, 3))
    exp_so3(1e-6, 2e-6, 0.0, rot)
    z3 = np.zeros((n, 3))
    f_n = z3.copy()
    f_n[:, 2] = 9.8
    consts = earth_constants()
    navigate_steps(1.0, f_n, z3.copy(), np.zeros(n), z3.copy(), np.zeros(3), z3.copy(), np.zeros(3),
                   np.zeros((n, 2)), np.full(n, 100.0), np.eye(3), np.array([0.5, 2.0, -100.0, 0.0, 0.0, 0.0, 0.0]),
                   0.01, 1.0, True, 1e-4, 0.06, 1e-3, 1e-5, consts, np.empty((n, 7)), np.empty((n, 3, 3)),
                   np.zeros((n, 4)))
