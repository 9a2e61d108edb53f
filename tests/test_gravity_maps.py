"""Map products (filter, sampling, map error, error budget), NetCDF I/O, the resolution study and the `map` CLI."""

import argparse
import math
import os

import numpy as np
import pytest
import xarray as xr

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.cli.map import add_map_commands
from rapins_grav.gravity.grids import write_gmt_grid
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.gravity.maps import (lowpass, lowpass_margin_deg, make_map, read_map,
                                      resolution_error_curve, write_map)


def rough_truth(lat0=20.0, lon0=130.0, size_deg=1.0, spacing_m=250.0, sigma=30.0, corr_km=10.0, seed=3):
    """A rough synthetic anomaly: white noise shaped to an exponential-covariance spectrum (PSD ~ (1+(kL)^2)^-1.5
    in 2-D, i.e. C(r) = sigma^2 exp(-r/L)), which keeps power at short wavelengths like a real rough sea floor."""
    dlat = spacing_m / 111e3
    lat = lat0 + np.arange(int(size_deg / dlat) + 1) * dlat
    dlon = dlat / math.cos(math.radians(lat0 + size_deg / 2))
    lon = lon0 + np.arange(int(size_deg / dlon) + 1) * dlon
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((lat.size, lon.size))
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(lat.size, spacing_m), np.fft.fftfreq(lon.size, spacing_m),
                              indexing="ij")) * 2 * np.pi
    f = np.fft.ifft2(np.fft.fft2(w) * (1 + (k * corr_km * 1e3) ** 2) ** -0.75).real
    f *= sigma / f.std()
    return xr.Dataset({"dg": (("lat", "lon"), f, {"units": "mGal"})}, coords={"lat": lat, "lon": lon},
                      attrs={"area": "test_rough", "field_kind": "spectral", "seed": seed})


@pytest.fixture(scope="module")
def truth():
    return rough_truth()


def test_resolution_error_grows_monotonically(truth):
    res = [0.25, 0.5, 1.0, 2.0, 5.0]
    t = np.linspace(0, 1, 3000)     # a diagonal track with a bend, inside every product's coverage
    lat = 20.2 + 0.6 * t
    lon = 130.2 + 0.6 * t ** 1.5
    rms = resolution_error_curve(truth, res, lat, lon)
    print("resolution error curve (arcmin -> mGal):", dict(zip(res, np.round(rms, 3))))
    assert np.all(np.diff(rms) > 0)
    assert rms[-1] > 4 * rms[0]
    assert rms[-1] < float(truth.dg.std())     # a 5' map still explains most of a 10 km-correlated field


def test_lowpass_has_half_power_at_twice_the_spacing():
    # truth: cosines in latitude; the map filter must pass 1/sqrt(2) in amplitude at wavelength 2 x spacing
    lat = 20.0 + np.arange(900) * (250.0 / 111e3)
    lon = np.linspace(130.0, 130.1, 8)
    res = 1.0
    out = []
    for wavelength_arcmin in (2 * res, 20 * res):
        v = np.cos(2 * np.pi * (lat - 20.0) * 60 / wavelength_arcmin)[:, None] * np.ones(lon.size)
        da = xr.DataArray(v, dims=("lat", "lon"), coords={"lat": lat, "lon": lon})
        f = lowpass(da, res).values[300:600, 4]
        out.append(np.sqrt(2 * np.mean(f**2)))
    assert out[0] == pytest.approx(1 / math.sqrt(2), abs=0.02)
    assert out[1] > 0.99


