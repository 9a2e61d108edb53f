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
from rapins_grav.estimation.map_field import (CovarianceModel, build_field, interpolation_error_variance,
                                               sparse_surrogate)
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.gravity.screening import screen_readings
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
WIENER_MIN_MARGIN_KM = 120.0                    # the track's region for the Wiener filter and the screening: at
                                                # least this margin (the spectrum needs room)
SCREEN_SPREAD_CELLS = 1                         # a replaced node's variance, read bilinearly, reaches one cell more
                                                # (the track is read at the INS position, a cell or so off)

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


# ----------------------------------------------------------------------------------------------------------------
# problem


@dataclass(frozen=True)
class ProblemParts:
    """The problem and what the evaluation needs next to it."""

    problem: FusionProblem         # what the factor graph solves (fusion.map_error_model)
    _temporal: object              # the temporal twin, or a function that builds it (see `temporal`)
    epoch_index: np.ndarray        # (K,) navigator sample of each epoch
    meas_index: np.ndarray         # (M,) index into the gravimeter measurements kept
    noise: dict                    # the noise budget (summary)
    field_length_m: float          # length scale L = std(dg) / std(gradient) of the map along the track region
    prior_position_sigma_m: float
    map_error_cov: object = None   # estimation.map_field.CovarianceModel of the correlated map error, or None
    map_flagged: object = None     # xr.DataArray (lat, lon) int8: map nodes the blunder screen replaced, or None
    reading_flags: object = None   # (N,) bool over all processed readings: left out by the reading screen, or None

    @property
    def temporal(self) -> FusionProblem:
        """The same data with the map error as a state in time (basin search, baselines), built on first use: its
        (K, 25, 25) transition and process arrays are 0.4 GB on a 30-day mission, and a run with the spatial map
        error and neither a basin search nor a baseline never reads them."""
        if callable(self._temporal):
            object.__setattr__(self, "_temporal", self._temporal())
        return self._temporal


