"""The gravity measurement model: h(x), its Jacobian, its coefficients and its noise budget (the one home of the
equation; the solvers, the bounds, the planner and the evaluation call it).

State x: the error state of `ins.error_model` (error = INS computed - true; layout `ins.state_layout`) plus the map
error, either as a state in time (``emap``, mGal) or as a field of map-error nodes n (mGal) in space
(`estimation.map_error`). A gravimeter reading, processed with the INS's Eotvos and normal-gravity corrections, is
the measurement (mGal) at time t_j:

    z_j = map(p_j) - e_map,j + c_j . x_{k_j} + v_j,       v_j ~ N(0, sigma_j^2),

    p_j = (lat_ins_j - dN / R_M(lat_ins_j),  lon_ins_j - dE / (R_N(lat_ins_j) cos lat_ins_j))   (the true position)

    c_j . x = [(2 Omega cos(lat) + 2 vE / R_N) dVE + (2 vN / R_M) dVN
               + (-2 Omega vE sin(lat) - d gamma / d lat) dN / R_M] / mGal + bgrav

with ``map`` the navigation map (Wiener-filtered when fusion.map_filter = "wiener", screened when
fusion.map_screening), c_j the linear part of the processing errors (the Eotvos error of the velocity error, the
normal-gravity error of the latitude error; `measurement_linear`), the gravimeter bias and, with
fusion.gravimeter_noise = "shaping", the processed gravimeter noise read from its shaping-filter states
(`estimation.gravimeter_noise`: a unit coefficient on the output state at the epoch's time, its rows for a reading
off the epoch set by the problem's assembly). The map error is
e_map,j = emap(t_j) (temporal model) or sum_i w_i(r_j) n_i, the field's interpolation weights at a reference
position r_j (spatial model, `predict_spatial`). The Jacobian on (dN, dE) is minus the map's gradient at p_j with
the exact chain-rule factors of `problem.jacobian_scales`.

Noise sigma_j^2 (the white part, `noise_budget`; derivations in docs/fusion.md "Noise budget"): the processed
gravimeter noise (none of it with the shaping states, which carry it as a coloured process), the map's
interpolation and omission errors, the map error's components too short to carry as a state and, in the spatial
model, the error of reading the node field between its nodes (`node_interpolation`), each correlated term at its
equivalent-information white level for the position (`estimation.noise_levels`, fusion.noise_levels = "information",
the default) or inflated for its correlation time over the measurement interval, its zero-frequency level
(`integral_correlation_time_s`; one map cell, one node spacing of travel; "zero_frequency"). What
reading the map error at a fixed reference leaves out, its gradient times the position error, is noise of variance
``meas_grad_var`` x trace(P_pos) (`map_error_gradient_variance`, `gradient_term_variance`), which the solvers add from
their own position covariance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.estimation.map_field import interpolation_error_variance, sparse_surrogate
from rapins_grav.estimation.problem import jacobian_scales, sample_map_safe, true_position
from rapins_grav.ins import earth
from rapins_grav.ins.state_layout import StateLayout
from rapins_grav.units import MGAL

GAUSS_TO_MARKOV = math.sqrt(math.pi) / 2.0     # integral-matched GM length of a Gaussian correlation exp(-(r/L)^2)

# ----------------------------------------------------------------------------------------------------------------
# h(x), its coefficients and its Jacobian


def _dgamma_dlat(lat, h):
    """d gamma / d lat of the normal gravity the processing used, m/s^2 per rad (central difference, 1e-6 rad)."""
    d = 1e-6
    return (earth.normal_gravity(lat + d, h) - earth.normal_gravity(lat - d, h)) / (2 * d)


def measurement_linear(lat, h, vel_e, vel_n, layout: StateLayout) -> np.ndarray:
    """The rows c_j of the non-map part of the measurement, and -1 on the map-error state.

    Parameters
    ----------
    lat, h, vel_e, vel_n : array_like (M,)
        The track the rows are evaluated along: latitude [rad], height [m], east and north velocity [m/s].
    layout : StateLayout
        The state the rows are over; -1 goes on the first state of its map-error block, if it has one, and 1 on the
        output of its gravimeter-noise block, if it has one.

    Returns
    -------
    np.ndarray (M, layout.size)
        mGal per state unit (the module docstring's c_j).
    """
    lat, h, vel_e, vel_n = (np.asarray(a, dtype=float) for a in (lat, h, vel_e, vel_n))
    r_m, r_n = earth.radii(lat)
    r_m, r_n = r_m + h, r_n + h
    om = earth.OMEGA_EARTH
    c = np.zeros((lat.size, layout.size))
    c[:, layout.vel_e] = (2 * om * np.cos(lat) + 2 * vel_e / r_n) / MGAL
    c[:, layout.vel_n] = (2 * vel_n / r_m) / MGAL
    c[:, layout.north] = (-2 * om * vel_e * np.sin(lat) - _dgamma_dlat(lat, h)) / r_m / MGAL
    c[:, layout.bgrav] = 1.0
    if layout.map_error.stop > layout.map_error.start:
        c[:, layout.emap] = -1.0
    if layout.gravimeter_noise.stop > layout.gravimeter_noise.start:
        c[:, layout.gravimeter_noise_output] = 1.0
    return c


def measurement_function(x, lat_ins, lon_ins, h_ins, vel_e_ins, vel_n_ins, map_sample, layout: StateLayout
                         ) -> np.ndarray:
    """The full (nonlinear) predicted measurement for error states x, mGal: the module docstring's h(x) without the
    linearization of the processing errors.

    Parameters
    ----------
    x : array_like (M, layout.size)
        Error states (temporal map-error model: with ``emap``).
    lat_ins, lon_ins, h_ins, vel_e_ins, vel_n_ins : array_like (M,)
        The INS states [rad, rad, m, m/s, m/s].
    map_sample : callable
        (lat_rad, lon_rad) -> (value mGal, d/dnorth, d/deast mGal/m).
    layout : StateLayout

    Returns
    -------
    np.ndarray (M,)
        map(true position) - emap + [E(ins) - E(true)] - [gamma(ins) - gamma(true)] + bgrav (+ the shaping
        filter's output), mGal, true = INS - error (used to check `measurement_linear` and the map Jacobian by finite
        differences).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    r_m, r_n = earth.radii(lat_ins)
    lat_t = lat_ins - x[:, layout.north] / (r_m + h_ins)
    lon_t = lon_ins - x[:, layout.east] / ((r_n + h_ins) * np.cos(lat_ins))
    ve_t, vn_t = vel_e_ins - x[:, layout.vel_e], vel_n_ins - x[:, layout.vel_n]
    m = map_sample(lat_t, lon_t)[0]
    de = earth.eotvos(lat_ins, vel_e_ins, vel_n_ins, h_ins) - earth.eotvos(lat_t, ve_t, vn_t, h_ins)
    dgam = earth.normal_gravity(lat_ins, h_ins) - earth.normal_gravity(lat_t, h_ins)
    shaped = layout.gravimeter_noise.stop > layout.gravimeter_noise.start
    noise = x[:, layout.gravimeter_noise_output] if shaped else 0.0
    return m - x[:, layout.emap] + (de - dgam) / MGAL + x[:, layout.bgrav] + noise


def predict_measurements(p, x_meas: np.ndarray):
    """h_j(x) and its Jacobian rows, the map error in the state (or absent); one vectorized map call.

    Parameters
    ----------
    p : FusionProblem
        (or any object with its ``meas_*``, ``map_sample``, ``i_north`` and ``i_east`` fields)
    x_meas : np.ndarray (M, n)
        States at the measurements' epochs.

    Returns
    -------
    h : np.ndarray (M,)
        Predicted measurements, mGal (NaN outside the map).
    H : np.ndarray (M, n)
        Jacobian rows, mGal per state unit (the map part 0 outside the map).
    inside : np.ndarray (M,) bool
    """
    lat_pt, lon_pt = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, x_meas[:, p.i_north], x_meas[:, p.i_east])
    v, dn, de, inside = sample_map_safe(p.map_sample, lat_pt, lon_pt)
    sn, se = jacobian_scales(p.meas_lat_ins_rad, lat_pt)
    h = v + np.einsum("mi,mi->m", p.meas_linear, x_meas)
    jac = p.meas_linear.copy()
    jac[:, p.i_north] -= np.where(inside, dn * sn, 0.0)
    jac[:, p.i_east] -= np.where(inside, de * se, 0.0)
    return h, jac, inside


