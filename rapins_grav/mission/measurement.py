"""The problem assembly of a simulated run: from the navigator's track, the gravimeter and the map to a
`FusionProblem` (no truth is read here, except in `true_jacobian`, which the evaluation's bounds use).

The measurement model (h(x), its coefficients, its noise budget) is `estimation.measurement_model`, the map-error
models `estimation.map_error`, the map's preparation (crop, screen, Wiener filter) `mission.map_preparation`; this
module puts them together along the INS track, and `noise_model` does the same without a track (information maps,
planning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.map_error import (SPATIAL_LAYOUT, TEMPORAL_LAYOUT, TemporalMapError, model_of,
                                               temporal_state)
from rapins_grav.estimation.gravimeter_noise import ShapingFilter
from rapins_grav.estimation.map_field import build_field, with_node_scale
from rapins_grav.estimation.measurement_model import (NoiseModel, map_error_gradient_variance, map_gradient_rows,
                                                      measurement_linear, node_interpolation, noise_budget)
from rapins_grav.estimation.noise_levels import information_budget
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.gravity.posterior_map import node_scale
from rapins_grav.gravity.screening import screen_readings
from rapins_grav.ins import error_model
from rapins_grav.ins.state_layout import INS
from rapins_grav.mission.fusion_config import FusionConfig
from rapins_grav.mission.map_preparation import navigation_map
from rapins_grav.units import HOUR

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
    _streamed: object = None       # a function that builds the temporal twin streamed by epoch (see `temporal_streamed`)
    layout: object = TEMPORAL_LAYOUT   # ins.state_layout.StateLayout of the temporal twin's states (the problem's
                                       #   are its first problem.n_states)

    @property
    def temporal(self) -> FusionProblem:
        """The same data with the map error as a state in time (basin search, baselines), built on first use: its
        (K, n, n) transition and process arrays are 0.4 GB on a 30-day mission, and a run with the spatial map
        error and neither a basin search nor a baseline never reads them."""
        if callable(self._temporal):
            object.__setattr__(self, "_temporal", self._temporal())
        return self._temporal

    @property
    def temporal_streamed(self) -> FusionProblem:
        """The temporal twin for a reader that takes its transitions and process noise one epoch at a time (the
        departure check, `estimation.departure`): `temporal` if it was built, else a twin whose (K, n, n) arrays are
        assembled per epoch on indexing (`StreamedTemporal`: the same matrices, no 0.4 GB on a 30-day mission)."""
        if not callable(self._temporal) or self._streamed is None:
            return self.temporal
        return self._streamed()


_CHUNK = 4096   # epochs per batch of the elementwise passes over the (K, n, n) arrays


def _open_loop_position_sigma(phi, q, p0) -> np.ndarray:
    """Horizontal position sigma (K,) of the INS alone, m: the prior propagated without measurements (in units of
    the prior sigmas, one epoch's normalized matrices at a time)."""
    s = np.sqrt(np.clip(np.diag(p0), 1e-300, None))
    P = p0 / np.outer(s, s)
    out = np.empty(phi.shape[0] + 1)
    i_n, i_e = INS.north, INS.east
    out[0] = math.sqrt(p0[i_n, i_n] + p0[i_e, i_e])
    for k in range(phi.shape[0]):
        phin = phi[k] * s[None, :] / s[:, None]
        P = phin @ P @ phin.T + q[k] / (s[:, None] * s[None, :])
        out[k + 1] = math.sqrt(P[i_n, i_n] * s[i_n] ** 2 + P[i_e, i_e] * s[i_e] ** 2)
    return out


def error_model_params(sc, gains, mean_speed_m_s: float, duration_h: float):
    """(ins.error_model.ErrorModelParams, the gravimeter's effective random walk mGal/sqrt(h)) of scenario `sc`
    (mission.scenario.Scenario) for a mission of `duration_h`: its drift rate enters as the random walk that reaches
    the same spread at the end."""
    gc = sc.gravity
    g = gc.gravimeter
    rw_eff = math.sqrt(g.random_walk_mgal_per_sqrt_h ** 2 + (g.drift_mgal_per_day / 24.0) ** 2
                       * max(duration_h, 1e-9))
    return error_model.params_from_config(sc.sensors, gains, mean_speed_m_s, rw_eff, step_s=sc.step_s), rw_eff


def prior_covariance(sc, fc: FusionConfig) -> tuple[np.ndarray, float]:
    """(P0 of the error states of `ins.error_model` (layout `ins.state_layout.INS`) in engineering units, the
    gravimeter bias prior sigma in mGal) of the fusion `fc` of scenario `sc` (mission.scenario.Scenario)."""
    gc = sc.gravity
    g = gc.gravimeter
    bsig = fc.gravimeter_bias_sigma_mgal
    if bsig is None:
        bsig = max(1.0, math.hypot(g.bias_mgal, 0.98 * g.scale_factor_ppm))
    p0_24 = error_model.initial_covariance(sc.initial_errors, sc.sensors, bsig)
    if fc.initial_position_sigma_m is not None:
        p0_24[INS.north, INS.north] = p0_24[INS.east, INS.east] = fc.initial_position_sigma_m ** 2
    return p0_24, bsig


def build_problem(sc, *, nav, env, meas, gains, nav_step_s: float | None = None) -> ProblemParts:
    """The FusionProblem of scenario `sc` (mission.scenario.Scenario: its [fusion] and [gravity] settings, the
    route's cruise speed) along the INS track `nav` (no truth is read here), with the map error as the configured
    model (`fusion.map_error_model`: "spatial" nodes or a "temporal" Gauss-Markov state), and its temporal twin.
    `nav_step_s`: the step of `nav` (s) when it holds only every few of the navigator's steps (a prediction's track
    at the epochs and readings, `mission.predict.bound_track`); default simulation.step_s."""
    fc, gc, mean_speed_m_s = sc.fusion, sc.gravity, sc.route.speed_m_s
    src = sc.source
    dt = sc.step_s
    epoch_index = np.arange(0, nav.time_s.size, int(round(fc.epoch_s / (dt if nav_step_s is None else nav_step_s))))
    t_ep = nav.time_s[epoch_index]
    K = epoch_index.size
    if K < 2:
        raise InputError(f"the mission is shorter than two fusion epochs ({fc.epoch_s:g} s)", file=src,
                         key="fusion.epoch_s")
    g = gc.gravimeter
    T_h = float(nav.time_s[-1] - nav.time_s[0]) / HOUR
    params, rw_eff = error_model_params(sc, gains, mean_speed_m_s, T_h)
    phi24, q24 = error_model.epoch_transitions(params, error_model.track_from_navigator(nav), epoch_index,
                                               substeps=fc.substeps)
    for a in range(0, q24.shape[0], _CHUNK):   # symmetrized in place, a chunk at a time (no second (K, n, n) array)
        q24[a:a + _CHUNK] = 0.5 * (q24[a:a + _CHUNK] + np.swapaxes(q24[a:a + _CHUNK], 1, 2))
    p0_24, bsig = prior_covariance(sc, fc)
    lay_s, lay_t = SPATIAL_LAYOUT, TEMPORAL_LAYOUT
    shaping = None
    if fc.gravimeter_noise == "shaping":   # the processed noise as states (estimation.gravimeter_noise)
        shaping = ShapingFilter.of_gravimeter(g, meas.sigma_mgal)
        lay_s = INS.with_gravimeter_noise(shaping.order)
        lay_t = lay_s.with_map_error(TEMPORAL_LAYOUT.names[TEMPORAL_LAYOUT.map_error],
                                     TEMPORAL_LAYOUT.units[TEMPORAL_LAYOUT.map_error])
        phi24, q24, p0_24 = shaping.extend(t_ep, phi24, q24, p0_24)
    prior_pos_sigma = float(np.sqrt(0.5 * (p0_24[INS.north, INS.north] + p0_24[INS.east, INS.east])))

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
    c = measurement_linear(lat_i, h_i, np.interp(tm, nav.time_s, nav.vel_e), np.interp(tm, nav.time_s, nav.vel_n),
                           lay_t)

    sampler, cov, white_corr, white_corr_len, extra_var, map_diag = navigation_map(gc, env, fc, lat_i, lon_i)
    levels = None
    if fc.noise_levels == "information":   # equivalent-information white levels (estimation.noise_levels)
        node = None
        if fc.map_error_model == "spatial" and cov is not None:
            node = node_interpolation(cov, fc.map_node_spacing_km, fc.map_node_stencil, fc.measurement_interval_s,
                                      mean_speed_m_s)[:2]
        _, gn, ge = sampler(lat_i, lon_i)
        levels = information_budget(g, dt, fc.measurement_interval_s, env.map.attrs, gc.map_resolution_arcmin,
                                    meas.sigma_mgal, mean_speed_m_s, white_corr, white_corr_len, cov, node, gn, ge,
                                    shaping is not None)
    budget = noise_budget(g, dt, fc.measurement_interval_s, env.map.attrs, gc.map_resolution_arcmin, meas.sigma_mgal,
                          mean_speed_m_s, white_corr, white_corr_len, fc.gravimeter_noise, levels)
    flagged_map = map_diag.pop("_flagged", None)
    budget.update({k: v for k, v in map_diag.items()})
    common = dict(epoch_time_s=t_ep, meas_epoch=k_of, meas_time_s=tm, meas_value_mgal=meas.dg_mgal[sel],
                  meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, i_north=INS.north, i_east=INS.east,
                  map_sample=sampler, robust=fc.robust, robust_k=fc.robust_k)
    if cov is not None:   # the map error's gradient times the position error, as noise (docs/fusion.md)
        common["meas_grad_var"] = map_error_gradient_variance(cov, fc.measurement_interval_s, mean_speed_m_s)
        budget["map_error_gradient_sigma_mgal_per_km"] = math.sqrt(cov.gradient_variance) * 1e3
    sig_emap, tau_emap = temporal_state(cov, mean_speed_m_s)
    budget["map_error_state_sigma_mgal"], budget["map_error_state_tau_s"] = sig_emap, tau_emap
    # a repaired blunder's error is as correlated along the track as the map's cell-scale errors
    extra = extra_var * budget["map_white_inflation"] ** 2
    if shaping is not None:   # a reading off its epoch reads the block through the filter's transition
        c[:, lay_t.gravimeter_noise], resid = shaping.reading_rows(tm - t_ep[k_of])
        extra = extra + resid
        budget["gravimeter_offset_sigma_mgal_max"] = float(np.sqrt(resid.max())) if resid.size else 0.0
    twin = (common, phi24, q24, p0_24, c, sig_emap, tau_emap, budget, extra, lay_t)
    temporal = lambda: _temporal_problem(*twin)  # noqa: E731
    streamed = lambda: _temporal_problem(*twin, streamed=True)  # noqa: E731
    problem = None
    if fc.map_error_model == "spatial" and cov is not None:
        sig_ol = _open_loop_position_sigma(phi24, q24, p0_24)
        c_ins = c[:, :lay_s.size]   # (a view of the temporal rows, as the solvers have always been given)
        problem = _spatial_problem(common, phi24, q24, p0_24, c_ins, cov, budget, mean_speed_m_s, fc,
                                   np.interp(tm, t_ep, sig_ol), extra, env.map, lay_s,
                                   None if levels is None else levels.get("node_interpolation"))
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
                        flagged_map, reading_flags, None if problem is temporal else streamed, lay_t)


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
    budget = noise_budget(gc.gravimeter, step_s, fc.measurement_interval_s, env.map.attrs, gc.map_resolution_arcmin,
                          meas.sigma_mgal, speed_m_s, white_corr, white_corr_len)
    budget.update(diag)
    var = budget["white_variance_mgal2"]
    model = "spatial" if (fc.map_error_model == "spatial" and cov is not None) else "temporal"
    grad_var = 0.0
    if cov is not None:
        grad_var = map_error_gradient_variance(cov, fc.measurement_interval_s, speed_m_s)
        if model == "spatial":
            _, interp, infl = node_interpolation(cov, fc.map_node_spacing_km, fc.map_node_stencil,
                                                 fc.measurement_interval_s, speed_m_s)
            var += interp * infl
    owner = getattr(sampler, "__self__", None)
    return NoiseModel(sampler, owner if isinstance(owner, _Sampler) else env.map_sampler, cov, model,
                      max(math.sqrt(var), 1e-3), grad_var, fc.measurement_interval_s, float(speed_m_s), budget)


