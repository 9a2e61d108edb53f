"""The measurement model of a simulated run: from the navigator's track, the gravimeter and the map to a
`FusionProblem` (no truth is read here, except in `true_jacobian`, which the evaluation's bounds use).

State: the 24 states of `ins.error_model` plus `emap` (mGal), the map error along the track as a first-order
Gauss-Markov process. Measurement (mGal): z_j = map(true position) - emap + c_j . x + bgrav + v_j with the
linear part c_j of the processing errors (Eotvos, normal gravity). The noise budget (gravimeter noise inflated for
its correlation, the map's white part) and the derivations are in docs/fusion.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.ins import earth, error_model
from rapins_grav.mission.fusion_config import FusionConfig
from rapins_grav.units import HOUR, MGAL

STATE_NAMES = error_model.STATE_NAMES + ("emap",)
STATE_UNITS = error_model.STATE_UNITS + ("mGal",)
N_STATES = len(STATE_NAMES)
I_N, I_E = error_model.IDX["dN"], error_model.IDX["dE"]
I_VE, I_VN = error_model.IDX["dVE"], error_model.IDX["dVN"]
I_BGRAV = error_model.IDX["bgrav"]
I_EMAP = N_STATES - 1
GAUSS_TO_MARKOV = math.sqrt(math.pi) / 2.0     # integral-matched GM length of a Gaussian correlation exp(-(r/L)^2)

# ----------------------------------------------------------------------------------------------------------------
# measurement model


def _dgamma_dlat(lat, h):
    """d gamma / d lat of the normal gravity the processing used, m/s^2 per rad (central difference, 1e-6 rad)."""
    d = 1e-6
    return (earth.normal_gravity(lat + d, h) - earth.normal_gravity(lat - d, h)) / (2 * d)


def measurement_linear(lat, h, vel_e, vel_n) -> np.ndarray:
    """c_j (M, N_STATES): mGal per state unit of the non-map part of the measurement, along the given track."""
    lat, h, vel_e, vel_n = (np.asarray(a, dtype=float) for a in (lat, h, vel_e, vel_n))
    r_m, r_n = earth.radii(lat)
    r_m, r_n = r_m + h, r_n + h
    om = earth.OMEGA_EARTH
    c = np.zeros((lat.size, N_STATES))
    c[:, I_VE] = (2 * om * np.cos(lat) + 2 * vel_e / r_n) / MGAL
    c[:, I_VN] = (2 * vel_n / r_m) / MGAL
    c[:, I_N] = (-2 * om * vel_e * np.sin(lat) - _dgamma_dlat(lat, h)) / r_m / MGAL
    c[:, I_BGRAV] = 1.0
    c[:, I_EMAP] = -1.0
    return c


def measurement_function(x, lat_ins, lon_ins, h_ins, vel_e_ins, vel_n_ins, map_sample) -> np.ndarray:
    """The full (nonlinear) predicted measurement, mGal, for error states x (M, N_STATES) at INS states (M,):
    map(true position) - emap + [E(ins) - E(true)] - [gamma(ins) - gamma(true)] + bgrav, true = INS - error.
    Used to check `measurement_linear` and the map Jacobian by finite differences."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    r_m, r_n = earth.radii(lat_ins)
    lat_t = lat_ins - x[:, I_N] / (r_m + h_ins)
    lon_t = lon_ins - x[:, I_E] / ((r_n + h_ins) * np.cos(lat_ins))
    ve_t, vn_t = vel_e_ins - x[:, I_VE], vel_n_ins - x[:, I_VN]
    m = map_sample(lat_t, lon_t)[0]
    de = earth.eotvos(lat_ins, vel_e_ins, vel_n_ins, h_ins) - earth.eotvos(lat_t, ve_t, vn_t, h_ins)
    dgam = earth.normal_gravity(lat_ins, h_ins) - earth.normal_gravity(lat_t, h_ins)
    return m - x[:, I_EMAP] + (de - dgam) / MGAL + x[:, I_BGRAV]