def predict_spatial(p, x_meas: np.ndarray, nodes: np.ndarray):
    """`predict_measurements` with the map-error field: h_j(x, n) and its Jacobian, one vectorized call.

    Parameters
    ----------
    p : FusionProblem
        With a ``map_field``; the nodes are read at ``p.node_ref`` (or, without one, at the estimated true
        position, with the correction's gradient in the position Jacobian).
    x_meas : np.ndarray (M, n)
        States at the measurements' epochs.
    nodes : np.ndarray (N,)
        Node values, mGal.

    Returns
    -------
    h : np.ndarray (M,)
        mGal.
    H_x : np.ndarray (M, n)
        mGal per state unit.
    node_ids : np.ndarray (M, S) int
        The S stencil nodes of each row.
    H_n : np.ndarray (M, S)
        dh/dn at those ids (the negated interpolation weights; 0 outside).
    inside : np.ndarray (M,) bool
        On the map and on the nodes.
    """
    f = p.map_field
    lat_pt, lon_pt = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, x_meas[:, p.i_north], x_meas[:, p.i_east])
    v, dn, de, on_map = sample_map_safe(p.map_sample, lat_pt, lon_pt)
    ref = p.node_ref
    ids, w, wn, we, on_nodes = f.interpolate(lat_pt, lon_pt) if ref is None else f.interpolate(ref[:, 0], ref[:, 1])
    inside = on_map & on_nodes
    sn, se = jacobian_scales(p.meas_lat_ins_rad, lat_pt)
    nv = nodes[ids]
    h = np.where(inside, v - np.sum(w * nv, axis=1), np.nan) + np.einsum("mi,mi->m", p.meas_linear, x_meas)
    jac = p.meas_linear.copy()
    gn, ge = (dn, de) if ref is not None else (dn - np.sum(wn * nv, axis=1), de - np.sum(we * nv, axis=1))
    jac[:, p.i_north] -= np.where(inside, gn * sn, 0.0)
    jac[:, p.i_east] -= np.where(inside, ge * se, 0.0)
    return h, jac, ids, np.where(inside[:, None], -w, 0.0), inside