def _temporal_problem(common, phi24, q24, p0_24, c, sig_emap, tau_emap, budget, extra_var, layout=TEMPORAL_LAYOUT,
                      streamed: bool = False) -> FusionProblem:
    """The map error as a first-order Gauss-Markov state `emap` in time (`estimation.map_error.TemporalMapError`)
    after the states of `phi24` (`layout`: theirs and ``emap``); `streamed`: a `StreamedTemporal` (its transitions
    and process noise extended per epoch on indexing)."""
    model = TemporalMapError(sig_emap, tau_emap)
    sigma = max(math.sqrt(budget["white_variance_mgal2"]), 1e-3)
    rest = dict(prior_mean=np.zeros(layout.size), meas_linear=c, meas_sigma_mgal=np.sqrt(sigma ** 2 + extra_var),
                state_names=layout.names, **common)
    if not streamed:
        phi, q, p0 = model.extend(common["epoch_time_s"], phi24, q24, p0_24)
        return FusionProblem(transition=phi, process_cov=q, prior_cov=p0, **rest)
    t = common["epoch_time_s"]
    e = layout.emap
    a, qe = np.empty(t.size - 1), np.empty(t.size - 1)
    p0 = None
    for i in range(0, t.size - 1, _CHUNK):   # the model's own extension, a chunk at a time: its diagonal entries
        phi, q, p0 = model.extend(t[i:i + _CHUNK + 1], phi24[i:i + _CHUNK], q24[i:i + _CHUNK], p0_24)
        a[i:i + _CHUNK], qe[i:i + _CHUNK] = phi[:, e, e], q[:, e, e]
    if p0 is None:
        p0 = model.extend(t, phi24, q24, p0_24)[2]
    return StreamedTemporal(transition=_Extended(phi24, a, e), process_cov=_Extended(q24, qe, e), prior_cov=p0,
                            **rest)


