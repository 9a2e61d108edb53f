"""True gravity fields and area presets: statistics, determinism, deflections, Parker vs prisms, timing, input errors."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest
import scipy.fft as sfft

from rapins_grav.ins.earth import normal_gravity_ellipsoid
from rapins_grav.errors import InputError
from rapins_grav.gravity.area import HALF_VALUE_X_MARKOV2, MAPS_DIR, area_from_dict, load_area
from rapins_grav.gravity.field import (
    _shaped_noise,
    _wavenumbers,
    deflections_from_anomaly,
    parker_gravity_hat,
    resolve_seamounts,
    synthesize_truth,
)
from rapins_grav.units import ARCSEC, DEG, MGAL

PRESETS = ["philippine_sea_rough", "abyssal_plain", "seamount_chain", "transit_rough_flat_rough"]


def _spectral_area(sigma=20.0, r_half_km=15.0, seed=1, spacing_m=1000.0, **field):
    """A ~300 km x 300 km spectral area around 30 N 135 E."""
    return area_from_dict({
        "lat_min_deg": 28.65, "lat_max_deg": 31.35, "lon_min_deg": 133.45, "lon_max_deg": 136.55,
        "truth_spacing_m": spacing_m, "seed": seed,
        "field": {"kind": "spectral", "sigma_mgal": sigma, "correlation_length_km": r_half_km, **field}})


def _empirical_covariance(f: np.ndarray, spacing_km: float, r_max_km: float):
    """Isotropic empirical covariance (mean removed), radially binned at one-spacing steps: (r_km, C(r))."""
    f = f - f.mean()
    ny, nx = f.shape
    shape = (2 * ny, 2 * nx)                    # zero-padded: linear (not circular) autocorrelation
    F = sfft.rfft2(f, s=shape)
    acf = sfft.irfft2(np.abs(F) ** 2, s=shape)
    ones = sfft.rfft2(np.ones_like(f), s=shape)
    cnt = sfft.irfft2(np.abs(ones) ** 2, s=shape)
    lag_y = np.fft.fftfreq(shape[0], 1.0 / shape[0])[:, None]
    lag_x = np.fft.fftfreq(shape[1], 1.0 / shape[1])[None, :]
    r = np.hypot(lag_y, lag_x) * spacing_km
    sel = (r <= r_max_km) & (cnt > 0.5)
    bins = np.round(r[sel] / spacing_km).astype(int)
    c_sum = np.bincount(bins, weights=acf[sel])
    n_sum = np.bincount(bins, weights=cnt[sel])
    return np.arange(c_sum.size) * spacing_km, c_sum / n_sum


def _half_value_distance(r, c):
    rho = c / c[0]
    i = int(np.argmax(rho < 0.5))
    return r[i - 1] + (rho[i - 1] - 0.5) / (rho[i - 1] - rho[i]) * (r[i] - r[i - 1])


def test_spectral_sigma_and_half_value_distance_match_request():
    """Markov-2 field: sample sigma and the half-value distance of the empirical covariance, mean of 6 seeds."""
    sigma, r_half = 20.0, 15.0
    sig, rh, c_at_l = [], [], []
    L = r_half / HALF_VALUE_X_MARKOV2
    for seed in range(6):
        ds = synthesize_truth(_spectral_area(sigma, r_half, seed=seed))
        f = ds.dg.values
        sig.append(f.std())
        r, c = _empirical_covariance(f, 1.0, 60.0)
        rh.append(_half_value_distance(r, c))
        c_at_l.append(np.interp(L, r, c / c[0]))
    print(f"\nsigma {np.mean(sig):.2f} mGal (req {sigma}), r_half {np.mean(rh):.2f} km (req {r_half}), "
          f"rho(L) {np.mean(c_at_l):.3f} (model {2 / math.e:.3f})")
    assert abs(np.mean(sig) / sigma - 1.0) < 0.10
    assert abs(np.mean(rh) / r_half - 1.0) < 0.10
    # the shape too: rho(L) = (1 + 1) e^-1 = 0.736 for the second-order Markov covariance
    assert abs(np.mean(c_at_l) - 2.0 / math.e) < 0.05


def test_power_law_model_sigma():
    """Power-law spectrum: the sample sigma matches the request (mean of 4 seeds) and the field is rougher at small
    scales than a Markov-2 field of the same sigma and roll-off (slope 3 < 5)."""
    sig = []
    grad_pl, grad_m2 = [], []
    for seed in range(4):
        a = area_from_dict({
            "lat_min_deg": 28.65, "lat_max_deg": 31.35, "lon_min_deg": 133.45, "lon_max_deg": 136.55,
            "truth_spacing_m": 1000.0, "seed": seed,
            "field": {"kind": "spectral", "model": "power_law", "sigma_mgal": 10.0, "spectral_slope": 3.0,
                      "rolloff_length_km": 15.0}})
        f = synthesize_truth(a).dg.values
        sig.append(f.std())
        grad_pl.append(np.std(np.diff(f, axis=1)))
        f2 = synthesize_truth(_spectral_area(10.0, 15.0 * HALF_VALUE_X_MARKOV2, seed=seed)).dg.values
        grad_m2.append(np.std(np.diff(f2, axis=1)))
    assert abs(np.mean(sig) / 10.0 - 1.0) < 0.10
    assert np.mean(grad_pl) > 1.5 * np.mean(grad_m2)


def test_deterministic_from_seed_and_seeds_differ():
    a = _spectral_area(seed=7, spacing_m=2000.0)
    d1, d2 = synthesize_truth(a), synthesize_truth(a)
    for v in ("dg", "xi", "eta"):
        np.testing.assert_array_equal(d1[v].values, d2[v].values)
    d3 = synthesize_truth(a, seed=8)
    corr = np.corrcoef(d1.dg.values.ravel(), d3.dg.values.ravel())[0, 1]
    assert abs(corr) < 0.2
    assert d3.attrs["seed"] == 8 and d1.attrs["seed"] == 7


def test_grid_layout_units_and_attrs(tmp_path):
    a = _spectral_area(spacing_m=2000.0)
    ds = synthesize_truth(a)
    lat, lon = ds.lat.values, ds.lon.values
    assert np.all(np.diff(lat) > 0) and np.all(np.diff(lon) > 0)
    assert lat[0] == a.lat_min_deg and lat[-1] >= a.lat_max_deg and lon[-1] >= a.lon_max_deg
    from rapins_grav.ins.earth import radii
    r_m, r_n = radii(30.0 * DEG)
    # equal spacing in metres at the central latitude
    assert np.diff(lat)[0] * DEG * r_m == pytest.approx(2000.0, rel=1e-9)
    assert np.diff(lon)[0] * DEG * r_n * math.cos(30.0 * DEG) == pytest.approx(2000.0, rel=1e-9)
    assert ds.dg.dims == ("lat", "lon")
    assert (ds.dg.attrs["units"], ds.xi.attrs["units"], ds.eta.attrs["units"]) == ("mGal", "arcsec", "arcsec")
    assert ds.attrs["field_kind"] == "spectral" and ds.attrs["field_sigma_mgal"] == 20.0
    assert abs(float(ds.dg.mean())) < 1e-9
    ds.to_netcdf(tmp_path / "t.nc")          # provenance attributes are netCDF-safe


def test_fft_deflections_match_harmonica_prisms():
    """xi, eta from the FFT of harmonica's g_z of a small prism seamount vs harmonica's analytic g_n, g_e.

    harmonica: g_z is the downward attraction (our dg), g_e / g_n the east / north attraction in mGal (towards the
    mass). Geodetic convention: g_N = -gamma xi, g_E = -gamma eta, so xi = -g_n / gamma, eta = -g_e / gamma.
    """
    hm = pytest.importorskip("harmonica")
    sp, n = 1000.0, 161
    x = (np.arange(n) - 80) * sp
    X, Y = np.meshgrid(x, x)
    xc = np.arange(-10, 11) * sp
    XC, YC = np.meshgrid(xc, xc)
    H = 1500.0 * np.exp(-((XC - 3000.0) ** 2 + (YC + 2000.0) ** 2) / 5000.0**2)   # off-centre, asymmetric grid
    m = H > 50.0
    prisms = np.column_stack([XC[m] - 500, XC[m] + 500, YC[m] - 500, YC[m] + 500,
                              np.full(m.sum(), -5000.0), -5000.0 + H[m]])
    dens = np.full(len(prisms), 1770.0)
    coords = (X.ravel(), Y.ravel(), np.zeros(X.size))
    gz, ge, gn = (hm.prism_gravity(coords, prisms, dens, field=f).reshape(X.shape) for f in ("g_z", "g_e", "g_n"))
    xi, eta = deflections_from_anomaly(gz, sp, 30.0)
    gamma = normal_gravity_ellipsoid(30.0 * DEG)
    xi_ref = -gn * MGAL / gamma / ARCSEC
    eta_ref = -ge * MGAL / gamma / ARCSEC
    inner = (slice(30, -30), slice(30, -30))
    for got, ref in ((xi, xi_ref), (eta, eta_ref)):
        g, r = got[inner], ref[inner]
        rel = np.sqrt(np.mean((g - r) ** 2)) / np.sqrt(np.mean(r**2))
        assert np.abs(r).max() > 1.0           # a real signal (arcsec)
        assert rel < 0.03


def test_parker_matches_harmonica_prism_sum():
    """Parker series (4 terms) vs harmonica's prism layer for a seamount on a rough floor; 1 term is worse."""
    hm = pytest.importorskip("harmonica")
    sp, n, depth, drho = 1000.0, 60, 5000.0, 1770.0
    x = (np.arange(n) - n / 2 + 0.5) * sp
    X, Y = np.meshgrid(x, x)
    h = 1500.0 * np.exp(-(X**2 + Y**2) / 6000.0**2)
    k, _, _ = _wavenumbers((n, n), sp)
    rng = np.random.default_rng(1)
    h += _shaped_noise(sfft.rfft2(rng.standard_normal((n, n))), k, 100.0, 4.0, 5000.0, (n, n), sp)
    layer = hm.prism_layer((x, x), surface=-depth + h, reference=np.full_like(h, -depth),
                           properties={"density": np.where(h >= 0, drho, -drho)})
    gz = layer.prism_layer.gravity((X, Y, np.zeros_like(X)), field="g_z")
    hp = np.zeros((2 * n, 2 * n))
    hp[:n, :n] = h                      # zero padding = no mass outside, as in the finite prism layer
    errs = {}
    for terms in (1, 4):
        dg = sfft.irfft2(parker_gravity_hat(hp, sp, depth, drho, terms), s=hp.shape)[:n, :n] / MGAL
        a, b = dg[10:-10, 10:-10], gz[10:-10, 10:-10]
        a, b = a - a.mean(), b - b.mean()
        errs[terms] = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))
    print(f"\nParker vs prisms relative RMS: 1 term {errs[1]:.4f}, 4 terms {errs[4]:.4f}")
    assert errs[4] < 0.02
    assert errs[1] > 3 * errs[4]


