"""Route planning: the label-setting search over the grid of moves on the start -> goal line (`mission.planning`
describes the graph, the covariance along a path and the search), planning on a map file, and route files.

`mission.planning` holds the planner's model (`planning_model`, `predict_path`); this module searches with it.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.ins import earth
from rapins_grav.ins.state_layout import INS
from rapins_grav.mission.planning import (APPROXIMATION, DEFAULT_MAX_DETOUR, LABELS_PER_NODE, MOVES, SAMPLES_PER_HALF,
                                          VEL_CURRENT, PathPrediction, PlanningModel, _local, _rows, _sigma, _step,
                                          planning_model, predict_path)


@dataclass(frozen=True)
class Plan:
    """A planned route and what the planner predicts for it (and for the direct route)."""

    waypoints_deg: np.ndarray      # (W, 2) lat, lon
    mode: str
    path: PathPrediction           # the planner's sigma along the planned route
    direct: PathPrediction         # ... along the direct route
    grid_km: float
    labels: int                    # labels expanded (search effort)
    max_sigma_m: float | None
    max_detour: float | None

    @property
    def length_m(self) -> float:
        return self.path.length_m

    @property
    def detour(self) -> float:
        return self.path.length_m / max(self.direct.length_m, 1e-9)

    @property
    def duration_s(self) -> float:
        return float(self.path.time_s[-1])


class _Grid:
    """Nodes (i along 0..N, j across -J..J) on the start -> goal line; positions in rad."""

    def __init__(self, model, start, goal, d_m, half_width_m):
        self.lat0, self.lon0 = math.radians(start[0]), math.radians(start[1])
        lat1, lon1 = math.radians(goal[0]), math.radians(goal[1])
        my, mx = _local(self.lat0, self.lon0, model.lat_mid_rad)
        dn, de = (lat1 - self.lat0) * my, (lon1 - self.lon0) * mx
        self.dist = math.hypot(dn, de)
        self.n = max(1, int(round(self.dist / d_m)))
        self.d = self.dist / self.n
        self.jmax = max(0, int(half_width_m // self.d))
        self.axis = math.atan2(de, dn)
        self.dlat, self.dlon = lat1 - self.lat0, lon1 - self.lon0
        self.perp = (-math.sin(self.axis) * self.d / my, math.cos(self.axis) * self.d / mx)
        ii, jj = np.meshgrid(np.arange(self.n + 1), np.arange(-self.jmax, self.jmax + 1), indexing="ij")
        self.lat = self.lat0 + ii / self.n * self.dlat + jj * self.perp[0]
        self.lon = self.lon0 + ii / self.n * self.dlon + jj * self.perp[1]
        self.ok = model.on_map(self.lat, self.lon)

    def index(self, i, j):
        return i * (2 * self.jmax + 1) + (j + self.jmax)

    def ij(self, k):
        return k // (2 * self.jmax + 1), k % (2 * self.jmax + 1) - self.jmax

    def position(self, i, j):
        return self.lat0 + i / self.n * self.dlat + j * self.perp[0], self.lon0 + i / self.n * self.dlon \
            + j * self.perp[1]


def _edge_tables(model, g: _Grid):
    """Per move: (Phi, Q, c, n_meas) of a half move, its geographic heading and length; per (node, move) the
    measurement rows of each half (2, S, 25) and whether the move stays on the map."""
    my, mx = _local(g.lat0, g.lon0, model.lat_mid_rad)
    n_nodes = (g.n + 1) * (2 * g.jmax + 1)
    heads, lengths, pieces = [], [], []
    for di, dj in MOVES:
        dn = di * (g.dlat / g.n) * my + dj * g.perp[0] * my
        de = di * (g.dlon / g.n) * mx + dj * g.perp[1] * mx
        heads.append(math.atan2(de, dn))
        lengths.append(math.hypot(dn, de))
        pieces.append(model.piece(heads[-1], 0.5 * lengths[-1]))
    phi = np.array([p[0] for p in pieces])
    q = np.array([p[1] for p in pieces])
    c = np.array([p[2] for p in pieces])
    nm = np.array([p[3] for p in pieces])
    ii, jj = np.divmod(np.arange(n_nodes), 2 * g.jmax + 1)
    jj = jj - g.jmax
    lat_a, lon_a = g.position(ii, jj)
    J = np.zeros((n_nodes, MOVES.shape[0], 2, SAMPLES_PER_HALF, model.n_states))
    valid = np.zeros((n_nodes, MOVES.shape[0]), dtype=bool)
    target = -np.ones((n_nodes, MOVES.shape[0]), dtype=np.int64)
    f = (np.arange(2 * SAMPLES_PER_HALF) + 0.5) / (2 * SAMPLES_PER_HALF)
    for m, (di, dj) in enumerate(MOVES):
        i2, j2 = ii + di, jj + dj
        inside = (i2 >= 0) & (i2 <= g.n) & (np.abs(j2) <= g.jmax)
        k2 = np.where(inside, g.index(np.clip(i2, 0, g.n), np.clip(j2, -g.jmax, g.jmax)), 0)
        lat_b, lon_b = g.position(i2, j2)
        la = lat_a[:, None] + f[None] * (lat_b - lat_a)[:, None]
        lo = lon_a[:, None] + f[None] * (lon_b - lon_a)[:, None]
        on = model.on_map(la, lo).all(axis=1) & g.ok.ravel() & inside & g.ok.ravel()[k2]
        J[:, m] = _rows(model, c[m], la, lo).reshape(n_nodes, 2, SAMPLES_PER_HALF, model.n_states)
        valid[:, m] = on
        target[:, m] = np.where(on, k2, -1)
    return phi, q, c, nm, np.array(heads), np.array(lengths), J, valid, target


PROGRESS_EVERY = 256             # expansions between two progress reports of the search
def _search(model, g: _Grid, tables, mode: str, max_sigma_m, max_length_m, progress=None):
    """Label-setting search; returns (goal label or None, labels list, expanded count). `progress(fraction)`: an
    estimate of the share done, every PROGRESS_EVERY expansions: the popped length over the longest allowed (least
    final sigma: the labels are popped by length and the search ends when none is left), else the farthest node
    reached along the start -> goal axis (the A* front)."""
    phi, q, c, nm, heads, lengths, J, valid, target = tables
    start, goal = g.index(0, 0), g.index(g.n, 0)
    my, mx = _local(g.lat0, g.lon0, model.lat_mid_rad)
    glat, glon = g.lat.ravel(), g.lon.ravel()
    lat1, lon1 = glat[goal], glon[goal]
    to_goal = np.hypot((glat - lat1) * my, (glon - lon1) * mx)
    v = model.speed_m_s
    P0 = model.p0.copy()
    s0 = float(_sigma(P0))
    # label: [node, time, length, sigma, peak, parent, P, alive]
    labels = [[start, 0.0, 0.0, s0, s0, -1, P0, True]]
    at_node = {start: [0]}

    def key(lab):
        if mode == "time":
            return lab[1] + to_goal[lab[0]] / v
        if mode == "final":
            return lab[2]
        return lab[4]

    def crit(lab):
        if len(lab) > 8:
            return lab[8]
        P = lab[6]
        pos, vel = P[INS.north, INS.north] + P[INS.east, INS.east], float(sum(P[i, i] for i in VEL_CURRENT))
        lab.append((lab[1] if mode == "time" else lab[2] if mode == "final" else lab[4], pos, vel))
        return lab[8]

    crit(labels[0])
    heap = [(key(labels[0]), 0)]
    best_goal, expanded = None, 0
    front = 0.0
    while heap:
        _, li = heapq.heappop(heap)
        lab = labels[li]
        if not lab[7]:
            continue
        node = lab[0]
        if progress is not None:
            front = max(front, lab[2] / max_length_m if mode == "final" else (node // (2 * g.jmax + 1)) / g.n)
            if expanded % PROGRESS_EVERY == 0:
                progress(min(front, 0.99))
        if node == goal:
            if mode in ("time", "peak"):
                return li, labels, expanded
            if best_goal is None or lab[3] < labels[best_goal][3]:
                best_goal = li
            continue
        expanded += 1
        ms = np.flatnonzero(valid[node])
        if not ms.size:
            continue
        newlen = lab[2] + lengths[ms]
        keep = newlen + to_goal[target[node, ms]] <= max_length_m * (1 + 1e-9)
        ms, newlen = ms[keep], newlen[keep]
        if not ms.size:
            continue
        P = np.broadcast_to(lab[6], (ms.size, model.n_states, model.n_states))
        P1 = _step(model, P, phi[ms], q[ms], J[node, ms, 0], nm[ms])
        P2 = _step(model, P1, phi[ms], q[ms], J[node, ms, 1], nm[ms])
        s1, s2 = _sigma(P1), _sigma(P2)
        peak = np.maximum(lab[4], np.maximum(s1, s2))
        for a, m in enumerate(ms):
            if max_sigma_m is not None and peak[a] > max_sigma_m:
                continue
            new = [int(target[node, m]), lab[1] + lengths[m] / v, float(newlen[a]), float(s2[a]), float(peak[a]),
                   li, P2[a], True]
            if _admit(labels, at_node, new, crit):
                labels.append(new)
                heapq.heappush(heap, (key(new), len(labels) - 1))
                at_node[new[0]].append(len(labels) - 1)
    return best_goal, labels, expanded


def _admit(labels, at_node, new, crit) -> bool:
    """Dominance pruning at the new label's node (tolerance 0.1 %); at most LABELS_PER_NODE alive labels.
    `at_node[node]` lists the alive labels of a node (kept up to date here)."""
    c_new = crit(new)
    alive = at_node.setdefault(new[0], [])
    for i in alive:
        c = labels[i][8]
        if c[0] <= c_new[0] * (1 + 1e-3) + 1e-12 and c[1] <= c_new[1] * (1 + 1e-3) + 1e-12 \
                and c[2] <= c_new[2] * (1 + 1e-3) + 1e-12:
            return False
    keep = []
    for i in alive:
        c = labels[i][8]
        if c_new[0] <= c[0] and c_new[1] <= c[1] and c_new[2] <= c[2]:
            labels[i][7] = False
        else:
            keep.append(i)
    if len(keep) >= LABELS_PER_NODE:
        # keep the best objective; drop the worst position variance among the rest (possibly the new one)
        best = min(keep, key=lambda i: labels[i][8][0])
        worst = max((i for i in keep if i != best), key=lambda i: labels[i][8][1])
        if labels[worst][8][0] >= c_new[0] or labels[worst][8][1] >= c_new[1]:
            labels[worst][7] = False
            keep.remove(worst)
        else:
            alive[:] = keep
            return False
    alive[:] = keep
    return True


def _waypoints(labels, li, g: _Grid) -> np.ndarray:
    nodes = []
    while li >= 0:
        nodes.append(labels[li][0])
        li = labels[li][5]
    nodes = nodes[::-1]
    ij = np.array([g.ij(k) for k in nodes])
    keep = [0]
    for a in range(1, len(nodes) - 1):
        d1, d2 = ij[a] - ij[a - 1], ij[a + 1] - ij[a]
        if d1[0] * d2[1] - d1[1] * d2[0] != 0 or np.dot(d1, d2) <= 0:
            keep.append(a)
    keep.append(len(nodes) - 1)
    out = []
    for a in keep:
        la, lo = g.position(*ij[a])
        out.append((math.degrees(la), math.degrees(lo)))
    return np.array(out)


SIMPLIFY_TOLERANCE = 0.01       # a waypoint goes if the route without it is at most 1 % worse in its objective
def _simplify(model, wps, mode, max_sigma_m, max_len):
    """Drop the grid path's waypoints whose removal (a straight leg instead of the stair steps) keeps the route
    within its constraints and worsens its objective (final sigma, or time) by at most SIMPLIFY_TOLERANCE."""
    def score(w):
        p = predict_path(model, w[:, 0], w[:, 1])
        ok = p.length_m <= max_len * (1 + 1e-9) and (max_sigma_m is None or p.max_sigma_m <= max_sigma_m)
        return p, ok, (p.final_sigma_m if mode == "final" else p.time_s[-1])

    path, _, best = score(wps)
    changed = True
    while changed and len(wps) > 2:
        changed = False
        for i in range(1, len(wps) - 1):
            trial = np.delete(wps, i, axis=0)
            p, ok, val = score(trial)
            if ok and val <= best * (1 + SIMPLIFY_TOLERANCE) and np.all(model.on_map(np.radians(trial[:, 0]),
                                                                                     np.radians(trial[:, 1]))):
                wps, path, best, changed = trial, p, min(best, val), True
                break
    return wps, path


def plan_route(model: PlanningModel, start_deg, goal_deg, *, max_sigma_m: float | None = None,
               max_detour: float | None = None, grid_km: float | None = None, progress=None) -> Plan:
    """Plan a route from `start_deg` to `goal_deg` ((lat, lon) degrees) on the model's map: least time with the
    predicted sigma <= max_sigma_m, or least final sigma within max_detour x the direct length (see the module
    docstring). InputError: a point off the map, an unreachable sigma bound (with the best achievable).
    `progress(fraction)`: the search's estimated share done (`_search`), 1 when the route is simplified."""
    for what, p in (("start", start_deg), ("goal", goal_deg)):
        if not bool(np.all(model.on_map(np.radians(p[0]), np.radians(p[1])))):
            lat, lon = model.info["lat"].values, model.info["lon"].values
            raise InputError(f"the {what} {p[0]:.4f},{p[1]:.4f} is off the map (lat {lat[0]:.3f}..{lat[-1]:.3f}, "
                             f"lon {lon[0]:.3f}..{lon[-1]:.3f} deg)", key="--from" if what == "start" else "--to")
    if max_sigma_m is not None and not (math.isfinite(max_sigma_m) and max_sigma_m > 0):
        raise InputError(f"expected a sigma bound above 0 m, got {max_sigma_m!r}", key="--max-sigma-m")
    if max_detour is not None and not (math.isfinite(max_detour) and max_detour >= 1.0):
        raise InputError(f"expected a detour factor of at least 1 (the direct route), got {max_detour!r}",
                         key="--max-detour")
    direct = predict_path(model, [start_deg[0], goal_deg[0]], [start_deg[1], goal_deg[1]])
    if direct.length_m < 1e3:
        raise InputError(f"the start and the goal are {direct.length_m:.0f} m apart: nothing to plan",
                         key="--to")
    d_m = (grid_km * 1e3) if grid_km is not None else max(1500.0, direct.length_m / 40.0)
    if not (math.isfinite(d_m) and d_m > 0):
        raise InputError(f"expected a grid spacing above 0 km, got {grid_km!r}", key="--grid-km")
    detour = max_detour if max_detour is not None else DEFAULT_MAX_DETOUR
    half = 0.5 * direct.length_m * math.sqrt(max(detour ** 2 - 1.0, 0.0))
    g = _Grid(model, start_deg, goal_deg, d_m, half)
    tables = _edge_tables(model, g)
    max_len = detour * g.dist
    mode = "time" if max_sigma_m is not None else ("final" if max_detour is not None else "time")
    li, labels, expanded = _search(model, g, tables, mode, max_sigma_m, max_len, progress)
    if li is None:
        if max_sigma_m is None:
            raise InputError("no route on the map joins the start and the goal within the detour", key="--to")
        lb, labs, _ = _search(model, g, tables, "peak", None, max_len)
        best = labs[lb][4] if lb is not None else float("nan")
        raise InputError(f"no route keeps the predicted sigma below {max_sigma_m:g} m (within a detour of "
                         f"{detour:g} x); the best achievable is {best:.0f} m", key="--max-sigma-m")
    wps = _waypoints(labels, li, g)
    wps, path = _simplify(model, wps, mode, max_sigma_m, max_len)
    if progress is not None:
        progress(1.0)
    return Plan(wps, {"time": "least time, sigma <= max_sigma_m", "final": "least final sigma within the detour"}
                [mode], path, direct, g.d / 1e3, expanded, max_sigma_m, max_detour)


