"""Global gravity models (gravity.models): published EGM96 and EGM2008 values reproduced; the coefficient recovery
from gravitas' public output is exact; the synthesis agrees with gravitas' own accelerations, with an independent
geoid integral, with brahe's EGM2008 (a second path) and with the FFT deflections the project derives from a grid;
grids carry CF attributes and are cached. Degree 120 keeps these fast (the recovery is ~3 s once, then cached);
the NGA test points need degree 360 and are marked slow (the first recovery takes ~2 minutes on 2 cores)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity import models as M
from rapins_grav.gravity.progress import EtaProgress
from rapins_grav.gravity import model_grids as MG
from rapins_grav.gravity import model_recovery as MR
from rapins_grav.gravity import model_synthesis as MS
from rapins_grav.ins import earth
from rapins_grav.studies.real_field_report import gravitas_point_values, radial_integral_geoid

REGION = (20.0, 30.0, 128.0, 136.0)     # the Philippine Sea region of scenarios/real_egm96_philippine_sea.toml


@pytest.fixture(scope="module")
def egm96_120():
    return M.coefficients("egm96", 120)


@pytest.fixture(scope="module")
def egm2008_120():
    return M.coefficients("egm2008", 120)


def test_published_coefficients(egm96_120, egm2008_120):
    """EGM96 (Lemoine et al. 1998, coefficient file, fully normalized, a = 6378137 m) and EGM2008 (Pavlis et al.
    2012): the recovered and the read coefficients are the published ones to their 12 digits."""
    c = egm96_120
    for (n, m), (cv, sv) in {(2, 0): (-4.84165371736e-4, 0.0), (2, 1): (-1.86987635955e-10, 1.19528012031e-9),
                             (2, 2): (2.43914352398e-6, -1.40016683654e-6), (3, 0): (9.57254173792e-7, 0.0),
                             (3, 1): (2.02998882184e-6, 2.48513158716e-7)}.items():
        # round-off of the quadrature: ~1e-14 on C20 (3e-11 of it), < 1e-18 on the tiny C21, S21
        assert c.C[n, m] == pytest.approx(cv, rel=1e-10, abs=2e-17), (n, m)
        assert c.S[n, m] == pytest.approx(sv, rel=1e-10, abs=2e-17), (n, m)
    assert c.C[0, 0] == pytest.approx(1.0, abs=1e-12) and np.max(np.abs(c.C[1, :2])) < 1e-15
    assert c.gm_m3_s2 == pytest.approx(3.986004400e14, rel=1e-12)     # gravitas' GM (EGM96 itself: ...4415e14)
    b = egm2008_120
    assert b.C[2, 0] == pytest.approx(-4.84165143790815e-4, rel=1e-13)
    assert (b.gm_m3_s2, b.radius_m, b.max_degree) == (3.986004415e14, 6378136.3, 120)
    assert np.all(b.C[np.triu_indices(121, 1)] == 0.0)               # m > n never read (brahe returns garbage)


def test_recovery_truncates_exactly(egm96_120):
    """gravitas' nmax truncates degree and order: a degree-40 recovery is the degree-120 one cut at 40."""
    c40 = M.coefficients("egm96", 40, use_cache=False)
    assert np.max(np.abs(c40.C - egm96_120.C[:41, :41])) < 1e-13     # round-off (measured 8e-15 on C20)
    assert np.max(np.abs(c40.S - egm96_120.S[:41, :41])) < 1e-13


def test_recovery_in_worker_processes_is_the_same(monkeypatch):
    """The process pool (used above degree 150) gives the in-process result, bit for bit."""
    monkeypatch.setattr(MR, "INPROCESS_MAX_DEGREE", 0)
    pooled = M.coefficients("egm96", 20, workers=2, use_cache=False)
    monkeypatch.setattr(MR, "INPROCESS_MAX_DEGREE", 150)
    alone = M.coefficients("egm96", 20, workers=2, use_cache=False)
    assert np.array_equal(pooled.C, alone.C) and np.array_equal(pooled.S, alone.S)



@pytest.mark.parametrize("inprocess_max", [150, 0])
def test_recovery_reports_progress(monkeypatch, inprocess_max):
    """The recovery reports the rows it has done as they finish, in process and from the pool: never backwards,
    ending at all rows, in more than a few steps (a degree-360 recovery takes minutes: issue 16)."""
    monkeypatch.setattr(MR, "INPROCESS_MAX_DEGREE", inprocess_max)
    calls = []
    M.coefficients("egm96", 20, workers=2, use_cache=False, progress=lambda done, total: calls.append((done, total)))
    done = [d for d, _ in calls]
    assert {t for _, t in calls} == {21} and done[-1] == 21       # 21 Gauss-Legendre rows at degree 20
    assert all(b > a for a, b in zip(done, done[1:])) and len(done) >= 10



