"""Route planning through informative ground: a graph search over the information map with the navigation error
covariance propagated along the candidate paths.

Graph. Nodes on a grid aligned with the start -> goal line (spacing `grid_km`; the direct route is the grid's axis,
so it is one of the candidates), 16 moves per node (headings every ~27 degrees), nodes only where the map is.

Covariance along a path (the planner's approximation of the filtering PCRB that `predict` computes):
  * the 24 error states of the RAPINS model (`ins.error_model`) of the scenario plus the map error along the track
    (`map_error_process`): with the run's spatial map-error nodes (the default) a critically damped second-order
    Gauss-Markov process with the nodes' along-track sigma and integral, with the temporal model the run's own
    first-order state; F frozen along each move: a straight leg at constant heading and speed at the region's mid
    latitude, discretized exactly (Van Loan); turns and the latitude change along the route are ignored;
  * every move in two halves, each propagated, then updated with the run's own measurement rows
    (`estimation.measurement_model.measurement_linear`: Eotvos on the velocity errors, normal gravity on dN, the
    gravimeter bias, -1 on emap; minus the gradient of the navigation map on dN/dE, as `measurement.true_jacobian`)
    at SAMPLES_PER_HALF points of the half, each standing for its share of the half's measurements, with the run's
    white noise per measurement (`measurement.noise_model`); the PCRB leaves out the map error's gradient term
    (`meas_grad_var`), so the planner does too;
  * the map error is a process along the track, not the run's spatial nodes: revisits of the same map-error patch
    gain nothing (planned routes seldom revisit).

Search: label setting (several covariance labels per node, pruned by dominance over (objective, position variance,
velocity/current variance), at most LABELS_PER_NODE). Modes: least travel time with the predicted horizontal sigma
at most `max_sigma_m` along the whole route (A*: remaining straight distance / speed), or least final sigma with the
route at most `max_detour` x the direct length; both constraints together: least time under both. An unreachable
sigma bound is reported with the best achievable (the least peak sigma, same search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import xarray as xr

from rapins_grav.ins import earth, error_model, linear_system
from rapins_grav.ins.rapins import damping_gains, ideal_output
from rapins_grav.estimation.map_error import temporal_state
from rapins_grav.estimation.measurement_model import NoiseModel, map_gradient_rows, measurement_linear
from rapins_grav.ins.state_layout import INS
from rapins_grav.mission.measurement import error_model_params, prior_covariance

MOVES = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1),
                  (2, 1), (1, 2), (-1, 2), (-2, 1), (-2, -1), (-1, -2), (1, -2), (2, -1)])
LABELS_PER_NODE = 8
SAMPLES_PER_HALF = 3             # measurement rows per half move (midpoint rule; ~3 measurements of 60 s in a
                                 # half move of 0.9 km at 5 m/s)
VEL_CURRENT = [*range(INS.size)[INS.velocity], *range(INS.size)[INS.current]]   # the dominance test's velocity
DEFAULT_MAX_DETOUR = 2.0         # the sigma-bound mode's search corridor (and the best-achievable search)
APPROXIMATION = ("24-state RAPINS error model frozen per straight move at the mid latitude (no turns) plus the map "
                 "error as a Gauss-Markov process along the track (second order with the spatial nodes' along-track "
                 "covariance, else the run's first-order state); "
                 "the run's measurement rows (map gradient, Eotvos, normal gravity, bias) and white noise at 3 points "
                 "per half move; no map-error nodes (revisits)")


@dataclass(frozen=True)
class PlanningModel:
    """What the search needs: the sensors' error model, the prior, the information map and the noise model."""

    params: object               # ins.error_model.ErrorModelParams
    p0: np.ndarray               # (n, n) prior covariance, engineering units (24 error states + the map error's)
    info: xr.Dataset             # the information map (gravity.information.information_map variables; figures)
    noise: NoiseModel
    speed_m_s: float
    lat_mid_rad: float
    h_m: float                   # -depth
    emap_sigma_mgal: float       # the map error along the track: sigma, mGal,
    emap_tau_s: float            #   its time constant, s (first order: tau; second order: 1 / (beta V)),
    emap_order: int              #   and the order of its Gauss-Markov model (1: the run's temporal state; 2: the
                                 #   spatial nodes' along-track covariance, integral-matched)
    on_map: object               # callable (lat_rad, lon_rad) -> bool array: the map covers the point
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_states(self) -> int:
        """The INS error states and the map error's (`layout`)."""
        return self.layout.size

    @property
    def layout(self):
        """The state layout (`ins.state_layout`): the INS error states and a map-error block of `emap_order`."""
        return INS.with_map_error(("emap", "emap_rate")[:self.emap_order], ("mGal", "mGal/s")[:self.emap_order])

    def piece(self, heading_rad: float, length_m: float):
        """(Phi (n, n), Q, c (n,) the non-map part of a measurement row, number of measurements) of a straight
        piece of `length_m` at `heading_rad` (n = n_states)."""
        key = (round(float(heading_rad), 9), round(float(length_m), 6))
        if key not in self._cache:
            self._cache[key] = _piece(self, heading_rad, length_m)
        return self._cache[key]


