"""WGS84 Earth model: radii, normal gravity against boule, Schuler and Foucault periods, Eotvos, gravity vector."""

import math
import warnings

import boule
import numpy as np
import pytest

from rapins_grav.ins import earth
from rapins_grav.units import DEG, MGAL

A = 6378137.0
F = 1.0 / 298.257223563
B = A * (1.0 - F)                 # semi-minor axis 6356752.3142 m


def test_radii_closed_form():
    """Equator: R_N = a, R_M = a (1 - e^2) = b^2 / a; poles: R_M = R_N = a^2 / b (= 6399593.6259 m)."""
    r_m, r_n = earth.radii(0.0)
    assert r_n == pytest.approx(A, abs=1e-6)
    assert r_m == pytest.approx(B * B / A, abs=1e-6)
    assert r_m == pytest.approx(6335439.327, abs=1e-3)
    r_m, r_n = earth.radii(math.pi / 2)
    assert r_m == pytest.approx(A * A / B, abs=1e-6)
    assert r_n == pytest.approx(6399593.626, abs=1e-3)
    # general latitude: the textbook forms a / W and a (1 - e^2) / W^3 with W = sqrt(1 - e^2 sin^2)
    lat = np.radians(np.linspace(-89.0, 89.0, 37))
    e2 = F * (2 - F)
    w = np.sqrt(1 - e2 * np.sin(lat) ** 2)
    r_m, r_n = earth.radii(lat)
    np.testing.assert_allclose(r_n, A / w, rtol=1e-14)
    np.testing.assert_allclose(r_m, A * (1 - e2) / w**3, rtol=1e-14)
    assert earth.mean_radius(np.radians(30.0)) == pytest.approx(math.sqrt(np.prod(earth.radii(np.radians(30.0)))))


def test_normal_gravity_boule():
    """Somigliana normal gravity: 978032.53 mGal at the equator and 983218.49 mGal at the poles (boule, WGS84)."""
    assert earth.normal_gravity_ellipsoid(0.0) / MGAL == pytest.approx(978032.53, abs=0.005)
    assert earth.normal_gravity_ellipsoid(math.pi / 2) / MGAL == pytest.approx(983218.49, abs=0.005)
    lat_deg = np.linspace(-90.0, 90.0, 91)
    ref = boule.WGS84.normal_gravity((np.zeros_like(lat_deg), lat_deg, np.zeros_like(lat_deg)),
                                     coordinate_system="geodetic", si_units=True)
    np.testing.assert_allclose(earth.normal_gravity_ellipsoid(np.radians(lat_deg)), ref, rtol=0, atol=1e-9)
    # above the ellipsoid: boule's exact formula (1000 m: about 308.6 mGal less)
    g_up = earth.normal_gravity(np.radians(lat_deg), np.full(lat_deg.size, 1000.0))
    ref_up = boule.WGS84.normal_gravity((np.zeros_like(lat_deg), lat_deg, np.full(lat_deg.size, 1000.0)),
                                        coordinate_system="geodetic", si_units=True)
    np.testing.assert_allclose(g_up, ref_up, rtol=0, atol=1e-9)
    assert np.all(np.abs((earth.normal_gravity_ellipsoid(np.radians(lat_deg)) - g_up) / MGAL / 1000 - 0.3086) < 0.001)


