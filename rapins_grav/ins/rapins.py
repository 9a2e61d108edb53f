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

The per-step loop is one numba kernel, `ins.navigator_kernel.navigate_steps`; this module prepares its inputs
(the true specific force, the log reading) and turns its output into a `NavigatorOutput`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.ins import earth, navigator_kernel
from rapins_grav.ins.damping import DampingGains, damping_gains  # noqa: F401 (re-exported)
from rapins_grav.ins.specs import InitialErrors
from rapins_grav.units import ARCSEC, DEG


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
    """Run the RAPINS along the truth trajectory with the given sensor errors.

    Parameters
    ----------
    traj : ins.trajectory.Trajectory
        The truth, sampled at the navigator's step.
    sensors : ins.sensors.SensorErrors
        One realization of every sensor error, at the n navigator steps.
    init_errors : InitialErrors
        The navigator's initial errors (pitch/roll arcsec, azimuth deg, north/east m, velocity m/s).
    gains : DampingGains
    depth_loop_period_s : float
        Period of the vertical channel's third-order depth loop (triple pole at -2 pi / period), s.
    dg, xi, eta : np.ndarray (n,), optional
        Gravity anomaly (m/s^2) and deflections of the vertical (rad) at the true positions (None: zero).

    Returns
    -------
    NavigatorOutput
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
    navigator_kernel.exp_so3(phi_e, phi_n, 0.0, rot)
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
    consts = navigator_kernel.earth_constants()
    out_state = np.empty((n, 7))
    out_cpn = np.empty((n, 3, 3))
    out_extra = np.zeros((n, 4))
    az_gain = 1.0 / gains.azimuth_time_constant_s if gains.azimuth_loop else 0.0
    navigator_kernel.navigate_steps(
        dt, f_n, w_in, np.ascontiguousarray(traj.heading_rate),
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
