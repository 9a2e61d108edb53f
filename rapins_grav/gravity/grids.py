"""Read gravity anomaly grids as users have them (GMT/COARDS, GMT's old 1-D format, CF, ICGEM .gdf) and write
test grids.

`read_grid` returns one `xr.DataArray` with dims ("lat", "lon"), coordinates in degrees, both ascending, values in
mGal, NaN where the file has no data. Longitudes come back as one continuous ascending range that covers the data
(e.g. 170..190 for a grid across the date line, 120..130 whether the file said 120..130 or -240..-230);
`interp.MapSampler` maps query longitudes in either convention (-180..180 or 0..360) onto that range.

Registration: in COARDS/CF files the coordinate variables hold the positions of the values (cell centres for a
pixel-registered grid, GMT's `node_offset = 1`), so they are used as they are. In GMT's old 1-D format
(`x_range`, `y_range`, `spacing`, `dimension`, `z`) the ranges are the grid's outer limits: cell edges for pixel
registration, so the value positions are offset by half a cell.

ICGEM .gdf (the grids of the ICGEM calculation service, e.g. `gravity_anomaly_cl`): read by harmonica's
`load_icgem_gdf`; the data column is the one whose unit is a gravity unit (or `variable`), the header's
`gapvalue` becomes NaN, and the header (modelname, max_used_degree, functional, tide_system, ...) is kept in the
attributes. Selected by the file name's `.gdf` suffix.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError

# Accepted unit spellings (compared lower-case with spaces removed) and the factor that converts them to mGal.
_UNITS_TO_MGAL = {
    "mgal": 1.0, "milligal": 1.0, "milligals": 1.0, "mgals": 1.0,
    "m/s^2": 1e5, "m/s2": 1e5, "ms-2": 1e5, "ms^-2": 1e5, "m.s-2": 1e5, "m/s**2": 1e5,
    "um/s^2": 0.1, "um/s2": 0.1, "ums-2": 0.1, "µm/s^2": 0.1, "μm/s^2": 0.1, "µms-2": 0.1, "μms-2": 0.1,
    "gu": 0.1, "g.u.": 0.1, "g.u": 0.1, "gravityunit": 0.1, "gravityunits": 0.1,
}

_LAT_NAMES = ("lat", "latitude", "y", "nav_lat")
_LON_NAMES = ("lon", "longitude", "x", "long", "nav_lon")
_LAT_UNITS = ("degrees_north", "degree_north", "degree_n", "degrees_n", "degreen", "degreesn")
_LON_UNITS = ("degrees_east", "degree_east", "degree_e", "degrees_e", "degreee", "degreese")


def mgal_factor(units: str | None, *, file: str, variable: str) -> float:
    """The factor that converts a value in `units` to mGal.

    Parameters
    ----------
    units : str or None
        The variable's units attribute (mGal, m/s^2, um/s^2, gu and their spellings).
    file, variable : str
        The file and variable an error names.

    Returns
    -------
    float

    Raises
    ------
    InputError
        For missing or non-gravity units.
    """
    if units is None or str(units).strip() == "":
        raise InputError(
            f"variable '{variable}' has no units attribute; a gravity grid must say mGal, m/s^2 or um/s^2 "
            f"(or pass units='mGal')", file=file)
    key = str(units).strip().lower().replace(" ", "")
    if key not in _UNITS_TO_MGAL:
        raise InputError(
            f"variable '{variable}' has units '{units}', expected mGal (or m/s^2, um/s^2, gu to be converted)",
            file=file)
    return _UNITS_TO_MGAL[key]


def _why(exc: Exception) -> str:
    """An exception as a short one-line reason: its type and the first line of its message, at most 120 chars."""
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    msg = msg if len(msg) <= 120 else msg[:117].rstrip() + "..."
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


def _open(path) -> xr.Dataset:
    from rapins_grav.files import check_readable

    p = check_readable(path, "NetCDF grid file")
    if p.suffix.lower() == ".gdf":
        return _open_gdf(p)
    try:
        ds = xr.open_dataset(p, mask_and_scale=True, decode_times=False)
        return ds.load()
    except Exception as exc:  # noqa: BLE001 - any failure to open means "not a NetCDF file we can read"
        text = str(exc)
        if "IO backends" in text or "engine" in text:  # xarray's several-line "no IO backend" text
            text = "not a NetCDF or HDF5 file: no xarray IO backend recognises it"
        text = " ".join(text.split())
        text = text if len(text) <= 300 else text[:297] + "..."
        raise InputError(f"cannot be read as NetCDF ({type(exc).__name__}: {text})", file=str(path)) from None


def _open_gdf(p: Path) -> xr.Dataset:
    """An ICGEM .gdf grid as a Dataset with (latitude, longitude) coordinates in degrees and each column's unit."""
    import warnings

    try:
        from harmonica import load_icgem_gdf

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # numpy's "no data" warning: the error below says it
            ds = load_icgem_gdf(p)
    except Exception as exc:  # noqa: BLE001 - any failure means "not a .gdf file we can read"
        raise InputError(f"cannot be read as an ICGEM .gdf grid ({_why(exc)})", file=str(p)) from exc
    names = str(ds.attrs.get("attributes", "")).split()
    unit_list = str(ds.attrs.get("attributes_units", "")).split()
    units = dict(zip(names, unit_list))
    try:
        gap = float(str(ds.attrs.get("gapvalue", "nan")).split()[0])
    except ValueError:
        gap = float("nan")
    for name in list(ds.data_vars):
        v = ds[name]
        if name == "height_over_ell":
            ds = ds.drop_vars(name)
            continue
        vals = np.asarray(v.values, dtype=float)
        if np.isfinite(gap):
            vals = np.where(np.isclose(vals, gap, rtol=1e-9, atol=0.0), np.nan, vals)
        u = units.get(name, "")
        ds[name] = (v.dims, vals, {"units": u, "long_name": name})
        if u.strip().lower().replace(" ", "") not in _UNITS_TO_MGAL:
            ds = ds.drop_vars(name)     # heights, geoid values: not a gravity grid
    # the service prints coordinates to 4-6 decimals: rebuild them from the header's limits and grid step
    try:
        step = float(str(ds.attrs.get("gridstep", "nan")).split()[0])
    except ValueError:
        step = float("nan")
    for name, start in (("latitude", "latlimit_south"), ("longitude", "longlimit_west")):
        c = np.asarray(ds[name].values, dtype=float)
        if math.isfinite(step) and step > 0 and c.size > 1:
            exact = float(ds.attrs[start]) + step * np.arange(c.size)
            if np.max(np.abs(exact - c)) < 0.01 * step:
                ds = ds.assign_coords({name: exact})
    ds["latitude"].attrs.update(units="degrees_north", standard_name="latitude")
    ds["longitude"].attrs.update(units="degrees_east", standard_name="longitude")
    ds.attrs["attributes"] = " ".join(names)
    ds.attrs["file_format"] = "ICGEM gdf"
    return ds