def test_map_geometry_and_attributes(truth):
    m = make_map(truth, resolution_arcmin=0.5, map_error_mgal=1.5, map_error_corr_km=7.0, seed=11)
    lat, lon = m["lat"].values, m["lon"].values
    step = 0.5 / 60
    assert np.allclose(np.diff(lat), step) and np.allclose(np.diff(lon), step)
    assert np.allclose(lat / step, np.round(lat / step), atol=1e-6)      # nodes at multiples of the spacing
    m_lat, m_lon = lowpass_margin_deg(truth, 0.5)
    assert lat[0] >= truth.lat.values[0] + m_lat and lat[-1] <= truth.lat.values[-1] - m_lat
    assert lon[0] >= truth.lon.values[0] + m_lon and lon[-1] <= truth.lon.values[-1] - m_lon
    assert m["dg"].attrs["units"] == "mGal" and m["lat"].attrs["units"] == "degrees_north"
    a = m.attrs
    assert (a["resolution_arcmin"], a["map_error_mgal"], a["map_error_corr_km"], a["map_seed"]) == (0.5, 1.5, 7.0, 11)
    assert a["provenance_area"] == "test_rough" and a["provenance_field_seed"] == 3
    assert "Gaussian low-pass" in a["provenance_filter"] and "map_seed=11" in a["provenance"]
    assert 0 < a["interp_error_mgal"] < 10 and a["omission_error_mgal"] > 0
    with pytest.raises(InputError, match="resolution_arcmin"):
        make_map(truth, resolution_arcmin=0.05)
    with pytest.raises(InputError, match="resolution_arcmin"):
        make_map(truth, resolution_arcmin=12.0)
    with pytest.raises(InputError, match="too small"):
        make_map(truth, resolution_arcmin=10.0)     # 1 deg area: fewer than 4 x 4 nodes inside the margin


def test_map_error_field_statistics():
    lat = np.linspace(10.0, 12.0, 241)
    lon = np.linspace(140.0, 142.0, 241)
    zero = xr.Dataset({"dg": (("lat", "lon"), np.zeros((lat.size, lon.size)))}, coords={"lat": lat, "lon": lon})
    sigma, corr_km = 3.0, 5.0
    m = make_map(zero, resolution_arcmin=0.5, map_error_mgal=sigma, map_error_corr_km=corr_km, seed=5)
    e = m["dg"].values
    assert e.std() == pytest.approx(sigma, rel=0.06)
    assert abs(e.mean()) < 0.15 * sigma
    # correlation along latitude at lag k nodes: exp(-(r/L)^2)
    r_m, _ = radii(math.radians(11.0))
    dy = math.radians(0.5 / 60) * r_m
    for k in (3, 5, 8):
        rho = np.mean(e[k:] * e[:-k]) / np.mean(e * e)
        assert rho == pytest.approx(math.exp(-((k * dy) / (corr_km * 1e3)) ** 2), abs=0.06)
    again = make_map(zero, resolution_arcmin=0.5, map_error_mgal=sigma, map_error_corr_km=corr_km, seed=5)
    other = make_map(zero, resolution_arcmin=0.5, map_error_mgal=sigma, map_error_corr_km=corr_km, seed=6)
    assert np.array_equal(again["dg"].values, e) and not np.allclose(other["dg"].values, e)


def test_interp_error_attribute_matches_independent_measurement(truth):
    rng = np.random.default_rng(99)
    prev = 0.0
    for res in (0.5, 2.0):
        m = make_map(truth, resolution_arcmin=res)
        smooth = lowpass(truth["dg"], res)
        la = rng.uniform(m.lat.values[0], m.lat.values[-1], 20000)
        lo = rng.uniform(m.lon.values[0], m.lon.values[-1], 20000)
        got = MapSampler.from_dataarray(m["dg"]).sample(np.radians(la), np.radians(lo))[0]
        ref = MapSampler.from_dataarray(smooth).sample(np.radians(la), np.radians(lo))[0]
        rms = float(np.sqrt(np.mean((got - ref) ** 2)))
        assert m.attrs["interp_error_mgal"] == pytest.approx(rms, rel=0.25)
        assert m.attrs["interp_error_mgal"] > prev
        prev = m.attrs["interp_error_mgal"]