def map_gradient_rows(rows: np.ndarray, d_dnorth, d_deast, layout: StateLayout) -> np.ndarray:
    """The rows c_j with minus the map's gradient added on dN and dE (the Jacobian of h at a given position), in
    place.

    Parameters
    ----------
    rows : np.ndarray (..., n)
        `measurement_linear` rows, modified in place and returned.
    d_dnorth, d_deast : array_like (...)
        The gradient of the map the model reads at the positions, mGal/m.
    layout : StateLayout
    """
    rows[..., layout.north] -= d_dnorth
    rows[..., layout.east] -= d_deast
    return rows


def gradient_term_variance(meas_grad_var: float, position_trace_m2):
    """The variance the map error's gradient times the position error adds to a measurement.

    Parameters
    ----------
    meas_grad_var : float
        The map error's gradient variance, mGal^2/m^2 (`map_error_gradient_variance`).
    position_trace_m2 : float or np.ndarray
        Trace of the horizontal position covariance, m^2.

    Returns
    -------
    float or np.ndarray
        Their product, mGal^2.
    """
    return meas_grad_var * position_trace_m2


# ----------------------------------------------------------------------------------------------------------------
# the noise budget


def integral_correlation_time_s(gcfg, dt_s: float) -> float:
    """Two-sided integral sum_L rho(L) dt of the processed gravimeter noise, s.

    Parameters
    ----------
    gcfg : gravity.gravimeter.GravimeterConfig
        The gravimeter and its processing filter.
    dt_s : float
        The processing step, s.
    """
    from rapins_grav.gravity.gravimeter_filter import processed_noise_autocorrelation, section_time_constant_s

    n = int(np.ceil(20 * section_time_constant_s(gcfg) * gcfg.filter_order / dt_s)) + 1
    rho = processed_noise_autocorrelation(gcfg, np.arange(n) * dt_s, dt_s)
    return float(dt_s * (2 * rho.sum() - rho[0]))