def _is_axis(ds: xr.Dataset, name: str, units: set | tuple, standard_name: str, names) -> bool:
    """Is variable/dimension `name` a geographic axis: by its units or standard_name, else by its name."""
    v = ds[name] if name in ds.variables else None
    if v is not None:
        u = str(v.attrs.get("units", "")).lower().replace(" ", "")
        if u in units or str(v.attrs.get("standard_name", "")).lower() == standard_name:
            return True
        if u in ("m", "km", "meters", "metres", "meter", "metre"):
            return False
    return name.lower() in names


def _is_lat(ds: xr.Dataset, name: str) -> bool:
    return _is_axis(ds, name, _LAT_UNITS, "latitude", _LAT_NAMES)


def _is_lon(ds: xr.Dataset, name: str) -> bool:
    return _is_axis(ds, name, _LON_UNITS, "longitude", _LON_NAMES)


def _coord_units_projected(ds: xr.Dataset, name: str) -> bool:
    if name not in ds.variables:
        return False
    u = str(ds[name].attrs.get("units", "")).lower().replace(" ", "")
    return u in ("m", "km", "meters", "metres", "meter", "metre")


def _legacy_to_2d(ds: xr.Dataset, file: str) -> xr.Dataset:
    """GMT's old 1-D grid format -> a Dataset with dims (lat, lon), values at their true positions."""
    try:
        x0, x1 = (float(v) for v in ds["x_range"].values)
        y0, y1 = (float(v) for v in ds["y_range"].values)
        nx, ny = (int(v) for v in ds["dimension"].values)
        z = ds["z"]
    except Exception as exc:  # noqa: BLE001
        raise InputError(f"looks like GMT's old grid format but its x_range/y_range/dimension/z are unusable ({exc})",
                         file=file) from exc
    if z.size != nx * ny or nx < 2 or ny < 2:
        raise InputError(f"GMT old-format grid has {z.size} values in 'z' but dimension says {nx} x {ny}", file=file)
    off = int(z.attrs.get("node_offset", ds.attrs.get("node_offset", 0)))
    if off == 1:  # ranges are cell edges
        dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
        lon = x0 + (np.arange(nx) + 0.5) * dx
        lat_top_down = y1 - (np.arange(ny) + 0.5) * dy
    else:
        lon = np.linspace(x0, x1, nx)
        lat_top_down = np.linspace(y1, y0, ny)
    # Rows are stored from the north (top) row down, each row west to east.
    data = np.asarray(z.values, dtype=float).reshape(ny, nx)
    out = xr.Dataset({"z": (("lat", "lon"), data, dict(z.attrs))},
                     coords={"lat": ("lat", lat_top_down, {"units": "degrees_north"}),
                             "lon": ("lon", lon, {"units": "degrees_east"})},
                     attrs=dict(ds.attrs))
    out["z"].attrs.pop("node_offset", None)
    out.attrs["node_offset"] = np.int32(off)
    return out


