"""`rapins-grav map info`, `map information` and `map sample`: what a map holds, its information map and its values
at points; see `cli.map`."""

from __future__ import annotations

import csv
import io
import math
import sys
from pathlib import Path

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError
from rapins_grav.files import check_output_file, check_readable, read_text


def _read(args):
    check_readable(args.map, "gravity grid (NetCDF)")   # before importing xarray: a missing file is refused at once
    from rapins_grav.gravity.maps import read_map

    return read_map(args.map, variable=args.variable, units=args.grid_units)


def cmd_info(args) -> int:
    import numpy as np

    from rapins_grav.ins.earth import radii

    ds = _read(args)
    dg = ds["dg"]
    lat = dg["lat"].values
    lon = dg["lon"].values
    dlat = (lat[-1] - lat[0]) / (lat.size - 1)
    dlon = (lon[-1] - lon[0]) / (lon.size - 1)
    lat0 = math.radians(0.5 * (lat[0] + lat[-1]))
    r_m, r_n = radii(lat0)
    v = dg.values
    fin = np.isfinite(v)
    out = [f"file        {args.map}",
           f"variable    {ds.attrs.get('source_variable', 'dg')} (mGal)",
           f"size        {lat.size} lat x {lon.size} lon nodes ({ds.attrs.get('registration', 'gridline')} "
           f"registration)",
           f"extent      lat {lat[0]:.6f} .. {lat[-1]:.6f} deg, lon {lon[0]:.6f} .. {lon[-1]:.6f} deg",
           f"spacing     {dlat * 60:.6g}' lat x {dlon * 60:.6g}' lon = {math.radians(dlat) * r_m / 1e3:.4g} km x "
           f"{math.radians(dlon) * r_n * math.cos(lat0) / 1e3:.4g} km at {math.degrees(lat0):.3f} deg"]
    if fin.any():
        w = v[fin]
        out.append(f"statistics  min {w.min():.3f}, max {w.max():.3f}, mean {w.mean():.3f}, std {w.std():.3f} mGal; "
                   f"{int((~fin).sum())} NaN of {v.size}")
    else:
        out.append(f"statistics  all {v.size} values are NaN")
    skip = {"source_file", "source_variable", "registration", "units", "long_name", "standard_name"}
    for k, val in ds.attrs.items():
        if k not in skip:
            out.append(f"attr        {k} = {val}")
    print("\n".join(out))
    return 0


def cmd_information(args) -> int:
    import numpy as np

    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    scenario = parse_scenario(load_scenario(args.scenario)) if args.scenario else None
    out = Path(args.out)
    if out.suffix.lower() == ".png":
        raise InputError("expected a NetCDF name for --out (the figure goes next to it with --png)", key="--out")
    check_output_file(out, "--out")
    for path in args.maps:
        check_readable(path, "map NetCDF")
    from rapins_grav.mission.information import check_speed, information_dataset, read_map_file   # heavy: after
    from rapins_grav.mission.information_figures import information_figure                          # the checks

    check_speed(args.speed_m_s)
    items = []
    for path in args.maps:
        ds = read_map_file(path)
        items.append((Path(path).stem, information_dataset(ds, speed_m_s=args.speed_m_s, scenario=scenario,
                                                           window_km=args.window_km, map_name=path)))
    enc = lambda d: {v: {"zlib": True, "complevel": 1, "dtype": "float32"} for v in d.data_vars}
    if len(items) == 1:
        atomic_write(out, lambda tmp: items[0][1].to_netcdf(tmp, engine="netcdf4", encoding=enc(items[0][1])))
    else:
        names = _unique([n for n, _ in items])

        def write(tmp):
            for k, (name, d) in enumerate(zip(names, (d for _, d in items))):
                d.to_netcdf(tmp, mode="w" if k == 0 else "a", group=name, engine="netcdf4", encoding=enc(d))
        atomic_write(out, write)
    print(f"wrote {out}" + (f" (groups {', '.join(_unique([n for n, _ in items]))})" if len(items) > 1 else ""))
    for name, d in items:
        tr = d["info_trace"].values
        print(f"  {name}: information per km of track median {np.nanmedian(tr):.3g} m^-2 (10-90 % "
              f"{np.nanpercentile(tr, 10):.3g}..{np.nanpercentile(tr, 90):.3g}); white noise "
              f"{d.attrs['white_sigma_mgal']:.2f} mGal per {d.attrs['measurement_interval_s']:g} s, map error "
              f"{d.attrs['map_error_sigma_mgal']:.2f} mGal ({d.attrs['map_error_model']})")
    if args.png:
        png = out.with_suffix(".png")
        information_figure(items, png)
        print(f"wrote {png}")
    return 0


def _unique(names):
    seen, out = {}, []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


def _read_points(path: str):
    import numpy as np

    text = read_text(path, "CSV with columns lat, lon (degrees)")
    lines = text.splitlines()
    rows = list(csv.reader(line for line in lines if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise InputError("is empty, expected a CSV header with columns lat, lon (degrees)", file=path)
    header = [h.strip().lower() for h in rows[0]]
    names = {"lat": ("lat", "lat_deg", "latitude"), "lon": ("lon", "lon_deg", "longitude", "long")}
    idx = {}
    for key, aliases in names.items():
        hit = [i for i, h in enumerate(header) if h in aliases]
        if not hit:
            raise InputError(f"has no '{key}' column in its header {rows[0]}", file=path, key=key)
        idx[key] = hit[0]
    lat, lon = [], []
    for n, row in enumerate(rows[1:], start=2):
        try:
            lat.append(float(row[idx["lat"]]))
            lon.append(float(row[idx["lon"]]))
        except (ValueError, IndexError):
            raise InputError(f"line {n} has no numeric lat, lon: {row}", file=path) from None
        if not (math.isfinite(lat[-1]) and math.isfinite(lon[-1])):
            raise InputError(f"line {n} has a non-finite lat, lon: {row}", file=path)
    return np.asarray(lat), np.asarray(lon)


def cmd_sample(args) -> int:
    import numpy as np

    check_readable(args.map, "gravity grid (NetCDF)")
    lat, lon = _read_points(args.points)     # the text checks before the grid's imports
    from rapins_grav.gravity.interp import MapSampler

    ds = _read(args)
    s = MapSampler.from_dataarray(ds["dg"], name=args.map)
    res = s.sample(np.radians(lat), np.radians(lon), outside=args.outside)
    buf = io.StringIO()
    table = np.column_stack([lat, lon, res.value, res.d_dnorth_per_km, res.d_deast_per_km])
    np.savetxt(buf, table, delimiter=",", fmt=["%.8f", "%.8f", "%.6f", "%.6f", "%.6f"],
               header="lat,lon,dg_mgal,ddg_dnorth_mgal_per_km,ddg_deast_mgal_per_km", comments="")
    sys.stdout.write(buf.getvalue())
    return 0