ON_MAP_MARGIN_M = 3000.0         # nodes keep this far from the map's edge (INS drift, the map stencil)
def default_scenario_path():
    """The sensors the planner assumes without --scenario: scenarios/survey_lawnmower.toml (the demo's damped
    RAPINS and 0.7 mGal gravimeter), from the source tree or the copy a wheel installs under share/."""
    import sys
    from pathlib import Path

    for base in (Path(__file__).resolve().parents[2] / "scenarios", Path(sys.prefix) / "share" / "rapins-grav"
                 / "scenarios"):
        if (base / "survey_lawnmower.toml").is_file():
            return base / "survey_lawnmower.toml"
    raise InputError("no default scenario found (scenarios/survey_lawnmower.toml); pass --scenario",
                     key="--scenario")


def _on_map(sampler, margin_m):
    def covers(lat_rad, lon_rad):
        lat, lon = np.broadcast_arrays(np.asarray(lat_rad, float), np.asarray(lon_rad, float))
        r_m, r_n = earth.radii(lat)
        dl, dn = margin_m / r_m, margin_m / (r_n * np.cos(lat))
        ok = np.ones(lat.shape, dtype=bool)
        for a, b in ((dl, 0 * dn), (-dl, 0 * dn), (0 * dl, dn), (0 * dl, -dn)):
            ok &= sampler.covers(lat + a, lon + b)
        return ok
    return covers