def navigation_map(gc, env, fc, lat_ins, lon_ins, *, own_error=None):
    """The map the fusion reads and the correlated part of its error: (sampler, CovarianceModel or None, white
    variance mGal^2, its 1/e length m, extra variance (M,) mGal^2 at the measurements, diagnostics). `own_error` =
    (sigma mGal, 1/e length km) overrides where the map's own error is read from (below); env needs only `map`
    (Dataset) and `map_sampler`.

    With `fusion.map_screening` the map's region around the track is first screened for blunders
    (`gravity.screening`): flagged nodes are replaced by their neighbours' prediction and their prediction variance
    is carried as extra white variance by the measurements near them. The map's own error (synthetic maps: the
    product's error field, sigma and 1/e length from its attributes; real grids: gravity.map_error_mgal /
    map_error_corr_km, added to the grid by gravity.environment) is in the map, so with `fusion.map_filter =
    "wiener"` the map is Wiener-filtered against it (`gravity.wiener`) over the track's region, and that part of the
    error model becomes the filtered map's error covariance. The residual a real grid's truth adds (gravity.residual: its sigma and half-value
    distance, as a second-order Markov component) is independent of the map and stays as it is. Components whose 1/e
    distance is below fusion.map_node_min_length_km carry little revisit information and would need dense nodes:
    they join the white budget instead."""
    from rapins_grav.gravity.wiener import wiener_map

    if own_error is not None:
        own = (float(own_error[0]), float(own_error[1]))
    elif gc.area is not None:
        own = (float(env.map.attrs.get("map_error_mgal", 0.0)), float(env.map.attrs.get("map_error_corr_km", 10.0)))
    else:
        own = (gc.map_error_mgal, gc.map_error_corr_km)
    r = getattr(env, "residual", None)
    residual = [("markov2", r.sigma_mgal, r.half_value_km * 1e3)] if r is not None and r.sigma_mgal > 0 else []
    sampler, diag = env.map_sampler.sample, {"map_filter": "none"}
    extra_var = np.zeros(np.size(lat_ins))
    mp = env.map["dg"].transpose("lat", "lon")
    if (fc.map_filter == "wiener" and own[0] > 0) or fc.map_screening:
        # the track's region: the Wiener filter's spectrum needs room around the corridor (a 170 km subset's
        # periodogram was too noisy: the filtered map's error 1.68 mGal where 1.07 was claimed, against 1.27 / 1.27
        # from the whole 330 km map, measured on the abyssal plain over 8 seeds)
        margin = max(fc.map_corridor_max_km + 3.0 * own[1], WIENER_MIN_MARGIN_KM) / 111.0
        mp = mp.sel(lat=slice(float(np.degrees(lat_ins.min())) - margin,
                              float(np.degrees(lat_ins.max())) + margin),
                    lon=slice(float(np.degrees(lon_ins.min())) - margin,
                              float(np.degrees(lon_ins.max())) + margin))
    if fc.map_screening:
        mp, extra_var, screen = _screened_map(mp, fc, lat_ins, lon_ins)
        diag.update(screen)
        if screen["map_screen_flagged"]:
            sampler = MapSampler.from_dataarray(mp, name=env.map_sampler.name + ", screened").sample
    parts = list(residual)
    table = ()
    if own[0] > 0:
        err = CovarianceModel((("gaussian", own[0], own[1] * 1e3),))
        if fc.map_filter == "wiener":
            filt, r_tab, c_tab, wdiag = wiener_map(mp, err)
            diag.update(wdiag, map_filter="wiener")
            sampler = MapSampler.from_dataarray(filt, name=env.map_sampler.name + ", Wiener-filtered").sample
            table = (r_tab, np.maximum(c_tab, 0.0) if c_tab[0] > 0 else c_tab)
        else:
            parts.append(("gaussian", own[0], own[1] * 1e3))
    keep, white, white_len = [], 0.0, 0.0
    for c in parts:
        e_fold = CovarianceModel((c,)).e_folding_m
        if e_fold < fc.map_node_min_length_km * 1e3:
            white += c[1] ** 2
            white_len = max(white_len, e_fold)
        else:
            keep.append(c)
    if table and CovarianceModel(table=table).e_folding_m < fc.map_node_min_length_km * 1e3:
        white += float(table[1][0])
        white_len = max(white_len, CovarianceModel(table=table).e_folding_m)
        table = ()
    cov = CovarianceModel(tuple(keep), table) if (keep or table) else None
    return sampler, cov, white, white_len, extra_var, diag


def _screened_map(mp, fc, lat_ins, lon_ins):
    """Blunder screening of the map region `mp` (lat, lon): (repaired DataArray, extra variance (M,) mGal^2 at the
    measurement positions, diagnostics). Skipped (the map as it is) where the map's length scale is under
    gravity.screening.MIN_LENGTH_NODES nodes. A replaced node's prediction variance is read bilinearly (the weights
    sum to one: above the bicubic sum of squared weights) after a one-cell dilation (the track is read at the INS
    position, off the true one by about a cell)."""
    from scipy import ndimage
    from scipy.interpolate import RegularGridInterpolator

    from rapins_grav.gravity.screening import MIN_LENGTH_NODES, field_length_nodes, screen_map

    length = field_length_nodes(mp.values)
    skipped = length < MIN_LENGTH_NODES   # the map does not oversample its field: real features look like blunders
    diag = {"map_screen_nodes": int(np.isfinite(mp.values).sum()), "map_screen_flagged": 0, "map_screen_rounds": 0,
            "map_screen_skipped": bool(skipped), "map_screen_field_length_nodes": float(length)}
    extra = np.zeros(np.size(lat_ins))
    if skipped:
        return mp, extra, diag
    res = screen_map(mp.values, z_threshold=fc.map_screening_z)
    n = int(res.flagged.sum())
    diag.update(map_screen_flagged=n, map_screen_rounds=res.rounds)
    if not n:
        return mp, extra, diag
    var = ndimage.maximum_filter(res.fill_sigma_mgal ** 2, size=2 * SCREEN_SPREAD_CELLS + 1, mode="constant")
    grid = RegularGridInterpolator((np.radians(mp["lat"].values), np.radians(mp["lon"].values)), var,
                                   bounds_error=False, fill_value=0.0)
    extra = grid(np.column_stack([lat_ins, lon_ins]))
    diag.update(map_screen_fill_sigma_mgal_median=float(np.median(res.fill_sigma_mgal[res.flagged])),
                map_screen_affected_fraction=float(np.mean(extra > 0)))
    out = mp.copy(data=res.repaired)
    out.attrs = dict(mp.attrs)
    screened = mp.copy(data=res.flagged.astype(np.int8))
    diag["_flagged"] = screened
    return out, extra, diag


