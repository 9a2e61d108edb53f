"""Truth trajectories: kinematic consistency, bounds, pattern geometry and input validation."""

import math
import time

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, quad, solve_ivp

from rapins_grav.ins.earth import A_WGS84, E2_WGS84, radii
from rapins_grav.errors import InputError
from rapins_grav.ins.geodesy import meridian_arc
from rapins_grav.ins.route_plan import build_trajectory, plan_route
from rapins_grav.mission.route_table import route_spec

HOUR = 3600.0
PAPER = dict(kind="legs", start_lat_deg=30.0, start_lon_deg=135.0, speed_m_s=20.0,
             legs=[dict(heading_deg=0.0, duration_h=48.0)])
LAWN = dict(kind="lawnmower", start_lat_deg=30.0, start_lon_deg=135.0, depth_m=200.0, speed_m_s=5.0,
            line_length_km=10.0, line_spacing_km=1.5, line_count=6, heading_deg=30.0, turn_side="left")


def _traj(route, **kw):
    """The trajectory of a [route] table (read by mission.route_table, as a scenario's is)."""
    return build_trajectory(route_spec(route, kw.get("source", "<route>")), **kw)


def ecef(lat, lon, h):
    n = A_WGS84 / np.sqrt(1.0 - E2_WGS84 * np.sin(lat) ** 2)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - E2_WGS84) + h) * np.sin(lat)], axis=-1)


def enu(tr, lat0, lon0):
    """Exact tangent-plane coordinates (east, north) in m about (lat0, lon0)."""
    d = ecef(tr.lat_rad, tr.lon_rad, tr.h_m) - ecef(lat0, lon0, tr.h_m[0])
    e = np.array([-math.sin(lon0), math.cos(lon0), 0.0])
    n = np.array([-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0)])
    return d @ e, d @ n


def ground_diff(lat_a, lon_a, lat_b, lon_b, h):
    r_m, r_n = radii(lat_a)
    return np.hypot((lat_a - lat_b) * (r_m + h), (lon_a - lon_b) * (r_n + h) * np.cos(lat_a))


def straight_runs(tr, heading, tol=1e-9):
    """Index ranges [i, j] of maximal runs of straight motion along `heading` or its reverse."""
    ok = (tr.heading_rate == 0.0) & (np.abs(np.sin(tr.heading_rad - heading)) < tol)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2] - 1))


# ---------------------------------------------------------------------------------------------------------------


def test_meridian_arc_is_the_integral_of_r_m():
    for lat in (0.1, 0.5, 1.0, 1.4):
        exact = quad(lambda x: radii(x)[0], 0.0, lat, epsabs=1e-8, epsrel=1e-13, limit=200)[0]
        assert abs(meridian_arc(lat) - exact) < 1e-6


def test_paper_leg_against_independent_ode_48h():
    tr = _traj(PAPER, dt_s=1.0, duration_s=48 * HOUR)
    assert tr.time_s.size == 172_801
    sol = solve_ivp(lambda t, y: [20.0 / (radii(y[0])[0] - 100.0)], [0.0, 48 * HOUR], [math.radians(30.0)],
                    method="DOP853", rtol=1e-13, atol=1e-16, t_eval=tr.time_s[::3600])
    r_m, _ = radii(sol.y[0])
    assert np.max(np.abs(sol.y[0] - tr.lat_rad[::3600]) * r_m) < 1e-3  # metres
    assert np.all(tr.lon_rad == math.radians(135.0))
    assert np.allclose(tr.vel_n, 20.0) and np.all(tr.vel_e == 0.0) and np.all(tr.h_m == -100.0)
    # 3456 km north of 30 N: about 61.1 N
    assert 60.9 < math.degrees(tr.lat_rad[-1]) < 61.3


