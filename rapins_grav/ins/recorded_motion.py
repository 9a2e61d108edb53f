"""Truth motion from recorded positions: a smoothing spline through the fixes, differentiated, at the INS step.

A recorded track gives positions (navigation fixes with noise, at irregular times, with gaps); the INS needs the
velocity and acceleration it feels. `motion_from_fixes` fits one cubic smoothing spline to the latitude and one to
the longitude as functions of time (both scaled to metres at the first fix, a constant factor, so the filter acts
on local north/east metres), minimising

    sum_i w_i (y_i - f(t_i))^2 + lambda * integral f''(t)^2 dt,     w_i = the time the fix stands for (s),

with w_i half the intervals to its neighbours, each capped at the track's median interval (a fix beside a gap stands
for no more time than a typical fix). On uniform data this is a zero-phase low-pass with the transfer function

    H(omega) = 1 / (1 + (omega / omega_c)^4),     omega_c = lambda^(-1/4) = 2 pi / cutoff_period_s

(H = 1/2 at the cut-off; the position error of a constant turn at rate r is the radius times (r/omega_c)^4, and the
turn rate of the smoothed circle is exact). Velocity and acceleration are the spline's derivatives, so they are
consistent with the positions by construction. `noise_gains` gives the velocity and acceleration noise the filter
passes from white fix noise.

The cut-off (default: the longer of 120 s and four median record intervals): a ship turns at up to ~0.5 deg/s (a
full circle in 12 min or more) and changes speed over minutes, so a 120 s cut-off passes the manoeuvres (a 0.5 deg/s
turn is attenuated by (120/720)^4 = 8e-4) while 3 m GNSS fixes at 1 s give ~1 cm/s of velocity noise and ~1 mm/s^2 of
acceleration noise (`noise_gains`). Faster dynamics (waves, yaw) are below the fix noise and not recovered; the
truth motion is the smoothed track by definition.

Gaps: the trajectory is continuous across a gap (the INS runs through): inside a gap the spline has no data and is
the cubic of least curvature joining the two sides. The truth over a gap is unknown; those samples are flagged
(`RecordedMotion.bridged`). Near the two ends of the track (about one cut-off period) the spline's natural end
conditions bias the derivatives. Heading is the course over ground (no drift angle), held where the speed is below
`MIN_SPEED_M_S`; the depth is constant (given by the caller: a recorded ship track has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import A_WGS84, E2_WGS84, radii
from rapins_grav.ins.trajectory import MAX_SAMPLES, Trajectory

__all__ = ["RecordedMotion", "motion_from_fixes", "default_cutoff_period_s", "noise_gains"]

DEFAULT_CUTOFF_PERIOD_S = 120.0
CUTOFF_RECORD_INTERVALS = 4.0   # the cut-off period is at least this many median record intervals
MIN_SPEED_M_S = 0.2             # below this the course over ground is held (a ship at rest has no course)
MIN_FIXES = 5


@dataclass(frozen=True)
class RecordedMotion:
    """The truth trajectory from recorded fixes. trajectory: as `build_trajectory` gives (time from the first fix);
    bridged: True at the samples inside a gap of the record (positions interpolated by the spline, truth unknown);
    cutoff_period_s: the filter's cut-off; residual_rms_m: RMS of fix minus smoothed position, m."""

    trajectory: Trajectory
    bridged: np.ndarray
    cutoff_period_s: float
    residual_rms_m: float


def default_cutoff_period_s(time_s) -> float:
    """The default cut-off period, s: max(120 s, 4 x the median interval between fixes)."""
    dt = np.diff(np.asarray(time_s, dtype=float))
    return max(DEFAULT_CUTOFF_PERIOD_S, CUTOFF_RECORD_INTERVALS * float(np.median(dt))) if dt.size else \
        DEFAULT_CUTOFF_PERIOD_S


def noise_gains(cutoff_period_s: float, interval_s: float) -> tuple[float, float]:
    """(sigma_v / sigma_p in 1/s, sigma_a / sigma_p in 1/s^2): velocity and acceleration noise of the smoothed
    track per metre of white fix noise at uniform `interval_s`, from H(omega) = 1 / (1 + (omega/omega_c)^4):
    sigma_v^2 = sigma_p^2 dt / (2 pi) * omega_c^3 * I_2,  sigma_a^2 = ... omega_c^5 * I_4,
    I_k = integral over the real line of x^k / (1 + x^4)^2 dx  (I_2 = I_4 = pi / (4 sqrt 2), by x -> 1/x)."""
    wc = 2.0 * math.pi / cutoff_period_s
    i24 = math.pi / (4.0 * math.sqrt(2.0))
    return (math.sqrt(interval_s / (2.0 * math.pi) * wc**3 * i24),
            math.sqrt(interval_s / (2.0 * math.pi) * wc**5 * i24))


def _weights(t: np.ndarray) -> np.ndarray:
    dt = np.diff(t)
    cap = float(np.median(dt))
    d = np.minimum(dt, cap)
    w = np.zeros(t.size)
    w[1:] += 0.5 * d
    w[:-1] += 0.5 * d
    w[0] += 0.5 * cap  # the end fixes stand for a typical interval too
    w[-1] += 0.5 * cap
    return w


def _radius_derivatives(lat):
    """d R_M / d lat and d R_N / d lat, m/rad (WGS84)."""
    s, c = np.sin(lat), np.cos(lat)
    w2 = 1.0 - E2_WGS84 * s * s
    d_rn = A_WGS84 * E2_WGS84 * s * c / w2**1.5
    d_rm = 3.0 * A_WGS84 * (1.0 - E2_WGS84) * E2_WGS84 * s * c / w2**2.5
    return d_rm, d_rn