def _open_loop_position_sigma(phi, q, p0) -> np.ndarray:
    """Horizontal position sigma (K,) of the INS alone, m: the prior propagated without measurements."""
    s = np.sqrt(np.clip(np.diag(p0), 1e-300, None))
    phin = phi * s[None, None, :] / s[None, :, None]
    qn = q / (s[None, :, None] * s[None, None, :])
    P = p0 / np.outer(s, s)
    out = np.empty(phi.shape[0] + 1)
    out[0] = math.sqrt(p0[I_N, I_N] + p0[I_E, I_E])
    for k in range(phi.shape[0]):
        P = phin[k] @ P @ phin[k].T + qn[k]
        out[k + 1] = math.sqrt(P[I_N, I_N] * s[I_N] ** 2 + P[I_E, I_E] * s[I_E] ** 2)
    return out


def error_model_params(cfg: dict, gc, gains, mean_speed_m_s: float, duration_h: float):
    """(ins.error_model.ErrorModelParams, the gravimeter's effective random walk mGal/sqrt(h)) of a mission of
    `duration_h`: its drift rate enters as the random walk that reaches the same spread at the end."""
    g = gc.gravimeter
    rw_eff = math.sqrt(g.random_walk_mgal_per_sqrt_h ** 2 + (g.drift_mgal_per_day / 24.0) ** 2
                       * max(duration_h, 1e-9))
    return error_model.params_from_config(cfg, gains, mean_speed_m_s, rw_eff), rw_eff


def prior_covariance(cfg: dict, fc: FusionConfig, gc) -> tuple[np.ndarray, float]:
    """(P0 of the 24 error states in engineering units, the gravimeter bias prior sigma in mGal) of the fusion."""
    g = gc.gravimeter
    bsig = fc.gravimeter_bias_sigma_mgal
    if bsig is None:
        bsig = max(1.0, math.hypot(g.bias_mgal, 0.98 * g.scale_factor_ppm))
    p0_24 = error_model.initial_covariance(cfg, bsig)
    if fc.initial_position_sigma_m is not None:
        p0_24[I_N, I_N] = p0_24[I_E, I_E] = fc.initial_position_sigma_m ** 2
    return p0_24, bsig


