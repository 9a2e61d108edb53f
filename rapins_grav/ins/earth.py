"""WGS84 Earth model: radii of curvature, Earth rate, normal gravity and the gravity vector.

Frames: local geodetic vertical (LGV) frame ENU (east, north, up), as in the seed paper.
Angles in radians, heights in metres above the ellipsoid (negative below: a submarine at depth d has h = -d).
"""

from __future__ import annotations

import math

import numpy as np

A_WGS84 = 6378137.0                       # semi-major axis, m
F_WGS84 = 1.0 / 298.257223563             # flattening
E2_WGS84 = F_WGS84 * (2.0 - F_WGS84)      # first eccentricity squared
OMEGA_EARTH = 7.292115e-5                 # Earth rotation rate, rad/s (WGS84)
GM_WGS84 = 3.986004418e14                 # m^3/s^2
# Normal gravity (Somigliana) constants of WGS84, m/s^2; boule's values (the tests check against boule).
GAMMA_EQUATOR = 9.7803253359
GAMMA_POLE = 9.8321849379
_K_SOMIGLIANA = (1.0 - F_WGS84) * GAMMA_POLE / GAMMA_EQUATOR - 1.0
# Free-air gradient of normal gravity near the ellipsoid, 1/s^2 (d gamma / dh = -2 gamma / a (1 + f + m - 2 f sin^2));
# 3.086e-6 s^-2 = 0.3086 mGal/m is the classical value used below the ellipsoid.
FREE_AIR_GRADIENT = 3.086e-6
# Inside the water column gravity *increases* with depth more slowly than the free-air value, because the water above
# attracts upward: d g / d depth = 0.3086 - 4 pi G rho_w = 0.3086 - 0.0863 = 0.2223 mGal/m for rho_w = 1030 kg/m^3
# (the "Bouguer-corrected" gradient, cf. Poisson's equation). Used for h < 0.
WATER_DENSITY = 1030.0
G_NEWTON = 6.67430e-11
UNDERWATER_GRADIENT = FREE_AIR_GRADIENT - 4.0 * math.pi * G_NEWTON * WATER_DENSITY


def radii(lat):
    """Meridian and prime-vertical radii of curvature of the WGS84 ellipsoid.

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude, rad.

    Returns
    -------
    r_m : float or ndarray
        Meridian radius R_M (R_phi in the seed paper), m.
    r_n : float or ndarray
        Prime-vertical radius R_N (R_lambda in the seed paper), m.
    """
    s2 = np.sin(lat) ** 2
    w = np.sqrt(1.0 - E2_WGS84 * s2)
    r_n = A_WGS84 / w
    r_m = A_WGS84 * (1.0 - E2_WGS84) / w**3
    return r_m, r_n


def mean_radius(lat):
    """Gaussian mean radius sqrt(R_M R_N): the R of the single-channel Schuler formulas.

    Parameters
    ----------
    lat : array_like
        Geodetic latitude of the point, rad.

    Returns
    -------
    float or ndarray
        Mean radius of curvature, m.
    """
    r_m, r_n = radii(lat)
    return np.sqrt(r_m * r_n)


def normal_gravity_ellipsoid(lat):
    """Somigliana normal gravity on the WGS84 ellipsoid.

    Closed form, numerically identical to boule.WGS84.normal_gravity at h = 0 (the tests compare the two); kept in
    closed form because the navigator calls it in its per-step loop.

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude on the ellipsoid, rad.

    Returns
    -------
    float or ndarray
        Normal gravity gamma_0 (the shape of `lat`), m/s^2.
    """
    s2 = np.sin(lat) ** 2
    return GAMMA_EQUATOR * (1.0 + _K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2_WGS84 * s2)


def normal_gravity(lat, h):
    """Normal gravity magnitude at a geodetic latitude and height, above or below the ellipsoid.

    Above the ellipsoid (h >= 0) this is boule's exact closed-form normal gravity. Below it (a submarine) boule warns
    and its formula is not meant for the inside of the masses, so depth is handled explicitly: gravity at depth
    d = -h inside sea water is gamma_0 + UNDERWATER_GRADIENT d (see the constant's comment).

    Parameters
    ----------
    lat : array_like
        Geodetic latitude, rad.
    h : array_like
        Height above the ellipsoid, m (negative below); broadcast with `lat`.

    Returns
    -------
    float or ndarray
        Normal gravity, m/s^2 (a float for scalar inputs).
    """
    lat = np.asarray(lat, dtype=float)
    h = np.asarray(h, dtype=float)
    lat_b, h_b = np.broadcast_arrays(lat, h)
    out = np.empty(lat_b.shape)
    above = h_b >= 0.0
    if np.any(above):
        import boule  # deferred, and only above the ellipsoid: its imports are slow and a submarine's
        #               gravity below it never needs them
        out[above] = boule.WGS84.normal_gravity(
            (np.zeros(np.count_nonzero(above)), np.degrees(lat_b[above]), h_b[above]),
            coordinate_system="geodetic",
            si_units=True,
        )
    below = ~above
    if np.any(below):
        out[below] = normal_gravity_ellipsoid(lat_b[below]) + UNDERWATER_GRADIENT * (-h_b[below])
    return out if out.ndim else float(out)


