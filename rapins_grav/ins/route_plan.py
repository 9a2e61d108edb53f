"""Route planning: a `RouteSpec` (its legs, waypoints, lawnmower or racetrack) turned into the `MotionPlan` of
segments of constant heading rate and acceleration that `ins.trajectory.sample_plan` samples (`plan_route`),
and `build_trajectory`, the two in one call.

Route kinds (`RouteSpec`; mission.route_table reads them from the `[route]` table of a scenario, whose keys are named
here):
- "legs": straight legs at given true headings joined by coordinated turns (shortest way, right for exactly 180
  degrees, unless a leg sets `turn_side`). The vehicle starts at the first leg's speed; a leg without `speed_m_s`
  goes at the route's `speed_m_s`. A leg's `length_km` or `duration_h` counts from the end of the turn into it to
  the start of the turn out of it, and includes the speed change at its start (bounded acceleration) if any.
  After the last leg the vehicle continues on the last heading.
- "waypoints": rhumb-line (constant true heading) legs between the waypoints, flown *over* each waypoint: the
  vehicle starts at the first waypoint on the rhumb course to the second, passes exactly over each waypoint, then
  turns (shortest way) onto the rhumb course from the end of the turn to the next waypoint (found by fixed-point
  iteration with the exact turn geometry). After the last waypoint it continues on the last heading.
- "lawnmower": `line_count` parallel lines (constant heading `heading_deg`, then reversed, alternately) of
  `line_length_km`, `line_spacing_km` apart, the first 180-degree turn to `turn_side`, turns alternating (a
  boustrophedon). After the last line the vehicle turns back onto the same line (a zero-offset reversal) and sweeps the
  lines in reverse order, and so on: it never leaves the survey area.
- "racetrack": two straight legs of `line_length_km`, `width_km` apart, joined by 180-degree turns to the same side
  (`turn_side`, default right); one lap is closed exactly on the ellipsoid (the return leg length and the second
  turn's offset are adjusted by Newton's method, by centimetres to metres) and repeated.

A 180-degree reversal with lateral offset d (turn radius rho = V/r, diameter D = 2 rho) is:
- d >= D: a 90-degree turn, a cross leg of length d - D, a 90-degree turn (a single half circle when d = D);
- d < D: an "omega" turn: turn beta away from the offset side, turn 180 + 2 beta toward it, turn beta away, with
  cos(beta) = (1 + d/D)/2, which ends on the new line (offset d, heading reversed) at the along-track position where
  it started. d = 0 (beta = 60 degrees) reverses onto the same line.
Heading rate steps between 0 and r at the turn boundaries (no ramp), so acceleration components are continuous
inside segments and jump only at those instants. Turns are flown at constant speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.ins.geodesy import GL_W, GL_X, arc_at_height, latitude_from_arc, rhumb_course_distance
from rapins_grav.ins.trajectory import MotionPlan, Trajectory, sample_plan, sample_times, seg_integral

__all__ = ["Leg", "RouteSpec", "plan_route", "build_trajectory"]


@dataclass(frozen=True)
class Leg:
    """One straight leg of a "legs" route.

    Attributes
    ----------
    heading_rad : float
        True heading, rad clockwise from north.
    speed_m_s : float
        Speed on the leg, m/s.
    turn_side : float
        The turn into the leg: +1 right, -1 left, 0 the shorter way (right for exactly 180 degrees).
    amount : float
        Its length, m (unit "length"), or its duration, s (unit "duration"), from the end of the turn into it.
    unit : str
        "length" or "duration".
    """

    heading_rad: float
    speed_m_s: float
    turn_side: float
    amount: float
    unit: str


@dataclass(frozen=True)
class RouteSpec:
    """A validated route (see the module docstring for the kinds); built by mission.route_table.

    Attributes
    ----------
    kind : str
        "legs", "waypoints", "lawnmower" or "racetrack".
    lat0_rad, lon0_rad : float
        The start, rad (the first waypoint for "waypoints").
    depth_m : float
        Constant depth, m (h = -depth).
    speed_m_s : float
        Cruise speed, m/s.
    turn_rate_rad_s : float
        Heading rate in coordinated turns, rad/s.
    max_accel_m_s2 : float
        Along-track acceleration in speed changes, m/s^2.
    legs : tuple of Leg
        "legs" only.
    waypoints_rad : tuple of (lat, lon) pairs
        "waypoints" only, rad.
    line_length_m, line_spacing_m, width_m : float
        Line length, spacing ("lawnmower") and width ("racetrack"), m.
    line_count : int
        "lawnmower": the number of lines.
    heading_rad : float
        The first line's heading ("lawnmower", "racetrack"), rad.
    turn_side : float
        The first 180-degree turn's side ("lawnmower", "racetrack"): +1 right, -1 left.
    """

    kind: str
    lat0_rad: float
    lon0_rad: float
    depth_m: float
    speed_m_s: float
    turn_rate_rad_s: float
    max_accel_m_s2: float
    legs: tuple = ()
    waypoints_rad: tuple = ()
    line_length_m: float = 0.0
    line_spacing_m: float = 0.0
    line_count: int = 0
    width_m: float = 0.0
    heading_rad: float = 0.0
    turn_side: float = 1.0


class _Builder:
    """Accumulates segments; tracks the exact state (time, heading, speed, position) at the end of the plan."""

    def __init__(self, lat0, lon0, h, psi0, v0):
        self.lat0, self.lon0, self.h = lat0, lon0, h
        self.segs: list[tuple[float, float, float, float, float]] = []  # (duration, psi0, rate, v0, acc)
        self.t, self.psi, self.v = 0.0, psi0, v0
        self.lat, self.lon = lat0, lon0

    def add(self, duration, rate=0.0, acc=0.0, track=False):
        """Append a segment of `duration` s at turn rate `rate` rad/s (positive clockwise) and acceleration `acc`
        m/s^2 from the current state (none if duration <= 0); `track`: also propagate the end position."""
        if duration <= 0.0:
            return
        seg = (float(duration), self.psi, float(rate), self.v, float(acc))
        self.segs.append(seg)
        if track:
            self.lat, self.lon = _propagate(self.lat, self.lon, self.h, [seg])
        self.t += duration
        self.psi += rate * duration
        self.v += acc * duration

    def turn(self, angle, rate, track=False):
        """Coordinated turn by `angle` rad (positive = right/clockwise) at |rate| rad/s; `track` as in `add`
        (nothing for a zero angle)."""
        if angle != 0.0:
            self.add(abs(angle) / rate, rate=math.copysign(rate, angle), track=track)

    def reversal(self, offset, rate, side_if_zero=1.0, track=False):
        """180-degree reversal at turn rate `rate` rad/s ending on a parallel line `offset` m to the right (negative:
        left; `side_if_zero` +1 right, -1 left for offset 0); `track` as in `add`. Constructions: module docstring."""
        rho = self.v / rate
        d_full = 2.0 * rho
        side = math.copysign(1.0, offset) if offset != 0.0 else side_if_zero
        d = abs(offset)
        if d >= d_full:
            self.turn(side * math.pi / 2.0, rate, track)
            self.add((d - d_full) / self.v, track=track)
            self.turn(side * math.pi / 2.0, rate, track)
        else:
            beta = math.acos(0.5 * (1.0 + d / d_full))
            self.turn(-side * beta, rate, track)
            self.turn(side * (math.pi + 2.0 * beta), rate, track)
            self.turn(-side * beta, rate, track)

    def position(self):
        """(lat, lon), rad, of the end of the segments added with `track` (the start if none)."""
        return self.lat, self.lon


def _propagate(lat0, lon0, h, segs):
    """Exact end position of a list of segments (duration, psi0, rate, v0, acc) starting at (lat0, lon0)."""
    lat, lon = lat0, lon0
    for dur, psi0, rate, v0, acc in segs:
        s_end = complex(seg_integral(psi0, rate, v0, acc, dur))
        g0 = float(arc_at_height(lat, h))
        r_m, _ = radii(lat)
        tau = 0.5 * dur * (1.0 + GL_X)
        s_nodes = seg_integral(psi0, rate, v0, acc, tau)
        lat_nodes = latitude_from_arc(g0 + s_nodes.real, h, lat + s_nodes.real / (r_m + h))
        _, r_n = radii(lat_nodes)
        ve = (v0 + acc * tau) * np.sin(psi0 + rate * tau)
        with np.errstate(divide="ignore", invalid="ignore"):
            lon += 0.5 * dur * float(np.sum(GL_W * ve / ((r_n + h) * np.cos(lat_nodes))))
        lat = float(latitude_from_arc(g0 + s_end.real, h, lat + s_end.real / (r_m + h)))
    return lat, lon


def _wrap_pi(a):
    """Angle to (-pi, pi]."""
    a = math.remainder(a, 2.0 * math.pi)
    return math.pi if a == -math.pi else a


def plan_route(route: RouteSpec, *, duration_s: float, source: str = "<route>") -> MotionPlan:
    """The segment plan of `route` covering [0, duration_s] (s). See the module docstring for the constructions.

    Parameters
    ----------
    route : RouteSpec
        The validated route (mission.route_table builds it from a scenario's [route] table).
    duration_s : float
        The time the plan must cover, s.
    source : str
        The file named by an InputError when the route cannot be flown (a speed change longer than its leg,
        waypoints too close to turn between, a racetrack that does not close).

    Returns
    -------
    MotionPlan
    """
    h = -route.depth_m
    speed, rate, amax = route.speed_m_s, route.turn_rate_rad_s, route.max_accel_m_s2
    lat0, lon0 = route.lat0_rad, route.lon0_rad
    period = None
    if route.kind == "legs":
        b = _plan_legs(route.legs, source, lat0, lon0, h, rate, amax, duration_s)
    elif route.kind == "waypoints":
        b = _plan_waypoints(list(route.waypoints_rad), source, h, speed, rate, duration_s)
    elif route.kind == "lawnmower":
        b = _plan_lawnmower(route, lat0, lon0, h, speed, rate, duration_s)
    else:
        b, period = _plan_racetrack(route, source, lat0, lon0, h, speed, rate, duration_s)

    seg = np.array(b.segs, dtype=float).reshape(-1, 5)
    dur, psi0, rr, v0, acc = seg.T
    t0 = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    s0 = np.concatenate([[0.0], np.cumsum(seg_integral(psi0, rr, v0, acc, dur))[:-1]])
    return MotionPlan(lat0=lat0, lon0=lon0, h=h, t0=t0, psi0=psi0, rate=rr, v0=v0, acc=acc, s0=s0,
                      t_end=float(t0[-1] + dur[-1]), period_s=period)


def _plan_legs(legs, source, lat0, lon0, h, rate, amax, duration_s):
    parsed = [(leg.heading_rad, leg.speed_m_s, leg.turn_side, leg.amount, leg.unit, f"route.legs[{i}]")
              for i, leg in enumerate(legs)]
    first = parsed[0]
    b = _Builder(lat0, lon0, h, first[0] % (2.0 * math.pi), first[1])
    for i, (head, v, side, amount, unit, pre) in enumerate(parsed):
        if i > 0:
            turn = _wrap_pi(head - b.psi)
            if side > 0 and turn < 0:
                turn += 2.0 * math.pi
            elif side < 0 and turn > 0:
                turn -= 2.0 * math.pi
            b.turn(turn, rate)
        t_dv = abs(v - b.v) / amax
        dist_dv = 0.5 * (v + b.v) * t_dv
        if unit == "length":
            if dist_dv > amount:
                raise InputError(f"the speed change to {v:g} m/s needs {dist_dv:.0f} m, longer than the leg.",
                                 file=source, key=f"{pre}.length_km")
            rest = (amount - dist_dv) / v
        else:
            if t_dv > amount:
                raise InputError(f"the speed change to {v:g} m/s needs {t_dv:.0f} s, longer than the leg.",
                                 file=source, key=f"{pre}.duration_h")
            rest = amount - t_dv
        b.add(t_dv, acc=math.copysign(amax, v - b.v))
        b.v = v  # remove rounding of v0 + a t
        if i == len(parsed) - 1:
            rest = max(rest, duration_s - b.t)  # continue on the last heading
        b.add(rest)
        if b.t >= duration_s:
            break
    return b


def _plan_waypoints(wps, source, h, speed, rate, duration_s):
    lat0, lon0 = wps[0]
    course, dist = rhumb_course_distance(lat0, lon0, *wps[1], h)
    if dist < 1.0:
        raise InputError("coincides with the previous waypoint.", file=source, key="route.waypoints[1]")
    b = _Builder(lat0, lon0, h, course % (2.0 * math.pi), speed)
    b.add(dist / speed, track=True)
    for i in range(2, len(wps)):
        if b.t >= duration_s:
            break
        lat_t, lon_t = wps[i]
        key = f"route.waypoints[{i}]"
        c, _ = rhumb_course_distance(*b.position(), lat_t, lon_t, h)
        ok = False
        for _ in range(200):
            turn = _wrap_pi(c - b.psi)
            trial = _Builder(*b.position(), h, b.psi, b.v)
            trial.turn(turn, rate, track=True)
            c_new, dist = rhumb_course_distance(*trial.position(), lat_t, lon_t, h)
            if abs(_wrap_pi(c_new - c)) < 1e-12:
                ok = True
                break
            c = c_new
        if not ok or dist < 1.0:
            raise InputError(f"is too close to waypoint {i - 1} to turn onto at {math.degrees(rate):g} deg/s "
                             f"(turn radius {speed / rate:.0f} m).", file=source, key=key)
        b.turn(_wrap_pi(c - b.psi), rate, track=True)
        b.add(dist / speed, track=True)
    b.add(max(duration_s - b.t, 0.0) + 1.0)  # continue on the last heading
    return b


def _plan_lawnmower(route, lat0, lon0, h, speed, rate, duration_s):
    length, spacing, count = route.line_length_m, route.line_spacing_m, route.line_count
    head = route.heading_rad % (2.0 * math.pi)
    sigma = route.turn_side
    b = _Builder(lat0, lon0, h, head, speed)
    line, step, along = 0, 1, 1.0  # index of the current line, +-1 sweep direction, +-1 direction along the lines
    while True:
        b.add(length / speed)
        if b.t >= duration_s:
            break
        nxt = line + step
        if not 0 <= nxt < count:  # end of a sweep: reverse onto the same line, sweep back
            step = -step
            b.reversal(0.0, rate, side_if_zero=-sigma * along * step)
        else:
            # lines lie at cross positions line*spacing toward the first turn's side sigma (for direction +1);
            # seen from the vehicle moving `along`, a shift of step*spacing that way is to the right by:
            b.reversal(step * spacing * sigma * along, rate)
            line = nxt
        along = -along
    return b


def _plan_racetrack(route, source, lat0, lon0, h, speed, rate, duration_s):
    length, width = route.line_length_m, route.width_m
    head = route.heading_rad % (2.0 * math.pi)
    sigma = route.turn_side

    def lap(x):
        b = _Builder(lat0, lon0, h, head, speed)
        b.add(length / speed)
        b.reversal(sigma * width, rate)
        b.add((length + x[0]) / speed)
        b.reversal(sigma * (width + x[1]), rate)
        return b

    def residual(x):
        b = lap(x)
        lat, lon = _propagate(lat0, lon0, h, b.segs)
        r_m, r_n = radii(lat0)
        return np.array([(lat - lat0) * (r_m + h), (lon - lon0) * (r_n + h) * math.cos(lat0)]), b

    # Newton on (return-leg length change, second-turn offset change) so the lap closes on the ellipsoid.
    x = np.zeros(2)
    for _ in range(10):
        res, b = residual(x)
        if np.max(np.abs(res)) < 1e-6:
            break
        jac = np.column_stack([(residual(x + dx)[0] - res) / 0.5 for dx in (np.array([0.5, 0]), np.array([0, 0.5]))])
        x = x - np.linalg.solve(jac, res)
    if np.max(np.abs(res)) > 1e-3 or length + x[0] <= 0.0 or width + x[1] <= 0.0:
        raise InputError("the racetrack cannot be closed with these dimensions.", file=source,
                         key="route.line_length_km")
    period = b.t
    reps = int(duration_s // period) + 1
    # the motion is autonomous given the heading/speed schedule, so a closed lap repeats exactly; heading stays
    # unwrapped across laps (each lap turns by 2 pi to the turn side)
    b.segs = [(d, p + 2.0 * math.pi * sigma * k, r, v, a) for k in range(reps) for d, p, r, v, a in b.segs]
    b.t = period * reps
    return b, period


def build_trajectory(route: RouteSpec, *, dt_s: float, duration_s: float, source: str = "<route>") -> Trajectory:
    """Truth trajectory of a route. "legs" and "waypoints" continue on the last heading, "lawnmower" sweeps back and
    forth over the area, "racetrack" repeats the (exactly closed) lap. See the module docstring for the turn
    constructions and the numerics.

    Parameters
    ----------
    route : RouteSpec
        The route (mission.route_table.route_spec reads a scenario's [route] table).
    dt_s, duration_s : float
        Sample step and duration, s: samples at time_s = k * dt_s, k = 0 .. floor(duration_s / dt_s).
    source : str
        The scenario file, for the messages.

    Returns
    -------
    Trajectory

    Raises
    ------
    InputError
        For a bad step or duration (`sample_times`), or a route within 1 degree of a pole (naming the time and the
        latitude).
    """
    times = sample_times(dt_s, duration_s, source)
    plan = plan_route(route, duration_s=float(duration_s), source=source)
    return sample_plan(plan, times, source)