def build_problem(cfg: dict, fc: FusionConfig, *, nav, env, meas, gc, mean_speed_m_s: float, gains
                  ) -> ProblemParts:
    """The FusionProblem along the INS track (no truth is read here), with the map error as the configured model
    (`fusion.map_error_model`: "spatial" nodes or a "temporal" Gauss-Markov state), and its temporal twin."""
    src = cfg["_source"]
    dt = float(cfg["simulation"]["step_s"])
    epoch_index = np.arange(0, nav.time_s.size, int(round(fc.epoch_s / dt)))
    t_ep = nav.time_s[epoch_index]
    K = epoch_index.size
    if K < 2:
        raise InputError(f"the mission is shorter than two fusion epochs ({fc.epoch_s:g} s)", file=src,
                         key="fusion.epoch_s")
    g = gc.gravimeter
    T_h = float(nav.time_s[-1] - nav.time_s[0]) / HOUR
    params, rw_eff = error_model_params(cfg, gc, gains, mean_speed_m_s, T_h)
    phi24, q24 = error_model.epoch_transitions(params, error_model.track_from_navigator(nav), epoch_index,
                                               substeps=fc.substeps)
    q24 = 0.5 * (q24 + np.swapaxes(q24, 1, 2))
    p0_24, bsig = prior_covariance(cfg, fc, gc)
    prior_pos_sigma = float(np.sqrt(0.5 * (p0_24[I_N, I_N] + p0_24[I_E, I_E])))

    # thinned measurements attached to the nearest epoch
    thin = int(round(fc.measurement_interval_s / g.measurement_interval_s))
    sel = np.arange(0, meas.time_s.size, thin)
    reading_flags = None
    if fc.reading_screening:   # isolated bad readings are left out (gravity.screening.screen_readings)
        reading_flags = screen_readings(meas.dg_mgal, z_threshold=fc.reading_screening_z)
        sel = sel[~reading_flags[sel]]
    sel = sel[(meas.time_s[sel] >= t_ep[0]) & (meas.time_s[sel] <= t_ep[-1])]
    tm = meas.time_s[sel]
    k_of = np.clip(np.rint((tm - t_ep[0]) / fc.epoch_s).astype(np.int64), 0, K - 1)
    lat_i = np.interp(tm, nav.time_s, nav.lat)
    lon_i = np.interp(tm, nav.time_s, np.unwrap(nav.lon))
    h_i = np.interp(tm, nav.time_s, nav.h)
    try:  # the navigator's own track must be on its map (the true route was checked before the simulation; the
        # navigator's drift can still take it off near an edge)
        env.map_sampler.sample(lat_i, lon_i, times_s=tm)
    except InputError as exc:
        raise InputError(f"the gravity map does not cover the navigator's track (its position error takes it off "
                         f"the map near the edge; move the route inward or use a larger map): {exc}", file=src,
                         key="gravity.area" if gc.area is not None else "gravity.map_file") from None
    c = measurement_linear(lat_i, h_i, np.interp(tm, nav.time_s, nav.vel_e), np.interp(tm, nav.time_s, nav.vel_n))

    sampler, cov, white_corr, white_corr_len, extra_var, map_diag = navigation_map(gc, env, fc, lat_i, lon_i)
    budget = _noise_budget(g, dt, fc, env, gc, meas, mean_speed_m_s, white_corr, white_corr_len)
    flagged_map = map_diag.pop("_flagged", None)
    budget.update({k: v for k, v in map_diag.items()})
    common = dict(epoch_time_s=t_ep, meas_epoch=k_of, meas_time_s=tm, meas_value_mgal=meas.dg_mgal[sel],
                  meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, i_north=I_N, i_east=I_E,
                  map_sample=sampler, robust=fc.robust, robust_k=fc.robust_k)
    if cov is not None:   # the map error's gradient times the position error, as noise (docs/fusion.md)
        common["meas_grad_var"] = map_error_gradient_variance(cov, fc, mean_speed_m_s)
        budget["map_error_gradient_sigma_mgal_per_km"] = math.sqrt(cov.gradient_variance) * 1e3
    sig_emap, tau_emap = _map_error_state(cov, mean_speed_m_s)
    budget["map_error_state_sigma_mgal"], budget["map_error_state_tau_s"] = sig_emap, tau_emap
    # a repaired blunder's error is as correlated along the track as the map's cell-scale errors
    extra = extra_var * budget["map_white_inflation"] ** 2
    temporal = lambda: _temporal_problem(common, phi24, q24, p0_24, c, sig_emap, tau_emap, budget,  # noqa: E731
                                         extra)
    problem = None
    if fc.map_error_model == "spatial" and cov is not None:
        sig_ol = _open_loop_position_sigma(phi24, q24, p0_24)
        problem = _spatial_problem(common, phi24, q24, p0_24, c[:, :24], cov, budget, mean_speed_m_s, fc,
                                   np.interp(tm, t_ep, sig_ol), extra)
    else:
        problem = temporal = temporal()
    noise = dict(budget, gravimeter_bias_prior_mgal=float(bsig), gravimeter_rw_mgal_per_sqrt_h=rw_eff,
                 n_used=int(sel.size), measurement_interval_s=fc.measurement_interval_s,
                 map_error_model=fc.map_error_model if problem is not temporal else "temporal",
                 white_sigma_mgal=float(np.min(problem.meas_sigma_mgal)) if sel.size else float("nan"),
                 map_nodes=problem.n_nodes)
    if problem is not temporal:
        noise.update(map_node_spacing_m=problem.map_field.spacing_m,
                     map_field_sigma_mgal=cov.sigma_mgal, map_field_e_folding_m=cov.e_folding_m)

    # field length scale over the track region: L = std(dg) / std(directional derivative)
    v, dn, de = env.map_sampler.sample(lat_i, lon_i)
    grad = math.sqrt(0.5 * (np.var(dn) + np.var(de)) + 1e-30)
    field_length = float(np.std(v) / grad) if grad > 0 else float("inf")
    if reading_flags is not None:
        noise.update(readings_screened=int(reading_flags.size), readings_flagged=int(reading_flags.sum()))
    return ProblemParts(problem, temporal, epoch_index, sel, noise, field_length, prior_pos_sigma, cov,
                        flagged_map, reading_flags)