def test_synthesis_reports_progress_and_is_unchanged(egm96_120):
    """A grid synthesis reports its progress over chunks and degrees (never backwards, ending at 1), and the
    reporting changes no number."""
    calls = []
    lat, lon = np.linspace(20.0, 21.0, 7), np.linspace(130.0, 131.0, 5)
    with_bar = MS.synthesize(egm96_120, lat, lon, chunk_rows=3, progress=calls.append)
    plain = MS.synthesize(egm96_120, lat, lon, chunk_rows=3)
    assert calls[-1] == 1.0 and all(b >= a for a, b in zip(calls, calls[1:])) and len(calls) > 20
    assert all(np.array_equal(with_bar[k], plain[k]) for k in plain)


def test_recovery_progress_lines_carry_an_estimate():
    """Plain output (not a terminal): one line per 10 %, each with the rows done, the time spent and the time left;
    the percentages advance to 100."""
    import io
    import re

    out = io.StringIO()
    bar = MR.RecoveryProgress("egm96", 361, stream=out, tty=False)
    assert isinstance(bar, EtaProgress)
    for done in range(1, 362, 7):
        bar.update(done)
    bar.update(361)
    lines = out.getvalue().splitlines()
    assert 9 <= len(lines) <= 10 and "\r" not in out.getvalue()
    pct = [float(re.search(r"recovery\s+([0-9.]+) %", x).group(1)) for x in lines]
    assert pct == sorted(pct) and pct[-1] == 100.0
    assert all(re.search(r"\(\d+ of 361 latitude rows\), \d+ s spent, about \d+ s left", x) for x in lines)


def test_synthesis_matches_gravitas_accelerations(egm96_120):
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(REGION[0], REGION[1], 40), rng.uniform(REGION[2], REGION[3], 40)
    dg, xi, eta = gravitas_point_values(lat, lon, 0.0, 120)
    p = MS.synthesize_points(egm96_120, lat, lon, 0.0)
    assert np.std(p["disturbance"]) > 10.0                       # a real signal (~20 mGal)
    # |g| - gamma vs -dT/dh: they differ at second order (gamma xi^2 / 2, 4e-3 mGal here)
    assert np.max(np.abs(p["disturbance"] - dg)) < 0.01
    assert np.max(np.abs(p["xi"] - xi)) < 1e-3 and np.max(np.abs(p["eta"] - eta)) < 1e-3
    # grid and scattered points are one synthesis; 1 km up the field changes by its vertical gradient only
    g = MS.synthesize(egm96_120, lat[:3], lon[:3])
    assert np.allclose(np.diag(g["anomaly"]), p["anomaly"][:3], atol=1e-9)
    up = MS.synthesize_points(egm96_120, lat, lon, 1000.0)
    dg_up = gravitas_point_values(lat, lon, 1000.0, 120)[0]
    assert np.max(np.abs(up["disturbance"] - dg_up)) < 0.01
    assert 0.0 < np.max(np.abs(up["disturbance"] - p["disturbance"])) < 1.0


def test_geoid_matches_an_independent_radial_integral(egm96_120):
    """T(r0) = r0 int_0^1 (-dT/dr)(r0/s) s^-2 ds is a polynomial in s of degree N for a degree-N model: Gauss-Legendre
    with 64 nodes on gravitas' radial accelerations (minus the normal field's, Legendre polynomials from numpy) is
    exact. No coefficients, no recursion, no latitude derivative: an independent check of the synthesized geoid."""
    rng = np.random.default_rng(1)
    lat, lon = rng.uniform(-60, 60, 8), rng.uniform(0, 360, 8)
    p = MS.synthesize_points(egm96_120, lat, lon, 0.0)
    n_int = radial_integral_geoid(lat, lon, 120)
    assert np.std(p["geoid"]) > 5.0
    assert np.max(np.abs(n_int - p["geoid"])) < 1e-4              # metres (measured: 4e-8)


def test_egm96_and_egm2008_agree_at_degree_120(egm96_120, egm2008_120):
    """Two independent paths (gravitas EGM96 recovered from accelerations; brahe's EGM2008 coefficients) over the
    scenario region at 5': EGM96 and EGM2008 share most of their long wavelengths (measured: 0.89 mGal rms
    anomaly difference, 0.15 m geoid, 0.15" deflections, against a 20 mGal signal)."""
    lat = np.arange(REGION[0], REGION[1] + 1e-9, 5 / 60)
    lon = np.arange(REGION[2], REGION[3] + 1e-9, 5 / 60)
    a, b = MS.synthesize(egm96_120, lat, lon), MS.synthesize(egm2008_120, lat, lon)
    rms = {k: float(np.sqrt(np.mean((a[k] - b[k]) ** 2))) for k in ("anomaly", "geoid", "xi", "eta")}
    assert 0.5 < rms["anomaly"] < 1.5 and np.std(b["anomaly"]) > 15.0
    assert rms["geoid"] < 0.3 and rms["xi"] < 0.3 and rms["eta"] < 0.3