def test_seamount_deflection_signs():
    """North of a seamount the plumb line tilts south (towards the mass): xi > 0; east of it eta > 0."""
    a = area_from_dict({
        "lat_min_deg": 29.5, "lat_max_deg": 30.5, "lon_min_deg": 134.5, "lon_max_deg": 135.5,
        "truth_spacing_m": 1000.0, "seed": 3,
        "field": {"kind": "geological", "roughness_rms_m": 0.0,
                  "seamounts": [{"lat_deg": 30.0, "lon_deg": 135.0, "height_m": 2000.0, "radius_km": 8.0}]}})
    ds = synthesize_truth(a)
    at = {"north": (30.1, 135.0), "south": (29.9, 135.0), "east": (30.0, 135.1), "west": (30.0, 134.9)}
    v = {k: ds.sel(lat=la, lon=lo, method="nearest") for k, (la, lo) in at.items()}
    assert float(v["north"].xi) > 0.5 and float(v["south"].xi) < -0.5
    assert float(v["east"].eta) > 0.5 and float(v["west"].eta) < -0.5
    assert float(ds.dg.sel(lat=30.0, lon=135.0, method="nearest")) > 30.0


def test_seamount_chain_flank_gradients():
    """Every seamount of the seamount_chain preset has a maximum surface flank gradient of 3-7 mGal/km."""
    a = load_area("seamount_chain")
    a = replace(a, field={**a.field, "roughness_rms_m": 0.0})
    ds = synthesize_truth(a, spacing_m=500.0)
    sp_km = ds.attrs["spacing_m"] / 1000.0
    gy, gx = np.gradient(ds.dg.values, sp_km)
    grad = np.hypot(gy, gx)
    lat, lon = ds.lat.values, ds.lon.values
    maxima = []
    for s in resolve_seamounts(a):
        iy, ix = np.argmin(abs(lat - s["lat_deg"])), np.argmin(abs(lon - s["lon_deg"]))
        w = int(2.5 * s["radius_km"] / sp_km)
        maxima.append(grad[max(0, iy - w):iy + w, max(0, ix - w):ix + w].max())
    print("\nflank gradients (mGal/km):", " ".join(f"{g:.2f}" for g in maxima))
    assert len(maxima) == 10
    assert 3.0 <= min(maxima) and max(maxima) <= 7.0