def _straight(lat, heading, speed, h):
    n = 1
    z = np.zeros(n)
    return SimpleNamespace(time_s=z, lat_rad=np.full(n, lat), lon_rad=z, h_m=np.full(n, h),
                           vel_e=np.full(n, speed * math.sin(heading)), vel_n=np.full(n, speed * math.cos(heading)),
                           vel_u=z, acc_e=z, acc_n=z, acc_u=z, heading_rad=np.full(n, heading), heading_rate=z,
                           speed=np.full(n, speed))


def _piece(model: PlanningModel, heading, length_m):
    v = model.speed_m_s
    tr = error_model.track_from_navigator(ideal_output(_straight(model.lat_mid_rad, heading, v, model.h_m)))
    F, Qc = error_model.continuous_model(model.params, tr)
    dt = length_m / v
    phi_ins, q_ins = linear_system.van_loan(F, Qc, dt)
    lay = model.layout
    n, ins, e, me = lay.size, lay.ins_states, lay.emap, lay.map_error
    phi, q = np.zeros((n, n)), np.zeros((n, n))
    phi[ins, ins], q[ins, ins] = phi_ins[0], 0.5 * (q_ins[0] + q_ins[0].T)
    sig, tau = model.emap_sigma_mgal, model.emap_tau_s
    if model.emap_order == 1:
        a = math.exp(-dt / tau)
        phi[e, e], q[e, e] = a, sig ** 2 * (1.0 - a * a)
    else:   # critically damped second order: C(t) = sig^2 (1 + t / tau) exp(-t / tau)
        b = 1.0 / tau
        Fm = np.array([[[0.0, 1.0], [-b * b, -2.0 * b]]])
        Qm = np.array([[[0.0, 0.0], [0.0, 4.0 * b ** 3 * sig ** 2]]])
        pm, qm = linear_system.van_loan(Fm, Qm, dt)
        phi[me, me], q[me, me] = pm[0], 0.5 * (qm[0] + qm[0].T)
    c = measurement_linear(tr.lat, tr.h, tr.vel_e, tr.vel_n, lay)[0]     # the run's rows; -1 on the map error itself
    return phi, q, c, dt / model.noise.measurement_interval_s


def planning_model(scenario, info: xr.Dataset, noise: NoiseModel, *, lat_mid_rad: float, duration_h: float,
                   on_map) -> PlanningModel:
    """The planner's model of `scenario` (mission.scenario.Scenario: sensors, damping at `lat_mid_rad`, gravimeter,
    fusion prior) on an information map `info` made with `noise` (same speed), for a mission of about
    `duration_h`."""
    from rapins_grav.mission.information import sensor_configs

    _, fc, _ = sensor_configs(scenario, info)
    gains = damping_gains(scenario.damping, lat_mid_rad, scenario.source)
    params, _ = error_model_params(scenario, gains, noise.speed_m_s, duration_h)
    p0_ins, _ = prior_covariance(scenario, fc)
    sig_emap, tau_emap, order = map_error_process(noise)
    lay = INS.with_map_error(("emap", "emap_rate")[:order], ("mGal", "mGal/s")[:order])
    ins, e = lay.ins_states, lay.emap
    p0 = np.zeros((lay.size, lay.size))
    p0[ins, ins], p0[e, e] = p0_ins, sig_emap ** 2
    if order == 2:
        r = lay.index("emap_rate")
        p0[r, r] = (sig_emap / tau_emap) ** 2      # the stationary rate: sig^2 beta^2
    depth = scenario.route.depth_m
    return PlanningModel(params, p0, info, noise, noise.speed_m_s, float(lat_mid_rad), -depth, sig_emap, tau_emap,
                         order, on_map)


def map_error_process(noise: NoiseModel) -> tuple[float, float, int]:
    """(sigma mGal, time constant s, order) of the planner's map error along the track. With the run's temporal
    model: its own first-order state (`estimation.map_error.temporal_state`). With the spatial nodes (the default): a
    critically damped second-order Gauss-Markov process C(t) = sigma^2 (1 + t / tau) exp(-t / tau) with the
    nodes' along-track covariance's sigma and integral (S(0) = 4 sigma^2 tau V, `along_track_spectrum` at k = 0):
    smooth like the nodes' Gaussian correlation, where the first-order state's exponential has more short-wavelength
    power and hides more of the map's gradient signal (docs/planning.md gives the difference)."""
    sig1, tau1 = temporal_state(noise.map_error_cov, noise.speed_m_s)
    if noise.map_error_cov is None or noise.map_error_model != "spatial":
        return sig1, tau1, 1
    from rapins_grav.gravity.information import along_track_spectrum

    c0 = float(noise.along_track_covariance(np.array([0.0]))[0])
    s0 = float(along_track_spectrum(noise.along_track_covariance, np.array([0.0]))[0])
    if not (c0 > 0 and s0 > 0):
        return sig1, tau1, 1
    return math.sqrt(c0), s0 / (4.0 * c0) / noise.speed_m_s, 2


