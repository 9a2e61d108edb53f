"""Truth trajectories of a marine vehicle on the WGS84 ellipsoid: a motion plan (`ins.motion_plan`) sampled at a
uniform step.

Position (frames and units: geodetic latitude/longitude in rad, ellipsoidal height h in m, h = -depth):
- latitude exactly: d lat/dt = V_N / (R_M + h) with h constant integrates to G(lat) = G(lat0) + S_N(t), where
  G(lat) = M(lat) + h lat and M is the WGS84 meridian arc (`ins.geodesy`), S(t) the plan's ground displacement.
  G is inverted by Newton's method at every sample;
- longitude by the midpoint rule in the exact east displacement: lon_{k+1} = lon_k + dS_E,k / ((R_N + h) cos lat),
  the metric factor taken at the exact mid-step latitude. The only error is the variation of the metric factor
  inside one step against the variation of V_E, below 1e-7 m per step (tests check it against an independent
  integration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import radii
from rapins_grav.ins.geodesy import arc_at_height, latitude_from_arc
from rapins_grav.ins.motion_plan import MotionPlan, RouteSpec, plan_route, segment_displacement

__all__ = ["Trajectory", "build_trajectory", "sample_plan", "sample_times", "MAX_SAMPLES", "LAT_LIMIT_RAD"]

MAX_SAMPLES = 50_000_000  # navigator steps of one trajectory
_LAT_LIMIT = math.radians(89.0)  # the route must stay equatorward of this (longitude is singular at the poles)
LAT_LIMIT_RAD = _LAT_LIMIT


@dataclass(frozen=True)
class Trajectory:
    """Truth motion sampled at a uniform step.

    A sample that falls exactly on a switching instant (start or end of a turn or speed change) carries the rates of
    the segment starting there.

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        Time since the start, s.
    lat_rad, lon_rad : ndarray, shape (n,)
        Geodetic latitude and longitude, rad.
    h_m : ndarray, shape (n,)
        Height above the ellipsoid, m: constant, minus the depth.
    vel_e, vel_n, vel_u : ndarray, shape (n,)
        ENU components of the velocity over the ground (at depth), m/s; vel_u = 0.
    acc_e, acc_n, acc_u : ndarray, shape (n,)
        Time derivatives of those components, m/s^2 (not the inertial acceleration); acc_u = 0.
    heading_rad : ndarray, shape (n,)
        True heading of the hull, rad clockwise from north, unwrapped.
    heading_rate : ndarray, shape (n,)
        Its derivative, rad/s.
    speed : ndarray, shape (n,)
        Speed over the ground, m/s.
    """

    time_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    h_m: np.ndarray
    vel_e: np.ndarray
    vel_n: np.ndarray
    vel_u: np.ndarray
    acc_e: np.ndarray
    acc_n: np.ndarray
    acc_u: np.ndarray
    heading_rad: np.ndarray
    heading_rate: np.ndarray
    speed: np.ndarray



def sample_plan(plan: MotionPlan, time_s: np.ndarray, source: str = "<route>") -> Trajectory:
    """Sample a motion plan at increasing times starting at 0.

    Parameters
    ----------
    plan : MotionPlan
        The segment plan (from `plan_route`).
    time_s : ndarray
        Increasing sample times from 0, s; steps of a few seconds or less (the longitude integration assumes it).
    source : str, optional
        File named in an error message.

    Returns
    -------
    Trajectory
        Positions, velocities, accelerations, heading and heading rate at the sample times.

    Raises
    ------
    InputError
        When the route comes within 1 degree of a pole (naming the time and the latitude).
    """
    t = np.asarray(time_s, dtype=float)
    t_mid = 0.5 * (t[1:] + t[:-1])

    def kin(tt):
        idx = np.clip(np.searchsorted(plan.t0, tt, side="right") - 1, 0, plan.t0.size - 1)
        tau = tt - plan.t0[idx]
        psi0, r, v0, a = plan.psi0[idx], plan.rate[idx], plan.v0[idx], plan.acc[idx]
        s = plan.s0[idx] + segment_displacement(psi0, r, v0, a, tau)
        return s, psi0 + r * tau, v0 + a * tau, r, a

    h = plan.h
    g0 = float(arc_at_height(plan.lat0, h))
    r_m0, _ = radii(plan.lat0)

    def lat_of(s_north):
        return latitude_from_arc(g0 + s_north, h, plan.lat0 + s_north / (r_m0 + h))

    s, psi, v, r, a = kin(t)
    lat = lat_of(s.real)
    bad = np.flatnonzero(np.abs(lat) > _LAT_LIMIT)
    if bad.size:
        k = bad[0]
        raise InputError(f"the route reaches latitude {math.degrees(lat[k]):.2f} deg at t = {t[k]:.0f} s; "
                         f"it must stay within +-{math.degrees(_LAT_LIMIT):g} deg.", file=source, key="route")
    s_mid = kin(t_mid)[0]
    lat_mid = lat_of(s_mid.real)
    _, r_n_mid = radii(lat_mid)
    dlon = np.diff(s.imag) / ((r_n_mid + h) * np.cos(lat_mid))
    lon = plan.lon0 + np.concatenate([[0.0], np.cumsum(dlon)])

    cos_p, sin_p = np.cos(psi), np.sin(psi)
    zeros = np.zeros_like(t)
    return Trajectory(
        time_s=t, lat_rad=lat, lon_rad=lon, h_m=np.full_like(t, h),
        vel_e=v * sin_p, vel_n=v * cos_p, vel_u=zeros,
        acc_e=a * sin_p + v * r * cos_p, acc_n=a * cos_p - v * r * sin_p, acc_u=zeros.copy(),
        heading_rad=psi, heading_rate=r.copy(), speed=v,
    )


def build_trajectory(route: RouteSpec, *, dt_s: float, duration_s: float, source: str = "<route>") -> Trajectory:
    """Truth trajectory of `route` (a RouteSpec: mission.route_table.route_spec reads a scenario's [route] table),
    sampled every `dt_s` seconds over [0, duration_s]. "legs" and "waypoints" continue on the last heading,
    "lawnmower" sweeps back and forth over the area, "racetrack" repeats the (exactly closed) lap. See the module
    docstring for the turn constructions and the numerics.

    Samples are at time_s = k * dt_s, k = 0 .. floor(duration_s / dt_s). A 48 h track at dt_s = 1 s takes ~0.1 s.
    A route that comes within 1 degree of a pole raises InputError naming the time and the latitude.
    """
    times = sample_times(dt_s, duration_s, source)
    plan = plan_route(route, duration_s=float(duration_s), source=source)
    return sample_plan(plan, times, source)


def sample_times(dt_s: float, duration_s: float, source: str = "<route>") -> np.ndarray:
    """The navigator's sample times k * dt_s, k = 0 .. floor(duration_s / dt_s), s; InputError naming `source`
    for a step or a duration that is not a positive number, or too many samples (> MAX_SAMPLES)."""
    for key, val in (("dt_s", dt_s), ("duration_s", duration_s)):
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
            raise InputError(f"expected a positive number, got {val!r}.", file=source, key=key)
    n = int(math.floor(duration_s / dt_s + 1e-9)) + 1
    if n > MAX_SAMPLES:
        raise InputError(f"{n} samples are too many; use a larger step.", file=source, key="dt_s")
    return np.arange(n) * float(dt_s)