def plan_on_map(map_ds: xr.Dataset, start_deg, goal_deg, speed_m_s: float, *, cfg=None,
                max_sigma_m=None, max_detour=None, grid_km=None, window_km: float = 20.0, map_name: str = "map",
                progress=None):
    """Plan on a map product with the sensors of scenario `cfg` (a Scenario or a resolved configuration; default:
    `default_scenario_path()`). Returns (Plan, information Dataset, PlanningModel). `progress`: as `plan_route`."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.information import check_speed, information_dataset
    from rapins_grav.mission.scenario import parse_scenario

    speed = check_speed(speed_m_s)
    sc = parse_scenario(cfg if cfg is not None else load_scenario(default_scenario_path()))
    lat = map_ds["lat"].values
    lon = map_ds["lon"].values
    for what, p in (("start", start_deg), ("goal", goal_deg)):
        if not (lat[0] <= p[0] <= lat[-1] and lon[0] <= p[1] <= lon[-1]):
            raise InputError(f"the {what} {p[0]:.4f},{p[1]:.4f} is off the map (lat {lat[0]:.3f}..{lat[-1]:.3f}, "
                             f"lon {lon[0]:.3f}..{lon[-1]:.3f} deg)", key="--from" if what == "start" else "--to")
    d_km = 111.0 * math.hypot(goal_deg[0] - start_deg[0],
                              (goal_deg[1] - start_deg[1]) * math.cos(math.radians(start_deg[0])))
    detour = max_detour if max_detour is not None else DEFAULT_MAX_DETOUR
    half_deg = 0.5 * d_km * math.sqrt(max(detour ** 2 - 1.0, 0.0)) / 111.0
    pad = max(1.2, half_deg + 0.5)
    sub = map_ds.sel(lat=slice(min(start_deg[0], goal_deg[0]) - pad, max(start_deg[0], goal_deg[0]) + pad),
                     lon=slice(min(start_deg[1], goal_deg[1]) - pad / math.cos(math.radians(start_deg[0])),
                               max(start_deg[1], goal_deg[1]) + pad / math.cos(math.radians(start_deg[0]))))
    info = information_dataset(sub, speed_m_s=speed, scenario=sc, window_km=window_km, map_name=map_name)
    from rapins_grav.mission.information import map_noise

    noise = map_noise(sub, speed_m_s=speed, scenario=sc, map_name=map_name)
    lat_mid = math.radians(0.5 * (start_deg[0] + goal_deg[0]))
    model = planning_model(sc, info, noise, lat_mid_rad=lat_mid, duration_h=detour * d_km * 1e3 / speed / 3600.0,
                           on_map=_on_map(noise.map_sampler, ON_MAP_MARGIN_M))
    plan = plan_route(model, start_deg, goal_deg, max_sigma_m=max_sigma_m, max_detour=max_detour, grid_km=grid_km,
                      progress=progress)
    return plan, info, model


def route_gravity(map_path, map_ds: xr.Dataset, scenario=None) -> dict:
    """The [gravity] keys a prediction of a route planned on the map file `map_path` needs to use that map with the
    planner's map error: map_file (absolute path), map_error_mgal and map_error_corr_km (the map's own error from
    its attributes as `map make` writes them, else those of `scenario`'s [gravity] table (a mission.scenario.
    Scenario), else none: as `information.map_noise` reads them)."""
    from pathlib import Path

    if "map_error_mgal" in map_ds.attrs:
        err = (float(map_ds.attrs["map_error_mgal"]), float(map_ds.attrs.get("map_error_corr_km", 10.0)))
    elif scenario is not None and scenario.gravity is not None:
        err = (scenario.gravity.map_error_mgal, scenario.gravity.map_error_corr_km)
    else:
        err = (0.0, 10.0)
    return {"map_file": str(Path(map_path).resolve()), "map_error_mgal": err[0], "map_error_corr_km": err[1]}


def route_table(plan: Plan, *, depth_m: float = 100.0, gravity: dict | None = None) -> dict:
    """The plan as a scenario's [route] table (waypoints, rhumb lines, speed, depth) plus a [plan] table of what
    the planner predicts (duration_h: the travel time, for the scenario's duration) and, when the plan was made on
    a map file, a [gravity] table (`route_gravity`) that `with_route` applies. max_sigma_m / max_detour are
    written only when the plan was given them."""
    table = {"mode": plan.mode, "duration_h": plan.duration_s / 3600.0, "length_km": plan.length_m / 1e3,
             "direct_length_km": plan.direct.length_m / 1e3, "detour": plan.detour,
             "predicted_sigma_final_m": plan.path.final_sigma_m, "predicted_sigma_max_m": plan.path.max_sigma_m,
             "predicted_sigma_rms_m": plan.path.rms_sigma_m,
             "direct_sigma_final_m": plan.direct.final_sigma_m, "direct_sigma_max_m": plan.direct.max_sigma_m}
    if plan.max_sigma_m is not None:
        table["max_sigma_m"] = float(plan.max_sigma_m)
    if plan.max_detour is not None:
        table["max_detour"] = float(plan.max_detour)
    table.update(grid_km=plan.grid_km, labels_expanded=plan.labels, approximation=APPROXIMATION)
    out = {"route": {"kind": "waypoints", "speed_m_s": plan.path.length_m / plan.duration_s,
                     "depth_m": float(depth_m),
                     "waypoints": [[round(float(a), 6), round(float(b), 6)] for a, b in plan.waypoints_deg]},
           "plan": table}
    if gravity:
        out["gravity"] = dict(gravity)
    return out


def write_route(plan: Plan, path, *, depth_m: float = 100.0, header: str = "", gravity: dict | None = None) -> None:
    """ROUTE.toml (atomic): [route] for a scenario, [plan] with the planner's prediction and, with `gravity`
    (`route_gravity`), the map and map error the plan assumed."""
    import tomli_w

    from rapins_grav.atomic import atomic_write

    text = tomli_w.dumps(route_table(plan, depth_m=depth_m, gravity=gravity))
    head = "".join(f"# {line}\n" for line in header.splitlines()) if header else ""

    def w(tmp):
        with open(tmp, "w") as fh:
            fh.write(head + text)
    atomic_write(path, w)


def read_route(path) -> tuple[dict, dict]:
    """([route], [plan] or {}) of a route file; InputError if it has no [route] table."""
    route, plan, _ = read_route_file(path)
    return route, plan


def read_route_file(path) -> tuple[dict, dict, dict]:
    """([route], [plan] or {}, [gravity] or {}) of a route file; InputError if it has no [route] table or a
    [plan] / [gravity] that is not a table."""
    import tomllib
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise InputError("route file not found (expected a TOML file with a [route] table)", file=str(path))
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc})", file=str(path)) from None
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text file", file=str(path)) from None
    if not isinstance(data.get("route"), dict):
        raise InputError("has no [route] table", file=str(path), key="route")
    for key in ("plan", "gravity"):
        if not isinstance(data.get(key, {}), dict):
            raise InputError("expected a table", file=str(path), key=key)
    return data["route"], data.get("plan", {}), data.get("gravity", {})


def with_route(cfg: dict, route_path, *, keep_duration: bool = False, keep_keys=()) -> dict:
    """A copy of scenario `cfg` flying the route of `route_path`; its duration becomes the route's travel time
    ([plan] duration_h) unless `keep_duration`; the route file's [gravity] keys (the map file and map error the
    plan was made with) replace the scenario's (the map file replaces an area or model), except the dotted keys in
    `keep_keys` (e.g. "gravity.map_error_mgal" given by --set)."""
    import copy

    from rapins_grav.gravity.environment import exclusive_sources

    route, plan, gravity = read_route_file(route_path)
    out = copy.deepcopy(cfg)
    out["route"] = route
    if not keep_duration and isinstance(plan.get("duration_h"), (int, float)):
        out["duration_h"] = float(plan["duration_h"])
    keep = {k.split(".", 1)[1] for k in keep_keys if k.startswith("gravity.")}
    gravity = {k: v for k, v in gravity.items() if k not in keep}
    if gravity and isinstance(out.get("gravity"), dict):
        out["gravity"] = exclusive_sources({**out["gravity"], **gravity}, set(gravity) | keep)
    return out