@dataclass(frozen=True)
class NoiseModel:
    """The measurement noise a run's FusionProblem would carry on a map, without a track (information maps and
    planning): the navigation map, the white part per thinned measurement and the correlated map error."""

    map_sample: object             # the navigation map's sampler (Wiener-filtered if fusion.map_filter = "wiener")
    map_sampler: object            # the same as a gravity.interp.MapSampler
    map_error_cov: object          # CovarianceModel of the correlated map error (nodes / emap), or None
    map_error_model: str           # "spatial" | "temporal": what a run would solve with
    white_sigma_mgal: float        # white noise per thinned measurement, mGal (FusionProblem.meas_sigma_mgal)
    meas_grad_var: float           # FusionProblem.meas_grad_var, mGal^2 per m^2 of position variance
    measurement_interval_s: float
    speed_m_s: float
    budget: dict

    @property
    def white_density_mgal2_m(self) -> float:
        """The white noise as a density along the track, mGal^2 m: sigma^2 x (speed x measurement interval)."""
        return self.white_sigma_mgal ** 2 * self.speed_m_s * self.measurement_interval_s

    def along_track_covariance(self, r_m):
        """Covariance of the correlated map error at along-track lag r (m), mGal^2, as the run's model has it: the
        nodes' sparse prior (spatial) or the Gauss-Markov state exp(-|r| / (V tau)) (temporal); 0 without one."""
        r = np.abs(np.asarray(r_m, dtype=float))
        if self.map_error_cov is None:
            return np.zeros_like(r)
        if self.map_error_model == "spatial":
            return sparse_surrogate(self.map_error_cov)(r)
        length = GAUSS_TO_MARKOV * self.map_error_cov.e_folding_m
        return max(self.map_error_cov.sigma_mgal, 1e-3) ** 2 * np.exp(-r / length)


def noise_model(gc, fc: FusionConfig, env, speed_m_s: float, lat_rad, lon_rad, *, step_s: float = 1.0,
                own_error=None) -> NoiseModel:
    """The noise budget of `build_problem` for a vehicle at `speed_m_s` over the region spanned by the points
    (lat_rad, lon_rad) (the Wiener filter's region), from the same helpers: gravimeter noise inflated for its
    correlation (processing at `step_s`), the map's omission and interpolation errors, the correlated map error
    (after the Wiener filter) and, in the spatial model, the node interpolation error. `env` needs only `map` and
    `map_sampler`; `own_error` as in `navigation_map`."""
    from types import SimpleNamespace

    from rapins_grav.gravity.interp import MapSampler as _Sampler

    lat_rad = np.atleast_1d(np.asarray(lat_rad, dtype=float))
    lon_rad = np.atleast_1d(np.asarray(lon_rad, dtype=float))
    # a screened map's repaired blunders add white variance near them only (per measurement in a run): not here
    sampler, cov, white_corr, white_corr_len, _, diag = navigation_map(gc, env, fc, lat_rad, lon_rad,
                                                                       own_error=own_error)
    diag.pop("_flagged", None)
    meas = SimpleNamespace(sigma_mgal=float(gc.gravimeter.noise_mgal))
    budget = _noise_budget(gc.gravimeter, step_s, fc, env, gc, meas, speed_m_s, white_corr, white_corr_len)
    budget.update(diag)
    var = budget["white_variance_mgal2"]
    model = "spatial" if (fc.map_error_model == "spatial" and cov is not None) else "temporal"
    grad_var = 0.0
    if cov is not None:
        grad_var = map_error_gradient_variance(cov, fc, speed_m_s)
        if model == "spatial":
            _, interp, infl = node_interpolation(cov, fc, speed_m_s)
            var += interp * infl
    owner = getattr(sampler, "__self__", None)
    return NoiseModel(sampler, owner if isinstance(owner, _Sampler) else env.map_sampler, cov, model,
                      max(math.sqrt(var), 1e-3), grad_var, fc.measurement_interval_s, float(speed_m_s), budget)