def test_transit_zones_change_roughness_smoothly():
    ds = synthesize_truth(load_area("transit_rough_flat_rough"), spacing_m=1000.0)
    lon = ds.lon.values
    dg = ds.dg.values
    std = [dg[:, (lon > a) & (lon < b)].std() for a, b in ((135.0, 139.0), (140.0, 143.5), (144.5, 148.5))]
    print("\nzone sigmas (mGal):", " ".join(f"{s:.1f}" for s in std))
    assert std[0] > 15 and std[2] > 15 and 2.0 < std[1] < 6.5
    # no seam: the largest column-to-column jump near a boundary is no larger than inside the rough zone
    jump = np.abs(np.diff(dg, axis=1)).max(axis=0)
    near = (lon[1:] > 139.2) & (lon[1:] < 139.8)
    rough = (lon[1:] > 135.0) & (lon[1:] < 139.0)
    assert jump[near].max() <= jump[rough].max()


@pytest.mark.parametrize("name", PRESETS)
def test_presets_load_and_cover_the_scenarios(name):
    a = load_area(name)
    assert a.name == name and a.source.endswith(f"{name}.toml")
    assert a.lat_min_deg < 30.0 < a.lat_max_deg and a.lon_min_deg <= 134.5 and a.lon_max_deg >= 136.5
    km_ns = (a.lat_max_deg - a.lat_min_deg) * 111.0
    assert km_ns >= 150.0
    if name.startswith("transit"):
        km_ew = (a.lon_max_deg - 135.0) * 111.3 * math.cos(30.0 * DEG)
        assert km_ew >= 1300.0                     # 72 h at 5 m/s
    else:
        assert km_ns >= 300.0 and (a.lon_max_deg - a.lon_min_deg) * 96.4 >= 300.0