@pytest.mark.parametrize("route", [PAPER, LAWN], ids=["paper", "lawnmower"])
def test_position_consistent_with_velocity_24h(route):
    """Integrate the velocity independently (trapezoid on a 2x finer sampling) and compare positions."""
    fine = _traj(route, dt_s=0.5, duration_s=24 * HOUR)
    tr = _traj(route, dt_s=1.0, duration_s=24 * HOUR)
    r_m, r_n = radii(fine.lat_rad)
    lat = fine.lat_rad[0] + cumulative_trapezoid(fine.vel_n / (r_m + fine.h_m), fine.time_s, initial=0.0)
    lon = fine.lon_rad[0] + cumulative_trapezoid(fine.vel_e / ((r_n + fine.h_m) * np.cos(fine.lat_rad)),
                                                 fine.time_s, initial=0.0)
    err = ground_diff(tr.lat_rad, tr.lon_rad, lat[::2], lon[::2], tr.h_m)
    assert err.max() < 1.0
    if route is LAWN:
        assert np.sum(np.abs(np.diff(tr.heading_rad))) > 100.0  # really many turns were integrated


def _switch_mask(tr):
    """Samples whose neighbours are in the same segment (same heading rate and along-track acceleration)."""
    a_t = (tr.acc_e * tr.vel_e + tr.acc_n * tr.vel_n) / tr.speed
    same = (np.diff(tr.heading_rate) == 0.0) & (np.abs(np.diff(a_t)) < 1e-12)
    return same[:-1] & same[1:]


SPEEDY = dict(kind="legs", start_lat_deg=-40.0, start_lon_deg=179.0, speed_m_s=6.0, turn_rate_deg_s=0.8,
              max_accel_m_s2=0.03, legs=[dict(heading_deg=100.0, length_km=5.0),
                                         dict(heading_deg=10.0, length_km=8.0, speed_m_s=12.0),
                                         dict(heading_deg=200.0, duration_h=0.5, speed_m_s=3.0),
                                         dict(heading_deg=190.0, length_km=4.0, turn_side="left")])


@pytest.mark.parametrize("route", [LAWN, SPEEDY], ids=["lawnmower", "legs"])
def test_acceleration_is_derivative_of_velocity(route):
    tr = _traj(route, dt_s=1.0, duration_s=6 * HOUR)
    m = _switch_mask(tr)
    assert m.mean() > 0.95
    for v, a in ((tr.vel_e, tr.acc_e), (tr.vel_n, tr.acc_n), (tr.speed, None)):
        fd = (v[2:] - v[:-2]) / 2.0
        ref = a[1:-1] if a is not None else (tr.acc_e * tr.vel_e + tr.acc_n * tr.vel_n)[1:-1] / tr.speed[1:-1]
        # central difference error in a turn: V r^3 dt^2 / 6 (5.4e-6 m/s^2 at 12 m/s, 0.8 deg/s)
        bound = tr.speed.max() * np.max(np.abs(tr.heading_rate)) ** 3 / 6.0
        assert np.max(np.abs(fd - ref)[m]) < 1.01 * bound + 1e-12
    fd_psi = (tr.heading_rad[2:] - tr.heading_rad[:-2]) / 2.0
    assert np.max(np.abs(fd_psi - tr.heading_rate[1:-1])[m]) < 1e-12
    # consistency of the heading with the velocity direction
    assert np.allclose(np.arctan2(tr.vel_e, tr.vel_n), np.angle(np.exp(1j * tr.heading_rad)), atol=1e-12)