def _continuous_lon(lon: np.ndarray) -> np.ndarray:
    """Longitudes (deg) as one continuous, increasing-or-decreasing run (unwrap jumps of 360 deg)."""
    lon = np.asarray(lon, dtype=float)
    return np.degrees(np.unwrap(np.radians(lon)))


def read_grid(path, *, variable: str | None = None, units: str | None = None) -> xr.DataArray:
    """Read a 2-D gravity anomaly grid from a NetCDF file.

    Parameters
    ----------
    path : str or path-like
        The NetCDF file (CF, COARDS, GMT's or GMT's legacy 1-D layout).
    variable : str, optional
        The name of the data variable; needed only when the file holds more than one 2-D (lat, lon) variable.
    units : str, optional
        The units to assume when the variable has no `units` attribute (e.g. "mGal"); never overrides the file.

    Returns
    -------
    xarray.DataArray
        Dims ("lat", "lon"), coordinates in degrees (ascending; longitudes one continuous run covering the data),
        values in mGal (float64, NaN where the file had `_FillValue`/missing data; packed `scale_factor`/`add_offset`
        values are unpacked). Attributes: units="mGal", source_file, source_variable, registration ("gridline" or
        "pixel", GMT's node_offset), plus the file's global and variable attributes.

    Raises
    ------
    InputError
        One sentence naming the file, for a missing file, a file that is not NetCDF, no recognizable
        latitude/longitude, an ambiguous or missing variable, units that are not gravity units, infinite values or
        no finite value at all (NaN nodes are gaps: a run refuses a route that crosses one).
    """
    file = str(path)
    ds = _open(path)
    if {"x_range", "y_range", "dimension", "z"} <= set(ds.variables) and ds["z"].ndim == 1:
        ds = _legacy_to_2d(ds, file)
    lat_dim, lon_dim = _lat_lon_dims(ds, file)
    name = _grid_variable(ds, lat_dim, lon_dim, variable, file)
    var = ds[name]
    u = var.attrs.get("units", None)
    if (u is None or str(u).strip() == "") and units is not None:
        u = units
    factor = mgal_factor(u, file=file, variable=name)

    var = var.transpose(lat_dim, lon_dim)
    data = np.asarray(var.values, dtype=float) * factor
    lat, lon = _checked_axes(ds, lat_dim, lon_dim, name, file)
    n_inf = int(np.isinf(data).sum())
    if n_inf:
        raise InputError(f"grid '{name}' has {n_inf} infinite value{'s' if n_inf > 1 else ''}; missing nodes must be "
                         f"NaN or the _FillValue", file=file)
    if not np.isfinite(data).any():
        raise InputError(f"grid '{name}' has no values (every node is NaN or the _FillValue)", file=file)
    lat, lon, data = _ascending(lat, lon, data, file)
    return xr.DataArray(data, dims=("lat", "lon"),
                        coords={"lat": ("lat", lat, {"units": "degrees_north", "standard_name": "latitude"}),
                                "lon": ("lon", lon, {"units": "degrees_east", "standard_name": "longitude"})},
                        name=name if name != "z" else "dg", attrs=_grid_attrs(ds, var, file, name))


