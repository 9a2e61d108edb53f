"""The linear RAPINS error model: eqs. (9)-(11) of the seed paper with the sensor error states and the damping terms.

State x (error = computed - true), in engineering units so that GTSAM and covariance algebra stay well conditioned
(x_SI = SCALE * x):

    0 dN [m], 1 dE [m]          horizontal position error along the ground (north, east)
    2 dVE, 3 dVN [m/s]          velocity error
    4 phiE, 5 phiN [arcsec]     attitude error of the computed frame about E, N: the platform tilt w.r.t. true level
    6 phiU [arcmin]             = dK, the azimuth error (eq. 8)
    7-9   bgx, bgy, bgz [deg/h] gyro constant drifts (x, y integrating gyros, z rate gyro)
    10-12 mgx, mgy, mgz [deg/h] gyro first-order Markov drifts
    13-15 sgx, sgy, sgz [ppm]   gyro scale-factor errors (integrating gyros: of the torquing command)
    16-17 bax, bay [ug]         horizontal accelerometer biases (constant + Wiener)
    18-19 sax, say [ppm]        horizontal accelerometer scale-factor errors
    20-21 cE, cN [m/s]          sea current (Gauss-Markov); the log's error is -c
    22 slog [ppm]               log scale-factor error
    23 bgrav [mGal]             gravimeter bias (random walk); enters only the gravity measurements

Continuous model x' = F(t) x + w, E[w w^T] = Qc(t) delta, F evaluated along a given track (for the estimator, the
INS-computed track: it never reads truth). Equations (phi formulation, ENU, V_U = 0, R_M, R_N the radii):

    dN' = dVN ,   dE' = dVE + vE tan(lat) dN / R_M - vN tan(lat) dE / R_M
    dVE' = fN phiU - fU phiN + da_E + dVN s sin(lat) + dlat vN s cos(lat) + dlam' vN sin(lat) - k1 (dVE - eE)
    dVN' = -fE phiU + fU phiE + da_N - dVE s sin(lat) - dlat vE s cos(lat) - dlam' vE sin(lat) - k1 (dVN - eN)
    phi' = -w x phi + dw_C + C_p^n eps_P - (0, 0, eps_z)                                          (eq. 9)
        dw_E = -dVN/R_M - k2 (dVN - eN)/R_M,   dw_N = dVE/R_N - Omega sin(lat) dlat + k2 (dVE - eE)/R_N,
        dw_U = tan(lat) dVE/R_N + (Omega cos(lat) + vE/(R_N cos^2 lat)) dlat + (1+k2)(dVN - eN)/(T_K R_M Omega cos lat)
    with s = 2 Omega + lam', dlat = dN/R_M, dlam' = dVE/(R_N cos lat) + dlat vE sin(lat)/(R_N cos^2 lat) (eq. 11),
    the log error in the computed frame eE = -cE + slog vE + phiU vN, eN = -cN + slog vN - phiU vE (the log is
    rotated by K_C = K + dK), gyro errors eps_x = bgx + mgx + sgx w_x (commanded rate), eps_z = bgz + mgz + sgz w_z
    (rate-gyro reading), accelerometer errors da_x = bax + sax f_x in platform axes rotated by K into ENU.

The gravity disturbance (deflections, anomaly) is not modelled: it is what the gravity factors measure, and its
effect on the level channels is bounded by damping. The vertical channel is slaved to the depth gauge (not a state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.ins import earth
from rapins_grav.ins.linear_system import van_loan
from rapins_grav.ins.specs import InitialErrors, SensorSpec
from rapins_grav.ins.state_layout import INS as LAYOUT
from rapins_grav.units import ARCMIN, ARCSEC, DEG_PER_H, HOUR, KM, MGAL, MICRO_G, PPM

STATE_NAMES = LAYOUT.names      # the state layout (ins.state_layout.INS): the order of the docstring above
STATE_UNITS = LAYOUT.units
_UNIT_SI = {"m": 1.0, "m/s": 1.0, "arcsec": ARCSEC, "arcmin": ARCMIN, "deg/h": DEG_PER_H, "ppm": PPM,
            "ug": MICRO_G, "mGal": MGAL}
SCALE = np.array([_UNIT_SI[u] for u in STATE_UNITS])      # SI per engineering unit
N_STATES = LAYOUT.size


@dataclass(frozen=True)
class ErrorModelParams:
    """Static parameters of the linear error model, SI.

    Attributes
    ----------
    k1 : float
        Velocity-damping gain, 1/s (0 when undamped).
    k2 : float
        Command-damping gain, dimensionless.
    azimuth_gain : float
        1 / T_K of the azimuth loop, 1/s (0: no loop).
    gyro_markov_tau_s, gyro_markov_sigma : ndarray, shape (3,)
        Correlation times (s) and 1-sigma (rad/s) of the gyros' Markov drifts, axes x, y, z.
    gyro_arw : ndarray, shape (3,)
        Angle random walk, rad/sqrt(s).
    gyro_rw : ndarray, shape (3,)
        Random walk of the drift (Wiener part), rad/s/sqrt(s).
    accel_rw : float
        Random walk of the accelerometer bias, m/s^2/sqrt(s).
    accel_vrw : float
        Accelerometer white-noise density (velocity random walk), m/s^2/sqrt(Hz).
    current_tau_s, current_sigma : float
        Correlation time (s) and 1-sigma (m/s) of the sea current, the relative log's error.
    log_noise_psd : float
        White log-noise density, (m/s)^2 s.
    gravimeter_rw : float
        Random walk of the gravimeter bias, m/s^2/sqrt(s).
    """

    k1: float                     # velocity damping gain, 1/s (0 when undamped)
    k2: float                     # command damping gain, dimensionless
    azimuth_gain: float           # 1/T_K, 1/s (0: no azimuth loop)
    gyro_markov_tau_s: np.ndarray     # (3,)
    gyro_markov_sigma: np.ndarray     # (3,) rad/s
    gyro_arw: np.ndarray              # (3,) rad/sqrt(s)
    gyro_rw: np.ndarray               # (3,) rad/s/sqrt(s), Wiener drift
    accel_rw: float                   # m/s^2/sqrt(s)
    accel_vrw: float                  # accelerometer white-noise density, m/s^2/sqrt(Hz) (velocity random walk)
    current_tau_s: float
    current_sigma: float              # m/s
    log_noise_psd: float              # (m/s)^2 s, white log noise density
    gravimeter_rw: float = 0.0        # m/s^2/sqrt(s)


def params_from_config(sensors: SensorSpec, gains, mean_speed_m_s: float, gravimeter_rw_mgal_per_sqrt_h: float = 0.0,
                       *, step_s: float) -> ErrorModelParams:
    """The error model of the sensors `sensors` with damping `gains` (ins.damping.DampingGains).

    Parameters
    ----------
    sensors : ins.specs.SensorSpec
        The sensors' error specifications.
    gains : ins.damping.DampingGains
        The navigator's damping and azimuth-loop gains.
    mean_speed_m_s : float
        The speed V of the current's correlation time L / V, m/s (the route's cruise speed).
    gravimeter_rw_mgal_per_sqrt_h : float
        The gravimeter's (effective) random walk, mGal/sqrt(h).
    step_s : float
        The navigator step, s: the log's white noise per step becomes a density (m/s)^2 s.
    """
    lv, rg, ac, lg = sensors.gyro_level, sensors.gyro_rate, sensors.accelerometer, sensors.log
    arw = lambda g: g.arw_deg_per_sqrt_h * math.radians(1.0) / math.sqrt(HOUR)
    rw = lambda g: g.random_walk_deg_per_h_per_sqrt_h * DEG_PER_H / math.sqrt(HOUR)
    return ErrorModelParams(
        k1=gains.k1 if gains.enabled else 0.0,
        k2=gains.k2 if gains.enabled else 0.0,
        azimuth_gain=(1.0 / gains.azimuth_time_constant_s) if (gains.enabled and gains.azimuth_loop) else 0.0,
        gyro_markov_tau_s=np.array([lv.markov_tau_h] * 2 + [rg.markov_tau_h]) * HOUR,
        gyro_markov_sigma=np.array([lv.markov_sigma_deg_per_h] * 2 + [rg.markov_sigma_deg_per_h]) * DEG_PER_H,
        gyro_arw=np.array([arw(lv)] * 2 + [arw(rg)]),
        gyro_rw=np.array([rw(lv)] * 2 + [rw(rg)]),
        accel_rw=ac.random_walk_ug_per_sqrt_h * MICRO_G / math.sqrt(HOUR),
        accel_vrw=ac.vrw_ug_per_sqrt_hz * MICRO_G,
        current_tau_s=lg.current_corr_length_km * KM / max(mean_speed_m_s, 0.1),
        current_sigma=lg.current_sigma_m_s,
        log_noise_psd=lg.noise_m_s ** 2 * step_s,
        gravimeter_rw=gravimeter_rw_mgal_per_sqrt_h * MGAL / math.sqrt(HOUR),
    )


@dataclass(frozen=True)
class Track:
    """The track along which the error model's F(t) is evaluated (m samples).

    Attributes
    ----------
    time_s : ndarray, shape (m,)
        Sample times, s.
    lat : ndarray, shape (m,)
        Geodetic latitude, rad.
    h : ndarray, shape (m,)
        Height above the ellipsoid, m.
    vel_e, vel_n : ndarray, shape (m,)
        East and north velocity, m/s.
    azimuth : ndarray, shape (m,)
        Platform azimuth K, rad.
    f_e, f_n, f_u : ndarray, shape (m,)
        Specific force in ENU, m/s^2.
    rate_z : ndarray, shape (m,)
        Rate-gyro reading (the platform's inertial rate about z), rad/s.
    """

    time_s: np.ndarray
    lat: np.ndarray
    h: np.ndarray
    vel_e: np.ndarray
    vel_n: np.ndarray
    azimuth: np.ndarray       # platform azimuth K (rad)
    f_e: np.ndarray           # specific force in ENU, m/s^2
    f_n: np.ndarray
    f_u: np.ndarray
    rate_z: np.ndarray        # rate-gyro reading (platform inertial rate about z), rad/s


def track_from_navigator(nav, index=None) -> Track:
    """The INS-computed track (what an estimator may use) at the navigator's samples `index`.

    Parameters
    ----------
    nav : ins.rapins.NavigatorOutput
        The navigator's output.
    index : array of int or slice, optional
        Samples to take (default all).

    Returns
    -------
    Track
        Computed latitude, height, velocity, azimuth, the accelerometers' specific force and the rate-gyro reading at
        those samples.
    """
    ix = slice(None) if index is None else index
    return Track(nav.time_s[ix], nav.lat[ix], nav.h[ix], nav.vel_e[ix], nav.vel_n[ix], nav.azimuth[ix],
                 nav.f_meas_enu[ix, 0], nav.f_meas_enu[ix, 1], nav.f_meas_enu[ix, 2], nav.rate_gyro[ix])


def continuous_model(p: ErrorModelParams, tr: Track) -> tuple[np.ndarray, np.ndarray]:
    """F (m, n, n) and Qc (m, n, n) in engineering units along track `tr`."""
    m = tr.time_s.size
    n = N_STATES
    F = np.zeros((m, n, n))
    om = earth.OMEGA_EARTH
    lat, ve, vn = tr.lat, tr.vel_e, tr.vel_n
    r_m, r_n = earth.radii(lat)
    r_m = r_m + tr.h
    r_n = r_n + tr.h
    sl, cl, tl = np.sin(lat), np.cos(lat), np.tan(lat)
    lam_dot = ve / (r_n * cl)
    s = 2.0 * om + lam_dot
    ck, sk = np.cos(tr.azimuth), np.sin(tr.azimuth)
    k1, k2, ka = p.k1, p.k2, p.azimuth_gain
    I = LAYOUT.index

    def add(row, col, val):
        F[:, I(row), I(col)] += val

    # d(lat) = dN / R_M ; d(lam') = dVE/(R_N cos) + dlat vE sin/(R_N cos^2)
    dlat_dN = 1.0 / r_m
    dlamdot_dVE = 1.0 / (r_n * cl)
    dlamdot_dN = dlat_dN * ve * sl / (r_n * cl * cl)
    # position (eq. 11)
    add("dN", "dVN", 1.0)
    add("dE", "dVE", 1.0)
    add("dE", "dN", ve * tl / r_m)
    add("dE", "dE", -vn * tl / r_m)
    # log error in the computed frame, as rows over the state: eE, eN
    eE = np.zeros((m, n))
    eN = np.zeros((m, n))
    eE[:, I("cE")] = -1.0
    eE[:, I("slog")] = ve
    eE[:, I("phiU")] = vn
    eN[:, I("cN")] = -1.0
    eN[:, I("slog")] = vn
    eN[:, I("phiU")] = -ve
    dE_row = np.zeros((m, n))       # the damping signal error dVE - eE, as a row
    dN_row = np.zeros((m, n))
    dE_row[:, I("dVE")] = 1.0
    dN_row[:, I("dVN")] = 1.0
    dE_row -= eE
    dN_row -= eN
    # velocity (eq. 10)
    add("dVE", "phiU", tr.f_n)
    add("dVE", "phiN", -tr.f_u)
    add("dVE", "dVN", s * sl)
    add("dVE", "dN", dlat_dN * vn * s * cl + dlamdot_dN * vn * sl)
    add("dVE", "dVE", dlamdot_dVE * vn * sl)
    add("dVN", "phiU", -tr.f_e)
    add("dVN", "phiE", tr.f_u)
    add("dVN", "dVE", -s * sl - dlamdot_dVE * ve * sl)
    add("dVN", "dN", -dlat_dN * ve * s * cl - dlamdot_dN * ve * sl)
    F[:, I("dVE"), :] -= k1 * dE_row
    F[:, I("dVN"), :] -= k1 * dN_row
    # accelerometer errors: platform axes (x starboard, y forward) -> ENU
    f_x = ck * tr.f_e - sk * tr.f_n
    f_y = sk * tr.f_e + ck * tr.f_n
    for row, cx, cy in (("dVE", ck, sk), ("dVN", -sk, ck)):
        add(row, "bax", cx)
        add(row, "bay", cy)
        add(row, "sax", cx * f_x)
        add(row, "say", cy * f_y)
    # attitude (eq. 9): -w x phi
    w_e = -vn / r_m
    w_n = om * cl + ve / r_n
    w_u = om * sl + ve * tl / r_n
    add("phiE", "phiU", -w_n)
    add("phiE", "phiN", w_u)
    add("phiN", "phiE", -w_u)
    add("phiN", "phiU", w_e)
    add("phiU", "phiN", -w_e)
    add("phiU", "phiE", w_n)
    # dw_C
    add("phiE", "dVN", -1.0 / r_m)
    F[:, I("phiE"), :] -= (k2 / r_m)[:, None] * dN_row
    add("phiN", "dVE", 1.0 / r_n)
    add("phiN", "dN", -om * sl * dlat_dN)
    F[:, I("phiN"), :] += (k2 / r_n)[:, None] * dE_row
    add("phiU", "dVE", tl / r_n)
    add("phiU", "dN", (om * cl + ve / (r_n * cl * cl)) * dlat_dN)
    if ka > 0.0:
        F[:, I("phiU"), :] += (ka * (1.0 + k2) / (r_m * om * cl))[:, None] * dN_row
    # gyro errors: platform x, y -> ENU; commanded rates recomputed from the track (damping part neglected)
    w_x = ck * w_e - sk * w_n
    w_y = sk * w_e + ck * w_n
    for row, cx, cy in (("phiE", ck, sk), ("phiN", -sk, ck)):
        add(row, "bgx", cx)
        add(row, "mgx", cx)
        add(row, "sgx", cx * w_x)
        add(row, "bgy", cy)
        add(row, "mgy", cy)
        add(row, "sgy", cy * w_y)
    add("phiU", "bgz", -1.0)
    add("phiU", "mgz", -1.0)
    add("phiU", "sgz", -tr.rate_z)
    # sensor state dynamics
    for j, name in enumerate(("mgx", "mgy", "mgz")):
        F[:, I(name), I(name)] = -1.0 / p.gyro_markov_tau_s[j]
    F[:, I("cE"), I("cE")] = -1.0 / p.current_tau_s
    F[:, I("cN"), I("cN")] = -1.0 / p.current_tau_s

    # process noise: white inputs w = G u, Qc = G S G^T (SI)
    Q = np.zeros((m, n, n))
    for j, name in enumerate(("mgx", "mgy", "mgz")):
        Q[:, I(name), I(name)] = 2.0 * p.gyro_markov_sigma[j] ** 2 / p.gyro_markov_tau_s[j]
    for j, name in enumerate(("bgx", "bgy", "bgz")):
        Q[:, I(name), I(name)] = p.gyro_rw[j] ** 2          # Wiener drift lives in the "constant" drift state
    Q[:, I("phiE"), I("phiE")] += p.gyro_arw[0] ** 2
    Q[:, I("phiN"), I("phiN")] += p.gyro_arw[1] ** 2
    Q[:, I("phiU"), I("phiU")] += p.gyro_arw[2] ** 2
    Q[:, I("bax"), I("bax")] = p.accel_rw ** 2
    Q[:, I("bay"), I("bay")] = p.accel_rw ** 2
    Q[:, I("dVE"), I("dVE")] += p.accel_vrw ** 2
    Q[:, I("dVN"), I("dVN")] += p.accel_vrw ** 2
    Q[:, I("cE"), I("cE")] = 2.0 * p.current_sigma ** 2 / p.current_tau_s
    Q[:, I("cN"), I("cN")] = 2.0 * p.current_sigma ** 2 / p.current_tau_s
    Q[:, I("bgrav"), I("bgrav")] = p.gravimeter_rw ** 2
    if p.log_noise_psd > 0.0 and (k1 > 0.0 or k2 > 0.0):
        # white log noise u_E, u_N enters through the damping signals d = dV - e with e += u
        g_e = np.zeros((m, n))
        g_n = np.zeros((m, n))
        g_e[:, I("dVE")] = k1
        g_e[:, I("phiN")] = -k2 / r_n
        g_n[:, I("dVN")] = k1
        g_n[:, I("phiE")] = k2 / r_m
        if ka > 0.0:
            g_n[:, I("phiU")] = -ka * (1.0 + k2) / (r_m * om * cl)
        Q += p.log_noise_psd * (g_e[:, :, None] * g_e[:, None, :] + g_n[:, :, None] * g_n[:, None, :])
    # engineering units: x_SI = D x  =>  F_eng = D^-1 F D, Q_eng = D^-1 Q D^-1
    F = F * SCALE[None, None, :] / SCALE[None, :, None]
    Q = Q / (SCALE[None, :, None] * SCALE[None, None, :])
    return F, Q


EPOCH_CHUNK = 1024   # epochs discretized at once: bounds the temporaries (Van Loan's 48 x 48 blocks) to ~100 MB


def epoch_transitions(p: ErrorModelParams, tr: Track, epoch_index: np.ndarray, substeps: int = 6,
                      chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrices Phi_k and process-noise covariances Q_k from epoch k to k+1 along a track.

    Each interval is split into `substeps` pieces with F frozen at each piece's start (the track is sampled there),
    discretized exactly (Van Loan) and composed: Phi = Phi_s ... Phi_1, Q accumulated as Q <- Phi_i Q Phi_i^T + Q_i.
    The intervals are processed `chunk` at a time, so the memory beyond the results stays bounded for any mission
    length; every interval is computed independently, so the numbers do not depend on the chunking.

    Parameters
    ----------
    p : ErrorModelParams
        The model's static parameters.
    tr : Track
        The track (the INS-computed one in a run) at its own samples.
    epoch_index : ndarray of int, shape (K,)
        Track samples of the epochs, increasing.
    substeps : int, optional
        Pieces per interval with F frozen.
    chunk : int, optional
        Intervals per batch (default EPOCH_CHUNK).

    Returns
    -------
    phi : ndarray, shape (K-1, n, n)
        Transition matrices, in the engineering units of `STATE_NAMES`.
    q : ndarray, shape (K-1, n, n)
        Process-noise covariances, state units squared (symmetrized).
    """
    epoch_index = np.asarray(epoch_index)
    k = epoch_index.size - 1
    chunk = max(1, int(EPOCH_CHUNK if chunk is None else chunk))
    # Phi keeps the memory layout of the unchunked computation, whose consumers' BLAS and einsum kernels round
    # differently on C- and F-ordered matrices: with one substep Phi is a transposed view (each matrix F-ordered),
    # with more it is the C-ordered product of the pieces.
    phi = np.empty((k, N_STATES, N_STATES))
    phi_f = substeps == 1
    q = np.empty((k, N_STATES, N_STATES))
    for a in range(0, k, chunk):
        b = min(a + chunk, k)
        ph, q[a:b] = _interval_transitions(p, tr, epoch_index[a:b + 1], substeps)
        phi[a:b] = np.transpose(ph, (0, 2, 1)) if phi_f else ph
    return (np.transpose(phi, (0, 2, 1)) if phi_f else phi), q


def _interval_transitions(p: ErrorModelParams, tr: Track, epoch_index: np.ndarray, substeps: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """`epoch_transitions` of the intervals between consecutive `epoch_index` entries, all at once."""
    k = epoch_index.size - 1
    # piece boundaries as track indices
    frac = np.linspace(0.0, 1.0, substeps + 1)
    bounds = np.rint(epoch_index[:-1, None] + frac[None, :] * np.diff(epoch_index)[:, None]).astype(int)
    starts = bounds[:, :-1].ravel()
    dts = (tr.time_s[bounds[:, 1:]] - tr.time_s[bounds[:, :-1]]).ravel()
    sub = Track(*(getattr(tr, f)[starts] for f in Track.__dataclass_fields__))
    F, Q = continuous_model(p, sub)
    phi_i, q_i = van_loan(F, Q, dts)
    del F, Q
    phi_i = phi_i.reshape(k, substeps, N_STATES, N_STATES)
    q_i = q_i.reshape(k, substeps, N_STATES, N_STATES)
    phi = phi_i[:, 0]
    q = q_i[:, 0]
    for j in range(1, substeps):
        q = phi_i[:, j] @ q @ np.transpose(phi_i[:, j], (0, 2, 1)) + q_i[:, j]
        phi = phi_i[:, j] @ phi
    return phi, 0.5 * (q + np.transpose(q, (0, 2, 1)))


def initial_state(initial_errors: InitialErrors, sensors=None) -> np.ndarray:
    """The true initial error state of a run. Markov states start at their realized first value.

    Parameters
    ----------
    initial_errors : InitialErrors
        The navigator's initial errors (computed - true).
    sensors : ins.sensors.SensorErrors, optional
        The realized constant sensor errors the nonlinear navigator was driven with (None: zero sensor states).

    Returns
    -------
    np.ndarray (N_STATES,)
        x0 in engineering units (`STATE_UNITS`); the tilts are not set here (`initial_tilt_state`).
    """
    x = np.zeros(N_STATES)
    ie = initial_errors
    x[LAYOUT.north], x[LAYOUT.east] = ie.north_m, ie.east_m
    x[LAYOUT.vel_e], x[LAYOUT.vel_n] = ie.vel_e_m_s, ie.vel_n_m_s
    x[LAYOUT.index("phiU")] = ie.azimuth_deg * 60.0
    if sensors is not None:
        x[LAYOUT.gyro_bias] = sensors.gyro_bias / DEG_PER_H
        x[LAYOUT.gyro_markov] = (sensors.gyro_drift[0] - sensors.gyro_bias) / DEG_PER_H
        x[LAYOUT.gyro_scale] = sensors.gyro_scale / PPM
        x[LAYOUT.accel_bias] = sensors.accel_bias[0, :2] / MICRO_G
        x[LAYOUT.accel_scale] = sensors.accel_scale[:2] / PPM
        x[LAYOUT.current] = sensors.current_e[0], sensors.current_n[0]
        x[LAYOUT.log_scale] = sensors.log_scale / PPM
    return x


def initial_tilt_state(initial_errors: InitialErrors, heading0_rad: float) -> tuple[float, float]:
    """The initial tilt errors in the navigation frame.

    Parameters
    ----------
    initial_errors : InitialErrors
        Its pitch and roll errors, arcsec (about platform x and y).
    heading0_rad : float
        Initial heading K, rad.

    Returns
    -------
    phiE, phiN : float
        The tilts rotated from platform x, y into east, north, arcsec.
    """
    c, s = math.cos(heading0_rad), math.sin(heading0_rad)
    px, py = initial_errors.pitch_arcsec, initial_errors.roll_arcsec
    return c * px + s * py, -s * px + c * py


def initial_covariance(initial_errors: InitialErrors, sensors: SensorSpec, gravimeter_bias_sigma_mgal: float = 1.0
                       ) -> np.ndarray:
    """Prior covariance P0 (engineering units) of what the navigator does not know at the start.

    Deterministic sensor errors of a scenario (its `bias_*` values) are unknown to the estimator: their magnitude is
    used as the 1-sigma of the prior (a calibrated sensor's spec value), combined with any random-constant sigma.

    Parameters
    ----------
    initial_errors : InitialErrors
    sensors : SensorSpec
    gravimeter_bias_sigma_mgal : float
        Prior sigma of the gravimeter bias state, mGal.

    Returns
    -------
    np.ndarray (N_STATES, N_STATES)
        Diagonal, engineering units squared.
    """
    ie, lv, rg, ac, lg = (initial_errors, sensors.gyro_level, sensors.gyro_rate, sensors.accelerometer, sensors.log)
    def mag(v):
        return max(abs(x) for x in v)
    sd = np.zeros(N_STATES)
    sd[LAYOUT.north] = max(ie.north_sigma_m, abs(ie.north_m), 1.0)
    sd[LAYOUT.east] = max(ie.east_sigma_m, abs(ie.east_m), 1.0)
    sd[LAYOUT.vel_e] = max(abs(ie.vel_e_m_s), 0.05)
    sd[LAYOUT.vel_n] = max(abs(ie.vel_n_m_s), 0.05)
    sd[LAYOUT.index("phiE")] = max(abs(ie.pitch_arcsec), abs(ie.roll_arcsec), 5.0)
    sd[LAYOUT.index("phiN")] = sd[LAYOUT.index("phiE")]
    sd[LAYOUT.index("phiU")] = max(abs(ie.azimuth_deg) * 60.0, 1.0)
    for i, g in enumerate((lv, lv, rg)):     # x, y level gyros, z rate gyro
        sd[LAYOUT.gyro_bias.start + i] = math.hypot(mag(g.bias_deg_per_h), g.bias_sigma_deg_per_h) or 1e-4
        sd[LAYOUT.gyro_markov.start + i] = g.markov_sigma_deg_per_h or 1e-6
        sd[LAYOUT.gyro_scale.start + i] = math.hypot(mag(g.scale_factor_ppm), g.scale_factor_sigma_ppm) or 1.0
    sd[LAYOUT.accel_bias] = math.hypot(mag(ac.bias_ug), ac.bias_sigma_ug) or 1.0
    sd[LAYOUT.accel_scale] = math.hypot(mag(ac.scale_factor_ppm), ac.scale_factor_sigma_ppm) or 1.0
    cur = math.hypot(lg.current_sigma_m_s, math.hypot(lg.current_mean_e_m_s, lg.current_mean_n_m_s))
    sd[LAYOUT.current] = cur or 1e-3
    sd[LAYOUT.log_scale] = math.hypot(lg.scale_factor_ppm, lg.scale_factor_sigma_ppm) or 1.0
    sd[LAYOUT.gravimeter_bias] = gravimeter_bias_sigma_mgal
    return np.diag(sd ** 2)