def test_write_read_roundtrip_atomic_and_real_grid_as_map(truth, tmp_path):
    m = make_map(truth, resolution_arcmin=1.0, map_error_mgal=2.0, seed=1)
    p = tmp_path / "sub" / "map.nc"
    write_map(m, p)
    assert sorted(os.listdir(p.parent)) == ["map.nc"]           # no temporary file left behind
    back = read_map(p)
    assert np.max(np.abs(back["dg"].values - m["dg"].values)) < 1e-4
    assert back.attrs["resolution_arcmin"] == 1.0 and back.attrs["interp_error_mgal"] == m.attrs["interp_error_mgal"]
    # a truth file with dg, xi, eta reads as a map (dg is chosen)
    t3 = truth.assign(xi=truth.dg * 0.1, eta=truth.dg * 0.2)
    t3["xi"].attrs["units"] = t3["eta"].attrs["units"] = "arcsec"
    write_map(t3, tmp_path / "truth.nc")
    assert np.max(np.abs(read_map(tmp_path / "truth.nc")["dg"].values - truth.dg.values)) < 1e-4
    # a packed, pixel-registered, north-down GMT grid in 0..360 is a map too
    write_gmt_grid(m["dg"], tmp_path / "gmt.nc", registration="pixel", y_decreasing=True, packed=True, lon360=True)
    g = read_map(tmp_path / "gmt.nc")
    assert np.max(np.abs(g["dg"].values - m["dg"].values)) < 2e-3


# --- CLI ----------------------------------------------------------------------------------------------------------