def test_turn_rate_and_acceleration_bounds():
    tr = _traj(SPEEDY, dt_s=1.0, duration_s=3 * HOUR)
    rate = math.radians(0.8)
    assert np.max(np.abs(tr.heading_rate)) <= rate * (1 + 1e-12)
    assert np.max(np.abs(np.diff(tr.heading_rad))) <= rate * (1 + 1e-9)
    assert np.max(np.abs(tr.heading_rate)) == pytest.approx(rate)  # turns do happen at the bound
    a_t = (tr.acc_e * tr.vel_e + tr.acc_n * tr.vel_n) / tr.speed
    assert np.max(np.abs(a_t)) <= 0.03 * (1 + 1e-9)
    assert np.max(np.abs(np.diff(tr.speed))) <= 0.03 * (1 + 1e-9)
    # a leg without its own speed goes at the route's speed_m_s
    assert tr.speed[0] == 6.0 and tr.speed[-1] == pytest.approx(6.0, abs=1e-12)
    assert tr.speed.max() == pytest.approx(12.0) and tr.speed.min() == pytest.approx(3.0)
    # the final heading is the last leg's (190 deg, reached turning left from 200), held to the end
    assert math.degrees(tr.heading_rad[-1]) % 360 == pytest.approx(190.0)
    assert np.all(tr.heading_rate[-100:] == 0.0)
    # leg 2 (8 km incl. the speed change) measured from the track
    e, n = enu(tr, tr.lat_rad[0], tr.lon_rad[0])
    runs = [r for r in straight_runs(tr, math.radians(10.0)) if math.cos(tr.heading_rad[r[0]] - math.radians(10)) > 0]
    assert len(runs) == 1
    i, j = runs[0]
    i -= 1  # the run starts with the speed change (nonzero along-track acceleration) right after the turn
    assert abs(np.hypot(e[j] - e[i], n[j] - n[i]) - 8000.0) < 2 * 12.0


