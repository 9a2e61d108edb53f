"""The `[route]` table of a scenario read into an `ins.route_plan.RouteSpec` (`route_spec`).

Keys (units in the names; every bad one raises InputError naming the file and `route.<key>`):

    kind              "legs" | "waypoints" | "lawnmower" | "racetrack"
    start_lat_deg     the start (not for waypoints: the start is the first waypoint; if given it must equal it)
    start_lon_deg
    depth_m = 100     constant depth (h = -depth), 0..11000 m
    speed_m_s         cruise speed, 0..100 m/s
    turn_rate_deg_s = 0.5   heading rate in coordinated turns
    max_accel_m_s2 = 0.05   along-track acceleration in speed changes
    legs              legs: [{heading_deg, length_km | duration_h, speed_m_s?, turn_side?}, ...]
    waypoints         waypoints: [[lat_deg, lon_deg], ...] (at least two), rhumb-line legs flown over each
    line_length_km, line_spacing_km, line_count, heading_deg, turn_side = "right"   lawnmower
    line_length_km, width_km, heading_deg, turn_side = "right"                      racetrack

The constructions are described in `ins.trajectory`. Values are checked by rapins_grav.fields.check_value, as every
section's are. This module needs the standard library only.
"""

from __future__ import annotations

import math

from rapins_grav.errors import InputError
from rapins_grav.fields import Field, check_value
from rapins_grav.ins.route_plan import Leg, RouteSpec
from rapins_grav.ins.trajectory import LAT_LIMIT_RAD

_COMMON = {"kind", "start_lat_deg", "start_lon_deg", "depth_m", "speed_m_s", "turn_rate_deg_s", "max_accel_m_s2"}
_KIND_KEYS = {
    "legs": {"legs"},
    "waypoints": {"waypoints"},
    "lawnmower": {"line_length_km", "line_spacing_km", "line_count", "heading_deg", "turn_side"},
    "racetrack": {"line_length_km", "width_km", "heading_deg", "turn_side"},
}
_LEG_KEYS = {"heading_deg", "length_km", "duration_h", "speed_m_s", "turn_side"}


def _num(route, key, source, *, default=None, lo=None, hi=None, lo_open=False, prefix="route"):
    """The number at `key` (checked by rapins_grav.fields.check_value), `default` when it is missing; a missing key
    without a default is an InputError."""
    full = f"{prefix}.{key}"
    if key not in route:
        if default is None:
            raise InputError("is required but missing.", file=source, key=full)
        return float(default)
    return check_value(route[key], Field(float, default, minimum=lo, exclusive_min=lo_open, maximum=hi), full, source)


def _side(route, key, source, default="right", prefix="route"):
    """+1 for "right", -1 for "left"."""
    val = check_value(route.get(key, default), Field(str, default, choices=("right", "left")), f"{prefix}.{key}",
                      source)
    return 1.0 if val == "right" else -1.0


def _check_keys(table, allowed, source, prefix):
    for key in table:
        if key not in allowed:
            raise InputError(f"unknown key; expected one of {', '.join(sorted(allowed))}.", file=source,
                             key=f"{prefix}.{key}")


def _waypoints(route, source, lat_lim):
    wps = route.get("waypoints")
    if not isinstance(wps, list) or len(wps) < 2:
        raise InputError("expected a list of at least two [lat_deg, lon_deg] pairs.", file=source,
                         key="route.waypoints")
    out = []
    for i, p in enumerate(wps):
        key = f"route.waypoints[{i}]"
        if (not isinstance(p, (list, tuple)) or len(p) != 2
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in p)):
            raise InputError(f"expected a pair [lat_deg, lon_deg] of numbers, got {p!r}.", file=source, key=key)
        if abs(p[0]) > lat_lim:
            raise InputError(f"latitude {p[0]:g} deg is beyond +-{lat_lim:g} deg.", file=source, key=key)
        out.append((math.radians(p[0]), math.radians(p[1])))
    return out


