"""The posterior map: the navigation map corrected by what a fused run learned about its error (map_posterior.nc).

The map-error nodes estimate e = map - truth (`estimation.map_field`; the map is the one the fusion read: the
navigation map, Wiener-filtered when fusion.map_filter = "wiener"). With the nodes' posterior N(m, Sigma)
(`estimation.node_posterior`) the corrected anomaly at a point p is map(p) - e_hat(p), e_hat(p) = w(p) . m with w(p)
the Catmull-Rom weights of the nodes' stencil (`MapErrorField.interpolate`), and its error variance is

    sigma_post^2(p) = w^T Sigma w + v_interp + v_white,

where v_interp is the variance of the map error the node field cannot represent between the nodes
(`map_field.interpolation_error_variance`, the run's noise budget) and v_white the map's errors the nodes do not
model (the omission error of the product and the correlated components too short for the nodes, which the fusion
treats as white noise). The prior sigma is sqrt(sigma_e^2 + v_white), sigma_e the correlated map error's sigma
(sqrt(r(p)^2 sigma_e^2 + v_white) on a previous run's posterior map, r the map's per-point scale,
`gravity.posterior_map`; the file's `prior_scale` holds r, 1 on a stock map). The file names the area whose truth
it was made on (`provenance_area`), so that a later run can take it as its map.

Grid: the navigation map's own grid points (its lat/lon axes). Inside the nodes' corridor (every stencil node
present) the correction and its variance are as above; outside it the file holds the prior map (correction 0) and
the prior sigma. A point is `informed` where sigma_post < INFORMED_SIGMA_RATIO x sigma_prior: the data removed at
least 19 % of the prior variance there; below that the correction is within the prior's noise (a point where the
measurements removed 5 % of the variance is the prior to the precision the sigma has at all). Units: mGal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from rapins_grav.estimation.problem import sample_map_safe
from rapins_grav.gravity.posterior_map import point_sigma_scale

INFORMED_SIGMA_RATIO = 0.9
FILE_NAME = "map_posterior.nc"
_CHUNK = 20000          # grid points per vectorized stencil block (16 x 16 covariance entries each)


@dataclass(frozen=True)
class GridPosterior:
    """One estimator's posterior on the grid (ny, nx): correction e_hat, its sigma, the corridor and informed masks,
    mGal."""

    correction_mgal: np.ndarray
    sigma_mgal: np.ndarray
    corridor: np.ndarray
    informed: np.ndarray


def grid_posterior(field, post, lat_deg: np.ndarray, lon_deg: np.ndarray, prior_sigma_mgal,
                   interp_var_mgal2: float, white_var_mgal2: float) -> GridPosterior:
    """The correction and its sigma at the grid points (lat_deg (ny,) x lon_deg (nx,)) from the node posterior
    `post` of `field`; outside the corridor correction 0 and sigma `prior_sigma_mgal`.

    Parameters
    ----------
    field : estimation.map_field.MapErrorField
    post : estimation.node_posterior.NodePosterior
    lat_deg, lon_deg : ndarray
        Grid axes, degrees.
    prior_sigma_mgal : float or ndarray (ny, nx)
        Prior sigma of the map error at the grid points, mGal.
    interp_var_mgal2, white_var_mgal2 : float
        Variance of the node field's interpolation error and of the map's unmodelled (white) errors, mGal^2.
    """
    la, lo = np.meshgrid(np.radians(lat_deg), np.radians(lon_deg), indexing="ij")
    ids, w, _, _, inside = field.interpolate(la.ravel(), lo.ravel())
    corr = np.zeros(la.size)
    prior_sd = np.broadcast_to(np.asarray(prior_sigma_mgal, dtype=float), la.shape).ravel()
    var = prior_sd ** 2
    cov = post.cov_mgal2
    idx = np.flatnonzero(inside)
    for a in range(0, idx.size, _CHUNK):
        sel = idx[a:a + _CHUNK]
        ii, ww = ids[sel], w[sel]
        corr[sel] = np.sum(ww * post.mean_mgal[ii], axis=1)
        if post.joint:
            c = cov[ii[:, :, None], ii[:, None, :]]
            var[sel] = np.einsum("mi,mij,mj->m", ww, c, ww)
        else:
            var[sel] = np.sum(ww * ww * np.diag(cov)[ii], axis=1)
        var[sel] += interp_var_mgal2 + white_var_mgal2
    sigma = np.sqrt(np.clip(var, 0.0, None))
    shape = la.shape
    informed = inside & (sigma < INFORMED_SIGMA_RATIO * prior_sd)
    return GridPosterior(corr.reshape(shape), sigma.reshape(shape), inside.reshape(shape), informed.reshape(shape))


def map_posterior_dataset(parts, env, solutions: dict, outputs: dict) -> xr.Dataset | None:
    """map_posterior.nc of a fused run (see the module docstring): the prior map the fusion read on the navigation
    map's grid and, per estimator whose solution carries a node posterior (`solutions` by name, `outputs` name ->
    output suffix), its corrected anomaly, sigma, correction and informed mask. None without map-error nodes."""
    p = parts.problem
    f = p.map_field
    if f is None or parts.map_error_cov is None:
        return None
    lat = np.asarray(env.map["lat"].values, dtype=float)
    lon = np.asarray(env.map["lon"].values, dtype=float)
    la, lo = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    prior, _, _, on_map = sample_map_safe(p.map_sample, la.ravel(), lo.ravel())
    prior = prior.reshape(la.shape)
    n = parts.noise
    white = float(env.map.attrs.get("omission_error_mgal", 0.0)) ** 2 + float(
        n.get("short_correlated_sigma_mgal", 0.0)) ** 2
    interp = float(n.get("node_interpolation_sigma_mgal", 0.0)) ** 2
    scale = point_sigma_scale(env.map)     # 1 on a stock map; a posterior map's own prior (gravity.posterior_map)
    prior_sigma = np.sqrt((scale * parts.map_error_cov.sigma_mgal) ** 2 + white) if np.ndim(scale) else \
        math.sqrt(parts.map_error_cov.sigma_mgal ** 2 + white)
    dims = ("lat", "lon")
    ds = xr.Dataset(coords={"lat": ("lat", lat, {"units": "degrees_north", "standard_name": "latitude"}),
                            "lon": ("lon", lon, {"units": "degrees_east", "standard_name": "longitude"})})
    ds["prior_anomaly"] = (dims, prior, {"units": "mGal", "long_name": "prior map the fusion read (free-air anomaly)"})
    ds["prior_sigma"] = (dims, np.where(on_map.reshape(la.shape), prior_sigma, np.nan),
                         {"units": "mGal", "long_name": "prior sigma of the map error"})
    ds["prior_scale"] = (dims, np.broadcast_to(np.asarray(scale, dtype=float), la.shape).copy(),
                         {"long_name": "prior sigma of the correlated map error / map_error_sigma_mgal"})
    notes = []
    for name, sol in solutions.items():
        post = getattr(sol, "node_posterior", None)
        if post is None:
            continue
        g = grid_posterior(f, post, lat, lon, prior_sigma, interp, white)
        sfx = outputs[name]
        ok = on_map.reshape(la.shape)
        ds[f"corrected_anomaly_{sfx}"] = (dims, np.where(ok, prior - g.correction_mgal, np.nan),
                                          {"units": "mGal", "long_name": f"map corrected by the {sfx} posterior "
                                                                         "(prior_anomaly - correction)"})
        ds[f"sigma_{sfx}"] = (dims, np.where(ok, g.sigma_mgal, np.nan),
                              {"units": "mGal", "long_name": f"sigma of the corrected anomaly ({sfx})"})
        ds[f"correction_{sfx}"] = (dims, g.correction_mgal,
                                   {"units": "mGal", "long_name": f"estimated map error map - truth ({sfx})"})
        ds[f"informed_{sfx}"] = (dims, (g.informed & ok).astype(np.int8),
                                 {"long_name": f"sigma_{sfx} < {INFORMED_SIGMA_RATIO:g} x prior_sigma",
                                  "flag_values": np.array([0, 1], dtype=np.int8),
                                  "flag_meanings": "prior informed"})
        ds[f"corridor_{sfx}"] = (dims, g.corridor.astype(np.int8),
                                 {"long_name": "inside the map-error nodes' corridor",
                                  "flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "outside inside"})
        notes.append(f"{sfx}: {post.source}")
    ds.attrs.update({
        "Conventions": "CF-1.8",
        "title": "posterior map: the navigation map corrected by the fused run's map-error nodes",
        "grid": "the navigation map's grid points; outside the nodes' corridor the prior map and its prior sigma",
        "node_posterior": "; ".join(notes),
        "informed_sigma_ratio": INFORMED_SIGMA_RATIO,
        "node_spacing_m": float(f.spacing_m),
        "node_interpolation_sigma_mgal": math.sqrt(interp),
        "white_map_sigma_mgal": math.sqrt(white),
        "map_error_sigma_mgal": float(parts.map_error_cov.sigma_mgal),
        "map_filter": str(n.get("map_filter", "none")),
        **({"provenance_area": env.source["area"]} if (env.source or {}).get("kind") == "area" else {}),
        "error_convention": "correction = map - truth (estimated); corrected = map - correction",
    })
    return ds
