"""read_grid: every file convention reads back to the same values; units; bad files -> InputError naming the file."""

import numpy as np
import pytest
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.grids import read_grid, write_gmt_grid
from rapins_grav.gravity.interp import MapSampler


def base(lon0=-66.0, lon1=-60.0):
    """A smooth anomaly on 0.1 deg nodes west of Greenwich (so -180..180 and 0..360 differ), with one NaN node."""
    lat = np.round(np.arange(10.0, 14.0 + 1e-9, 0.1), 10)
    lon = np.round(np.arange(lon0, lon1 + 1e-9, 0.1), 10)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    v = 40.0 * np.sin(la * 1.3) * np.cos(lo * 0.9) + 3.0 * (la - 12.0) - 25.0
    v[5, 7] = np.nan
    return xr.DataArray(v, dims=("lat", "lon"), coords={"lat": lat, "lon": lon}, attrs={"units": "mGal"})


CONVENTIONS = [
    dict(),                                                    # GMT: y/x, gridline, y up, float
    dict(registration="pixel"),
    dict(y_decreasing=True),
    dict(packed=True),
    dict(lon360=True),
    dict(dims=("lat", "lon")),                                 # CF
    dict(dims=("lat", "lon"), y_decreasing=True, lon360=True, packed=True, registration="pixel"),
    dict(legacy=True),                                         # GMT's old 1-D format
    dict(legacy=True, registration="pixel"),
    dict(legacy=True, lon360=True),
]


@pytest.mark.parametrize("conv", CONVENTIONS, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()) or "gmt")
def test_each_convention_reads_back_the_same(tmp_path, conv):
    da = base()
    path = tmp_path / "g.nc"
    write_gmt_grid(da, path, **conv)
    got = read_grid(path)
    assert got.dims == ("lat", "lon") and got.attrs["units"] == "mGal"
    assert got.attrs["registration"] == conv.get("registration", "gridline")
    # same node positions (up to a whole turn in longitude) and values
    assert np.allclose(got["lat"].values, da["lat"].values, atol=1e-9)
    assert np.allclose(np.mod(got["lon"].values - da["lon"].values + 180, 360) - 180, 0, atol=1e-9)
    assert np.all(np.diff(got["lon"].values) > 0) and np.all(np.diff(got["lat"].values) > 0)
    tol = (np.nanmax(da.values) - np.nanmin(da.values)) / 65000 if conv.get("packed") else 1e-4  # packing / float32
    assert np.array_equal(np.isnan(got.values), np.isnan(da.values))
    assert np.nanmax(np.abs(got.values - da.values)) <= tol
    # the sampler gives the same values at test points whatever the longitude convention of the query
    ref = MapSampler.from_dataarray(da)
    s = MapSampler.from_dataarray(got)
    la = np.radians([10.55, 12.31, 13.9])
    lo_deg = np.array([-64.2, -61.03, -60.5])
    v_ref = ref.sample(la, np.radians(lo_deg))[0]
    for q in (lo_deg, lo_deg + 360.0):
        assert np.max(np.abs(s.sample(la, np.radians(q))[0] - v_ref)) <= 2 * tol


def test_dateline_grid_comes_back_continuous(tmp_path):
    da = base(175.0, 185.0)
    path = tmp_path / "dl.nc"
    write_gmt_grid(da, path)              # written in -180..180: 175 .. 180, -179.9 .. -175 in file order
    raw = xr.open_dataset(path)
    assert raw["x"].values.min() < 0 < raw["x"].values.max()
    raw.close()
    got = read_grid(path)
    assert np.allclose(got["lon"].values, da["lon"].values, atol=1e-9)
    assert np.nanmax(np.abs(got.values - da.values)) < 1e-4


@pytest.mark.parametrize("units,factor", [("m/s^2", 1e5), ("m s-2", 1e5), ("um/s^2", 0.1), ("gu", 0.1),
                                          ("milligal", 1.0), ("mgal", 1.0)])
def test_units_are_converted_to_mgal(tmp_path, units, factor):
    da = base()
    path = tmp_path / "u.nc"
    write_gmt_grid(da / factor, path, units=units)
    got = read_grid(path)
    assert np.nanmax(np.abs(got.values - da.values)) < 1e-4 * np.nanmax(np.abs(da.values))


def test_bad_units_and_missing_units(tmp_path):
    da = base()
    path = tmp_path / "k.nc"
    write_gmt_grid(da, path, units="K")
    with pytest.raises(InputError) as e:
        read_grid(path)
    assert "k.nc" in str(e.value) and "'z'" in str(e.value) and "'K'" in str(e.value)
    write_gmt_grid(da, path, units="")
    with pytest.raises(InputError, match="no units"):
        read_grid(path)
    assert np.nanmax(np.abs(read_grid(path, units="mGal").values - da.values)) < 1e-4


def test_bad_files_raise_one_sentence_naming_the_file(tmp_path):
    with pytest.raises(InputError, match="nothere.nc.*not found"):
        read_grid(tmp_path / "nothere.nc")
    txt = tmp_path / "notes.nc"
    txt.write_text("this is not a NetCDF file\n")
    with pytest.raises(InputError, match="notes.nc.*NetCDF"):
        read_grid(txt)
    nolat = tmp_path / "nolat.nc"
    xr.Dataset({"z": (("a", "b"), np.zeros((3, 3)), {"units": "mGal"})}).to_netcdf(nolat)
    with pytest.raises(InputError, match="nolat.nc.*latitude/longitude"):
        read_grid(nolat)
    two = tmp_path / "two.nc"
    d = base()
    xr.Dataset({"faa": d, "bouguer": d + 1}).to_netcdf(two)
    with pytest.raises(InputError, match="two.nc.*2 candidate"):
        read_grid(two)
    assert np.nanmax(np.abs(read_grid(two, variable="bouguer").values - (d.values + 1))) < 1e-9
    with pytest.raises(InputError, match="two.nc.*no variable 'dg'"):
        read_grid(two, variable="dg")
    proj = tmp_path / "proj.nc"
    xr.Dataset({"z": (("y", "x"), np.zeros((3, 3)), {"units": "mGal"})},
               coords={"y": ("y", [0.0, 1e3, 2e3], {"units": "m"}),
                       "x": ("x", [0.0, 1e3, 2e3], {"units": "m"})}).to_netcdf(proj)
    with pytest.raises(InputError, match="proj.nc.*metres"):
        read_grid(proj)