def _noise_budget(g, dt, fc, env, gc, meas, speed, white_corr, white_corr_len) -> dict:
    """The white part of the measurement noise (see docs/fusion.md "Noise budget"): the processed gravimeter noise
    and the map's interpolation/omission errors, each inflated for its correlation time."""
    tau_g = integral_correlation_time_s(g, dt)
    infl_g = max(1.0, tau_g / fc.measurement_interval_s)
    white_map = math.sqrt(float(env.map.attrs.get("interp_error_mgal", 0.0)) ** 2
                          + float(env.map.attrs.get("omission_error_mgal", 0.0)) ** 2)
    cell_m = float(env.map.attrs.get("resolution_arcmin", gc.map_resolution_arcmin)) * 1852.0
    infl_o = max(1.0, cell_m / max(speed, 0.1) / fc.measurement_interval_s)
    infl_c = max(1.0, GAUSS_TO_MARKOV * white_corr_len / max(speed, 0.1) / fc.measurement_interval_s)
    var = meas.sigma_mgal ** 2 * infl_g + white_map ** 2 * infl_o + white_corr * infl_c
    return {"gravimeter_sigma_mgal": float(meas.sigma_mgal), "gravimeter_corr_time_s": tau_g,
            "gravimeter_inflation": math.sqrt(infl_g), "map_white_sigma_mgal": white_map,
            "map_white_inflation": math.sqrt(infl_o), "short_correlated_sigma_mgal": math.sqrt(white_corr),
            "short_correlated_inflation": math.sqrt(infl_c), "white_variance_mgal2": var}


def _map_error_state(cov, speed) -> tuple[float, float]:
    """Sigma (mGal) and correlation time (s) of the temporal map-error state: tau = 0.886 L / V."""
    sig_emap = max(cov.sigma_mgal, 1e-3) if cov is not None else 1e-3
    length = cov.e_folding_m if cov is not None else 10e3
    return sig_emap, GAUSS_TO_MARKOV * length / max(speed, 0.1)


def _temporal_problem(common, phi24, q24, p0_24, c, sig_emap, tau_emap, budget, extra_var) -> FusionProblem:
    """The map error as a first-order Gauss-Markov state `emap` in time (tau = 0.886 L / V)."""
    K = common["epoch_time_s"].size
    a = np.exp(-np.diff(common["epoch_time_s"]) / tau_emap)
    phi = np.zeros((K - 1, N_STATES, N_STATES))
    q = np.zeros((K - 1, N_STATES, N_STATES))
    phi[:, :24, :24] = phi24
    q[:, :24, :24] = q24
    phi[:, I_EMAP, I_EMAP] = a
    q[:, I_EMAP, I_EMAP] = sig_emap ** 2 * (1 - a * a)
    p0 = np.zeros((N_STATES, N_STATES))
    p0[:24, :24] = p0_24
    p0[I_EMAP, I_EMAP] = sig_emap ** 2
    sigma = max(math.sqrt(budget["white_variance_mgal2"]), 1e-3)
    return FusionProblem(transition=phi, process_cov=q, prior_mean=np.zeros(N_STATES), prior_cov=p0, meas_linear=c,
                         meas_sigma_mgal=np.sqrt(sigma ** 2 + extra_var), state_names=STATE_NAMES, **common)