def gravity_vector_enu(lat, h, dg=0.0, xi=0.0, eta=0.0):
    """Gravity vector in the LGV (ENU) frame with the anomaly and the deflections of the vertical.

    Geodetic sign convention (Torge, Jekeli): g_N = -gamma xi, g_E = -gamma eta, g_U = -(gamma + dg). The paper's
    eq. (10) writes -g0 eta and -g0 xi in the velocity errors, i.e. the opposite sign of xi, eta; the package follows
    geodesy.

    Parameters
    ----------
    lat : array_like
        Geodetic latitude, rad.
    h : array_like
        Height above the ellipsoid, m (negative below: the underwater gradient applies).
    dg : array_like, optional
        Gravity anomaly, m/s^2, taken as the vertical disturbance (the planar approximation).
    xi : array_like, optional
        North-south deflection of the vertical, rad, positive when the plumb line points north of the normal.
    eta : array_like, optional
        East-west deflection, rad, positive when it points east of the normal.

    Returns
    -------
    g_e, g_n, g_u : ndarray
        Components of the gravity vector, m/s^2 (g_u negative: down).
    """
    gamma = normal_gravity_ellipsoid(lat) + np.where(np.asarray(h) < 0.0, UNDERWATER_GRADIENT * -np.asarray(h),
                                                      -FREE_AIR_GRADIENT * np.asarray(h))
    return -gamma * eta, -gamma * xi, -(gamma + dg)


def transport_and_earth_rate(lat, vel_e, vel_n, h=0.0):
    """Angular rate of the LGV (ENU) frame with respect to inertial space, in LGV axes (seed paper eq. 1).

    Earth rate plus the transport rate of a vehicle moving over the ellipsoid.

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude (the frame's origin), rad.
    vel_e, vel_n : float or ndarray
        East and north velocity over the ground, m/s.
    h : float or ndarray, optional
        Height above the ellipsoid, m (negative below it).

    Returns
    -------
    w_e, w_n, w_u : float or ndarray
        Components omega_E, omega_N, omega_U of the frame's rate, rad/s.
    """
    r_m, r_n = radii(lat)
    w_e = -vel_n / (r_m + h)
    w_n = OMEGA_EARTH * np.cos(lat) + vel_e / (r_n + h)
    w_u = OMEGA_EARTH * np.sin(lat) + vel_e * np.tan(lat) / (r_n + h)
    return w_e, w_n, w_u


def schuler_period(lat, h=0.0):
    """Schuler period 2 pi sqrt(R / g) of this Earth model.

    Parameters
    ----------
    lat : float
        Geodetic latitude, rad.
    h : float, optional
        Height above the ellipsoid, m, added to the Gaussian mean radius R.

    Returns
    -------
    float
        Period, s (g: normal gravity on the ellipsoid at `lat`).
    """
    r = mean_radius(lat) + h
    return 2.0 * math.pi * math.sqrt(r / float(normal_gravity_ellipsoid(lat)))


def foucault_period(lat):
    """Foucault period 2 pi / (Omega sin(lat)): the beat of the two Schuler lines of an undamped INS.

    Parameters
    ----------
    lat : float
        Geodetic latitude, rad (not 0: the period is infinite at the equator).

    Returns
    -------
    float
        Period, s.
    """
    return 2.0 * math.pi / (OMEGA_EARTH * abs(math.sin(lat)))


def eotvos(lat, vel_e, vel_n, h=0.0):
    """Eotvos correction: what must be *added* to a moving gravimeter's reading to get gravity at rest.

    E = 2 Omega V_E cos(lat) + V_E^2 / R_N + V_N^2 / R_M: the Coriolis and centripetal parts of the vertical specific
    force of a vehicle moving on the ellipsoid (Harlan 1968; Glicken's 7.503 V cos(lat) sin(alpha) + 0.004154 V^2
    mGal, V in knots, is its spherical form).

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude, rad.
    vel_e, vel_n : float or ndarray
        East and north velocity over the ground, m/s.
    h : float or ndarray, optional
        Height above the ellipsoid, m.

    Returns
    -------
    float or ndarray
        The correction, m/s^2.
    """
    r_m, r_n = radii(lat)
    return 2.0 * OMEGA_EARTH * vel_e * np.cos(lat) + vel_e**2 / (r_n + h) + vel_n**2 / (r_m + h)