def _check(time_s, lat_rad, lon_rad, dt_s, source):
    t = np.asarray(time_s, dtype=float)
    lat = np.asarray(lat_rad, dtype=float)
    lon = np.asarray(lon_rad, dtype=float)
    if not (t.ndim == 1 and t.shape == lat.shape == lon.shape):
        raise InputError("the fixes' time, latitude and longitude must be 1-D arrays of one length.", file=source)
    if t.size < MIN_FIXES:
        raise InputError(f"has {t.size} fixes; a recorded trajectory needs at least {MIN_FIXES}.", file=source)
    if not (np.isfinite(t).all() and np.isfinite(lat).all() and np.isfinite(lon).all()):
        raise InputError("the fixes must be finite (skip the missing ones first).", file=source)
    if np.any(np.diff(t) <= 0.0):
        raise InputError("the fixes' times must increase.", file=source)
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"expected a positive step, got {dt_s!r}.", file=source, key="dt_s")
    return t - t[0], lat, np.unwrap(lon)


def motion_from_fixes(time_s, lat_rad, lon_rad, *, dt_s: float, depth_m: float = 0.0,
                      cutoff_period_s: float | None = None, gaps_s=(), end_s: float | None = None,
                      source: str = "<fixes>") -> RecordedMotion:
    """Truth trajectory through recorded fixes (module docstring), sampled every `dt_s` from the first fix.

    time_s: fix times, s (increasing); lat_rad, lon_rad: geodetic fix positions, rad; depth_m: the constant vehicle
    depth, m (h = -depth); cutoff_period_s: the filter's cut-off period, s (None: `default_cutoff_period_s`);
    gaps_s: (start, end) times of the record's gaps, s, relative to the first fix (the samples strictly inside are
    flagged); end_s: the last time to sample, s (default and at most: the last fix). Fixes after end_s still shape
    the spline, so that a mission cut short of the record's end keeps its end free of the end conditions."""
    from scipy.interpolate import make_smoothing_spline

    t, lat, lon = _check(time_s, lat_rad, lon_rad, dt_s, source)
    tc = default_cutoff_period_s(t) if cutoff_period_s is None else float(cutoff_period_s)
    if not (math.isfinite(tc) and tc > 0):
        raise InputError(f"expected a positive cut-off period, got {cutoff_period_s!r}.", file=source,
                         key="cutoff_period_s")
    t_end = float(t[-1]) if end_s is None else min(float(end_s), float(t[-1]))
    n = int(math.floor(t_end / dt_s + 1e-9)) + 1
    if n > MAX_SAMPLES:
        raise InputError(f"{n} samples are too many; use a larger step.", file=source, key="dt_s")
    h = -float(depth_m)
    lat0, lon0 = float(lat[0]), float(lon[0])
    r_m0, r_n0 = radii(lat0)
    scale = np.array([r_m0, r_n0 * math.cos(lat0)])  # rad -> m at the first fix
    y = np.column_stack([(lat - lat0) * scale[0], (lon - lon0) * scale[1]])
    lam = (tc / (2.0 * math.pi)) ** 4
    spl = make_smoothing_spline(t, y, w=_weights(t), lam=lam)
    residual = y - spl(t)
    ts = np.arange(n) * float(dt_s)
    p, dp, ddp = spl(ts), spl(ts, 1), spl(ts, 2)
    la = lat0 + p[:, 0] / scale[0]
    lo = lon0 + p[:, 1] / scale[1]
    dla, dlo = dp[:, 0] / scale[0], dp[:, 1] / scale[1]
    ddla, ddlo = ddp[:, 0] / scale[0], ddp[:, 1] / scale[1]
    r_m, r_n = radii(la)
    d_rm, d_rn = _radius_derivatives(la)
    cos_l, sin_l = np.cos(la), np.sin(la)
    vn = (r_m + h) * dla
    ve = (r_n + h) * cos_l * dlo
    an = d_rm * dla**2 + (r_m + h) * ddla
    ae = (d_rn * cos_l - (r_n + h) * sin_l) * dla * dlo + (r_n + h) * cos_l * ddlo
    speed = np.hypot(ve, vn)
    heading, rate = _course(ve, vn, ae, an, speed)
    zeros = np.zeros(n)
    traj = Trajectory(time_s=ts, lat_rad=la, lon_rad=lo, h_m=np.full(n, h), vel_e=ve, vel_n=vn, vel_u=zeros,
                      acc_e=ae, acc_n=an, acc_u=zeros.copy(), heading_rad=heading, heading_rate=rate, speed=speed)
    bridged = np.zeros(n, dtype=bool)
    for a, b in gaps_s:
        bridged |= (ts > a) & (ts < b)
    return RecordedMotion(trajectory=traj, bridged=bridged, cutoff_period_s=tc,
                          residual_rms_m=float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))))


def _course(ve, vn, ae, an, speed):
    """Course over ground (unwrapped, rad) and its rate (rad/s); held, with zero rate, below MIN_SPEED_M_S."""
    moving = speed >= MIN_SPEED_M_S
    if not moving.any():
        return np.zeros(speed.size), np.zeros(speed.size)
    psi = np.arctan2(ve, vn)
    last = np.maximum.accumulate(np.where(moving, np.arange(speed.size), -1))
    first = int(np.argmax(moving))
    src = np.where(last >= 0, last, first)
    psi = np.unwrap(psi[src])
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(moving, (vn * ae - ve * an) / np.maximum(speed, MIN_SPEED_M_S) ** 2, 0.0)
    return psi, rate
