"""Passive navigation of a run: the RAPINS error model and the gravimeter fused over the gravity map with GTSAM.

`run_fusion` is called by `experiments.run.run_scenario` when a scenario has a `[fusion]` table. It builds a
`FusionProblem` from what the navigator knows (the INS track, the sensor specifications, the map), runs the batch
smoother (post-mission) and the fixed-lag smoother (online), and evaluates both against the truth (errors, PCRB with
the Jacobian at the TRUE track, NEES). Truth is read in the evaluation only.

The `[fusion]` table (units in the key names; every key optional):

    epoch_s = 60.0                 fusion epoch (one error state per epoch, on the navigator grid), s; a multiple
                                   of simulation.step_s and >= measurement_interval_s
    lag_s = 3600.0                 window of the fixed-lag (online) smoother, s (>= epoch_s)
    robust = "huber"               robust kernel of the gravity factors: "huber" | "cauchy" | "none"
    robust_k = 1.345               kernel parameter, whitened-residual units (Huber 1.345: 95 % efficiency)
    measurement_interval_s = 60.0  thinning of the processed gravimeter output (a multiple of
                                   gravity.gravimeter.measurement_interval_s); see "Noise budget"
    estimators = ["batch", "online"]  which estimators to run: the factor graph ("batch", "online") and the
                                   classical baselines on exactly the same FusionProblem ("tercom", "iccp", "pmf",
                                   "ekf"; see "Baselines" below). `solvers` is the older name of the same key (the
                                   factor-graph entries only); `estimators` wins when both are given
    basin_search = "auto"          true | false | "auto": grid search of the initial position error before
                                   Gauss-Newton; "auto" runs it when the prior position sigma exceeds
                                   basin_auto_fraction x the field length scale (see below)
    basin_auto_fraction = 0.25     capture radius of Gauss-Newton on a field of length scale L is ~L/2; a quarter
                                   keeps 2-sigma starts inside it. L = std(map) / std(map gradient) over the
                                   track region (the distance over which the field changes by one sigma; 12 km
                                   for a second-order Markov field of 20 km half-value distance). The basin
                                   search's figure of merit is its posterior mass within L/2 of the best offset.
    basin_window_s = 7200.0        measurements used by the basin search, s (2 h = 36 km at 5 m/s, ~3 L)
    initial_position_sigma_m       overrides the prior horizontal position sigma (north and east), m
    gravimeter_bias_sigma_mgal     prior sigma of the gravimeter bias, mGal; default: the gravimeter's spec,
                                   hypot(bias_mgal, 0.98 scale_factor_ppm), at least 1 mGal (a harbour tie)
    substeps = 3                   pieces per epoch in the exact discretization of the error model (20 s at 60 s;
                                   F changes only with the track: 2 and 6 pieces agree to 0.1 m on the survey)

State. The 24 states of `error_model` (error = INS - true, engineering units) plus one augmented state `emap`
(mGal): the map error along the track, map - truth at the true position, a first-order Gauss-Markov process with
the map's error sigma and correlation time tau = 0.886 L_map / V (0.886 = sqrt(pi)/2 matches the integral of the
map's Gaussian correlation exp(-(r/L)^2) along a straight track; 1772 s for 10 km at 5 m/s). The map error is 2
mGal correlated over ~30 epochs: as white noise it would be counted ~30 times over and make the smoother 5x
overconfident. The full 24-state model is kept: the scale-factor states are weakly observable but not negligible
(0.3 % of the Earth-rate command is 0.04 deg/h, as large as the gyro bias), and dropping them would leave their
error unmodelled; the cost of 25 states is well within budget (see the timing in the summary).

Measurement model (mGal, engineering units):
    z_j = map(true position) - emap + c_j . x + bgrav + v_j,   true position = INS - (dN, dE)
  with the linear part c_j of the processing errors (the processing used the INS state, see gravimeter.py):
    Eotvos:  E(ins) - E(true):  dE/dVE = 2 Omega cos(lat) + 2 vE / R_N,  dE/dVN = 2 vN / R_M,
             dE/dN = -2 Omega vE sin(lat) / R_M  (0.006 mGal/km at 5 m/s; kept for exactness)
    normal gravity: -(gamma(ins) - gamma(true)):  dh/dN = -(d gamma / d lat) / R_M  (-0.81 sin 2lat mGal/km)
    bgrav: +1.  Not modelled: the tilt effect a_h theta (~0.1 mGal only while turning, DESIGN.md) and the 0.1 m
    depth-gauge noise (0.02 mGal).

Noise budget (white part, per thinned measurement). The processed gravimeter noise is strongly correlated (its
autocorrelation is 0.94 at 30 s, 0.54 at 120 s; the two-sided integral correlation time tau_g = sum rho dt is
309 s for the default 2 x 120 s filter, computed here from the filter itself). N measurements Delta apart over a
time T >> tau_g carry the information of T / tau_g independent ones, so thinning to Delta and inflating the
variance by max(1, tau_g / Delta) keeps the total information right whatever Delta is: the default Delta = 60 s
(one value per epoch) inflates 0.7 mGal to 1.6 mGal. The map's interpolation and omission errors (map attributes,
~0.2 mGal each for 1') are correlated over about one map cell, so they are inflated the same way with
tau_o = cell / V. The gravimeter drift (drift_mgal_per_day) and random walk drive `bgrav` as a random walk of
intensity q^2 = rw^2 + drift^2 T (the same 1-sigma at the end of the mission T as the drift).

Baselines (rapins_grav.baselines, defaults from their docstrings): TERCOM de-meaned MSD over 1 h windows (step
30 min), 100 m grid, tracking (each window's grid centred on the previous window's answer, radius max(3 km,
3 prior sigma): a fixed grid round the reference has to cover the whole drift, and over 24 h a +-1.5 km one was
too small), the map-error sigma as model sigma (measured on the 8 h survey, seeds 1/5: 30 min windows left 12 of
31 best offsets on a 1.5 km tracking grid's edge, RMS 977/1263 m; 1 h windows with 3 km: 783/1279 m); ICCP translation + bias over the same windows; PMF 61 x 61
adaptive grid with the Rao-Blackwellized bias; EKF with the analytic map gradient. Their bound is the FILTERING
PCRB: right for the causal PMF and EKF; for TERCOM/ICCP, whose windows also use up to 15 min of later data, the
smoothing bound over a window would be somewhat lower, so their RMS / PCRB ratio is slightly flattering.

Consistency on flat maps (measured with the truth, issue 4; no modelling change made yet). abyssal_plain, 0.25'
map, 8 h survey, 12 integer seeds: batch RMS pooled 1.54 km vs INS 2.92 km (the fused error is below the INS in 11
of 12 seeds, seed 11: 2.13 vs 2.01 km), batch NEES mean 3.8 with seeds 9 and 11 at 15.5 and 11.2. What goes wrong:
  * not the basin: Gauss-Newton started at the true horizontal error converges to the same solution (same cost);
  * not the measurement model: z - truth(true position) - the INS-induced terms (predicted_error_mgal) is the
    gravimeter bias plus white-looking noise of 0.71-0.73 mGal std (spec 0.70), no trend; map - truth 1.8 mGal (model
    2.0); so the Eotvos / normal-gravity / bias / map-error terms are right;
  * the error is driven by the sea current: with current_sigma 0.001 m/s the same seeds give NEES 0.4-0.7; with no
    map error or no gravimeter bias the bad seeds stay bad (11.1 / 15.7 for seed 9). On a flat map the position
    information comes mostly from the Eotvos signal of the current-driven velocity error (12.6 mGal per m/s at 30 N,
    1.3 mGal for the 0.1 m/s current, against 0.22 mGal/km of field gradient), and the smoother splits a slow offset
    between the current, the gravimeter bias and the map-error state `emap` (seed 11: emap swings +-2.8 mGal while
    the true velocity error goes -0.14 -> +0.12 m/s and is estimated flat at +0.07 m/s);
  * the simulator (sensors.py) and the error model use the same Gauss-Markov current (0.1 m/s, tau = 100 km /
    mean speed), so there is no coded mismatch; but over 12 seeds x 2 axes the 8 h mean current has RMS 0.120 m/s
    where that model predicts 0.081 m/s (seed 9: 0.216 m/s east; its INS error alone has NEES 7.1 against its own
    open-loop covariance): to be confirmed over more seeds; a prior violated this way cannot give a consistent
    posterior on a map that carries little information.
Candidate fixes (not made; error_model.py and sensors.py are not this module's): a consistency gate on the batch
(normalized innovation statistic) falling back to the filtered solution, and a check of the current's statistics.

Outputs: see `run_fusion`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
import xarray as xr

from rapins_grav.ins import earth, error_model
from rapins_grav.errors import InputError
from rapins_grav.mission import metrics
from rapins_grav.estimation.ambiguity import basin_search
from rapins_grav.estimation.pcrb import nees, pcrb_filter, pcrb_smoother
from rapins_grav.estimation.problem import FusionProblem, ROBUST_KERNELS
from rapins_grav.estimation.smoother import smooth_batch, smooth_fixed_lag
from rapins_grav.ins.rapins import navigation_errors
from rapins_grav.units import HOUR, MGAL

STATE_NAMES = error_model.STATE_NAMES + ("emap",)
STATE_UNITS = error_model.STATE_UNITS + ("mGal",)
N_STATES = len(STATE_NAMES)
I_N, I_E = error_model.IDX["dN"], error_model.IDX["dE"]
I_VE, I_VN = error_model.IDX["dVE"], error_model.IDX["dVN"]
I_BGRAV = error_model.IDX["bgrav"]
I_EMAP = N_STATES - 1
GAUSS_TO_MARKOV = math.sqrt(math.pi) / 2.0     # integral-matched GM length of a Gaussian correlation exp(-(r/L)^2)
SOLVERS = ("batch", "online")
BASELINES = ("tercom", "iccp", "pmf", "ekf")
ESTIMATORS = SOLVERS + BASELINES
MAP_FIGURE_NODES = 240                          # the stored map subset is decimated to at most this many nodes a side


@dataclass(frozen=True)
class FusionConfig:
    """The validated `[fusion]` table (SI: seconds, metres, mGal)."""

    epoch_s: float = 60.0
    lag_s: float = 3600.0
    robust: str = "huber"
    robust_k: float = 1.345
    measurement_interval_s: float = 60.0
    solvers: tuple = SOLVERS                 # the factor-graph solvers among `estimators`
    estimators: tuple = SOLVERS
    basin_search: object = "auto"            # True | False | "auto"
    basin_auto_fraction: float = 0.25
    basin_window_s: float = 7200.0
    initial_position_sigma_m: float | None = None
    gravimeter_bias_sigma_mgal: float | None = None
    substeps: int = 3


_POSITIVE = ("epoch_s", "lag_s", "robust_k", "measurement_interval_s", "basin_auto_fraction", "basin_window_s",
             "initial_position_sigma_m", "gravimeter_bias_sigma_mgal")


def _distinct_choices(value, allowed: tuple, source: str, key: str) -> list:
    """A string or a non-empty list of distinct names from `allowed`; InputError naming `key` otherwise."""
    chosen = [value] if isinstance(value, str) else value
    if not isinstance(chosen, list) or not chosen or any(x not in allowed for x in chosen) \
            or len(set(chosen)) != len(chosen):
        raise InputError(f"expected a non-empty list of distinct {key.split('.')[-1]} from {list(allowed)}, got "
                         f"{value!r}", file=source, key=key)
    return chosen


def fusion_config(table: dict, source: str, *, step_s: float, gravimeter_interval_s: float) -> FusionConfig:
    """Validate the `[fusion]` table; InputError(file=source, key='fusion.<key>') on the first bad entry."""
    if not isinstance(table, dict):
        raise InputError("expected a table", file=source, key="fusion")
    known = set(FusionConfig.__dataclass_fields__)
    for key in table:
        if key not in known:
            raise InputError(f"unknown key (known here: {', '.join(sorted(known))})", file=source,
                             key=f"fusion.{key}")
    out = {}
    for key in _POSITIVE:
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"expected a number, got {v!r}", file=source, key=f"fusion.{key}")
        if v <= 0:
            raise InputError(f"expected a positive number, got {v!r}", file=source, key=f"fusion.{key}")
        out[key] = float(v)
    if "robust" in table:
        if table["robust"] not in ROBUST_KERNELS:
            raise InputError(f"expected one of {', '.join(ROBUST_KERNELS)}, got {table['robust']!r}", file=source,
                             key="fusion.robust")
        out["robust"] = table["robust"]
    # `solvers` (the factor graph's two) is the older name of `estimators` (any of ESTIMATORS)
    for key, allowed in (("solvers", SOLVERS), ("estimators", ESTIMATORS)):
        if key in table:
            chosen = _distinct_choices(table[key], allowed, source, f"fusion.{key}")
            out["estimators"] = tuple(x for x in ESTIMATORS if x in chosen)
            out["solvers"] = tuple(x for x in SOLVERS if x in chosen)
    if "basin_search" in table:
        b = table["basin_search"]
        if not (isinstance(b, bool) or b == "auto"):
            raise InputError(f"expected true, false or \"auto\", got {b!r}", file=source, key="fusion.basin_search")
        out["basin_search"] = b
    if "substeps" in table:
        v = table["substeps"]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 60:
            raise InputError(f"expected an integer from 1 to 60, got {v!r}", file=source, key="fusion.substeps")
        out["substeps"] = v
    fc = FusionConfig(**out)

    def multiple(a, b):
        return abs(a / b - round(a / b)) < 1e-9 and round(a / b) >= 1

    if not multiple(fc.epoch_s, step_s):
        raise InputError(f"expected a multiple of simulation.step_s ({step_s:g} s), got {fc.epoch_s:g} s",
                         file=source, key="fusion.epoch_s")
    if not multiple(fc.measurement_interval_s, gravimeter_interval_s):
        raise InputError(f"expected a multiple of gravity.gravimeter.measurement_interval_s "
                         f"({gravimeter_interval_s:g} s), got {fc.measurement_interval_s:g} s", file=source,
                         key="fusion.measurement_interval_s")
    if fc.epoch_s < fc.measurement_interval_s:
        raise InputError(f"the fusion epoch ({fc.epoch_s:g} s) is shorter than the measurement interval "
                         f"({fc.measurement_interval_s:g} s): epochs without a measurement; expected epoch_s >= "
                         f"measurement_interval_s", file=source, key="fusion.epoch_s")
    if fc.lag_s < fc.epoch_s:
        raise InputError(f"expected a lag of at least one epoch ({fc.epoch_s:g} s), got {fc.lag_s:g} s",
                         file=source, key="fusion.lag_s")
    return fc


@dataclass(frozen=True)
class FusedRun:
    """What the run merges: the epoch-wise Dataset, the summary blocks and the timing (s)."""

    dataset: xr.Dataset
    summary: dict
    timing: dict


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


# ----------------------------------------------------------------------------------------------------------------
# run


def _basin(parts: ProblemParts, fc: FusionConfig):
    """Run the basin search if asked; returns (BasinResult | None, offset, posterior sigma of the offset, m)."""
    p = parts.problem
    run = fc.basin_search is True or (fc.basin_search == "auto"
                                      and parts.prior_position_sigma_m > fc.basin_auto_fraction
                                      * parts.field_length_m)
    if not run:
        return None, None, None
    sig = parts.prior_position_sigma_m
    step = min(sig / 20.0, parts.field_length_m / 3.0)
    step = max(step, 6 * sig / 400)     # at most ~400 x 400 offsets
    n = parts.noise
    # the map-error state is correlated over tau: as white noise in a window its weight must drop by tau / Delta
    model = n["map_error_state_sigma_mgal"] * math.sqrt(max(1.0, n["map_error_state_tau_s"]
                                                            / fc.measurement_interval_s))
    # Capture radius L/2: neighbouring minima of a misfit surface with length scale L lie ~L apart, and
    # Gauss-Newton started within L/2 of the true minimum descends into it.
    res = basin_search(p, window_s=fc.basin_window_s, search_sigma_m=sig, grid_step_m=step, prior_sigma_m=sig,
                       model_sigma_mgal=model, capture_radius_m=0.5 * parts.field_length_m)
    # spread of the posterior inside the chosen basin, for the online solver's prior
    on, oe = np.meshgrid(res.grid_north_m, res.grid_east_m, indexing="ij")
    w = np.exp(res.log_posterior)
    near = (on - res.offset_north_m) ** 2 + (oe - res.offset_east_m) ** 2 <= (0.5 * parts.field_length_m) ** 2
    w = np.where(near, w, 0.0)
    w /= w.sum()
    var = float(np.sum(w * ((on - res.offset_north_m) ** 2 + (oe - res.offset_east_m) ** 2)) / 2)
    post_sigma = max(math.sqrt(var), step)
    return res, (res.offset_north_m, res.offset_east_m), post_sigma


def _quarters(t, e_n, e_e) -> list:
    hor = np.hypot(e_n, e_e)
    edges = np.linspace(t[0], t[-1], 5)
    out = []
    for i in range(4):
        m = (t >= edges[i]) & ((t < edges[i + 1]) if i < 3 else (t <= edges[i + 1])) & np.isfinite(hor)
        out.append(float(np.sqrt(np.mean(hor[m] ** 2))) if m.any() else float("nan"))
    return out


def _block(t, e_n, e_e, pos_cov, bound, sol, amb) -> dict:
    ok = np.all(np.isfinite(pos_cov.reshape(len(t), -1)), axis=1) & np.isfinite(e_n) & np.isfinite(e_e)
    ne = nees(np.column_stack([e_n[ok], e_e[ok]]), pos_cov[ok]) if ok.any() else np.array([np.nan])
    pb = np.sqrt(bound[:, 0, 0] + bound[:, 1, 1])
    return {
        "position_error_m": metrics.position_stats(e_n, e_e),
        "pcrb_m_rms": float(np.sqrt(np.mean(pb ** 2))),
        "sigma_m_rms": float(np.sqrt(np.nanmean(pos_cov[:, 0, 0] + pos_cov[:, 1, 1]))),
        "nees_mean": float(np.mean(ne)),
        "nees_median": float(np.median(ne)),
        "quarter_rms_m": _quarters(t, e_n, e_e),
        "ambiguity": amb,
        "converged": bool(sol.converged),
        "iterations": int(sol.iterations),
        "message": sol.message,
        "epochs_valid": int(ok.sum()),
    }


def _failed_solution(p: FusionProblem, message: str):
    from rapins_grav.estimation.problem import FusionSolution

    K, n = p.n_epochs, p.n_states
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=np.full((K, n), np.nan),
                          pos_cov=np.full((K, 2, 2), np.nan), var=np.full((K, n), np.nan), iterations=0,
                          converged=False, message=message, timing_s=0.0)


def run_baseline(name: str, parts: ProblemParts):
    """One classical baseline on the run's FusionProblem with the defaults of the module docstring ("Baselines")."""
    p = parts.problem
    n = parts.noise
    if name == "tercom":
        from rapins_grav.estimation.baselines.tercom import tercom

        radius = max(3000.0, 3.0 * parts.prior_position_sigma_m)
        step = 100.0 if radius <= 6000.0 else radius / 60.0        # at most ~121 x 121 offsets
        return tercom(p, window_s=3600.0, search_radius_m=radius, grid_step_m=step, track=True,
                      model_sigma_mgal=n["map_error_state_sigma_mgal"])
    if name == "iccp":
        from rapins_grav.estimation.baselines.iccp import iccp

        return iccp(p, window_s=1800.0)
    if name == "pmf":
        from rapins_grav.estimation.baselines.pmf import pmf

        return pmf(p)
    if name == "ekf":
        from rapins_grav.estimation.baselines.ekf import ekf

        return ekf(p)
    raise InputError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})", key="fusion.estimators")


