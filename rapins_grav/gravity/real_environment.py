"""The gravity environment of a real grid or a spherical-harmonic model (`gravity.environment` describes both kinds).

The truth is the grid (cropped to the track's region when large) plus its residual (what the grid omits,
`gravity.residual`) synthesized over the track's corridor; the navigator's map is the grid plus a correlated map
error (low-passed if asked), or a map product made from that truth by `gravity.maps.make_map`.

The functions take the run's `gravity.environment.GravityConfig` as `gc` (not imported here: `gravity.environment`
imports this module).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.gravity.environment_base import (
    MAP_CROP_MARGIN_DEG,
    MAP_CROP_NODES,
    PRODUCT_TRUTH_MAX_SPACING_M,
    GravityEnvironment,
    product_box_deg,
    product_margin_km,
)

if TYPE_CHECKING:
    import xarray as xr

    from rapins_grav.gravity.interp import MapSampler


MAX_DEFLECTION_NODES = 25_000_000   # larger grids (e.g. global 1') get no deflections: the padded FFT would need GBs


def deflections_of_grid(dg: xr.DataArray) -> tuple[xr.DataArray, xr.DataArray] | None:
    """The deflections of the vertical of a lat/lon anomaly grid, by the synthetic fields' planar FFT.

    The grid is resampled (cubic, along longitude) to equal spacing in metres at its central latitude, NaN holes are
    filled with the mean (zero after de-meaning), and `field.deflections_from_anomaly` is applied.

    Parameters
    ----------
    dg : xarray.DataArray
        The anomaly, mGal, on ("lat", "lon") degrees ascending.

    Returns
    -------
    (xi, eta) : tuple of xarray.DataArray, or None
        The deflections, arcsec, on the resampled grid; None for grids above MAX_DEFLECTION_NODES (a warning on
        stderr says so).
    """
    import xarray as xr
    import sys

    from rapins_grav.ins.earth import radii
    from rapins_grav.gravity.field import deflections_from_anomaly

    lat = dg["lat"].values
    lon = dg["lon"].values
    lat0 = math.radians(0.5 * (lat[0] + lat[-1]))
    r_m, r_n = radii(lat0)
    dy = r_m * math.radians(lat[1] - lat[0])
    dlon = math.degrees(dy / (r_n * math.cos(lat0)))
    nlon = int(math.floor((lon[-1] - lon[0]) / dlon)) + 1
    if nlon * lat.size > MAX_DEFLECTION_NODES:
        print(f"warning: the grid is too large ({nlon * lat.size:.3g} nodes) for FFT deflections; the INS is not "
              "forced by deflections of the vertical", file=sys.stderr)
        return None
    iso = dg.interp(lon=lon[0] + dlon * np.arange(nlon), method="cubic")
    vals = iso.values
    vals = np.where(np.isfinite(vals), vals, np.nanmean(vals))
    xi, eta = deflections_from_anomaly(vals, dy, lat)
    coords = {"lat": iso["lat"], "lon": iso["lon"]}
    mk = lambda v, name: xr.DataArray(v, coords=coords, dims=("lat", "lon"), name=name, attrs={"units": "arcsec"})
    return mk(xi, "xi"), mk(eta, "eta")


def _grid_extras(path: str) -> dict:
    """The xi, eta variables of a model grid file (arcsec, on its lat/lon), if it has them."""
    import xarray as xr

    if str(path).lower().endswith(".gdf"):
        return {}
    try:
        with xr.open_dataset(path, decode_times=False) as ds:
            if "xi" in ds and "eta" in ds and set(ds["xi"].dims) == {"lat", "lon"}:
                return {k: ds[k].load().transpose("lat", "lon").astype(float) for k in ("xi", "eta")}
    except Exception:  # noqa: BLE001 - read_map has already read this file; no extras then
        pass
    return {}


def _check_covers(sampler: MapSampler, track, source: str, key: str, what: str) -> None:
    """InputError naming `key` when the true track leaves the grid (before anything is synthesized)."""
    lat, lon, t = track
    ok = sampler.covers(lat, lon)
    if not np.all(ok):
        k = int(np.argmin(ok))
        la, lo = float(np.degrees(lat[k])), float(np.degrees(lon[k]))
        inside = (sampler.lat0_deg <= la <= sampler.lat_max_deg
                  and np.mod(lo - sampler.lon0_deg, 360.0) <= sampler.lon_max_deg - sampler.lon0_deg)
        why = "has missing (NaN) values under the route" if inside else "does not cover the route"
        raise InputError(
            f"{what} (lat {sampler.lat0_deg:.4f}..{sampler.lat_max_deg:.4f}, lon {sampler.lon0_deg:.4f}.."
            f"{sampler.lon_max_deg:.4f} deg) {why}: at t = {t[k]:.0f} s the track is at lat {la:.4f}, "
            f"lon {lo:.4f} deg", file=source, key=key)


def _crop_to_track(dg: xr.DataArray, track) -> xr.DataArray:
    """`dg` cut to the track's region plus MAP_CROP_MARGIN_DEG when it has more than MAP_CROP_NODES nodes."""
    if dg.size <= MAP_CROP_NODES or track is None:
        return dg
    lat, lon = np.degrees(track[0]), np.degrees(track[1])
    lon0 = float(dg["lon"].values[0])
    lon = lon0 + np.mod(lon - lon0, 360.0)
    return dg.sel(lat=slice(lat.min() - MAP_CROP_MARGIN_DEG, lat.max() + MAP_CROP_MARGIN_DEG),
                  lon=slice(lon.min() - MAP_CROP_MARGIN_DEG, lon.max() + MAP_CROP_MARGIN_DEG))