# ---------------------------------------------------------------------------------------------------------------
# one step of the covariance recursion (batched over candidate moves)


def _rows(model: PlanningModel, c, lat_rad, lon_rad):
    """Measurement rows (..., n) at points (lat, lon rad, shape (...)) for the non-map row `c` (..., n)
    broadcasting: c with minus the navigation map's gradient on dN, dE (as `measurement.true_jacobian`); zero
    gradient where the map does not cover the point (such moves are not taken)."""
    _, gn, ge, ok = model.noise.map_sampler.sample(lat_rad, lon_rad, outside="flag")
    h = np.array(np.broadcast_to(c, np.shape(lat_rad) + (model.n_states,)))
    return map_gradient_rows(h, np.where(ok, gn, 0.0), np.where(ok, ge, 0.0), INS)


def _step(model: PlanningModel, P, phi, q, rows, n_meas):
    """Propagate P (B, n, n) over a piece, then update it with the rows (B, S, n) at the piece's sample points,
    each one standing for n_meas / S measurements (B,) of the run's white noise."""
    P = phi @ P @ np.swapaxes(phi, 1, 2) + q
    S = rows.shape[1]
    r = model.noise.white_sigma_mgal ** 2 * S / np.maximum(np.asarray(n_meas, float), 1e-12)
    r = np.broadcast_to(r, (P.shape[0],))
    # the S rows at once (independent noises: the same as S sequential scalar updates)
    PH = P @ np.swapaxes(rows, 1, 2)                                   # (B, n, S)
    M = rows @ PH + r[:, None, None] * np.eye(S)[None]                 # (B, S, S)
    P = P - PH @ np.linalg.solve(M, np.swapaxes(PH, 1, 2))
    return 0.5 * (P + np.swapaxes(P, 1, 2))


def _sigma(P):
    i_n, i_e = INS.north, INS.east
    return np.sqrt(np.maximum(P[..., i_n, i_n] + P[..., i_e, i_e], 0.0))


@dataclass(frozen=True)
class PathPrediction:
    """The planner's predicted filtering sigma along a route: at the end of every piece (time s, position rad)."""

    time_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    sigma_m: np.ndarray
    length_m: float

    @property
    def final_sigma_m(self) -> float:
        return float(self.sigma_m[-1])

    @property
    def max_sigma_m(self) -> float:
        return float(self.sigma_m.max())

    @property
    def rms_sigma_m(self) -> float:
        return float(np.sqrt(np.mean(self.sigma_m ** 2)))


def _local(lat0, lon0, lat_mid):
    r_m, r_n = earth.radii(lat_mid)
    return float(r_m), float(r_n * math.cos(lat_mid))


def predict_path(model: PlanningModel, lat_deg, lon_deg, *, piece_m: float = 1500.0) -> PathPrediction:
    """The planner's covariance recursion along a polyline of waypoints (degrees), in pieces of about `piece_m`."""
    lat = np.radians(np.asarray(lat_deg, float))
    lon = np.radians(np.asarray(lon_deg, float))
    my, mx = _local(lat[0], lon[0], model.lat_mid_rad)
    P = model.p0[None].copy()
    t, s = [0.0], [float(_sigma(P)[0])]
    out_lat, out_lon = [lat[0]], [lon[0]]
    total = 0.0
    for a in range(lat.size - 1):
        dn, de = (lat[a + 1] - lat[a]) * my, (lon[a + 1] - lon[a]) * mx
        length = math.hypot(dn, de)
        if length < 1.0:
            continue
        head = math.atan2(de, dn)
        n = max(1, int(math.ceil(length / piece_m)))
        ell = length / n
        phi, q, c, nm = model.piece(head, ell)
        for k in range(n):
            f = (k + (np.arange(SAMPLES_PER_HALF) + 0.5) / SAMPLES_PER_HALF) / n
            rows = _rows(model, c, lat[a] + f * (lat[a + 1] - lat[a]), lon[a] + f * (lon[a + 1] - lon[a]))
            P = _step(model, P, phi[None], q[None], rows[None], nm)
            total += ell
            t.append(total / model.speed_m_s)
            s.append(float(_sigma(P)[0]))
            out_lat.append(lat[a] + (k + 1) / n * (lat[a + 1] - lat[a]))
            out_lon.append(lon[a] + (k + 1) / n * (lon[a + 1] - lon[a]))
    return PathPrediction(np.array(t), np.array(out_lat), np.array(out_lon), np.array(s), total)