def test_egm2008_synthesis_matches_brahes_own_kernel(egm2008_120):
    """brahe's compute_spherical_harmonics (its own synthesis) against ours at a few points: the coefficients are
    read right (m <= n, normalization, GM and radius)."""
    import brahe

    g = brahe.GravityModel.from_model_type(brahe.GravityModelType.EGM2008_120)
    lat, lon = np.array([21.3, 25.0, 28.7]), np.array([129.1, 132.5, 135.9])
    dg = []
    for la, lo in zip(lat, lon):
        phi, lam = math.radians(la), math.radians(lo)
        rn = earth.A_WGS84 / math.sqrt(1 - earth.E2_WGS84 * math.sin(phi) ** 2)
        x = np.array([rn * math.cos(phi) * math.cos(lam), rn * math.cos(phi) * math.sin(lam),
                      rn * (1 - earth.E2_WGS84) * math.sin(phi)])
        acc = np.asarray(g.compute_spherical_harmonics(x, 120, 120)) + earth.OMEGA_EARTH ** 2 * np.array(
            [x[0], x[1], 0.0])
        dg.append((np.linalg.norm(acc) - earth.normal_gravity(phi, 0.0)) / 1e-5)
    p = MS.synthesize_points(egm2008_120, lat, lon, 0.0)
    assert np.max(np.abs(p["disturbance"] - np.array(dg))) < 0.01


def test_model_deflections_against_the_grids_fft_deflections(egm96_120):
    """The model's own deflections vs `deflections_of_grid` (planar FFT of the anomaly grid), inside the region:
    they agree to a few % once the regional mean and tilt are removed, which a regional grid's FFT cannot see
    (wavelengths longer than the grid; measured at degree 360: 0.14-0.16" of 3.7-4.1", and a 1.6-2.2" mean)."""
    from rapins_grav.gravity.real_environment import deflections_of_grid

    ds = MG.model_grid(M.GridRequest("egm96", REGION, 5.0, "anomaly", 120))
    xi, eta = deflections_of_grid(ds["dg"])
    sel = dict(lat=slice(REGION[0] + 1.5, REGION[1] - 1.5), lon=slice(REGION[2] + 1.5, REGION[3] - 1.5))
    for fft, name in ((xi, "xi"), (eta, "eta")):
        model = ds[name].interp(lat=fft.lat, lon=fft.lon).sel(**sel).values
        f = fft.sel(**sel).values
        la, lo = np.meshgrid(fft.sel(**sel).lat.values, fft.sel(**sel).lon.values, indexing="ij")
        a = np.column_stack([np.ones(la.size), la.ravel(), lo.ravel()])

        def detrend(v):
            return v.ravel() - a @ np.linalg.lstsq(a, v.ravel(), rcond=None)[0]

        d = detrend(f) - detrend(model)
        assert np.sqrt(np.mean(d ** 2)) < 0.1 * np.sqrt(np.mean(detrend(model) ** 2)), name
        assert np.corrcoef(f.ravel(), model.ravel())[0, 1] > 0.95, name


def test_model_grid_attributes_and_interpolation(egm96_120):
    ds = MG.model_grid(M.GridRequest("egm96", (24.0, 26.0, 130.0, 132.5), 10.0, "disturbance", 120))
    assert ds.sizes == {"lat": 13, "lon": 16} and set(ds.data_vars) == {"dg", "xi", "eta", "geoid"}
    a = ds.attrs
    assert a["Conventions"] == "CF-1.8" and a["model"] == "egm96" and a["max_degree"] == 120
    assert a["model_max_degree"] == 360 and a["quantity"] == "disturbance" and a["surface"] == "ellipsoid"
    assert "EGM96" in a["title"] and "gravitas" in a["source"] and a["tide_system"] == "tide-free"
    assert ds["dg"].attrs["units"] == "mGal" and ds["xi"].attrs["units"] == "arcsec"
    assert ds["geoid"].attrs["standard_name"] == "geoid_height_above_reference_ellipsoid"
    p = MS.synthesize_points(egm96_120, [25.0], [131.0], 0.0)
    assert float(ds["dg"].sel(lat=25.0, lon=131.0)) == pytest.approx(p["disturbance"][0], abs=1e-9)
    assert 0.0 < a["interp_error_mgal"] < 0.05       # degree 120 at 10' (measured at 360 and 2': 1.4e-4)
    anomaly = MG.model_grid(M.GridRequest("egm96", (24.0, 26.0, 130.0, 132.5), 10.0, "anomaly", 120))["dg"]
    # Dg - dg = (dgamma/dh / gamma) T ~ -0.3086 mGal/m x N
    n = ds["geoid"] - M.MODELS["egm96"].zero_degree_geoid_m
    assert np.allclose(anomaly - ds["dg"], -0.3086 * n, rtol=0.01, atol=0.01)


