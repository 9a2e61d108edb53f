"""Pick the basin first: a TERCOM-style grid search for the initial horizontal position error.

Gravity matching is multimodal: when the initial position uncertainty exceeds the field's correlation length,
Gauss-Newton from the prior mean can lock onto a wrong local minimum. ``basin_search`` evaluates, over the first
``window_s`` seconds of measurements, a grid of horizontal offsets (dN, dE) of the epoch-0 error within
+-3 search_sigma_m of the prior mean, with ONE vectorized map call (chunked only to bound memory):

  * the offset is an initial-position error: it is propagated through the model's transition, so the horizontal
    error at measurement j is  mean_k + A_k (dN, dE)  with A_k the position block of Phi(k, 0) (for a random-walk or
    damped-INS model A_k ~ I: a constant offset over the window). The prior mean is propagated the same way, so a
    known deterministic drift over the window is allowed for; an unknown drift is not (it must stay small compared
    with the correlation length over the window: choose window_s accordingly);
  * residual r_j = z_j - map(true position for that error) - c_j . x_k, with the unknown constant (bias) removed by
    a weighted de-meaning;
  * log posterior = -chi^2/2 (weights 1/(sigma_j^2 + model_sigma^2)) - |offset|^2 / (2 prior_sigma^2).

The figure of merit is the posterior probability mass within ``capture_radius_m`` of the best grid point
(default 3 grid steps; the grid step must resolve the field: step <= L/3 for correlation length L, so the radius
is about L, the capture radius of Gauss-Newton on such a field). ``ambiguous`` is True when the merit is below
``merit_threshold`` = 0.9 (DEFAULT_MERIT_THRESHOLD): less than 90 % of the posterior lies in the chosen basin, so a
second basin (or a flat likelihood spread by the prior) keeps at least a 10 % chance of starting Gauss-Newton in
the wrong place. On a flat map the posterior is the prior itself; its mass within the radius is
1 - exp(-r^2 / (2 prior_sigma^2)), small for a wide prior, hence ambiguous. With a prior tighter than the capture
radius the search is not ambiguous even on a flat map, which is right: the prior alone puts Gauss-Newton in the basin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, sample_map_safe, true_position

DEFAULT_MERIT_THRESHOLD = 0.9


@dataclass(frozen=True)
class BasinResult:
    """The basin search's answer: start Gauss-Newton from prior_mean + offset.

    Attributes
    ----------
    offset_north_m, offset_east_m : float
        Best offset of the epoch-0 horizontal error relative to the prior mean, m.
    figure_of_merit : float
        Posterior mass within the capture radius of the best grid point (0..1).
    ambiguous : bool
        figure_of_merit < merit_threshold.
    cost_surface : np.ndarray (n_north, n_east)
        De-meaned mean squared difference on the grid, mGal^2 (rows: grid_north_m, columns: grid_east_m).
    grid_north_m, grid_east_m : np.ndarray
        The grid's offsets, m.
    log_posterior : np.ndarray (n_north, n_east)
        On the same grid, max 0, -inf where the window left the map.
    n_measurements : int
        Measurements in the window.
    merit_threshold : float
        The threshold applied.
    """

    offset_north_m: float
    offset_east_m: float
    figure_of_merit: float
    ambiguous: bool
    cost_surface: np.ndarray
    grid_north_m: np.ndarray
    grid_east_m: np.ndarray
    log_posterior: np.ndarray
    n_measurements: int
    merit_threshold: float


def basin_search(problem: FusionProblem, *, window_s: float, search_sigma_m: float, grid_step_m: float,
                 prior_sigma_m: float, capture_radius_m: float | None = None,
                 merit_threshold: float = DEFAULT_MERIT_THRESHOLD, model_sigma_mgal: float = 0.0,
                 max_points_per_call: int = 4_000_000) -> BasinResult:
    """Grid search of the initial horizontal error over the first ``window_s`` s of gravity measurements.

    search_sigma_m: the grid spans +-3 search_sigma_m in north and east; grid_step_m: its spacing;
    prior_sigma_m: isotropic prior sigma of the offset; model_sigma_mgal: extra noise for unmodelled errors (map
    error, filtering), added in quadrature to the measurement sigma. See the module docstring for the merit.
    """
    p = problem
    for name, val in (("window_s", window_s), ("search_sigma_m", search_sigma_m), ("grid_step_m", grid_step_m),
                      ("prior_sigma_m", prior_sigma_m)):
        if not (np.isfinite(val) and val > 0):
            raise InputError(f"basin search needs a positive {name}, got {val}.", key=name)
    if not (np.isfinite(model_sigma_mgal) and model_sigma_mgal >= 0):
        raise InputError(f"model_sigma_mgal must be >= 0, got {model_sigma_mgal}.", key="model_sigma_mgal")
    half = int(np.floor(3.0 * search_sigma_m / grid_step_m))
    if half < 1:
        raise InputError(f"grid_step_m = {grid_step_m} m must be smaller than 3 search_sigma_m = "
                         f"{3 * search_sigma_m} m.", key="grid_step_m")
    if (2 * half + 1) ** 2 > 4_000_000:
        raise InputError(f"grid of {(2 * half + 1) ** 2} offsets is too fine; increase grid_step_m.",
                         key="grid_step_m")
    radius = 3.0 * grid_step_m if capture_radius_m is None else float(capture_radius_m)
    if p.n_meas == 0:
        raise InputError("basin search needs gravity measurements.", key="meas_value_mgal")
    sel = np.flatnonzero(p.meas_time_s <= p.meas_time_s[0] + window_s)
    if sel.size < 3:
        raise InputError(f"basin search window of {window_s} s holds {sel.size} measurements; it needs at least 3.",
                         key="window_s")

    # Mean error and offset sensitivity at the window's epochs: x_k = mean_k + B_k o, B_k = Phi(k,0)[:, (iN, iE)].
    i_n, i_e = p.i_north, p.i_east
    k_max = int(p.meas_epoch[sel].max())
    n = p.n_states
    mean = np.empty((k_max + 1, n))
    sens = np.empty((k_max + 1, n, 2))
    mean[0] = p.prior_mean
    sens[0] = 0.0
    sens[0, i_n, 0] = 1.0
    sens[0, i_e, 1] = 1.0
    for k in range(k_max):
        mean[k + 1] = p.transition[k] @ mean[k]
        sens[k + 1] = p.transition[k] @ sens[k]
    ke = p.meas_epoch[sel]
    m_pos = mean[ke][:, [i_n, i_e]]                   # (Mw, 2)
    b_pos = sens[ke][:, [i_n, i_e], :]                # (Mw, 2, 2)
    c = p.meas_linear[sel]
    lin0 = np.einsum("mi,mi->m", c, mean[ke])         # linear part at the prior mean
    lin_o = np.einsum("mi,mij->mj", c, sens[ke])      # its change per metre of offset, (Mw, 2)
    z = p.meas_value_mgal[sel]
    w = 1.0 / (p.meas_sigma_mgal[sel] ** 2 + model_sigma_mgal**2)
    lat_i = p.meas_lat_ins_rad[sel]
    lon_i = p.meas_lon_ins_rad[sel]

    u = np.arange(-half, half + 1) * grid_step_m
    on, oe = np.meshgrid(u, u, indexing="ij")
    off = np.stack([on.ravel(), oe.ravel()], axis=1)  # (G, 2)
    G, Mw = off.shape[0], sel.size
    chi2 = np.empty(G)
    msd = np.empty(G)
    rows = max(1, int(max_points_per_call // Mw))
    for g0 in range(0, G, rows):                       # one call unless memory says otherwise
        o = off[g0:g0 + rows]
        err = m_pos[None] + np.einsum("mij,gj->gmi", b_pos, o)          # (g, Mw, 2) horizontal error
        lat, lon = true_position(lat_i[None], lon_i[None], err[..., 0], err[..., 1])
        v, _, _, inside = sample_map_safe(p.map_sample, lat, lon)
        r = z[None] - v - lin0[None] - o @ lin_o.T
        bias = np.sum(w * r, axis=1) / np.sum(w)
        d = r - bias[:, None]
        ok = np.all(inside, axis=1)
        chi2[g0:g0 + rows] = np.where(ok, np.sum(w * d * d, axis=1), np.inf)
        msd[g0:g0 + rows] = np.where(ok, np.mean(d * d, axis=1), np.nan)
    logpost = -0.5 * chi2 - 0.5 * np.sum(off**2, axis=1) / prior_sigma_m**2
    if not np.any(np.isfinite(logpost)):
        raise InputError("basin search: for every offset on the grid the window leaves the map.", key="map_sample")
    best = int(np.argmax(logpost))
    logpost = logpost - logpost[best]
    post = np.exp(logpost)
    post /= post.sum()
    near = np.sum((off - off[best]) ** 2, axis=1) <= radius**2
    merit = float(post[near].sum())
    shape = (u.size, u.size)
    return BasinResult(offset_north_m=float(off[best, 0]), offset_east_m=float(off[best, 1]),
                       figure_of_merit=merit, ambiguous=bool(merit < merit_threshold),
                       cost_surface=msd.reshape(shape), grid_north_m=u.copy(), grid_east_m=u.copy(),
                       log_posterior=logpost.reshape(shape), n_measurements=int(Mw),
                       merit_threshold=float(merit_threshold))