def real_environment(gc, map_seed: int, source: str, track, residual_seed) -> GravityEnvironment:
    """The environment of a real grid or a spherical-harmonic model.

    The truth is the grid (cropped to the track) plus its residual over the track's corridor; the map a map product of
    that truth or the grid plus a correlated map error.

    Parameters
    ----------
    gc : gravity.environment.GravityConfig
        The run's gravity configuration (a map file or a model region).
    map_seed : int
        The seed of the map error's realization.
    source : str
        The scenario file an error names.
    track : tuple of 3 arrays or None
        (lat rad, lon rad, time s) of the true route; the grid must cover it (needed for a residual or a product).
    residual_seed : int or None
        The seed of the residual's realization.

    Returns
    -------
    GravityEnvironment

    Raises
    ------
    InputError
        When the grid does not cover the route (or the product's box), or a residual cannot be made.
    """
    from rapins_grav.gravity.interp import SumSampler

    path, key, label, what, grid, dg, extras, base = _truth_grid(gc, source, track)
    # the truth: the grid plus its residual over the track's corridor
    parts_dg, parts_xi, parts_eta = [base], *_grid_deflection_parts(gc, dg, extras, path)
    product = gc.map_product == "from_truth"
    if product and track is None:
        raise InputError("a map product of a real field is made over the track's corridor: build_environment "
                         "needs the track", file=source, key="gravity.map_product")
    if product:
        _check_product_border(gc, base, track, source, key, what)
    stats = None
    if gc.residual_model != "none":
        stats = _add_residual(gc, grid, track, source, residual_seed, product, path, parts_dg, parts_xi, parts_eta)
    name = f"{path} (truth: grid + residual)" if len(parts_dg) > 1 else f"{path} (truth: grid)"
    tdg = SumSampler(tuple(parts_dg), name) if len(parts_dg) > 1 else base
    txi = teta = None
    if parts_xi:
        txi = SumSampler(tuple(parts_xi), f"{path} (truth deflections)") if len(parts_xi) > 1 else parts_xi[0]
        teta = SumSampler(tuple(parts_eta), f"{path} (truth deflections)") if len(parts_eta) > 1 else parts_eta[0]

    src = {"kind": "model" if gc.model is not None else "map_file", "path": path, "residual_model": gc.residual_model,
           "map_product": gc.map_product}
    if gc.model is not None:
        src.update(model=gc.model.model, max_degree=gc.model.max_degree, quantity=gc.model.quantity,
                   region_deg=list(gc.model.region_deg), spacing_arcmin=gc.model.spacing_arcmin)
    if product:
        return _product_environment(gc, map_seed, path, label, track, tdg, txi, teta, stats, src)
    return _grid_map_environment(gc, map_seed, path, label, grid, dg, tdg, txi, teta, stats, src)