class _Extended:
    """(K-1, N, N) matrices assembled on indexing by an integer epoch: the INS block `ins[k]` ((K-1, n, n)) in the
    top-left corner and `diag[k]` at (e, e), zeros elsewhere (`TemporalMapError.extend`'s matrices, one at a time)."""

    def __init__(self, ins: np.ndarray, diag: np.ndarray, e: int):
        self.ins, self.diag, self.e = ins, diag, e
        self.shape = (ins.shape[0], ins.shape[1] + 1, ins.shape[2] + 1)

    def __getitem__(self, k):
        n = self.ins.shape[1]
        out = np.zeros(self.shape[1:])
        out[:n, :n] = self.ins[k]
        out[self.e, self.e] = self.diag[k]
        return out

    def __len__(self) -> int:
        return self.shape[0]


class StreamedTemporal(FusionProblem):
    """The temporal twin of a spatial problem whose `transition` and `process_cov` are `_Extended`: a matrix per epoch
    on indexing, for readers that take one epoch at a time (`estimation.departure`). Not validated again: its parts
    are the spatial problem's validated arrays and the Gauss-Markov state's diagonal."""

    def __post_init__(self):
        object.__setattr__(self, "state_names", tuple(self.state_names))


def _spatial_problem(common, phi24, q24, p0_24, c24, cov, budget, speed, fc, sigma_ol_m, extra_var, env_map=None,
                     layout=SPATIAL_LAYOUT, interp_level=None) -> FusionProblem:
    """The map error as a field of nodes over the INS track's corridor (radius 3 x the INS-alone position sigma,
    capped at fusion.map_corridor_max_km), read by Catmull-Rom interpolation; its interpolation error joins the
    white budget (its zero-frequency inflation, or `interp_level`, its equivalent-information white variance per
    reading, mGal^2). On a posterior map (`gravity.posterior_map`) the nodes' prior is scaled per node to its
    sigma."""
    h, interp, infl = node_interpolation(cov, fc.map_node_spacing_km, fc.map_node_stencil, fc.measurement_interval_s,
                                         speed)
    if interp_level is not None and interp > 0:
        infl = interp_level / interp
    radius = np.minimum(3.0 * sigma_ol_m, fc.map_corridor_max_km * 1e3)
    field = build_field(common["meas_lat_ins_rad"], common["meas_lon_ins_rad"], radius, cov, h,
                        n_parents=fc.map_node_parents, stencil=fc.map_node_stencil)
    scale = node_scale(env_map, field.node_lat_rad, field.node_lon_rad) if env_map is not None else None
    if scale is not None:
        field = with_node_scale(field, scale)
    sigma = max(math.sqrt(budget["white_variance_mgal2"] + interp * infl), 1e-3)
    budget["node_interpolation_sigma_mgal"], budget["node_interpolation_inflation"] = math.sqrt(interp), \
        math.sqrt(infl)
    return FusionProblem(transition=phi24, process_cov=q24, prior_mean=np.zeros(layout.size),
                         prior_cov=p0_24, meas_linear=c24, meas_sigma_mgal=np.sqrt(sigma ** 2 + extra_var),
                         state_names=layout.names, map_field=field, **common)