def map_white_error(map_attrs, map_resolution_arcmin: float) -> tuple[float, float]:
    """The map product's white error and the length it is correlated over.

    Parameters
    ----------
    map_attrs : mapping
        The map's attributes (``interp_error_mgal``, ``omission_error_mgal``, ``resolution_arcmin``).
    map_resolution_arcmin : float
        The cell size when the map does not say, arcmin.

    Returns
    -------
    tuple
        (variance of the interpolation and omission errors together mGal^2, the map's cell m).
    """
    variance = (float(map_attrs.get("interp_error_mgal", 0.0)) ** 2
                + float(map_attrs.get("omission_error_mgal", 0.0)) ** 2)
    return variance, float(map_attrs.get("resolution_arcmin", map_resolution_arcmin)) * 1852.0


def noise_budget(g, dt, measurement_interval_s: float, map_attrs, map_resolution_arcmin: float, sigma_mgal: float,
                 speed, white_corr, white_corr_len, gravimeter_noise: str = "inflated", levels: dict | None = None
                 ) -> dict:
    """The white part of the measurement noise per thinned measurement (docs/fusion.md "Noise budget").

    Parameters
    ----------
    g : gravity.gravimeter.GravimeterConfig
    dt : float
        Processing step, s.
    measurement_interval_s : float
        Interval of the thinned measurements, s.
    map_attrs : mapping
        The map's attributes (``interp_error_mgal``, ``omission_error_mgal``, ``resolution_arcmin``).
    map_resolution_arcmin : float
        The cell size when the map does not say, arcmin.
    sigma_mgal : float
        The gravimeter's white noise, mGal.
    speed : float
        Vehicle speed, m/s.
    white_corr, white_corr_len : float
        Variance (mGal^2) and 1/e length (m) of the map-error components carried as white noise.
    gravimeter_noise : str
        "inflated": the gravimeter noise is a white term inflated for its correlation time; "shaping": it is carried
        by the shaping-filter states (`estimation.gravimeter_noise`), so the white part has no gravimeter term
        (``gravimeter_inflation`` 0 and ``gravimeter_noise`` "shaping" in the result).
    levels : dict, optional
        fusion.noise_levels = "information": the white variance per reading of the terms "gravimeter", "map_white"
        and "short_correlated" (`noise_levels.information_levels`, mGal^2) in place of their zero-frequency inflations
        (``noise_levels`` "information" in the result). None: the zero-frequency inflations.

    Returns
    -------
    dict
        Each term's sigma (mGal) and inflation, and ``white_variance_mgal2``, the total variance, mGal^2.
    """
    tau_g = integral_correlation_time_s(g, dt)
    infl_g = max(1.0, tau_g / measurement_interval_s)
    white_var, cell_m = map_white_error(map_attrs, map_resolution_arcmin)
    white_map = math.sqrt(white_var)
    infl_o = max(1.0, cell_m / max(speed, 0.1) / measurement_interval_s)
    infl_c = max(1.0, GAUSS_TO_MARKOV * white_corr_len / max(speed, 0.1) / measurement_interval_s)
    extra = {}
    if levels is not None:   # the equivalent-information levels replace the zero-frequency inflations
        ratio = lambda name, var, zero: levels[name] / var if var > 0 and name in levels else zero  # noqa: E731
        infl_g = ratio("gravimeter", sigma_mgal ** 2, infl_g)
        infl_o = ratio("map_white", white_map ** 2, infl_o)
        infl_c = ratio("short_correlated", white_corr, infl_c)
        extra["noise_levels"] = "information"
    shaping = gravimeter_noise == "shaping"
    if shaping:
        infl_g = 0.0
        extra["gravimeter_noise"] = "shaping"
    var = sigma_mgal ** 2 * infl_g + white_map ** 2 * infl_o + white_corr * infl_c
    return {**extra, "gravimeter_sigma_mgal": float(sigma_mgal), "gravimeter_corr_time_s": tau_g,
            "gravimeter_inflation": math.sqrt(infl_g), "map_white_sigma_mgal": white_map,
            "map_white_inflation": math.sqrt(infl_o), "short_correlated_sigma_mgal": math.sqrt(white_corr),
            "short_correlated_inflation": math.sqrt(infl_c), "white_variance_mgal2": var}