def _truth_grid(gc, source: str, track):
    """The real grid (a map file, or a model's grid computed once and cached): its path, the configuration key and
    labels naming it, the grid Dataset, its anomaly (cropped to the track when given), the model's deflection
    grids (when asked) and the anomaly's sampler."""
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import read_map

    if gc.model is not None:
        from rapins_grav.gravity.model_grids import model_grid_path
        from rapins_grav.gravity.models import MODELS

        req = gc.model
        path = str(model_grid_path(req, progress=True))
        key = "gravity.model_region_deg"
        label = f"{MODELS[req.model].title} to degree {req.max_degree}"
        what = f"the {label} region"
    else:
        path, key, label = gc.map_file, "gravity.map_file", f"real grid {gc.map_file}"
        what = f"the map file {gc.map_file}"
    try:
        grid = read_map(path)
    except InputError as exc:
        raise InputError(f"{exc}", file=source, key=key) from None
    dg = grid["dg"]
    extras = _grid_extras(path) if gc.deflections else {}
    base = MapSampler.from_dataarray(dg, name=f"{path} (truth: grid)")
    if track is not None:
        _check_covers(base, track, source, key, what)
        dg = _crop_to_track(dg, track)
        extras = {k: _crop_to_track(v, track) for k, v in extras.items()}
        base = MapSampler.from_dataarray(dg, name=f"{path} (truth: grid)")
    return path, key, label, what, grid, dg, extras, base


def _grid_deflection_parts(gc, dg, extras: dict, path: str):
    """The truth's deflection samplers (xi, eta lists, arcsec): the model's own deflection grids, or the FFT
    deflections of the anomaly grid; empty lists without deflections."""
    from rapins_grav.gravity.interp import MapSampler

    parts_xi, parts_eta = [], []
    if gc.deflections:
        if extras:
            parts_xi.append(MapSampler.from_dataarray(extras["xi"], name=f"{path} (model deflections)"))
            parts_eta.append(MapSampler.from_dataarray(extras["eta"], name=f"{path} (model deflections)"))
        else:
            defl = deflections_of_grid(dg)
            if defl is not None:
                parts_xi.append(MapSampler.from_dataarray(defl[0], name=f"{path} (truth deflections)"))
                parts_eta.append(MapSampler.from_dataarray(defl[1], name=f"{path} (truth deflections)"))
    return parts_xi, parts_eta


def _check_product_border(gc, base, track, source: str, key: str, what: str) -> None:
    """InputError unless the grid covers the border of the map product's truth box around the track."""
    pb = product_box_deg(np.degrees(track[0]), np.degrees(track[1]), gc.map_resolution_arcmin)
    edge = np.linspace(0.0, 1.0, 64)
    blat = np.concatenate([pb[0] + (pb[1] - pb[0]) * edge, np.full(64, pb[1]),
                           pb[1] - (pb[1] - pb[0]) * edge, np.full(64, pb[0])])
    blon = np.concatenate([np.full(64, pb[2]), pb[2] + (pb[3] - pb[2]) * edge, np.full(64, pb[3]),
                           pb[3] - (pb[3] - pb[2]) * edge])
    _check_covers(base, (np.radians(blat), np.radians(blon), np.zeros(blat.size)), source, key,
                  f"{what} (the border of the {gc.map_resolution_arcmin:g}' product's truth, "
                  f"{product_margin_km(gc.map_resolution_arcmin):.0f} km around the route)")


