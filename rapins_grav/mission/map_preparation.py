"""Map preparation: the navigation map a run reads and the model of its error, from the product or grid.

`navigation_map` crops the map to the track's region, screens it for blunders (`gravity.screening`, `screened_map`),
Wiener-filters it against its own error (`gravity.wiener`) and splits the map error into the correlated part the
map-error model carries (an `estimation.map_field.CovarianceModel`) and the short-correlated part that joins the
white noise budget (`estimation.measurement_model.noise_budget`).
"""

from __future__ import annotations

import numpy as np

from rapins_grav.estimation.map_field import CovarianceModel
from rapins_grav.gravity.interp import MapSampler

WIENER_MIN_MARGIN_KM = 120.0                    # the track's region: at least this margin (the spectrum needs room)
SCREEN_SPREAD_CELLS = 1                         # a replaced node's variance, read bilinearly, reaches one cell more
                                                # (the track is read at the INS position, a cell or so off)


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
    # a posterior map (gravity.map_posterior_file): no Wiener filter, it assumes a stationary map error
    wiener = fc.map_filter == "wiener" and "map_posterior_file" not in env.map.attrs
    if (wiener and own[0] > 0) or fc.map_screening:
        # the track's region: the Wiener filter's spectrum needs room around the corridor (a small subset's
        # periodogram is too noisy for the filter; docs/consistency.md, Wiener-filtered navigation map)
        margin = max(fc.map_corridor_max_km + 3.0 * own[1], WIENER_MIN_MARGIN_KM) / 111.0
        mp = mp.sel(lat=slice(float(np.degrees(lat_ins.min())) - margin,
                              float(np.degrees(lat_ins.max())) + margin),
                    lon=slice(float(np.degrees(lon_ins.min())) - margin,
                              float(np.degrees(lon_ins.max())) + margin))
    if fc.map_screening:
        mp, extra_var, screen = screened_map(mp, fc, lat_ins, lon_ins)
        diag.update(screen)
        if screen["map_screen_flagged"]:
            sampler = MapSampler.from_dataarray(mp, name=env.map_sampler.name + ", screened").sample
    parts = list(residual)
    table = ()
    if own[0] > 0:
        err = CovarianceModel((("gaussian", own[0], own[1] * 1e3),))
        if wiener:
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


def screened_map(mp, fc, lat_ins, lon_ins):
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