def _legs(route, source, speed) -> tuple[Leg, ...]:
    legs = route.get("legs")
    if not isinstance(legs, list) or not legs:
        raise InputError("expected a non-empty list of leg tables.", file=source, key="route.legs")
    parsed = []
    for i, leg in enumerate(legs):
        pre = f"route.legs[{i}]"
        if not isinstance(leg, dict):
            raise InputError(f"expected a table, got {leg!r}.", file=source, key=pre)
        _check_keys(leg, _LEG_KEYS, source, pre)
        head = math.radians(_num(leg, "heading_deg", source, prefix=pre))
        v = _num(leg, "speed_m_s", source, default=speed, lo=0.0, lo_open=True, hi=100.0, prefix=pre)
        side = _side(leg, "turn_side", source, prefix=pre) if "turn_side" in leg else 0.0
        if ("length_km" in leg) == ("duration_h" in leg):
            raise InputError("give exactly one of length_km and duration_h.", file=source, key=f"{pre}.length_km")
        if "length_km" in leg:
            amount, unit = _num(leg, "length_km", source, lo=0.0, lo_open=True, prefix=pre) * 1e3, "length"
        else:
            amount, unit = _num(leg, "duration_h", source, lo=0.0, lo_open=True, prefix=pre) * 3600.0, "duration"
        parsed.append(Leg(head, v, side, amount, unit))
    return tuple(parsed)


def route_spec(route: dict, source: str = "<route>") -> RouteSpec:
    """The RouteSpec of a `[route]` table; InputError naming `source` and the key on the first bad entry."""
    if not isinstance(route, dict):
        raise InputError(f"expected a table, got {type(route).__name__}.", file=source, key="route")
    kind = route.get("kind")
    if kind not in _KIND_KEYS:
        raise InputError(f"expected one of {', '.join(repr(k) for k in _KIND_KEYS)}, got {kind!r}.", file=source,
                         key="route.kind")
    _check_keys(route, _COMMON | _KIND_KEYS[kind], source, "route")
    depth = _num(route, "depth_m", source, default=100.0, lo=0.0, hi=11000.0)
    speed = _num(route, "speed_m_s", source, lo=0.0, lo_open=True, hi=100.0)
    rate = math.radians(_num(route, "turn_rate_deg_s", source, default=0.5, lo=0.0, lo_open=True, hi=20.0))
    amax = _num(route, "max_accel_m_s2", source, default=0.05, lo=0.0, lo_open=True, hi=10.0)
    lat_lim = math.degrees(LAT_LIMIT_RAD)
    common = dict(kind=kind, depth_m=depth, speed_m_s=speed, turn_rate_rad_s=rate, max_accel_m_s2=amax)

    if kind == "waypoints":
        wps = _waypoints(route, source, lat_lim)
        for key, val in (("start_lat_deg", wps[0][0]), ("start_lon_deg", wps[0][1])):
            if key in route:
                given = math.radians(_num(route, key, source))
                if abs(math.remainder(given - val, 2.0 * math.pi)) > 1e-9:
                    raise InputError("must equal the first waypoint (or be left out).", file=source,
                                     key=f"route.{key}")
        return RouteSpec(lat0_rad=wps[0][0], lon0_rad=wps[0][1], waypoints_rad=tuple(wps), **common)
    lat0 = math.radians(_num(route, "start_lat_deg", source, lo=-lat_lim, hi=lat_lim))
    lon0 = math.radians(_num(route, "start_lon_deg", source, lo=-360.0, hi=360.0))
    if kind == "legs":
        return RouteSpec(lat0_rad=lat0, lon0_rad=lon0, legs=_legs(route, source, speed), **common)
    length = _num(route, "line_length_km", source, lo=0.0, lo_open=True) * 1e3
    if kind == "lawnmower":
        spacing = _num(route, "line_spacing_km", source, lo=0.0, lo_open=True) * 1e3
        if "line_count" not in route:
            raise InputError("is required but missing.", file=source, key="route.line_count")
        count = check_value(route["line_count"], Field(int, 1, minimum=1), "route.line_count", source)
        head = math.radians(_num(route, "heading_deg", source))
        return RouteSpec(lat0_rad=lat0, lon0_rad=lon0, line_length_m=length, line_spacing_m=spacing,
                         line_count=count, heading_rad=head, turn_side=_side(route, "turn_side", source), **common)
    width = _num(route, "width_km", source, lo=0.0, lo_open=True) * 1e3
    head = math.radians(_num(route, "heading_deg", source))
    return RouteSpec(lat0_rad=lat0, lon0_rad=lon0, line_length_m=length, width_m=width, heading_rad=head,
                     turn_side=_side(route, "turn_side", source), **common)
