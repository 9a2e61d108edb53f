"""Truth trajectories of a marine vehicle (a submarine at constant depth) on the WGS84 ellipsoid.

The motion is planned as a list of *segments*, each with a constant heading rate r (0 on straight legs, the bounded
turn rate in coordinated turns) and a constant along-track acceleration a (0 except during speed changes, where
|a| = max_accel). Inside a segment heading and speed are therefore exact polynomials of time,
    psi(t) = psi0 + r tau,   V(t) = V0 + a tau,   tau = t - t0,
and the horizontal velocity over ground is (north + i east) = V e^{i psi}. Its time integral, the ground
displacement S(t) = S_N + i S_E (metres along the surface at depth), is known in closed form (see `seg_integral`).

Position (frames and units: geodetic latitude/longitude in rad, ellipsoidal height h in m, h = -depth):
- latitude exactly: d lat/dt = V_N / (R_M + h) with h constant integrates to G(lat) = G(lat0) + S_N(t), where
  G(lat) = M(lat) + h lat and M is the WGS84 meridian arc (Bessel/Helmert series in n, error < 1e-7 m, the exact
  integral of `earth.radii`'s R_M). G is inverted by Newton's method at every sample;
- longitude by the midpoint rule in the exact east displacement: lon_{k+1} = lon_k + dS_E,k / ((R_N + h) cos lat),
  the metric factor taken at the exact mid-step latitude. The only error is the variation of the metric factor
  inside one step against the variation of V_E, below 1e-7 m per step (tests check it against an independent
  integration).

The route kinds (legs, waypoints, lawnmower, racetrack) and how each is planned into segments are in
`ins.route_plan`, which makes the `MotionPlan` this module samples (`sample_plan`); the meridian arc and the
rhumb lines are in `ins.geodesy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.ins.geodesy import arc_at_height, latitude_from_arc

__all__ = ["Trajectory", "MotionPlan", "sample_plan", "sample_times", "seg_integral"]

MAX_SAMPLES = 50_000_000  # navigator steps of one trajectory
_LAT_LIMIT = math.radians(89.0)  # the route must stay equatorward of this (longitude is singular at the poles)
LAT_LIMIT_RAD = _LAT_LIMIT


# ----------------------------------------------------------------------------------------------------------------
# data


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


@dataclass(frozen=True)
class MotionPlan:
    """Piecewise heading and speed schedule of a route (segment k from t0[k]; the last one to t_end).

    Attributes
    ----------
    lat0, lon0 : float
        Start, rad.
    h : float
        Height above the ellipsoid, m (minus the depth).
    t0 : ndarray, shape (K,)
        Segment start times, s.
    psi0 : ndarray, shape (K,)
        Heading at each segment's start, rad.
    rate : ndarray, shape (K,)
        Heading rate, rad/s.
    v0 : ndarray, shape (K,)
        Speed at each segment's start, m/s.
    acc : ndarray, shape (K,)
        Along-track acceleration, m/s^2.
    s0 : ndarray of complex, shape (K,)
        Ground displacement north + i east from the start to t0[k], m.
    t_end : float
        End of the last segment, s.
    period_s : float or None
        Repeat period of a racetrack lap, s (None otherwise).
    """

    lat0: float
    lon0: float
    h: float
    t0: np.ndarray
    psi0: np.ndarray
    rate: np.ndarray
    v0: np.ndarray
    acc: np.ndarray
    s0: np.ndarray
    t_end: float
    period_s: float | None = None


# ----------------------------------------------------------------------------------------------------------------
# geodesy helpers


# ----------------------------------------------------------------------------------------------------------------
# segment kinematics


def seg_integral(psi0, rate, v0, acc, tau):
    """Ground displacement over the first tau seconds of a segment, in closed form.

    Parameters
    ----------
    psi0 : float
        Heading at the segment's start, rad (clockwise from north).
    rate : float
        Turn rate, rad/s (0: straight).
    v0, acc : float
        Speed at the start, m/s, and acceleration, m/s^2.
    tau : float or np.ndarray
        Time into the segment, s.

    Returns
    -------
    complex or np.ndarray of complex
        north + i east, m.
    """
    e0 = np.exp(1j * psi0)
    turning = rate != 0.0
    r = np.where(turning, rate, 1.0)
    e1 = np.exp(1j * (psi0 + r * tau))
    v1 = v0 + acc * tau
    # integral of (v0 + a s) e^{i(psi0 + r s)} ds = (v1 e1 - v0 e0)/(i r) + a (e1 - e0)/r^2
    turn = (v1 * e1 - v0 * e0) / (1j * r) + acc * (e1 - e0) / r**2
    straight = (v0 * tau + 0.5 * acc * tau**2) * e0
    return np.where(turning, turn, straight)


# ----------------------------------------------------------------------------------------------------------------
# planning


# ----------------------------------------------------------------------------------------------------------------
# sampling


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
        s = plan.s0[idx] + seg_integral(psi0, r, v0, a, tau)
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


def sample_times(dt_s: float, duration_s: float, source: str = "<route>") -> np.ndarray:
    """The navigator's sample times k * dt_s, k = 0 .. floor(duration_s / dt_s).

    Parameters
    ----------
    dt_s, duration_s : float
        Step and duration, s (positive).
    source : str
        The scenario file, for the message.

    Returns
    -------
    np.ndarray
        The times, s.

    Raises
    ------
    InputError
        Naming `source`, for a step or a duration that is not a positive number, or more than MAX_SAMPLES samples.
    """
    for key, val in (("dt_s", dt_s), ("duration_s", duration_s)):
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
            raise InputError(f"expected a positive number, got {val!r}.", file=source, key=key)
    n = int(math.floor(duration_s / dt_s + 1e-9)) + 1
    if n > MAX_SAMPLES:
        raise InputError(f"{n} samples are too many; use a larger step.", file=source, key="dt_s")
    return np.arange(n) * float(dt_s)