@pytest.mark.parametrize("spacing_km", [1.5, 0.4, 2 * 5.0 / math.radians(0.5) / 1e3], ids=["cross", "omega", "half"])
def test_lawnmower_geometry(spacing_km):
    route = dict(LAWN, line_spacing_km=spacing_km)
    tr = _traj(route, dt_s=1.0, duration_s=20 * HOUR)
    lat0, lon0 = tr.lat_rad[0], tr.lon_rad[0]
    e, n = enu(tr, lat0, lon0)
    head = math.radians(30.0)
    u = np.array([math.sin(head), math.cos(head)])
    left = np.array([-u[1], u[0]])
    along = e * u[0] + n * u[1]
    cross = e * left[0] + n * left[1]
    runs = [(i, j) for i, j in straight_runs(tr, head) if j - i > 100]
    s = spacing_km * 1e3
    dx = 5.0 * 1.0  # one step of motion
    # every line is 10 km long (first and last samples within a step of the line ends)
    for i, j in runs[1:-1]:
        assert abs(abs(along[j] - along[i]) - 10_000.0) <= 2 * dx + 1.0
    # line index from the cross position: first sweep 0..5, then back 5..0, ...
    idx = cross[[(i + j) // 2 for i, j in runs]] / s
    k = np.round(idx)
    assert np.max(np.abs(idx - k) * s) < 0.002 * s * 6 + 1.0
    expect = [0, 1, 2, 3, 4, 5, 5, 4, 3, 2, 1, 0, 0, 1, 2]
    assert list(k[:15].astype(int)) == expect
    # the spacing, measured between consecutive lines of the first sweep
    gaps = np.diff(cross[[(i + j) // 2 for i, j in runs[:6]]])
    assert np.all(np.abs(gaps - s) < 0.002 * s + 1.0)
    # it stays in the survey area, all 20 h
    rho = 5.0 / math.radians(0.5)
    assert cross.min() > -2 * rho - 1 and cross.max() < 5 * s + 2 * rho + 1
    # (the zero-offset omega turn at the end of a sweep reaches (1 + sqrt 3) rho beyond the line end)
    reach = (1 + math.sqrt(3.0)) * rho + 1.0
    assert along.min() > -reach and along.max() < 10_000 + reach
    assert np.all((tr.heading_rate == 0.0) | np.isclose(np.abs(tr.heading_rate), math.radians(0.5), rtol=1e-14, atol=0))


def test_racetrack_closes_and_repeats():
    route = dict(kind="racetrack", start_lat_deg=50.0, start_lon_deg=-20.0, speed_m_s=8.0, line_length_km=30.0,
                 width_km=3.0, heading_deg=0.0, turn_rate_deg_s=0.3)
    plan = plan_route(route_spec(route), duration_s=10 * HOUR)
    k = round(plan.period_s)
    tr = _traj(route, dt_s=plan.period_s / k, duration_s=3.2 * plan.period_s)
    # after one and two laps: back at the start with the same heading (+2 pi), same velocity
    for lap in (1, 2, 3):
        d = ground_diff(tr.lat_rad[0], tr.lon_rad[0], tr.lat_rad[lap * k], tr.lon_rad[lap * k], tr.h_m[0])
        assert d < 0.01
        assert tr.heading_rad[lap * k] - tr.heading_rad[0] == pytest.approx(lap * 2 * math.pi, abs=1e-9)
    d = ground_diff(tr.lat_rad[:k], tr.lon_rad[:k], tr.lat_rad[k:2 * k], tr.lon_rad[k:2 * k], tr.h_m[0])
    assert d.max() < 0.01
    # geometry: 30 km legs, 3 km apart (tangent plane at the start; meridian convergence ~ 1e-3 relative)
    e, n = enu(tr, tr.lat_rad[0], tr.lon_rad[0])
    runs = [(i, j) for i, j in straight_runs(tr, 0.0) if j - i > 100]
    i, j = runs[1]
    assert abs(abs(n[j] - n[i]) - 30_000.0) < 2 * 8.0 + 1.0
    assert abs(e[(i + j) // 2] - 3000.0) < 10.0
    # the lap time is the flat-geometry one (two legs, two omega turns since 3 km < 2 rho) up to the closure
    # correction on the ellipsoid: meridians converge, so the southern turn must shift by about
    # 3 km * tan(50 deg) * 30 km / R ~ 17 m more, which changes that omega turn's time by ~ 16 s (near d = 2 rho
    # the omega turn's duration is very sensitive to its offset)
    rate = math.radians(0.3)
    beta = math.acos(0.5 * (1 + 3000.0 / (2 * 8.0 / rate)))
    flat = 2 * 30_000 / 8.0 + 2 * (math.pi + 4 * beta) / rate
    assert -30.0 < plan.period_s - flat < 0.0


def test_waypoints_flown_over():
    wps = [[30.0, 135.0], [30.2, 135.1], [30.1, 135.4], [29.9, 135.2], [29.95, 134.9]]
    route = dict(kind="waypoints", speed_m_s=8.0, waypoints=wps, depth_m=50.0)
    tr = _traj(route, dt_s=1.0, duration_s=6 * HOUR)
    e, n = enu(tr, tr.lat_rad[0], tr.lon_rad[0])
    for lat, lon in wps[1:]:
        class P:  # one point as a trajectory for enu()
            lat_rad = np.array([math.radians(lat)])
            lon_rad = np.array([math.radians(lon)])
            h_m = np.array([-50.0])
        pe, pn = enu(P, tr.lat_rad[0], tr.lon_rad[0])
        # distance from the waypoint to the sampled polyline (straight between samples on the legs)
        ax, ay, bx, by = e[:-1], n[:-1], e[1:], n[1:]
        t = np.clip(((pe - ax) * (bx - ax) + (pn - ay) * (by - ay)) / ((bx - ax) ** 2 + (by - ay) ** 2), 0, 1)
        dist = np.hypot(ax + t * (bx - ax) - pe, ay + t * (by - ay) - pn)
        assert dist.min() < 0.05
    # after the last waypoint: straight on, at constant heading and speed
    assert np.all(tr.heading_rate[-600:] == 0.0) and np.allclose(tr.speed, 8.0)


def test_timing_48h_at_1s():
    _traj(PAPER, dt_s=1.0, duration_s=60.0)
    t0 = time.perf_counter()
    _traj(PAPER, dt_s=1.0, duration_s=48 * HOUR)
    _traj(dict(LAWN, line_spacing_km=0.4), dt_s=1.0, duration_s=48 * HOUR)
    assert (time.perf_counter() - t0) / 2 < 1.0


BAD = [
    (dict(PAPER, colour="red"), "route.colour"),
    (dict(PAPER, speed_m_s=0.0), "route.speed_m_s"),
    (dict(PAPER, speed_m_s="20"), "route.speed_m_s"),
    (dict(PAPER, speed_m_s=True), "route.speed_m_s"),
    (dict(PAPER, turn_rate_deg_s=-1.0), "route.turn_rate_deg_s"),
    (dict(PAPER, max_accel_m_s2=0.0), "route.max_accel_m_s2"),
    (dict(PAPER, depth_m=-5.0), "route.depth_m"),
    (dict(PAPER, start_lat_deg=95.0), "route.start_lat_deg"),
    ({k: v for k, v in PAPER.items() if k != "start_lon_deg"}, "route.start_lon_deg"),
    (dict(PAPER, kind="spiral"), "route.kind"),
    (dict(PAPER, legs=[]), "route.legs"),
    (dict(PAPER, legs=[dict(heading_deg=0.0, length_km=-3.0)]), "route.legs[0].length_km"),
    (dict(PAPER, legs=[dict(heading_deg=0.0, length_km=3.0, duration_h=1.0)]), "route.legs[0].length_km"),
    (dict(PAPER, legs=[dict(heading_deg=0.0, length_km=3.0), dict(heading_deg=9, length_km=1, speed_m_s=2)]),
     "route.legs[1].length_km"),
    (dict(PAPER, legs=[dict(heading_deg=0.0, length_km=3.0, speed=3)]), "route.legs[0].speed"),
    (dict(LAWN, line_count=0), "route.line_count"),
    (dict(LAWN, line_count=2.5), "route.line_count"),
    (dict(LAWN, line_spacing_km=0.0), "route.line_spacing_km"),
    (dict(LAWN, turn_side="up"), "route.turn_side"),
    ({k: v for k, v in LAWN.items() if k != "line_length_km"}, "route.line_length_km"),
    (dict(kind="racetrack", start_lat_deg=0, start_lon_deg=0, speed_m_s=5, line_length_km=-1, width_km=1,
          heading_deg=0), "route.line_length_km"),
    (dict(kind="waypoints", speed_m_s=5.0, waypoints=[[0, 0]]), "route.waypoints"),
    (dict(kind="waypoints", speed_m_s=5.0, waypoints=[[0, 0], [0, "1"]]), "route.waypoints[1]"),
    (dict(kind="waypoints", speed_m_s=5.0, waypoints=[[0, 0], [0, 1], [0.01, 1.0]]), "route.waypoints[2]"),
    (dict(kind="waypoints", speed_m_s=5.0, waypoints=[[0, 0], [0, 1]], start_lat_deg=3.0), "route.start_lat_deg"),
    # a 48 h leg north from 60 N would cross the pole
    (dict(PAPER, start_lat_deg=60.0), "route"),
]


@pytest.mark.parametrize("route,key", BAD, ids=[k for _, k in BAD])
def test_bad_input_names_the_key(route, key):
    with pytest.raises(InputError) as info:
        _traj(route, dt_s=1.0, duration_s=48 * HOUR, source="scen.toml")
    assert info.value.key == key and info.value.file == "scen.toml"
    assert "scen.toml" in str(info.value)


@pytest.mark.parametrize("dt,dur,key", [(0.0, 10.0, "dt_s"), (1.0, -1.0, "duration_s"), (math.nan, 1.0, "dt_s")])
def test_bad_sampling(dt, dur, key):
    with pytest.raises(InputError) as info:
        _traj(PAPER, dt_s=dt, duration_s=dur)
    assert info.value.key == key