def integral_correlation_time_s(gcfg, dt_s: float) -> float:
    """Two-sided integral sum_L rho(L) dt of the processed gravimeter noise, s (309 s for the default filter)."""
    from rapins_grav.gravity.gravimeter import processed_noise_autocorrelation, section_time_constant_s

    n = int(np.ceil(20 * section_time_constant_s(gcfg) * gcfg.filter_order / dt_s)) + 1
    rho = processed_noise_autocorrelation(gcfg, np.arange(n) * dt_s, dt_s)
    return float(dt_s * (2 * rho.sum() - rho[0]))


def _map_sampler(env):
    ms = env.map_sampler
    return lambda lat, lon: ms.sample(lat, lon)


# ----------------------------------------------------------------------------------------------------------------
# problem


@dataclass(frozen=True)
class ProblemParts:
    """The problem and what the evaluation needs next to it."""

    problem: FusionProblem
    epoch_index: np.ndarray        # (K,) navigator sample of each epoch
    meas_index: np.ndarray         # (M,) index into the gravimeter measurements kept
    noise: dict                    # the noise budget (summary)
    field_length_m: float          # length scale L = std(dg) / std(gradient) of the map along the track region
    prior_position_sigma_m: float


def build_problem(cfg: dict, fc: FusionConfig, *, nav, env, meas, gc, mean_speed_m_s: float, gains
                  ) -> ProblemParts:
    """The FusionProblem along the INS track (no truth is read here)."""
    src = cfg["_source"]
    dt = float(cfg["simulation"]["step_s"])
    n_nav = nav.time_s.size
    step = int(round(fc.epoch_s / dt))
    epoch_index = np.arange(0, n_nav, step)
    t_ep = nav.time_s[epoch_index]
    K = epoch_index.size
    if K < 2:
        raise InputError(f"the mission is shorter than two fusion epochs ({fc.epoch_s:g} s)", file=src,
                         key="fusion.epoch_s")

    g = gc.gravimeter
    T_h = float(nav.time_s[-1] - nav.time_s[0]) / HOUR
    rw_eff = math.sqrt(g.random_walk_mgal_per_sqrt_h ** 2 + (g.drift_mgal_per_day / 24.0) ** 2 * max(T_h, 1e-9))
    params = error_model.params_from_config(cfg, gains, mean_speed_m_s, rw_eff)
    track = error_model.track_from_navigator(nav)
    phi24, q24 = error_model.epoch_transitions(params, track, epoch_index, substeps=fc.substeps)

    # map error state
    map_err = float(env.map.attrs.get("map_error_mgal", 0.0)) if gc.area is not None else 0.0
    map_err_corr_m = float(env.map.attrs.get("map_error_corr_km", gc.map_error_corr_km)) * 1e3
    sig_emap = max(map_err, 1e-3)
    tau_emap = GAUSS_TO_MARKOV * map_err_corr_m / max(mean_speed_m_s, 0.1)
    a = np.exp(-np.diff(t_ep) / tau_emap)
    phi = np.zeros((K - 1, N_STATES, N_STATES))
    q = np.zeros((K - 1, N_STATES, N_STATES))
    phi[:, :24, :24] = phi24
    q[:, :24, :24] = q24
    phi[:, I_EMAP, I_EMAP] = a
    q[:, I_EMAP, I_EMAP] = sig_emap ** 2 * (1 - a * a)

    # prior
    bsig = fc.gravimeter_bias_sigma_mgal
    if bsig is None:
        bsig = max(1.0, math.hypot(g.bias_mgal, 0.98 * g.scale_factor_ppm))
    p0 = np.zeros((N_STATES, N_STATES))
    p0[:24, :24] = error_model.initial_covariance(cfg, bsig)
    p0[I_EMAP, I_EMAP] = sig_emap ** 2
    if fc.initial_position_sigma_m is not None:
        p0[I_N, I_N] = p0[I_E, I_E] = fc.initial_position_sigma_m ** 2
    prior_pos_sigma = float(np.sqrt(0.5 * (p0[I_N, I_N] + p0[I_E, I_E])))

    # thinned measurements attached to the nearest epoch
    thin = int(round(fc.measurement_interval_s / g.measurement_interval_s))
    sel = np.arange(0, meas.time_s.size, thin)
    sel = sel[(meas.time_s[sel] >= t_ep[0]) & (meas.time_s[sel] <= t_ep[-1])]
    tm = meas.time_s[sel]
    k_of = np.clip(np.rint((tm - t_ep[0]) / fc.epoch_s).astype(np.int64), 0, K - 1)
    lat_i = np.interp(tm, nav.time_s, nav.lat)
    lon_i = np.interp(tm, nav.time_s, np.unwrap(nav.lon))
    h_i = np.interp(tm, nav.time_s, nav.h)
    ve_i = np.interp(tm, nav.time_s, nav.vel_e)
    vn_i = np.interp(tm, nav.time_s, nav.vel_n)
    try:  # the navigator's own track must be on its map
        env.map_sampler.sample(lat_i, lon_i, times_s=tm)
    except InputError as exc:
        raise InputError(f"the gravity map does not cover the track: {exc}", file=src, key="gravity") from None
    c = measurement_linear(lat_i, h_i, ve_i, vn_i)

    # noise budget
    tau_g = integral_correlation_time_s(g, dt)
    infl_g = max(1.0, tau_g / fc.measurement_interval_s)
    white_map = math.sqrt(max(env.map_sigma_mgal ** 2 - map_err ** 2, 0.0))
    cell_m = float(env.map.attrs.get("resolution_arcmin", gc.map_resolution_arcmin)) * 1852.0
    tau_o = cell_m / max(mean_speed_m_s, 0.1)
    infl_o = max(1.0, tau_o / fc.measurement_interval_s)
    sigma = math.sqrt(meas.sigma_mgal ** 2 * infl_g + white_map ** 2 * infl_o)
    sigma = max(sigma, 1e-3)
    noise = {"gravimeter_sigma_mgal": float(meas.sigma_mgal), "gravimeter_corr_time_s": tau_g,
             "gravimeter_inflation": math.sqrt(infl_g), "map_white_sigma_mgal": white_map,
             "map_white_inflation": math.sqrt(infl_o), "white_sigma_mgal": sigma,
             "map_error_state_sigma_mgal": sig_emap, "map_error_state_tau_s": tau_emap,
             "gravimeter_bias_prior_mgal": float(bsig), "gravimeter_rw_mgal_per_sqrt_h": rw_eff,
             "n_used": int(sel.size), "measurement_interval_s": fc.measurement_interval_s}

    # field length scale over the track region: L = std(dg) / std(directional derivative)
    v, dn, de = env.map_sampler.sample(lat_i, lon_i)
    grad = math.sqrt(0.5 * (np.var(dn) + np.var(de)) + 1e-30)
    field_length = float(np.std(v) / grad) if grad > 0 else float("inf")

    prob = FusionProblem(
        epoch_time_s=t_ep, transition=phi, process_cov=0.5 * (q + np.swapaxes(q, 1, 2)),
        prior_mean=np.zeros(N_STATES), prior_cov=p0, meas_epoch=k_of, meas_time_s=tm,
        meas_value_mgal=meas.dg_mgal[sel], meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, meas_linear=c,
        meas_sigma_mgal=np.full(sel.size, sigma), i_north=I_N, i_east=I_E, map_sample=_map_sampler(env),
        robust=fc.robust, robust_k=fc.robust_k, state_names=STATE_NAMES)
    return ProblemParts(prob, epoch_index, sel, noise, field_length, prior_pos_sigma)


def true_jacobian(parts: ProblemParts, traj, env) -> np.ndarray:
    """H_j at the TRUE track (evaluation only): c_j at the true state, map gradient at the true position."""
    p = parts.problem
    tm = p.meas_time_s
    lat_t = np.interp(tm, traj.time_s, traj.lat_rad)
    lon_t = np.interp(tm, traj.time_s, np.unwrap(traj.lon_rad))
    h_t = np.interp(tm, traj.time_s, traj.h_m)
    H = measurement_linear(lat_t, h_t, np.interp(tm, traj.time_s, traj.vel_e), np.interp(tm, traj.time_s, traj.vel_n))
    _, dn, de = env.map_sampler.sample(lat_t, lon_t, times_s=tm)
    H[:, I_N] -= dn
    H[:, I_E] -= de
    return H