def true_jacobian(parts: ProblemParts, traj, env):
    """Measurement Jacobian at the TRUE track (evaluation only): c_j at the true state, the gradient of the map the
    model reads (`problem.map_sample`: the Wiener-filtered navigation map when fusion.map_filter = "wiener") at the
    true position (`estimation.measurement_model`). Returns (H (M, n), node_ids (M, S), H_n (M, S)): with map-error
    nodes, the rows on the nodes are the (negated) interpolation weights at the true position; S = 0 without.

    The gradient is the model's, not the raw product's: the raw map's gradient adds the gradient of its own error,
    information the model does not have (docs/planning.md). `env` is kept for the signature."""
    p = parts.problem
    tm = p.meas_time_s
    lat_t = np.interp(tm, traj.time_s, traj.lat_rad)
    lon_t = np.interp(tm, traj.time_s, np.unwrap(traj.lon_rad))
    h_t = np.interp(tm, traj.time_s, traj.h_m)
    lay = parts.layout
    H = measurement_linear(lat_t, h_t, np.interp(tm, traj.time_s, traj.vel_e), np.interp(tm, traj.time_s, traj.vel_n),
                           lay)
    if lay.gravimeter_noise.stop > lay.gravimeter_noise.start:   # the shaping rows do not depend on the track
        H[:, lay.gravimeter_noise] = p.meas_linear[:, lay.gravimeter_noise]
    _, dn, de = p.map_sample(lat_t, lon_t, times_s=tm)
    map_gradient_rows(H, dn, de, lay)
    ids, h_n, inside = model_of(p).node_rows_at(lat_t, lon_t)
    if not inside.all():
        j = int(np.argmin(inside))
        raise InputError(f"the true track at t = {tm[j]:.0f} s is outside the map-error nodes' corridor (no bound)",
                         key="fusion.map_corridor_max_km")
    return H[:, :p.n_states], ids, h_n
