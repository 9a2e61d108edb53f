"""The WGS84 meridian arc and rhumb lines, for placing a vehicle on the ellipsoid.

M(lat) is the meridian arc (Bessel/Helmert series in the third flattening n, the exact integral of
`earth.radii`'s R_M); at constant height h the arc is G(lat) = M(lat) + h lat (`arc_at_height`), inverted by
Newton's method (`latitude_from_arc`). A rhumb line keeps a constant true heading; `rhumb_course_distance`
gives its course and length between two points (Gauss-Legendre quadrature, nodes `GL_X`, weights `GL_W`).
`ins.trajectory` and `ins.route_plan` use them.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.ins.earth import A_WGS84, F_WGS84, radii

__all__ = ["meridian_arc", "arc_at_height", "latitude_from_arc", "rhumb_course_distance"]

_N3 = F_WGS84 / (2.0 - F_WGS84)  # third flattening n
GL_X, GL_W = np.polynomial.legendre.leggauss(24)  # Gauss-Legendre nodes on [-1, 1] for per-segment quadrature


def meridian_arc(lat):
    """WGS84 meridian arc length from the equator (series in the third flattening n up to n^4).

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude of the arc's end, rad.

    Returns
    -------
    float or ndarray
        Arc length along the meridian, m (negative south of the equator).
    """
    n = _N3
    lat = np.asarray(lat, dtype=float)
    return (A_WGS84 / (1.0 + n)) * (
        (1.0 + n**2 / 4.0 + n**4 / 64.0) * lat
        - 1.5 * (n - n**3 / 8.0) * np.sin(2.0 * lat)
        + (15.0 / 16.0) * (n**2 - n**4 / 4.0) * np.sin(4.0 * lat)
        - (35.0 / 48.0) * n**3 * np.sin(6.0 * lat)
        + (315.0 / 512.0) * n**4 * np.sin(8.0 * lat)
    )


def arc_at_height(lat, h):
    """G(lat), the meridian arc at constant height: the integral of (R_M + h) d lat from the equator.

    Parameters
    ----------
    lat : array_like
        Geodetic latitude, rad.
    h : float
        Height above the ellipsoid, m.

    Returns
    -------
    np.ndarray
        G, m, the shape of `lat`.
    """
    return meridian_arc(lat) + h * np.asarray(lat, dtype=float)


def latitude_from_arc(g_target, h, lat_guess):
    """Invert the meridian arc at constant height, G(lat) = g_target, by Newton's method.

    A fixed number of iterations for every element (no convergence test over the whole array), so that each element
    depends on its own inputs only: a track's first samples come out bit for bit the same whatever its length. From a
    guess within 1 rad it converges to below 1e-15 rad.

    Parameters
    ----------
    g_target : float or ndarray
        Arc length from the equator at height h, m.
    h : float or ndarray
        Height above the ellipsoid, m.
    lat_guess : float or ndarray
        Starting latitude, rad.

    Returns
    -------
    float or ndarray
        Geodetic latitude, rad.
    """
    lat = np.array(lat_guess, dtype=float, copy=True)
    g_target = np.asarray(g_target, dtype=float)
    for _ in range(6):
        r_m, _ = radii(lat)
        lat = lat - (arc_at_height(lat, h) - g_target) / (r_m + h)
    return lat


def _iso_lat_diff(lat1, lat2, h):
    """Integral of (R_M + h) / ((R_N + h) cos lat) d lat from lat1 to lat2 (isometric latitude at height h)."""
    half = 0.5 * (lat2 - lat1)
    x = 0.5 * (lat1 + lat2) + half * GL_X
    r_m, r_n = radii(x)
    return half * float(np.sum(GL_W * (r_m + h) / ((r_n + h) * np.cos(x))))


def rhumb_course_distance(lat1, lon1, lat2, lon2, h=0.0):
    """Rhumb line (constant true heading) from point 1 to point 2 at height h, the shorter way in longitude.

    Parameters
    ----------
    lat1, lon1, lat2, lon2 : float
        Geodetic latitudes and longitudes of the two points, rad.
    h : float, optional
        Height above the ellipsoid, m.

    Returns
    -------
    course : float
        True heading, rad, clockwise from north.
    distance : float
        Length along the surface at height h, m.
    """
    dlon = (lon2 - lon1 + math.pi) % (2.0 * math.pi) - math.pi
    dg = float(arc_at_height(lat2, h) - arc_at_height(lat1, h))
    if abs(lat2 - lat1) < 1e-12:
        _, r_n = radii(0.5 * (lat1 + lat2))
        east = dlon * (r_n + h) * math.cos(0.5 * (lat1 + lat2))
    else:
        dq = _iso_lat_diff(lat1, lat2, h)
        east = dlon * dg / dq  # = tan(course) * dg, stable as the course approaches east/west
    return math.atan2(east, dg), math.hypot(dg, east)