def map_error_gradient_variance(cov, fc, speed) -> float:
    """`FusionProblem.meas_grad_var`, mGal^2 per m^2 of position variance: the map error's gradient variance, its
    cross-track half inflated for its correlation time along the track (tau = 0.886 L / V) over the measurement
    interval; the along-track half is the derivative of the along-track error, whose correlation integrates to
    zero (white)."""
    tau = GAUSS_TO_MARKOV * cov.e_folding_m / max(speed, 0.1)
    return cov.gradient_variance * 0.5 * (1.0 + max(1.0, tau / fc.measurement_interval_s))


def node_interpolation(cov, fc, speed) -> tuple[float, float, float]:
    """The spatial model's node spacing h (m), the variance of reading the node field between the nodes (mGal^2)
    and its inflation for its correlation over one node spacing along the track (variance factor)."""
    h = fc.map_node_spacing_km * 1e3 if fc.map_node_spacing_km is not None else cov.e_folding_m / 2.0
    return (h, interpolation_error_variance(cov, h, stencil=fc.map_node_stencil),
            max(1.0, h / max(speed, 0.1) / fc.measurement_interval_s))


def _spatial_problem(common, phi24, q24, p0_24, c24, cov, budget, speed, fc, sigma_ol_m, extra_var
                     ) -> FusionProblem:
    """The map error as a field of nodes over the INS track's corridor (radius 3 x the INS-alone position sigma,
    capped at fusion.map_corridor_max_km), read by Catmull-Rom interpolation; its interpolation error joins the
    white budget."""
    h, interp, infl = node_interpolation(cov, fc, speed)
    radius = np.minimum(3.0 * sigma_ol_m, fc.map_corridor_max_km * 1e3)
    field = build_field(common["meas_lat_ins_rad"], common["meas_lon_ins_rad"], radius, cov, h,
                        n_parents=fc.map_node_parents, stencil=fc.map_node_stencil)
    sigma = max(math.sqrt(budget["white_variance_mgal2"] + interp * infl), 1e-3)
    budget["node_interpolation_sigma_mgal"], budget["node_interpolation_inflation"] = math.sqrt(interp), \
        math.sqrt(infl)
    return FusionProblem(transition=phi24, process_cov=q24, prior_mean=np.zeros(24), prior_cov=p0_24,
                         meas_linear=c24, meas_sigma_mgal=np.sqrt(sigma ** 2 + extra_var),
                         state_names=STATE_NAMES[:24], map_field=field, **common)


def true_jacobian(parts: ProblemParts, traj, env):
    """Measurement Jacobian at the TRUE track (evaluation only): c_j at the true state, the gradient of the map the
    model reads (`problem.map_sample`: the Wiener-filtered navigation map when fusion.map_filter = "wiener") at the
    true position. Returns (H (M, n), node_ids (M, S) or None, H_n (M, S) or None): with map-error nodes, the rows
    on the nodes are the (negated) interpolation weights at the true position.

    The gradient is the model's, not the raw product's: the raw map's gradient adds the gradient of its own error
    (0.29 mGal/km on a 2 mGal / 10 km error, against the abyssal plain's 0.2 mGal/km field), information the model
    does not have (its bound was 0.56-0.71 x the achieved median RMS on the abyssal plain, 5 runs per point;
    docs/planning.md). `env` is kept for the signature."""
    p = parts.problem
    tm = p.meas_time_s
    lat_t = np.interp(tm, traj.time_s, traj.lat_rad)
    lon_t = np.interp(tm, traj.time_s, np.unwrap(traj.lon_rad))
    h_t = np.interp(tm, traj.time_s, traj.h_m)
    H = measurement_linear(lat_t, h_t, np.interp(tm, traj.time_s, traj.vel_e), np.interp(tm, traj.time_s, traj.vel_n))
    _, dn, de = p.map_sample(lat_t, lon_t, times_s=tm)
    H[:, I_N] -= dn
    H[:, I_E] -= de
    if p.map_field is None:
        return H, None, None
    ids, w, _, _, inside = p.map_field.interpolate(lat_t, lon_t)
    if not inside.all():
        j = int(np.argmin(inside))
        raise InputError(f"the true track at t = {tm[j]:.0f} s is outside the map-error nodes' corridor (no bound)",
                         key="fusion.map_corridor_max_km")
    return H[:, :p.n_states], ids, -w