def test_normal_gravity_below_sea_surface():
    """At depth d inside sea water, gamma_0 + (0.3086 - 4 pi G rho_w) d: 0.2223 mGal/m for rho_w = 1030 kg/m^3,
    with no warning (boule warns below the ellipsoid)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = earth.normal_gravity(np.radians(30.0), -100.0)
    g0 = earth.normal_gravity_ellipsoid(np.radians(30.0))
    assert (g - g0) / MGAL / 100.0 == pytest.approx(0.3086 - 4 * math.pi * 6.67430e-11 * 1030.0 / MGAL, abs=1e-6)
    assert (g - g0) / MGAL / 100.0 == pytest.approx(0.2223, abs=1e-4)


def test_schuler_period_from_model_radius_and_gravity():
    """earth.schuler_period equals 2 pi sqrt(R/g) with R = sqrt(R_M R_N) and g = boule's normal gravity, computed
    here independently; the value is near the textbook 84.4 min for every latitude (R and g vary by < 1 %)."""
    e2 = F * (2 - F)
    for lat_deg in (0.0, 30.0, 45.0, 61.0, 80.0):
        lat = math.radians(lat_deg)
        w = math.sqrt(1 - e2 * math.sin(lat) ** 2)
        r = math.sqrt(A / w * A * (1 - e2) / w**3)
        g = float(boule.WGS84.normal_gravity((0.0, lat_deg, 0.0), coordinate_system="geodetic", si_units=True))
        expected = 2 * math.pi * math.sqrt(r / g)
        assert earth.schuler_period(lat) == pytest.approx(expected, rel=1e-10)
        assert earth.schuler_period(lat) / 60 == pytest.approx(84.4, abs=0.5)
    # depth lowers R (h < 0; g is the surface value): 100 m below the surface scales the period by sqrt((R-100)/R)
    lat = math.radians(30.0)
    r = earth.mean_radius(lat)
    assert earth.schuler_period(lat, -100.0) / earth.schuler_period(lat) == pytest.approx(
        math.sqrt((r - 100.0) / r), rel=1e-12)


def test_foucault_period():
    """2 pi / (Omega sin 30 deg) = 172328 s = 47.87 h (Omega = 7.292115e-5 rad/s)."""
    assert earth.foucault_period(math.radians(30.0)) == pytest.approx(2 * math.pi / (7.292115e-5 * 0.5), rel=1e-12)
    assert earth.foucault_period(math.radians(30.0)) / 3600 == pytest.approx(47.87, abs=0.01)
    assert earth.foucault_period(math.radians(-30.0)) == earth.foucault_period(math.radians(30.0))


def test_earth_rate_transport_rate_and_eotvos():
    """Transport + Earth rate (eq. 1) at rest equals Omega (0, cos, sin); Eotvos sensitivity 2 Omega cos(lat) per m/s
    east: 14.58 mGal per m/s, 7.503 mGal per knot at the equator."""
    lat = math.radians(30.0)
    w = earth.transport_and_earth_rate(lat, 0.0, 0.0)
    np.testing.assert_allclose(w, [0.0, earth.OMEGA_EARTH * math.cos(lat), earth.OMEGA_EARTH * 0.5], atol=1e-18)
    r_m, r_n = earth.radii(lat)
    w = earth.transport_and_earth_rate(lat, 10.0, 20.0)
    assert w[0] == pytest.approx(-20.0 / r_m)
    assert w[2] == pytest.approx(earth.OMEGA_EARTH * 0.5 + 10.0 * math.tan(lat) / r_n)
    de = (earth.eotvos(0.0, 1.0, 0.0) - earth.eotvos(0.0, 0.0, 0.0)) / MGAL
    assert de == pytest.approx(2 * earth.OMEGA_EARTH / MGAL + 1.0 / A / MGAL, rel=1e-12)
    assert 2 * earth.OMEGA_EARTH / MGAL == pytest.approx(14.584, abs=0.001)   # the Coriolis part
    assert 2 * earth.OMEGA_EARTH * 1852.0 / 3600.0 / MGAL == pytest.approx(7.503, abs=0.001)


def test_gravity_vector_sign_convention():
    """g_U = -(gamma + dg), g_N = -gamma xi, g_E = -gamma eta (geodetic convention)."""
    lat = 30 * DEG
    gamma = earth.normal_gravity_ellipsoid(lat)
    g_e, g_n, g_u = earth.gravity_vector_enu(lat, 0.0, dg=50 * MGAL, xi=1e-5, eta=-2e-5)
    assert g_u == pytest.approx(-(gamma + 50 * MGAL))
    assert g_n == pytest.approx(-gamma * 1e-5)
    assert g_e == pytest.approx(gamma * 2e-5)