def map_error_gradient_variance(cov, measurement_interval_s: float, speed) -> float:
    """`FusionProblem.meas_grad_var`, mGal^2 per m^2 of position variance.

    The map error's gradient variance, its cross-track half inflated for its correlation time along the track
    (tau = 0.886 L / V) over the measurement interval; the along-track half is the derivative of the along-track
    error, whose correlation integrates to zero (white).

    Parameters
    ----------
    cov : estimation.map_field.CovarianceModel
        The correlated map error.
    measurement_interval_s : float
        s.
    speed : float
        m/s.
    """
    tau = GAUSS_TO_MARKOV * cov.e_folding_m / max(speed, 0.1)
    return cov.gradient_variance * 0.5 * (1.0 + max(1.0, tau / measurement_interval_s))


def node_interpolation(cov, node_spacing_km, stencil: str, measurement_interval_s: float, speed
                       ) -> tuple[float, float, float]:
    """The spatial model's node spacing and the error of reading the node field between its nodes.

    Parameters
    ----------
    cov : estimation.map_field.CovarianceModel
    node_spacing_km : float or None
        The configured spacing, km (None: half the error's 1/e length).
    stencil : str
        "cubic" | "linear".
    measurement_interval_s, speed : float
        s, m/s.

    Returns
    -------
    tuple
        (node spacing h m, the variance of reading the field between the nodes mGal^2, its inflation for its
        correlation over one node spacing along the track, a variance factor).
    """
    h = node_spacing_km * 1e3 if node_spacing_km is not None else cov.e_folding_m / 2.0
    return (h, interpolation_error_variance(cov, h, stencil=stencil),
            max(1.0, h / max(speed, 0.1) / measurement_interval_s))


@dataclass(frozen=True)
class NoiseModel:
    """The measurement noise a run's FusionProblem would carry on a map, without a track (information maps and
    planning): the navigation map, the white part per thinned measurement and the correlated map error.

    Attributes
    ----------
    map_sample : callable
        The navigation map's sampler (Wiener-filtered if fusion.map_filter = "wiener").
    map_sampler : gravity.interp.MapSampler
        The same as a MapSampler.
    map_error_cov : estimation.map_field.CovarianceModel or None
        The correlated map error (nodes / emap).
    map_error_model : str
        "spatial" | "temporal": what a run would solve with.
    white_sigma_mgal : float
        White noise per thinned measurement, mGal (FusionProblem.meas_sigma_mgal).
    meas_grad_var : float
        FusionProblem.meas_grad_var, mGal^2 per m^2 of position variance.
    measurement_interval_s, speed_m_s : float
        s, m/s.
    budget : dict
        `noise_budget`'s terms.
    """

    map_sample: object
    map_sampler: object
    map_error_cov: object
    map_error_model: str
    white_sigma_mgal: float
    meas_grad_var: float
    measurement_interval_s: float
    speed_m_s: float
    budget: dict

    @property
    def white_density_mgal2_m(self) -> float:
        """The white noise as a density along the track, mGal^2 m: sigma^2 x (speed x measurement interval)."""
        return self.white_sigma_mgal ** 2 * self.speed_m_s * self.measurement_interval_s

    def along_track_covariance(self, r_m):
        """Covariance of the correlated map error along the track, as the run's model has it: the nodes' sparse
        prior (spatial) or the Gauss-Markov state exp(-|r| / (V tau)) (temporal); 0 without one.

        Parameters
        ----------
        r_m : array_like
            Along-track lag, m.

        Returns
        -------
        np.ndarray
            The covariance, mGal^2, the shape of `r_m`.
        """
        r = np.abs(np.asarray(r_m, dtype=float))
        if self.map_error_cov is None:
            return np.zeros_like(r)
        if self.map_error_model == "spatial":
            return sparse_surrogate(self.map_error_cov)(r)
        length = GAUSS_TO_MARKOV * self.map_error_cov.e_folding_m
        return max(self.map_error_cov.sigma_mgal, 1e-3) ** 2 * np.exp(-r / length)