def _lat_lon_dims(ds: xr.Dataset, file: str) -> tuple[str, str]:
    """The names of the latitude and longitude dimensions of `ds` (InputError for projected or unrecognizable
    coordinates)."""
    dims = list(ds.dims)
    for d in dims:
        if d.lower() in _LAT_NAMES + _LON_NAMES and _coord_units_projected(ds, d):
            raise InputError(f"coordinate '{d}' is in metres (a projected grid); expected longitude/latitude "
                             f"in degrees", file=file)
    lat_dims = [d for d in dims if _is_lat(ds, d)]
    lon_dims = [d for d in dims if _is_lon(ds, d) and d not in lat_dims]
    if not lat_dims or not lon_dims:
        raise InputError(f"no recognizable latitude/longitude dimensions (found dims {dims}); expected lat/lon, "
                         f"latitude/longitude or GMT's y/x in degrees", file=file)
    return lat_dims[0], lon_dims[0]


def _grid_variable(ds: xr.Dataset, lat_dim: str, lon_dim: str, variable: str | None, file: str) -> str:
    """The name of the grid's data variable: `variable`, or the only 2-D (lat, lon) variable (InputError when it is
    missing, not 2-D, or ambiguous)."""
    candidates = [n for n, v in ds.data_vars.items() if set(v.dims) == {lat_dim, lon_dim} and v.ndim == 2]
    if variable is not None:
        if variable not in ds.data_vars:
            raise InputError(f"has no variable '{variable}' (2-D variables: {candidates})", file=file)
        if variable not in candidates:
            raise InputError(f"variable '{variable}' is not a 2-D ({lat_dim}, {lon_dim}) grid", file=file)
        return variable
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise InputError(f"has no 2-D variable on ({lat_dim}, {lon_dim})", file=file)
    raise InputError(f"has {len(candidates)} candidate grid variables {candidates}; choose one with variable=",
                     file=file)


def _checked_axes(ds: xr.Dataset, lat_dim: str, lon_dim: str, name: str, file: str):
    """The latitude and longitude coordinate values, degrees (InputError when missing, fewer than 2, non-finite or
    a latitude beyond +-90)."""
    if lat_dim in ds.coords or lat_dim in ds.variables:
        lat = np.asarray(ds[lat_dim].values, dtype=float)
    else:
        raise InputError(f"dimension '{lat_dim}' has no coordinate values", file=file)
    if lon_dim in ds.coords or lon_dim in ds.variables:
        lon = np.asarray(ds[lon_dim].values, dtype=float)
    else:
        raise InputError(f"dimension '{lon_dim}' has no coordinate values", file=file)
    if lat.size < 2 or lon.size < 2:
        raise InputError(f"grid '{name}' is {lat.size} x {lon.size}; need at least 2 x 2 nodes", file=file)
    if np.any(~np.isfinite(lat)) or np.any(~np.isfinite(lon)):
        raise InputError("latitude or longitude coordinate has non-finite values", file=file)
    if np.any(np.abs(lat) > 90.0 + 1e-9):
        raise InputError(f"latitude coordinate '{lat_dim}' is outside -90..90 degrees; expected degrees", file=file)
    return lat, lon