def _add_residual(gc, grid, track, source: str, residual_seed, product: bool, path: str, parts_dg,
                  parts_xi, parts_eta):
    """Synthesize the grid's residual (what it omits) over the track's corridor and append its samplers (mGal,
    arcsec) to the truth's parts; returns its statistics."""
    from rapins_grav.gravity import residual as res_mod
    from rapins_grav.gravity.interp import MapSampler

    if track is None:
        raise InputError("a residual is synthesized over the track's corridor: build_environment needs the "
                         "track", file=source, key="gravity.residual_model")
    if gc.residual_model == "markov2":
        spec = res_mod.ResidualSpec("markov2", gc.residual_sigma_mgal, gc.residual_corr_km)
    else:
        n = grid.attrs.get("max_degree", grid.attrs.get("max_used_degree"))
        try:
            n = int(str(n).split()[0])
        except (TypeError, ValueError):
            raise InputError("a tscherning_rapp residual needs the grid's maximum degree (attribute max_degree "
                             "or max_used_degree), which this grid does not give; use residual_model = "
                             "\"markov2\"", file=source, key="gravity.residual_model") from None
        spec = res_mod.ResidualSpec("tscherning_rapp", gc.residual_sigma_mgal or None, None, n)
    margin = product_margin_km(gc.map_resolution_arcmin) if product else res_mod.CORRIDOR_MARGIN_KM
    rds, stats = res_mod.synthesize_residual(spec, track[0], track[1], seed=residual_seed,
                                             deflections=gc.deflections and bool(parts_xi), margin_km=margin)
    parts_dg.append(MapSampler.from_dataarray(rds["dg"], name=f"{path} (truth: residual over the corridor)"))
    if gc.deflections and parts_xi:
        parts_xi.append(MapSampler.from_dataarray(rds["xi"], name=f"{path} (residual deflections)"))
        parts_eta.append(MapSampler.from_dataarray(rds["eta"], name=f"{path} (residual deflections)"))
    return stats


def _grid_map_environment(gc, map_seed: int, path: str, label: str, grid, dg, tdg, txi, teta,
                          stats, src: dict) -> GravityEnvironment:
    """The environment whose map is the grid (low-passed if asked) plus a correlated map error, as a synthetic map
    product; its sigma (mGal) sums the map, interpolation, omission and residual errors in quadrature."""
    import xarray as xr
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import correlated_error, lowpass

    mdg = dg.transpose("lat", "lon")
    omission = 0.0
    if gc.map_lowpass_arcmin > 0:
        sm = lowpass(mdg, gc.map_lowpass_arcmin)
        omission = float(np.sqrt(np.nanmean((sm.values - mdg.values) ** 2)))
        mdg = sm
    lat, lon = mdg["lat"].values, mdg["lon"].values
    err = correlated_error(lat, lon, gc.map_error_mgal, gc.map_error_corr_km, np.random.default_rng(map_seed))
    spacing = 60.0 * float(lat[1] - lat[0])
    attrs = dict(grid.attrs)
    attrs.update(resolution_arcmin=spacing, map_error_mgal=gc.map_error_mgal, map_error_corr_km=gc.map_error_corr_km,
                 map_seed=int(map_seed), interp_error_mgal=float(grid.attrs.get("interp_error_mgal", 0.0)),
                 omission_error_mgal=omission, map_lowpass_arcmin=gc.map_lowpass_arcmin)
    mp = xr.Dataset({"dg": (("lat", "lon"), mdg.values + err, {"units": "mGal", "long_name": "map anomaly"})},
                    coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                            "lon": ("lon", lon, {"units": "degrees_east"})}, attrs=attrs)
    ms = MapSampler.from_dataarray(mp["dg"], name=f"{path} (map)")
    res_sig = stats.sigma_mgal if stats is not None else 0.0
    sig = math.sqrt(gc.map_error_mgal ** 2 + attrs["interp_error_mgal"] ** 2 + omission ** 2 + res_sig ** 2)
    desc = f"{label}, map error {gc.map_error_mgal:g} mGal"
    if stats is not None:
        desc += f", {stats.kind} residual {stats.sigma_mgal:.2f} mGal (half-value {stats.half_value_km:.1f} km)"
    return GravityEnvironment(tdg, txi, teta, mp, ms, sig, desc, stats, src)