def test_cache_reuse_truncation_corruption_and_fallback(tmp_path, monkeypatch):
    monkeypatch.setenv("RAPINS_GRAV_CACHE_DIR", str(tmp_path / "cache"))
    c30 = M.coefficients("egm96", 30)
    files = sorted((tmp_path / "cache" / "coefficients").glob("*.npz"))
    assert [f.name for f in files] == [f"egm96-gravitas-{c30.provider_version}-n30.npz"]

    def boom(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(M, "_gravitas_coefficients", boom)
    assert np.array_equal(M.coefficients("egm96", 30).C, c30.C)              # read back, not recomputed
    files[0].write_bytes(b"not a npz")
    monkeypatch.undo()
    monkeypatch.setenv("RAPINS_GRAV_CACHE_DIR", str(tmp_path / "cache"))
    assert np.array_equal(M.coefficients("egm96", 30).C, c30.C)              # a broken file is remade
    # a grid is cached under its parameters, and found again
    req = M.GridRequest("egm96", (24.0, 25.0, 130.0, 131.0), 15.0, "anomaly", 30).resolved()
    p1 = MG.model_grid_path(req)
    assert p1.parent == tmp_path / "cache" / "grids" and MG.model_grid_path(req) == p1
    assert MG.model_grid_path(M.GridRequest("egm96", (24.0, 25.0, 130.0, 131.0), 15.0, "anomaly", 20).resolved()) != p1
    with xr.open_dataset(p1) as ds:
        assert ds.attrs["max_degree"] == 30 and ds.sizes == {"lat": 5, "lon": 5}
    # an unusable cache folder falls back to one in the temporary directory
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("RAPINS_GRAV_CACHE_DIR", str(tmp_path / "file" / "cache"))
    assert M.cache_dir().name.startswith("rapins-grav-cache-")


@pytest.mark.parametrize("call, key", [
    (lambda: M.model_info("egm2020"), "model"),
    (lambda: M.check_degree(M.MODELS["egm96"], 400), "max_degree"),
    (lambda: M.check_degree(M.MODELS["egm2008"], 121), "max_degree"),
    (lambda: M.check_region((85.0, 95.0, 0.0, 10.0)), "region"),
    (lambda: M.check_region((10.0, 20.0, 30.0, 20.0)), "region"),
    (lambda: M.grid_axes((10.0, 20.0, 30.0, 40.0), 0.01), "spacing_arcmin"),
])
def test_bad_requests_name_their_key(call, key):
    with pytest.raises(InputError) as e:
        call()
    assert e.value.key == key and str(e.value).count("\n") == 0


@pytest.mark.slow
def test_nga_egm96_test_points():
    """The six test points of NGA's EGM96 package (README / OUTINTPT.DAT: lat, lon, N in m), degree 360 with NGA's
    -0.53 m zero-degree term. NGA's values include their land correction (CORRCOEF, height anomaly -> geoid) and
    come from a 15' grid: the ocean and coastal points agree to millimetres, the two land points to decimetres
    (measured: +3, +32, +354 (Mongolia), +59 (Australia), +6, +1 mm)."""
    c = M.coefficients("egm96", 360)
    pts = np.array([(38.6281550, 269.7791550, -31.628), (-14.6212170, 305.0211140, -2.969),
                    (46.8743190, 102.4487290, -43.575), (-23.6174460, 133.8747120, 15.871),
                    (38.6254730, 359.9995000, 50.066), (-0.4667440, 0.0023000, 17.329)])
    d = MS.synthesize_points(c, pts[:, 0], pts[:, 1], 0.0)["geoid"] - pts[:, 2]
    assert np.all(np.abs(d[[0, 4, 5]]) < 0.01)          # St. Louis, the Spanish coast, the Gulf of Guinea
    assert abs(d[1]) < 0.05                              # central Brazil
    assert abs(d[2]) < 0.5 and abs(d[3]) < 0.1           # Mongolia, central Australia (land: CORRCOEF)