def _ascending(lat, lon, data, file: str):
    """The grid sorted to ascending latitude and longitude (degrees; longitudes one continuous run, starting in
    -180..180 where possible); InputError for repeated coordinates."""
    lon = _continuous_lon(lon)
    ilat = np.argsort(lat, kind="stable")
    ilon = np.argsort(lon, kind="stable")
    lat, lon = lat[ilat], lon[ilon]
    data = data[np.ix_(ilat, ilon)]
    if np.any(np.diff(lat) <= 0) or np.any(np.diff(lon) <= 0):
        raise InputError("latitude or longitude coordinate has repeated values", file=file)
    if lon[0] >= 180.0:  # report the range in the -180..360 band closest to the usual convention
        lon = lon - 360.0 * np.floor(lon[0] / 360.0)
    elif lon[0] < -180.0:
        lon = lon + 360.0 * np.ceil((-180.0 - lon[0]) / 360.0)
    return lat, lon, data


def _grid_attrs(ds: xr.Dataset, var: xr.DataArray, file: str, name: str) -> dict:
    """The grid's attributes: the file's global and the variable's own (less its packing and range), units="mGal",
    source_file, source_variable and registration ("gridline" or "pixel", GMT's node_offset)."""
    off = var.attrs.get("node_offset", ds.attrs.get("node_offset", 0))
    try:
        registration = "pixel" if int(np.asarray(off).ravel()[0]) == 1 else "gridline"
    except (TypeError, ValueError):
        registration = "gridline"
    attrs = {k: v for k, v in ds.attrs.items()}
    attrs.update({k: v for k, v in var.attrs.items()
                  if k not in ("units", "scale_factor", "add_offset", "_FillValue", "missing_value",
                               "actual_range", "valid_range", "node_offset")})
    attrs.update(units="mGal", source_file=file, source_variable=name, registration=registration)
    return attrs


def atomic_write_netcdf(ds: xr.Dataset, path, *, encoding=None) -> None:
    """Write a Dataset to NetCDF atomically (`rapins_grav.atomic.atomic_write`).

    Parameters
    ----------
    ds : xarray.Dataset
        What to write.
    path : str or path-like
        The file.
    encoding : dict, optional
        xarray's per-variable encoding.
    """
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, encoding=encoding, engine="netcdf4"))