def product_truth(truth_dg, lat_deg, lon_deg, resolution_arcmin: float) -> xr.Dataset:
    """The truth a real field's map product is made from, on a regular grid.

    `truth_dg` read by its bicubic interpolant over the box of the track plus `product_margin_km`, at a spacing of at
    most PRODUCT_TRUTH_MAX_SPACING_M and a quarter of the product's (the product's kernel then spans >= 2 nodes per
    sigma).

    Parameters
    ----------
    truth_dg : sampler
        The true anomaly (grid + residual), mGal.
    lat_deg, lon_deg : array_like
        The true track, degrees.
    resolution_arcmin : float
        The product's node spacing, arcmin.

    Returns
    -------
    xarray.Dataset
        dg (mGal) on ("lat", "lon") degrees.
    """
    import xarray as xr

    from rapins_grav.ins.earth import radii

    b = product_box_deg(lat_deg, lon_deg, resolution_arcmin)
    lat0 = math.radians(0.5 * (b[0] + b[1]))
    r_m, r_n = radii(lat0)
    h_m = min(PRODUCT_TRUTH_MAX_SPACING_M, 0.25 * 1852.0 * float(resolution_arcmin))
    h_lat = math.degrees(h_m / float(r_m))
    h_lon = math.degrees(h_m / (float(r_n) * math.cos(lat0)))
    # strictly inside the box, which the truth's parts cover (checked against the grid, made for the residual)
    lat = b[0] + h_lat * (0.5 + np.arange(int((b[1] - b[0]) / h_lat)))
    lon = b[2] + h_lon * (0.5 + np.arange(int((b[3] - b[2]) / h_lon)))
    LA, LO = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    vals = np.empty(LA.shape)
    for i0 in range(0, lat.size, 256):            # rows in blocks: bounded temporaries on large corridors
        vals[i0:i0 + 256] = truth_dg.sample(LA[i0:i0 + 256], LO[i0:i0 + 256])[0]
    return xr.Dataset({"dg": (("lat", "lon"), vals, {"units": "mGal"})}, coords={"lat": lat, "lon": lon},
                      attrs={"area": "real field", "field_kind": getattr(truth_dg, "name", "truth")})


def _product_environment(gc, map_seed, path, label, track, tdg, txi, teta, stats, src) -> GravityEnvironment:
    """A real field's map product made from its truth by `make_map` (the synthetic areas' product model)."""
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import make_map

    truth = product_truth(tdg, np.degrees(track[0]), np.degrees(track[1]), gc.map_resolution_arcmin)
    mp = make_map(truth, resolution_arcmin=gc.map_resolution_arcmin, map_error_mgal=gc.map_error_mgal,
                  map_error_corr_km=gc.map_error_corr_km, seed=map_seed)
    mp.attrs["provenance_area"] = f"{label} + {gc.residual_model} residual"
    ms = MapSampler.from_dataarray(mp["dg"], name=f"{path} ({gc.map_resolution_arcmin:g}' product of the truth)")
    sig = math.sqrt(gc.map_error_mgal ** 2 + float(mp.attrs["interp_error_mgal"]) ** 2
                    + float(mp.attrs["omission_error_mgal"]) ** 2)
    desc = f"{label}"
    if stats is not None:
        desc += f" + {stats.kind} residual {stats.sigma_mgal:.2f} mGal (half-value {stats.half_value_km:.1f} km)"
        # the residual is in the map now (less the product's omission): the fusion must not count it again
        src["residual"] = {"kind": stats.kind, "sigma_mgal": stats.sigma_mgal, "half_value_km": stats.half_value_km,
                           "spacing_m": stats.spacing_m, "resolved_fraction": stats.resolved_fraction,
                           "synthesis_nodes": stats.nodes, "synthesis_s": round(stats.seconds, 4)}
    desc += f", map {gc.map_resolution_arcmin:g}' made from the truth with {gc.map_error_mgal:g} mGal error"
    src.update(map_resolution_arcmin=gc.map_resolution_arcmin, truth_nodes=int(truth["dg"].size),
               product_margin_km=product_margin_km(gc.map_resolution_arcmin))
    return GravityEnvironment(tdg, txi, teta, mp, ms, sig, desc, None, src)