def _map_subset(env, lat, lon, margin_deg=0.15) -> xr.Dataset:
    mp = env.map["dg"].transpose("lat", "lon")
    sub = mp.sel(lat=slice(np.nanmin(lat) - margin_deg, np.nanmax(lat) + margin_deg),
                 lon=slice(np.nanmin(lon) - margin_deg, np.nanmax(lon) + margin_deg))
    s_lat = max(1, int(np.ceil(sub.sizes["lat"] / MAP_FIGURE_NODES)))
    s_lon = max(1, int(np.ceil(sub.sizes["lon"] / MAP_FIGURE_NODES)))
    sub = sub.isel(lat=slice(None, None, s_lat), lon=slice(None, None, s_lon))
    return xr.Dataset(
        {"map_dg": (("map_lat", "map_lon"), np.asarray(sub.values, float),
                    {"units": "mGal", "long_name": "navigator's gravity anomaly map (subset around the track)"})},
        coords={"map_lat": ("map_lat", np.asarray(sub["lat"].values, float), {"units": "degrees_north"}),
                "map_lon": ("map_lon", np.asarray(sub["lon"].values, float), {"units": "degrees_east"})})


def run_fusion(cfg: dict, *, traj, nav, sensors, gains, env, meas, seed, progress=None) -> FusedRun:
    """Fuse the run (see `_run_fusion`), with BLAS limited to one thread: every matrix here is at most 50 x 50,
    where threads only cost; on this 2-core machine under load a threaded batched expm took 17.7 s instead of
    1.1 s."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it the run is only slower under load
        return _run_fusion(cfg, traj=traj, nav=nav, sensors=sensors, gains=gains, env=env, meas=meas, seed=seed,
                           progress=progress)
    with threadpool_limits(limits=1):
        return _run_fusion(cfg, traj=traj, nav=nav, sensors=sensors, gains=gains, env=env, meas=meas, seed=seed,
                           progress=progress)


def _run_fusion(cfg: dict, *, traj, nav, sensors, gains, env, meas, seed, progress=None) -> FusedRun:
    """Fuse the run: build the problem, run the solvers of `[fusion].solvers`, evaluate against the truth.

    Dataset (dimension `epoch_time`, s): lat/lon_fused[_online] (degrees), err_north/east_fused[_online],
    sigma_north/east_fused[_online], pcrb_north/east_fused[_online] (m), err_north/east_ins_epoch (m), the map
    subset map_dg(map_lat, map_lon). Summary blocks "fused" (batch) and "online", "fusion" (configuration, noise
    budget, timing per update) and "quarter_rms_m"; timing keys fusion_batch, fusion_online, fusion_eval (s).
    """
    src = cfg["_source"]
    gc_gm = None
    from rapins_grav.gravity.environment import gravity_config

    gc = gravity_config(cfg["gravity"], src)
    gc_gm = gc.gravimeter
    fc = fusion_config(cfg["fusion"], src, step_s=float(cfg["simulation"]["step_s"]),
                       gravimeter_interval_s=gc_gm.measurement_interval_s)
    step = (lambda label: progress.step(label)) if progress is not None else (lambda label: None)
    timing = {}
    t0 = time.perf_counter()
    parts = build_problem(cfg, fc, nav=nav, env=env, meas=meas, gc=gc, mean_speed_m_s=float(np.mean(traj.speed)),
                          gains=gains)
    p = parts.problem
    timing["fusion_problem"] = time.perf_counter() - t0

    # ---- batch (with the basin search, if any)
    t0 = time.perf_counter()
    basin, offset, post_sigma = (None, None, None)
    amb = None
    try:
        basin, offset, post_sigma = _basin(parts, fc)
    except InputError as exc:
        print(f"warning: basin search failed: {exc}", file=sys.stderr)
        amb = {"ran": True, "failed": str(exc)}
    if basin is not None:
        amb = {"figure_of_merit": basin.figure_of_merit, "ambiguous": basin.ambiguous,
               "offset_north_m": basin.offset_north_m, "offset_east_m": basin.offset_east_m,
               "posterior_sigma_m": post_sigma, "window_s": fc.basin_window_s,
               "n_measurements": basin.n_measurements, "merit_threshold": basin.merit_threshold}
    sols = {}
    if "batch" in fc.solvers:
        try:
            sols["batch"] = smooth_batch(p, initial_offset=offset, max_iterations=40, cost_rtol=1e-9)
        except Exception as exc:  # noqa: BLE001 - a solver failure must not lose the run
            sols["batch"] = _failed_solution(p, f"batch smoother failed: {type(exc).__name__}: {exc}")
    timing["fusion_batch"] = time.perf_counter() - t0
    step("fusion: batch smoother")

    # ---- online: the fixed-lag smoother; after a basin search it starts from the chosen basin
    t0 = time.perf_counter()
    if "online" in fc.solvers:
        p_on = p
        if offset is not None and not basin.ambiguous:
            x0 = p.prior_mean.copy()
            x0[I_N] += offset[0]
            x0[I_E] += offset[1]
            p0 = p.prior_cov.copy()
            p0[I_N, :] = p0[:, I_N] = 0.0
            p0[I_E, :] = p0[:, I_E] = 0.0
            p0[I_N, I_N] = p0[I_E, I_E] = post_sigma ** 2
            p_on = replace(p, prior_mean=x0, prior_cov=p0)
        try:
            sols["online"] = smooth_fixed_lag(p_on, lag_s=fc.lag_s)
        except Exception as exc:  # noqa: BLE001
            sols["online"] = _failed_solution(p, f"fixed-lag smoother failed: {type(exc).__name__}: {exc}")
    timing["fusion_online"] = time.perf_counter() - t0
    step("fusion: fixed-lag smoother")

    # ---- classical baselines on the same problem
    for name in fc.estimators:
        if name in SOLVERS:
            continue
        t0 = time.perf_counter()
        try:
            sols[name] = run_baseline(name, parts)
        except Exception as exc:  # noqa: BLE001 - a baseline failure must not lose the run
            sols[name] = _failed_solution(p, f"{name} failed: {type(exc).__name__}: {exc}")
        timing[f"estimator_{name}"] = time.perf_counter() - t0

    # ---- evaluation (truth allowed here)
    t0 = time.perf_counter()
    ix = parts.epoch_index
    err = navigation_errors(traj, nav)
    t_ep = p.epoch_time_s
    lat_t, lon_t, h_t = traj.lat_rad[ix], traj.lon_rad[ix], traj.h_m[ix]
    lat_i, lon_i = nav.lat[ix], nav.lon[ix]
    r_mt, r_nt = earth.radii(lat_t)
    r_mi, r_ni = earth.radii(lat_i)
    bounds = {}
    try:
        H = true_jacobian(parts, traj, env)
        if "batch" in sols:
            bounds["batch"] = pcrb_smoother(p, H)[:, [I_N, I_E]][:, :, [I_N, I_E]]
        if any(name != "batch" for name in sols):
            filt = pcrb_filter(p, H)[:, [I_N, I_E]][:, :, [I_N, I_E]]
            for name in sols:
                if name != "batch":
                    bounds[name] = filt
    except InputError as exc:   # the true track left the map: no bound
        print(f"warning: no PCRB: {exc}", file=sys.stderr)
    dsv = xr.Dataset(coords={"epoch_time": ("epoch_time", t_ep, {"units": "s",
                                                                   "long_name": "fusion epoch time since start"})})

    def put(name, values, units, long_name):
        dsv[name] = ("epoch_time", np.asarray(values, dtype=float), {"units": units, "long_name": long_name})

    e_ins_n, e_ins_e = err["err_north"][ix], err["err_east"][ix]
    put("err_north_ins_epoch", e_ins_n, "m", "RAPINS north position error at the fusion epochs")
    put("err_east_ins_epoch", e_ins_e, "m", "RAPINS east position error at the fusion epochs")
    summary = {}
    quarters = {"ins": _quarters(t_ep, e_ins_n, e_ins_e)}
    names = {"batch": ("fused", "_fused", "batch smoother"), "online": ("online", "_online", "fixed-lag smoother"),
             **{b: (b, "_" + b, f"{b.upper()} baseline") for b in BASELINES}}
    for solver, sol in sols.items():
        block, suf, what = names[solver]
        lat_f = lat_i - sol.mean[:, I_N] / (r_mi + h_t)
        lon_f = lon_i - sol.mean[:, I_E] / ((r_ni + h_t) * np.cos(lat_i))
        e_n = (lat_f - lat_t) * (r_mt + h_t)
        e_e = (lon_f - lon_t) * (r_nt + h_t) * np.cos(lat_t)
        bound = bounds.get(solver, np.full((p.n_epochs, 2, 2), np.nan))
        put("lat" + suf, np.degrees(lat_f), "degrees_north", f"latitude corrected by the {what}")
        put("lon" + suf, np.degrees(lon_f), "degrees_east", f"longitude corrected by the {what}")
        put("err_north" + suf, e_n, "m", f"north position error after the {what} (computed - true)")
        put("err_east" + suf, e_e, "m", f"east position error after the {what} (computed - true)")
        put("sigma_north" + suf, np.sqrt(sol.pos_cov[:, 0, 0]), "m", f"reported north sigma of the {what}")
        put("sigma_east" + suf, np.sqrt(sol.pos_cov[:, 1, 1]), "m", f"reported east sigma of the {what}")
        put("pcrb_north" + suf, np.sqrt(bound[:, 0, 0]), "m",
            f"posterior Cramer-Rao bound, north ({'smoothing' if solver == 'batch' else 'filtering'})")
        put("pcrb_east" + suf, np.sqrt(bound[:, 1, 1]), "m",
            f"posterior Cramer-Rao bound, east ({'smoothing' if solver == 'batch' else 'filtering'})")
        summary[block] = _block(t_ep, e_n, e_e, sol.pos_cov, bound, sol, amb if solver in SOLVERS else None)
        if solver in BASELINES:
            summary[block]["bound"] = "filtering PCRB"
            summary[block]["estimator_time_s"] = timing.get(f"estimator_{solver}")
        summary[block]["solver_time_s"] = sol.timing_s
        quarters[block] = summary[block]["quarter_rms_m"]
        if sol.message or not sol.converged:
            print(f"warning: {what}: {'not converged; ' if not sol.converged else ''}{sol.message}", file=sys.stderr)
    for block in ("fused", "online"):
        summary.setdefault(block, None)
    upd = sols["online"].update_time_s if "online" in sols else None
    mission_s = float(t_ep[-1] - t_ep[0]) + fc.epoch_s
    summary["fusion"] = {
        "epoch_s": fc.epoch_s, "lag_s": fc.lag_s, "robust": fc.robust, "robust_k": fc.robust_k,
        "solvers": list(fc.solvers), "estimators": list(fc.estimators), "n_states": p.n_states, "n_epochs": p.n_epochs, "n_meas": p.n_meas,
        "noise": parts.noise, "field_length_km": parts.field_length_m / 1e3,
        "prior_position_sigma_m": parts.prior_position_sigma_m,
        "basin_search": amb,
        "online_realtime_factor": (mission_s / float(np.nansum(upd))) if upd is not None and np.nansum(upd) > 0
        else None,
        "online_update_ms_median": 1e3 * float(np.nanmedian(upd)) if upd is not None else None,
        "online_update_ms_max": 1e3 * float(np.nanmax(upd)) if upd is not None else None,
    }
    summary["quarter_rms_m"] = quarters
    dsv = dsv.merge(_map_subset(env, np.degrees(np.r_[lat_t, lat_i]), np.degrees(np.r_[lon_t, lon_i])))
    timing["fusion_eval"] = time.perf_counter() - t0
    step("fusion: evaluation")
    return FusedRun(dsv, summary, timing)