def write_gmt_grid(da: xr.DataArray, path, *, registration: str = "gridline", y_decreasing: bool = False,
                   packed: bool = False, lon360: bool = False, dims: tuple[str, str] = ("y", "x"),
                   legacy: bool = False, units: str = "mGal", variable: str = "z") -> None:
    """Write a grid in one of the file conventions that `read_grid` reads (a test helper, and a way to hand a map
    to GMT).

    Parameters
    ----------
    da : xarray.DataArray
        The grid: dims (lat, lon) ascending, degrees, values (in `units`) at the node positions.
    path : str or path-like
        The NetCDF file to write (atomically).
    registration : {"gridline", "pixel"}
        node_offset = 0, or 1: the values are cell centres (the coordinates stay the value positions, the
        `actual_range` and old-format ranges are cell edges).
    y_decreasing : bool
        Store rows north to south.
    packed : bool
        int16 with scale_factor/add_offset and _FillValue -32768 (NaN -> fill), steps of about 0.01 mGal.
    lon360 : bool
        Longitudes in 0..360 instead of -180..180.
    dims : tuple of str
        ("y", "x") as GMT writes, or ("lat", "lon") with CF units degrees_north/degrees_east.
    legacy : bool
        GMT's old 1-D format (x_range, y_range, z_range, spacing, dimension, z); ignores dims and y_decreasing.
    units : str
        The values' units attribute.
    variable : str
        The data variable's name.
    """
    if registration not in ("gridline", "pixel"):
        raise ValueError(f"registration must be 'gridline' or 'pixel', not {registration!r}")
    lat = np.asarray(da["lat"].values, dtype=float)
    lon = np.asarray(da["lon"].values, dtype=float)
    lon = np.mod(lon, 360.0) if lon360 else (np.mod(lon + 180.0, 360.0) - 180.0)
    z = np.asarray(da.values, dtype=float)
    node_offset = 1 if registration == "pixel" else 0
    dlat = float(lat[1] - lat[0])
    dlon = float(np.mod(lon[1] - lon[0], 360.0))
    half = 0.5 if node_offset else 0.0
    path = Path(path)

    if legacy:
        _write_legacy_grid(path, lat, lon, z, dlat, dlon, half, node_offset, units)
        return

    ydim, xdim = dims
    if y_decreasing:
        lat, z = lat[::-1], z[::-1, :]
    if ydim == "lat":
        ya = {"long_name": "latitude", "units": "degrees_north", "standard_name": "latitude"}
        xa = {"long_name": "longitude", "units": "degrees_east", "standard_name": "longitude"}
    else:
        ya = {"long_name": "y", "units": "degrees_north"}
        xa = {"long_name": "x", "units": "degrees_east"}
    ya["actual_range"] = np.array([lat.min() - half * abs(dlat), lat.max() + half * abs(dlat)])
    xa["actual_range"] = np.array([lon.min() - half * dlon, lon.max() + half * dlon])
    za = {"long_name": "gravity anomaly", "units": units,
          "actual_range": np.array([np.nanmin(z), np.nanmax(z)])}
    ds = xr.Dataset({variable: ((ydim, xdim), z, za)},
                    coords={ydim: (ydim, lat, ya), xdim: (xdim, lon, xa)},
                    attrs={"Conventions": "CF-1.7" if ydim == "lat" else "COARDS, CF-1.5",
                           "title": "rapins-grav test grid", "node_offset": np.int32(node_offset)})
    enc = {ydim: {"_FillValue": None}, xdim: {"_FillValue": None}}
    if packed:
        lo, hi = float(np.nanmin(z)), float(np.nanmax(z))
        scale = max(hi - lo, 1e-12) / 65000.0
        enc[variable] = {"dtype": "int16", "scale_factor": scale, "add_offset": 0.5 * (lo + hi),
                         "_FillValue": np.int16(-32768)}
    else:
        enc[variable] = {"dtype": "float32", "_FillValue": np.float32(np.nan)}
    atomic_write_netcdf(ds, path, encoding=enc)


def _write_legacy_grid(path: Path, lat, lon, z, dlat: float, dlon: float, half: float, node_offset: int,
                       units: str) -> None:
    """Write GMT's old 1-D grid format (x_range, y_range, z_range, spacing, dimension, z, rows north to south) of
    the nodes lat (ascending), lon (degrees) and values z; `half` is 0.5 for pixel registration (ranges at cell
    edges), else 0."""
    import netCDF4

    def write_legacy(tmp):
        with netCDF4.Dataset(tmp, "w", format="NETCDF3_CLASSIC") as nc:
            nc.createDimension("side", 2)
            nc.createDimension("xysize", z.size)
            x_range = nc.createVariable("x_range", "f8", ("side",))
            y_range = nc.createVariable("y_range", "f8", ("side",))
            z_range = nc.createVariable("z_range", "f8", ("side",))
            spacing = nc.createVariable("spacing", "f8", ("side",))
            dimension = nc.createVariable("dimension", "i4", ("side",))
            zv = nc.createVariable("z", "f4", ("xysize",), fill_value=np.float32(np.nan))
            x_range[:] = [lon[0] - half * dlon, lon[0] + (lon.size - 1 + half) * dlon]
            y_range[:] = [lat[0] - half * dlat, lat[-1] + half * dlat]
            z_range[:] = [np.nanmin(z), np.nanmax(z)]
            spacing[:] = [dlon, dlat]
            dimension[:] = [lon.size, lat.size]
            zv.units = units
            zv.scale_factor = 1.0
            zv.add_offset = 0.0
            zv.node_offset = node_offset
            zv[:] = z[::-1, :].ravel().astype(np.float32)
            nc.title = "rapins-grav test grid"
            nc.source = "rapins_grav.gravity.grids.write_gmt_grid(legacy=True)"

    atomic_write(path, write_legacy)