def run_cli(argv):
    parser = argparse.ArgumentParser(prog="rapins-grav")
    sub = parser.add_subparsers(dest="command")
    add_map_commands(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def quad(la, lo):
    return 5.0 + 20.0 * (la - 20.5) - 12.0 * (lo - 130.5) + 30.0 * (la - 20.5) * (lo - 130.5)


@pytest.fixture()
def quad_map(tmp_path):
    lat = np.arange(20.0, 21.0 + 1e-9, 1 / 60)
    lon = np.arange(130.0, 131.0 + 1e-9, 1 / 60)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ds = xr.Dataset({"dg": (("lat", "lon"), quad(la, lo), {"units": "mGal"})}, coords={"lat": lat, "lon": lon},
                    attrs={"resolution_arcmin": 1.0})
    p = tmp_path / "quad.nc"
    write_map(ds, p)
    return p


def test_cli_sample_columns_and_known_value(quad_map, tmp_path, capsys):
    pts = tmp_path / "pts.csv"
    pts.write_text("lat,lon\n20.5,130.5\n20.7,130.2\n20.3,-229.1\n")   # last one in the other longitude convention
    assert run_cli(["map", "sample", str(quad_map), "--points", str(pts)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "lat,lon,dg_mgal,ddg_dnorth_mgal_per_km,ddg_deast_mgal_per_km"
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    assert rows.shape == (3, 5)
    la = np.array([20.5, 20.7, 20.3])
    lo = np.array([130.5, 130.2, 130.9])
    assert np.allclose(rows[:, 2], quad(la, lo), atol=2e-4)       # float32 storage of the nodes
    assert rows[0, 2] == pytest.approx(5.0, abs=1e-4)
    r_m, r_n = radii(np.radians(la))
    dn = (20.0 + 30.0 * (lo - 130.5)) / (math.radians(1) * r_m) * 1e3   # mGal/km
    de = (-12.0 + 30.0 * (la - 20.5)) / (math.radians(1) * r_n * np.cos(np.radians(la))) * 1e3
    assert np.allclose(rows[:, 3], dn, atol=1e-4) and np.allclose(rows[:, 4], de, atol=1e-4)
    bad = tmp_path / "bad.csv"
    bad.write_text("lat,lon\n20.5,130.5\n25.0,130.5\n")
    with pytest.raises(InputError, match=r"lat 25\.000000 deg, lon 130\.500000 deg.*outside"):
        run_cli(["map", "sample", str(quad_map), "--points", str(bad)])
    assert run_cli(["map", "sample", str(quad_map), "--points", str(bad), "--outside", "flag"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[2].split(",")[2] == "nan"
    nocol = tmp_path / "nocol.csv"
    nocol.write_text("y,x\n1,2\n")
    with pytest.raises(InputError, match="nocol.csv.*'lat'"):
        run_cli(["map", "sample", str(quad_map), "--points", str(nocol)])


def test_cli_info_prints_extent_spacing_statistics(quad_map, capsys):
    assert run_cli(["map", "info", str(quad_map)]) == 0
    out = capsys.readouterr().out
    assert "61 lat x 61 lon" in out and "lat 20.000000 .. 21.000000" in out and "spacing     1' lat x 1' lon" in out
    v = quad(*np.meshgrid(np.arange(20.0, 21.0 + 1e-9, 1 / 60), np.arange(130.0, 131.0 + 1e-9, 1 / 60)))
    assert f"max {v.max():.3f}" in out and "resolution_arcmin = 1.0" in out
    with pytest.raises(InputError, match="missing.nc"):
        run_cli(["map", "info", "missing.nc"])


def test_cli_show_writes_png_with_track(quad_map, tmp_path):
    n = 200
    t = np.linspace(0, 1, n)
    res = xr.Dataset({"lat_true": ("time", 20.2 + 0.6 * t, {"units": "degrees_north"}),
                      "lon_true": ("time", 130.2 + 0.5 * t, {"units": "degrees_east"}),
                      "lat_ins": ("time", np.radians(20.2 + 0.62 * t), {"units": "rad"}),
                      "lon_ins": ("time", np.radians(130.2 + 0.55 * t), {"units": "rad"})},
                     coords={"time": ("time", t * 3600, {"units": "s"})})
    rp = tmp_path / "result.nc"
    res.to_netcdf(rp)
    png = tmp_path / "map.png"
    assert run_cli(["map", "show", str(quad_map), "--track", str(rp), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert [f for f in os.listdir(tmp_path) if f.startswith(".")] == []
    with pytest.raises(InputError, match="lat_true"):
        xr.Dataset({"x": ("t", [1.0])}).to_netcdf(tmp_path / "empty.nc")
        run_cli(["map", "show", str(quad_map), "--track", str(tmp_path / "empty.nc"), "--out", str(png)])


def test_cli_make_uses_map_table_defaults(tmp_path, capsys):
    pytest.importorskip("rapins_grav.gravity.field")
    spec = tmp_path / "tiny.toml"
    spec.write_text(
        'name = "tiny"\nlat_min_deg = 20.0\nlat_max_deg = 20.5\nlon_min_deg = 130.0\nlon_max_deg = 130.5\n'
        'truth_spacing_m = 250.0\nseed = 7\n[field]\nkind = "spectral"\nsigma_mgal = 30.0\n'
        'correlation_length_km = 10.0\n[map]\nmap_error_mgal = 2.0\nmap_error_corr_km = 8.0\nseed = 4\n')
    out, tr = tmp_path / "m.nc", tmp_path / "t.nc"
    assert run_cli(["map", "make", str(spec), "--resolution-arcmin", "1", "--out", str(out),
                    "--truth-out", str(tr)]) == 0
    m = read_map(out)
    assert (m.attrs["map_error_mgal"], m.attrs["map_error_corr_km"], m.attrs["map_seed"]) == (2.0, 8.0, 4)
    assert m.attrs["provenance_area"] == "tiny" and m.attrs["provenance_field_seed"] == 7
    truth = xr.open_dataset(tr)
    assert {"dg", "xi", "eta"} <= set(truth.data_vars)
    # the map minus the truth at the map's nodes: about the map error plus the omitted short wavelengths
    s = MapSampler.from_dataarray(truth["dg"].load())
    la, lo = np.meshgrid(np.radians(m.lat.values), np.radians(m.lon.values), indexing="ij")
    d = m["dg"].values - s.sample(la, lo)[0]
    expect = math.hypot(2.0, m.attrs["omission_error_mgal"])
    assert 0.5 * expect < d.std() < 1.6 * expect
    truth.close()
    assert run_cli(["map", "make", str(spec), "--resolution-arcmin", "1", "--out", str(out),
                    "--map-error-mgal", "0"]) == 0
    assert read_map(out).attrs["map_error_mgal"] == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text('lat_min_deg = 20.0\n[map]\nresolution = 1.0\n')
    with pytest.raises(InputError, match=r"bad.toml.*map.resolution"):
        run_cli(["map", "make", str(bad), "--out", str(out)])