def _synthesis_time_s(area: str, spacing_m: float) -> float:
    t0 = time.perf_counter()
    synthesize_truth(load_area(area), spacing_m=spacing_m)
    return time.perf_counter() - t0


def test_timing_spectral_and_geological():
    t_spec = _synthesis_time_s("philippine_sea_rough", 250.0)
    t_geo = _synthesis_time_s("seamount_chain", 250.0)
    print(f"\nsynthesis 300 km x 300 km at 250 m: spectral {t_spec:.2f} s, geological {t_geo:.2f} s")
    assert t_spec < 15.0
    assert t_geo < 60.0


def _write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """lat_min_deg = 29.0
lat_max_deg = 31.0
lon_min_deg = 134.0
lon_max_deg = 136.0
seed = 1
"""


@pytest.mark.parametrize("text,key", [
    (GOOD + '[field]\nkind = "spectral"\nsigma_mgal = -3.0\ncorrelation_length_km = 10.0\n', "field.sigma_mgal"),
    (GOOD.replace("lat_max_deg = 31.0", "lat_max_deg = 28.0")
     + '[field]\nkind = "spectral"\nsigma_mgal = 3.0\ncorrelation_length_km = 10.0\n', "lat_max_deg"),
    (GOOD + '[field]\nkind = "spectral"\nsigmaa_mgal = 3.0\nsigma_mgal = 3.0\ncorrelation_length_km = 10.0\n',
     "field.sigmaa_mgal"),
    (GOOD.replace("seed = 1", 'seed = "one"')
     + '[field]\nkind = "spectral"\nsigma_mgal = 3.0\ncorrelation_length_km = 10.0\n', "seed"),
    (GOOD + '[field]\nkind = "fractal"\n', "field.kind"),
    (GOOD + '[field]\nkind = "spectral"\nsigma_mgal = 3.0\n', "field.correlation_length_km"),
    (GOOD, "field"),
    (GOOD + '[field]\nkind = "spectral"\ncorrelation_length_km = 10.0\n'
     '[[field.zones]]\nlon_max_deg = 135.0\nsigma_mgal = 30.0\n[[field.zones]]\nlon_max_deg = 134.5\n'
     'sigma_mgal = 3.0\n[[field.zones]]\nsigma_mgal = 30.0\n', "field.zones[1].lon_max_deg"),
    (GOOD + '[field]\nkind = "geological"\n[[field.seamounts]]\nlat_deg = 30.0\nlon_deg = 135.0\n'
     'height_m = 6000.0\nradius_km = 5.0\n', "field.seamounts[0].height_m"),
    (GOOD + '[field]\nkind = "geological"\nroughness_rms_m = 100\n[field.chain]\nfrom_lat_deg = 30.0\n', 
     "field.chain.from_lon_deg"),
])
def test_bad_area_toml_names_file_and_key(tmp_path, text, key):
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as ei:
        load_area(str(p))
    assert ei.value.file == str(p) and ei.value.key == key
    assert str(p) in str(ei.value) and key in str(ei.value)


def test_missing_preset_and_invalid_toml(tmp_path):
    with pytest.raises(InputError) as ei:
        load_area("no_such_area")
    assert "no_such_area.toml" in str(ei.value) and "philippine_sea_rough" in str(ei.value)
    p = _write(tmp_path, "lat_min_deg = = 3\n")
    with pytest.raises(InputError) as ei:
        load_area(str(p))
    assert ei.value.file == str(p)


def test_maps_dir_is_the_repo_maps_folder():
    assert (MAPS_DIR / "philippine_sea_rough.toml").is_file()
