"""The RAPINS navigator: the true two-gimbal platform and the navigation computer, simulated together (nonlinear).

Seed paper §1. The platform is kept level by torquing its two integrating gyros (x, y) at the commanded rates
    [w_x, w_y]^T = [[cos K_C, -sin K_C], [sin K_C, cos K_C]] [w_EC, w_NC]^T,
disturbed by the gyro drifts and torquer scale factors. It has no azimuth gimbal, so its azimuth K follows the hull
heading; the rate gyro on it measures its inertial rate about z, which the computer integrates (eq. 6) into K_C.
The accelerometers measure the specific force in the *actual* (tilted) platform axes (eq. 2); the computer rotates
them by K_C into its ENU frame and integrates eqs. (3)-(5).

Simulation of the true platform: its attitude C_p^n (platform -> true ENU) is propagated as a full rotation,
    C_p^n(k+1) = Exp(-w_in dt) C_p^n(k) Exp(w_ip^p dt),
with w_in the true rate of the true ENU frame and w_ip^p = commanded (x, y) rates with gyro errors, and a z rate
imposed by the hull (the platform azimuth follows the heading). Accelerometers integrate specific force over the
step (trapezoid), the computer uses a predictor-corrector for the Coriolis terms: the scheme is second order, so a
run with no sensor or initial error stays within a metre for a day (a test checks it).

Velocity damping by the relative log (switch `damping.enabled`): with d = V_C - V_log (velocity difference in
the computed ENU frame; V_log = the log's hull-axes velocity rotated by K_C), the computer uses
    dV_C/dt = ... - k1 d                 (velocity equations)
    w_EC    = -V_NC/R - k2 d_N / R,     w_NC = Omega cos(lat) + V_EC/R + k2 d_E / R   (platform commands)
One channel (docs/physics.md, "Velocity damping"): dV' = -g phi - k1 (dV - e), phi' = (1 + k2) dV/R - k2 e/R + eps, so
    w_n = w_s sqrt(1 + k2),  zeta = k1 / (2 w_n)    =>  k2 = (w_n/w_s)^2 - 1,  k1 = 2 zeta w_n.
Steady state under a constant level gyro drift eps and a constant log error e:
    dV = (k2 e - R eps)/(1 + k2),  tilt = 2 zeta (eps/w_n) + 2 zeta e/(R w_n)   (magnitudes)
so a large k2 makes the velocity error follow the log error (the sea current) and shrinks the gyro part R eps by
1/(1 + k2); k2 = 0 leaves the R eps velocity error of an undamped INS. See `damping_gains`.

Optional gyrocompass-type azimuth loop (`damping.azimuth_loop`): an azimuth error dK makes the platform drift about
east at -Omega cos(lat) dK, which in the damped north channel gives a steady velocity difference
d_N = -R Omega cos(lat) dK / (1 + k2). Feeding K_C' += (1 + k2) d_N / (T_K R Omega cos lat_C) gives
dK' = -dK / T_K: a first-order azimuth loop with time constant T_K. Its steady state is the classical gyrocompass
error dK = eps_E / (Omega cos lat) (east gyro drift) and -e_N / (R Omega cos lat) (north current).

Vertical channel: slaved to the depth gauge by a third-order loop (triple pole at 2 pi / `depth_gauge.loop_period_s`),
the usual stabilization of the unstable inertial vertical channel; its integrator absorbs the vertical accelerometer
error (0.3 % scale factor x g = 3000 ug), so no steady vertical velocity error couples into the level channels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rapins_grav.ins import earth
from rapins_grav.ins.damping import DampingGains, damping_gains  # noqa: F401 (re-exported)
from rapins_grav.ins.specs import InitialErrors
from rapins_grav.units import ARCSEC, DEG, HOUR


@njit(cache=True)
def _exp_so3(vx, vy, vz, out):
    """Rotation matrix of the rotation vector (vx, vy, vz), Rodrigues' formula, into out (3x3)."""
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
def _navigate(dt, f_n, w_in, head_rate, gyro_drift, gyro_scale, accel_bias, accel_scale, log_xy, depth_meas,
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
        _exp_so3(wpx * dt, wpy * dt, wpz * dt, rot)
        _matmul3(cpn, rot, tmp)
        _exp_so3(-wie * dt, -win * dt, -wiu * dt, rot)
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

    `navigate` calls `_exp_so3` (from Python) and `_navigate` with float64 C arrays, Python floats and a bool; this
    calls them the same way on a few steps, so that the first run after installation does not pay the compilation
    (seconds). The Makefile's install step runs it; it is idempotent and fast once cached.
    """
    n = 4
    rot = np.empty((3, 3))
    _exp_so3(1e-6, 2e-6, 0.0, rot)
    z3 = np.zeros((n, 3))
    f_n = z3.copy()
    f_n[:, 2] = 9.8
    consts = np.array([earth.OMEGA_EARTH, earth.A_WGS84, earth.E2_WGS84, earth.GAMMA_EQUATOR, earth._K_SOMIGLIANA,
                       earth.FREE_AIR_GRADIENT, earth.UNDERWATER_GRADIENT])
    _navigate(1.0, f_n, z3.copy(), np.zeros(n), z3.copy(), np.zeros(3), z3.copy(), np.zeros(3), np.zeros((n, 2)),
              np.full(n, 100.0), np.eye(3), np.array([0.5, 2.0, -100.0, 0.0, 0.0, 0.0, 0.0]), 0.01, 1.0, True,
              1e-4, 0.06, 1e-3, 1e-5, consts, np.empty((n, 7)), np.empty((n, 3, 3)), np.zeros((n, 4)))


@dataclass(frozen=True)
class NavigatorOutput:
    """RAPINS output at every navigator step (n samples), computed quantities unless named true.

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        Time since the start, s.
    lat, lon : ndarray, shape (n,)
        Computed geodetic latitude and longitude, rad.
    h : ndarray, shape (n,)
        Computed height above the ellipsoid, m (negative below).
    vel_e, vel_n, vel_u : ndarray, shape (n,)
        Computed velocity over the ground, ENU, m/s.
    azimuth : ndarray, shape (n,)
        K_C, the computed platform azimuth, rad.
    c_pn : ndarray, shape (n, 3, 3)
        True platform attitude, platform -> true ENU.
    f_meas_enu : ndarray, shape (n, 3)
        Specific force as the accelerometers read it, rotated into the computed ENU frame, m/s^2.
    rate_gyro : ndarray, shape (n,)
        Rate-gyro reading, rad/s.
    f_z_platform : ndarray, shape (n,)
        True specific force along the actual platform z axis (the gravimeter's input), m/s^2.
    tilt_enu : ndarray, shape (n, 3)
        phi_E, phi_N, phi_U: attitude error of the computed frame (seed paper eq. 8), rad.
    """

    time_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_e: np.ndarray
    vel_n: np.ndarray
    vel_u: np.ndarray
    azimuth: np.ndarray        # K_C, computed platform azimuth
    c_pn: np.ndarray           # (n, 3, 3) true platform attitude, platform -> true ENU
    f_meas_enu: np.ndarray     # (n, 3) measured specific force rotated into the computed ENU frame, m/s^2
    rate_gyro: np.ndarray      # (n,) rate-gyro reading, rad/s
    f_z_platform: np.ndarray   # (n,) true specific force along the actual platform z axis (gravimeter input)
    tilt_enu: np.ndarray       # (n, 3) phi_E, phi_N, phi_U = attitude error of the computed frame (eq. 8), rad


def true_specific_force(traj, g_e, g_n, g_u):
    """True specific force in the true ENU frame (the a_h of the seed paper's eq. 2) and the frame's inertial rate.

    Parameters
    ----------
    traj : ins.trajectory.Trajectory
        The truth motion (positions rad and m, velocities m/s, accelerations m/s^2).
    g_e, g_n, g_u : ndarray, shape (n,)
        Gravity vector in true ENU at the true positions, m/s^2.

    Returns
    -------
    f : ndarray, shape (n, 3)
        Specific force, ENU, m/s^2.
    w_in : ndarray, shape (n, 3)
        Rate of the true ENU frame with respect to inertial space, ENU axes, rad/s.
    """
    lat, h = traj.lat_rad, traj.h_m
    r_m, r_n = earth.radii(lat)
    lam_dot = traj.vel_e / ((r_n + h) * np.cos(lat))
    phi_dot = traj.vel_n / (r_m + h)
    s2 = 2.0 * earth.OMEGA_EARTH + lam_dot
    f_e = traj.acc_e + traj.vel_u * s2 * np.cos(lat) - traj.vel_n * s2 * np.sin(lat) - g_e
    f_n = traj.acc_n + traj.vel_e * s2 * np.sin(lat) + traj.vel_u * phi_dot - g_n
    f_u = traj.acc_u - traj.vel_e * s2 * np.cos(lat) - traj.vel_n * phi_dot - g_u
    w = np.column_stack(earth.transport_and_earth_rate(lat, traj.vel_e, traj.vel_n, h))
    return np.column_stack([f_e, f_n, f_u]), w


def platform_axes(k):
    """Attitude matrix C_p^n of a level platform at azimuth `k`.

    Parameters
    ----------
    k : float
        Platform azimuth (of its y axis, clockwise from north), rad.

    Returns
    -------
    ndarray, shape (3, 3)
        Columns: the platform's x (starboard), y (forward) and z (up) axes in ENU.
    """
    c, s = math.cos(k), math.sin(k)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def navigate(traj, sensors, init_errors: InitialErrors, gains: DampingGains, *, depth_loop_period_s: float = 300.0,
             dg=None, xi=None, eta=None) -> NavigatorOutput:
    """Run the RAPINS along the truth trajectory `traj` with the sensor errors `sensors`.

    dg, xi, eta: gravity anomaly (m/s^2) and deflections of the vertical (rad) at the true positions, or None.
    init_errors: the navigator's initial errors (ins.specs.InitialErrors: pitch/roll arcsec, azimuth deg, north/east
    m, vel m/s).
    """
    n = traj.time_s.size
    dt = float(traj.time_s[1] - traj.time_s[0])
    # the kernel's inputs, in chunks (elementwise, so the bits do not depend on the chunking): whole-mission
    # temporaries took ~25 arrays of n samples, 0.5 GB for a 30-day mission at 1 s
    f_n = np.empty((n, 3))
    w_in = np.empty((n, 3))
    log_xy = np.empty((n, 2))
    for a in range(0, n, _CHUNK):
        b = min(a + _CHUNK, n)
        f_n[a:b], w_in[a:b], log_xy[a:b] = _kernel_inputs(traj, sensors, slice(a, b), dg, xi, eta)

    k0 = float(traj.heading_rad[0])
    c, s = math.cos(k0), math.sin(k0)
    px, py = init_errors.pitch_arcsec * ARCSEC, init_errors.roll_arcsec * ARCSEC
    phi_e, phi_n = c * px + s * py, -s * px + c * py     # platform -> ENU
    rot = np.empty((3, 3))
    _exp_so3(phi_e, phi_n, 0.0, rot)
    c_pn0 = rot @ platform_axes(k0)
    r_m, r_n = earth.radii(traj.lat_rad[0])
    h0 = traj.h_m[0]
    state0 = np.array([
        traj.lat_rad[0] + init_errors.north_m / (r_m + h0),
        traj.lon_rad[0] + init_errors.east_m / ((r_n + h0) * math.cos(traj.lat_rad[0])),
        h0,
        traj.vel_e[0] + init_errors.vel_e_m_s,
        traj.vel_n[0] + init_errors.vel_n_m_s,
        traj.vel_u[0],
        k0 + init_errors.azimuth_deg * DEG,
    ])
    w_v = 2.0 * math.pi / depth_loop_period_s
    # third-order vertical loop, poles at -w_v (triple): the integrator drives the steady vertical velocity error to
    # zero (a second-order loop leaves dV_U = k1 * dh, which couples into the level channels through Coriolis)
    kv1, kv2, kv3 = 3.0 * w_v, 3.0 * w_v * w_v, w_v ** 3
    consts = np.array([earth.OMEGA_EARTH, earth.A_WGS84, earth.E2_WGS84, earth.GAMMA_EQUATOR, earth._K_SOMIGLIANA,
                       earth.FREE_AIR_GRADIENT, earth.UNDERWATER_GRADIENT])
    out_state = np.empty((n, 7))
    out_cpn = np.empty((n, 3, 3))
    out_extra = np.zeros((n, 4))
    az_gain = 1.0 / gains.azimuth_time_constant_s if gains.azimuth_loop else 0.0
    _navigate(dt, f_n, w_in, np.ascontiguousarray(traj.heading_rate),
              np.ascontiguousarray(sensors.gyro_drift), sensors.gyro_scale, np.ascontiguousarray(sensors.accel_bias),
              sensors.accel_scale, log_xy,
              np.ascontiguousarray(sensors.depth_meas), c_pn0, state0, gains.k1 if gains.enabled else 0.0,
              gains.k2 if gains.enabled else 0.0, gains.enabled, az_gain, kv1, kv2, kv3, consts, out_state, out_cpn,
              out_extra)
    out_extra[-1] = out_extra[-2]
    kc = out_state[:, 6]
    tilt = np.empty((n, 3))
    f_z = np.empty(n)
    for a in range(0, n, _CHUNK):  # in chunks: the (n, 3, 3) temporaries of a 30-day mission would take 370 MB
        b = min(a + _CHUNK, n)
        tilt[a:b], f_z[a:b] = _tilt_and_vertical_force(out_cpn[a:b], kc[a:b], f_n[a:b])
    return NavigatorOutput(traj.time_s, out_state[:, 0], out_state[:, 1], out_state[:, 2], out_state[:, 3],
                           out_state[:, 4], out_state[:, 5], kc, out_cpn, out_extra[:, :3], out_extra[:, 3], f_z,
                           tilt)


_CHUNK = 65536   # navigator samples per chunk of the pre- and post-processing


def _kernel_inputs(traj, sensors, ix: slice, dg, xi, eta):
    """True specific force (m, 3) and ENU rate (m, 3) in true ENU, and the log reading along the hull axes (m, 2),
    at the navigator samples `ix`."""
    tr = _TrajSlice(traj, ix)
    zero = np.zeros(tr.lat_rad.size)
    g_e, g_n, g_u = earth.gravity_vector_enu(tr.lat_rad, tr.h_m, zero if dg is None else dg[ix],
                                             zero if xi is None else xi[ix], zero if eta is None else eta[ix])
    f_n, w_in = true_specific_force(tr, g_e, g_n, g_u)
    # log reading: water-relative velocity along hull axes, with scale factor and noise
    v_rel_e = tr.vel_e - sensors.current_e[ix]
    v_rel_n = tr.vel_n - sensors.current_n[ix]
    ch, sh = np.cos(tr.heading_rad), np.sin(tr.heading_rad)
    log_x = (ch * v_rel_e - sh * v_rel_n) * (1.0 + sensors.log_scale) + sensors.log_noise[ix, 0]
    log_y = (sh * v_rel_e + ch * v_rel_n) * (1.0 + sensors.log_scale) + sensors.log_noise[ix, 1]
    return f_n, w_in, np.column_stack([log_x, log_y])


class _TrajSlice:
    """The samples `ix` of a trajectory's arrays (what `true_specific_force` reads)."""

    def __init__(self, traj, ix: slice):
        for name in ("lat_rad", "h_m", "vel_e", "vel_n", "vel_u", "acc_e", "acc_n", "acc_u", "heading_rad"):
            setattr(self, name, getattr(traj, name)[ix])


def _tilt_and_vertical_force(cpn, kc, f_n):
    """Attitude error (m, 3) of the computed frame and the specific force (m,) along the platform z axis."""
    m = kc.size
    # attitude error of the computed frame: C_c^n = C_p^n C_p^c^T = I + [phi x]
    cc, sc = np.cos(kc), np.sin(kc)
    # C_p^c columns: x = (c, -s, 0), y = (s, c, 0), z = (0, 0, 1);  C_c^n = sum_j C_p^n[:, j] C_p^c[:, j]^T
    cpc = np.zeros((m, 3, 3))
    cpc[:, 0, 0], cpc[:, 1, 0] = cc, -sc
    cpc[:, 0, 1], cpc[:, 1, 1] = sc, cc
    cpc[:, 2, 2] = 1.0
    ccn = np.einsum("nij,nkj->nik", cpn, cpc)
    tilt = np.column_stack([0.5 * (ccn[:, 2, 1] - ccn[:, 1, 2]), 0.5 * (ccn[:, 0, 2] - ccn[:, 2, 0]),
                            0.5 * (ccn[:, 1, 0] - ccn[:, 0, 1])])
    return tilt, np.einsum("ni,ni->n", cpn[:, :, 2], f_n)


def navigation_errors(traj, nav: NavigatorOutput) -> dict:
    """Errors (computed - true) of a navigator run along the ground and of the platform attitude.

    Parameters
    ----------
    traj : ins.trajectory.Trajectory
        The truth the navigator ran along.
    nav : NavigatorOutput
        The navigator's output at the same samples.

    Returns
    -------
    dict of str to ndarray, each shape (n,)
        ``err_north``, ``err_east``, ``err_h`` (m), ``err_vel_e``, ``err_vel_n`` (m/s), ``err_pitch`` (about the
        platform's x axis), ``err_roll`` (about its y axis) and ``err_azimuth`` (rad).
    """
    r_m, r_n = earth.radii(traj.lat_rad)
    err_north = (nav.lat - traj.lat_rad) * (r_m + traj.h_m)
    err_east = (nav.lon - traj.lon_rad) * (r_n + traj.h_m) * np.cos(traj.lat_rad)
    k = traj.heading_rad
    phi_e, phi_n = nav.tilt_enu[:, 0], nav.tilt_enu[:, 1]
    return {
        "err_north": err_north, "err_east": err_east,
        "err_vel_e": nav.vel_e - traj.vel_e, "err_vel_n": nav.vel_n - traj.vel_n,
        # platform horizontal attitude errors in platform axes: pitch about x (starboard), roll about y (forward)
        "err_pitch": np.cos(k) * phi_e - np.sin(k) * phi_n,
        "err_roll": np.sin(k) * phi_e + np.cos(k) * phi_n,
        "err_azimuth": nav.tilt_enu[:, 2],
        "err_h": nav.h - traj.h_m,
    }


def ideal_output(traj, *, dg=None) -> NavigatorOutput:
    """What an error-free RAPINS would output along the truth.

    The true position, velocity and heading (K_C = K), the true specific force in ENU (normal gravity, plus the anomaly
    `dg` if given) and the rate-gyro reading of a level platform (the true ENU up-rate minus the heading rate). The
    linear error model only needs a track to be linearized along (`ins.error_model.Track`); a prediction without
    simulated sensors (`mission.predict`) takes this one, the truth, where a run takes the INS track.

    Parameters
    ----------
    traj : ins.trajectory.Trajectory
        The truth motion.
    dg : ndarray, shape (n,), optional
        Gravity anomaly at the true positions, m/s^2.

    Returns
    -------
    NavigatorOutput
        The ideal output at the trajectory's samples (zero tilt).
    """
    n = traj.time_s.size
    zero = np.zeros(n)
    g_e, g_n, g_u = earth.gravity_vector_enu(traj.lat_rad, traj.h_m, zero if dg is None else dg, zero, zero)
    f, w_in = true_specific_force(traj, g_e, g_n, g_u)
    ck, sk = np.cos(traj.heading_rad), np.sin(traj.heading_rad)
    c_pn = np.zeros((n, 3, 3))
    c_pn[:, 0, 0], c_pn[:, 0, 1], c_pn[:, 1, 0], c_pn[:, 1, 1], c_pn[:, 2, 2] = ck, sk, -sk, ck, 1.0
    return NavigatorOutput(traj.time_s, traj.lat_rad, traj.lon_rad, traj.h_m, traj.vel_e, traj.vel_n, traj.vel_u,
                           traj.heading_rad, c_pn, f, w_in[:, 2] - traj.heading_rate, f[:, 2], np.zeros((n, 3)))
