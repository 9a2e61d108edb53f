"""One run of a scenario: truth -> environment -> sensors -> RAPINS -> gravimeter -> fusion -> evaluation.

`run_scenario(cfg, seed=...)` returns a RunResult (an xarray Dataset that follows the data contract of result.nc, and
the summary dict of summary.json). Nothing here reads or writes files except through `outputs.write_outputs`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import tomli_w
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.faults import FaultConfig, blunder_map, outlier_readings
from rapins_grav.ins import earth
from rapins_grav.ins.rapins import damping_gains, navigate, navigation_errors
from rapins_grav.ins.sensors import realize_sensor_errors, stream
from rapins_grav.mission import estimators as estimator_registry
from rapins_grav.mission import evaluate, recorded_route
from rapins_grav.mission.check import MAX_CHECK_POINTS, check_scenario  # noqa: F401 (re-exported)
from rapins_grav.mission.config import check_seed
from rapins_grav.mission.scenario import Scenario
from rapins_grav.mission.progress import Progress
from rapins_grav.units import ARCMIN, ARCSEC, HOUR, MGAL
from rapins_grav.version import __version__


@dataclass(frozen=True)
class RunResult:
    dataset: xr.Dataset
    summary: dict
    internals: dict = field(default_factory=dict, repr=False)  # traj, nav, sensors, env, meas (for tests/figures)
    products: dict = field(default_factory=dict, repr=False)   # further files by name (xr.Dataset): map_posterior.nc


@dataclass(frozen=True)
class Simulation:
    """What the simulator made for one run: truth, environment, sensors, the navigator's output, the gravimeter."""

    traj: object                 # ins.trajectory.Trajectory (truth)
    gains: object                # ins.damping.DampingGains (at the start of the track, computed once per run)
    sensors: object              # ins.sensors.SensorErrors
    nav: object                  # the navigator's output (ins.rapins.navigate)
    err: dict                    # navigation errors against the truth (ins.rapins.navigation_errors)
    gc: object = None            # gravity.environment.GravityConfig
    env: object = None           # gravity.environment.GravityEnvironment
    dg: np.ndarray | None = None     # true anomaly along the truth track, m/s^2
    xi: np.ndarray | None = None     # true deflections along the truth track, rad
    eta: np.ndarray | None = None
    meas: object = None          # gravity.gravimeter processed measurements
    faults: dict = field(default_factory=dict)  # injected faults: "map_blunders" (map-shaped mask), "outliers" (M,)
    recorded: dict | None = None  # a recorded-track mission's summary block (mission.recorded_route)


def run_scenario(cfg: dict | Scenario, *, seed: int | None = None, progress: bool | Progress = False,
                 keep_internals: bool = False, parallel: bool = False) -> RunResult:
    """Simulate scenario `cfg` for run `seed` (default: simulation.seed). `cfg`: a configuration resolved by
    config.load_scenario, checked here once (`check.check_scenario`: parsed, and the map's coverage of the route),
    or the Scenario that check_scenario returned.

    BLAS runs on one thread: the hot linear algebra is many small matrices (batched 48x48 expm in the error model,
    GTSAM's own elimination), where threaded OpenBLAS is slower (docs/gtsam.md), and sweeps run one
    process per core anyway. progress: True for a bar on stderr over the run's stages (weighted by their cost,
    see `run_stages`), or a caller's `Progress` made from `run_stages(scenario, ...)` (then not finished here).
    parallel: the batch smoother in a second process beside the online one (`mission.fusion.run_fusion`; the
    same numbers), for a single run on a machine of its own, not for a sweep's workers.
    """
    from threadpoolctl import threadpool_limits

    seed = None if seed is None else check_seed(seed, "seed")
    sc = cfg if isinstance(cfg, Scenario) else check_scenario(cfg)
    seed = sc.simulation.seed if seed is None else seed
    own = not isinstance(progress, Progress)   # a caller's bar (e.g. with an outputs stage) is finished by it
    bar = Progress(stages=run_stages(sc), enabled=bool(progress)) if own else progress
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            res = _run(sc, seed, bar, keep_internals, parallel)
    except BaseException:
        bar.clear()  # the error message must start on a clean line
        raise
    if own:
        bar.finish()
    return res


# Measured cost of each stage, the progress bar's weights: (fixed s, s per unit), the unit being a navigator step
# (simulation.step_s) or a fusion epoch (fusion.epoch_s). From timing_s of summary.json on the 2-core reference
# machine: survey_lawnmower 8 h and 24 h, paper_damped 48 h. Only the ratios matter; they need not be exact for the
# bar to advance with the work (tests/test_progress.py checks it does). The estimators' own costs are in their
# registry entries (mission.estimators), one stage each.
STAGE_COST = {
    "trajectory": (0.0, 2e-7),
    "gravity field and map": (1.5, 0.0),      # the truth field and map products of the area (first run in a process)
    "sensors": (0.0, 2e-7),
    "RAPINS navigator": (0.0, 7e-7),
    "gravimeter": (0.0, 1e-6),                # processing and the gravity outputs
    "fusion: evaluation": (0.1, 0.7e-3),
    "outputs": (0.0, 1e-7),                   # result.nc and summary.json
    "figures": (0.4, 0.0),                    # + "gravity figures" with a [gravity] table
    "gravity figures": (0.8, 0.0),
}
ONLINE_STAGE = estimator_registry.bound_owner("filtering").stage   # "fusion: fixed-lag smoother"


def run_stages(sc: Scenario, *, outputs: bool = False) -> list[tuple[str, float]]:
    """The stages of a run of scenario `sc` in order, each with its estimated cost (s on the reference machine);
    `outputs`: include writing result.nc, summary.json and the figures."""

    def cost(name, units=0.0, on=True):
        fixed, per = STAGE_COST[name]
        return (fixed + per * units) * bool(on)

    hours = sc.duration_h
    steps = hours * HOUR / sc.step_s
    gravity = sc.gravity is not None
    stages = [("trajectory", cost("trajectory", steps))]
    if gravity:
        stages.append(("gravity field and map", cost("gravity field and map")))
    stages += [("sensors", cost("sensors", steps)), ("RAPINS navigator", cost("RAPINS navigator", steps))]
    if gravity:
        stages.append(("gravimeter", cost("gravimeter", steps)))
    fusion = sc.fusion
    if fusion is not None:
        epochs = hours * HOUR / fusion.epoch_s
        stages += [(e.stage, e.cost[0] + e.cost[1] * epochs)
                   for e in estimator_registry.run_order(list(fusion.estimators))]
        stages.append(("fusion: evaluation", cost("fusion: evaluation", epochs)))
    if outputs:
        figures = sc.output.figures
        stages.append(("outputs", cost("outputs", steps) + cost("figures", on=figures)
                       + cost("gravity figures", on=figures and gravity)))
    return stages


def _run(sc: Scenario, seed: int, bar, keep_internals: bool, parallel: bool = False) -> RunResult:
    timing: dict[str, float] = {}
    t_all = time.perf_counter()
    sim = simulate(sc, seed, bar, timing)
    ds = ins_dataset(sc, sim)
    summary = ins_summary(sc, seed, sim)
    if sim.recorded is not None:
        summary["recorded_track"] = sim.recorded
    internals = {"traj": sim.traj, "nav": sim.nav, "sensors": sim.sensors, "gains": sim.gains, "err": sim.err}
    if sim.meas is not None:
        t0 = time.perf_counter()
        ds, summary["gravity"] = gravity_outputs(sc, ds, sim)
        timing["gravimeter"] += time.perf_counter() - t0
        bar.step("gravimeter")
        internals.update(env=sim.env, meas=sim.meas, gc=sim.gc)
    traj, nav, gains, env, meas, faults = sim.traj, sim.nav, sim.gains, sim.env, sim.meas, sim.faults
    if not keep_internals:
        # the sensor errors, the INS errors and the true gravity along the track (~20 arrays of the navigator's
        # length, 0.4 GB on a 30-day mission) are in the outputs already: free them before the fusion
        del sim
        internals = {}
        traj, nav = _fusion_view(traj, nav)
    products = {}
    if sc.fusion is not None:
        from rapins_grav.mission.fusion import run_fusion

        fused = run_fusion(sc, traj=traj, nav=nav, gains=gains, env=env, meas=meas, progress=bar, faults=faults,
                           parallel=parallel)
        ds = ds.merge(fused.dataset)
        summary.update(fused.summary)
        timing.update(fused.timing)
        internals["fusion"] = fused
        products = fused.products
    timing["total_run"] = time.perf_counter() - t_all
    summary["timing_s"] = {k: round(v, 4) for k, v in timing.items()}
    ds.attrs.update({
        "title": f"rapins-grav run of scenario {sc.name}",
        "scenario": sc.name,
        "seed": seed,
        "package_version": __version__,
        "Conventions": "CF-1.8",
        "error_convention": "error = computed - true",
        "configuration_toml": tomli_w.dumps(sc.table),
    })
    return RunResult(ds, summary, internals if keep_internals else {}, products)


# the navigator's and the truth's per-step arrays the fusion never reads (it reads the INS track, its velocity, the
# platform azimuth, the specific force and the rate gyro to build the problem, and the true track and the INS
# attitude errors to evaluate): 11 and 6 arrays of the navigator's length, 0.2 GB on a 30-day mission at 2 s
_NAV_UNREAD = ("vel_u", "c_pn", "f_z_platform")
_TRAJ_UNREAD = ("vel_u", "acc_e", "acc_n", "acc_u", "heading_rate", "speed")


def _fusion_view(traj, nav):
    """(traj, nav) without the arrays the fusion does not read (None there), so that they are freed before it."""
    return (dataclasses.replace(traj, **dict.fromkeys(_TRAJ_UNREAD)),
            dataclasses.replace(nav, **dict.fromkeys(_NAV_UNREAD)))


def map_seed(seed: int) -> int:
    """The seed of run `seed`'s map-error realization (its own "map" stream)."""
    return int(stream(seed, "map").integers(2**31))


def simulate(sc: Scenario, seed: int, bar, timing: dict) -> Simulation:
    """The simulated world of run `seed` of scenario `sc`: truth trajectory, gravity environment, sensor errors,
    the RAPINS navigator and the gravimeter (each stochastic part from its own seeded stream). `timing` gets one
    entry per stage, s."""
    src = sc.source
    t0 = time.perf_counter()
    traj, motion = recorded_route.route_trajectory(sc)   # motion: a recorded route's, else None
    track = None if motion is None else sc.route.track
    timing["trajectory"] = time.perf_counter() - t0
    gains = damping_gains(sc.damping, float(traj.lat_rad[0]), src)
    gc = sc.gravity
    bar.step("trajectory")

    env = dg = xi = eta = None
    if gc is not None:  # the true field at the true positions
        from rapins_grav.gravity.environment import build_environment

        t0 = time.perf_counter()
        env = build_environment(gc, map_seed(seed), src, track=(traj.lat_rad, traj.lon_rad, traj.time_s),
                                residual_seed=int(stream(seed, "residual").integers(2**31)))
        if track is not None:   # the truth along the track is the record's anomaly, not the field
            env = recorded_route.with_recorded_truth(env, track)
        dg = _sample_along(env.truth_dg, traj) * MGAL
        if env.truth_xi is not None:
            xi = _sample_along(env.truth_xi, traj) * ARCSEC
            eta = _sample_along(env.truth_eta, traj) * ARCSEC
        timing["gravity_field"] = time.perf_counter() - t0
        bar.step("gravity field and map")
    faults = {}
    fcfg = sc.faults
    if env is not None and fcfg.map_blunder_fraction > 0:
        env, faults["map_blunders"] = _blunder_environment(env, fcfg, stream(seed, "map_faults"))

    t0 = time.perf_counter()
    sensors = realize_sensor_errors(sc.sensors, traj.time_s, -traj.h_m, sc.route.speed_m_s, seed)
    timing["sensors"] = time.perf_counter() - t0
    bar.step("sensors")
    t0 = time.perf_counter()
    nav = navigate(traj, sensors, sc.initial_errors, gains, depth_loop_period_s=sc.sensors.depth_gauge.loop_period_s,
                   dg=dg, xi=xi, eta=eta)
    err = navigation_errors(traj, nav)
    timing["navigator"] = time.perf_counter() - t0
    bar.step("RAPINS navigator")

    meas, dropped = None, 0
    if gc is not None:
        from rapins_grav.gravity.gravimeter import process_gravimeter, read_gravimeter

        t0 = time.perf_counter()
        reading = read_gravimeter(traj.time_s, nav.f_z_platform, gc.gravimeter, stream(seed, "gravimeter"))
        meas = process_gravimeter(traj.time_s, reading, nav.lat, nav.h, nav.vel_e, nav.vel_n, gc.gravimeter)
        if track is not None:   # no measurement from a gap of the record (its truth is unknown)
            from rapins_grav.gravity.gravimeter import startup_transient_s

            meas, dropped = recorded_route.drop_gap_measurements(meas, track, startup_transient_s(gc.gravimeter))
        if meas.time_s.size == 0:
            raise InputError("the mission is too short for the gravimeter filter start-up", file=src,
                             key="duration_h")
        if fcfg.gravimeter_outlier_fraction > 0:
            dgm, faults["outliers"] = outlier_readings(meas.dg_mgal, fcfg.gravimeter_outlier_fraction,
                                                       fcfg.gravimeter_outlier_mgal, stream(seed, "gravimeter_faults"))
            meas = dataclasses.replace(meas, dg_mgal=dgm)
        timing["gravimeter"] = time.perf_counter() - t0
    summary = None if track is None else recorded_route.summary_block(track, motion, sc.duration_s,
                                                                      dropped)
    return Simulation(traj, gains, sensors, nav, err, gc, env, dg, xi, eta, meas, faults, summary)


def _blunder_environment(env, fcfg: FaultConfig, rng):
    """The environment with blunders in its map (the truth untouched). Returns (environment, mask (lat, lon))."""
    from rapins_grav.gravity.interp import MapSampler

    dg = env.map["dg"].transpose("lat", "lon")
    vals, mask = blunder_map(dg.values, fcfg.map_blunder_fraction, fcfg.map_blunder_mgal, rng)
    mp = env.map.copy()
    mp["dg"] = dg.copy(data=vals)
    sampler = MapSampler.from_dataarray(mp["dg"], name=env.map_sampler.name)
    desc = f"{env.description}; {fcfg.map_blunder_fraction:g} of the map's nodes off by +-{fcfg.map_blunder_mgal:g} mGal"
    return dataclasses.replace(env, map=mp, map_sampler=sampler, description=desc), mask


_CHUNK = 65536   # samples per map look-up along the truth track (bounded temporaries for long missions)


def _sample_along(sampler, traj) -> np.ndarray:
    """The sampler's value at every truth sample, in chunks: one look-up makes ~14 temporaries of the track's
    length (values, gradients, indices), 0.4 GB on a 30-day mission at 1 s. Elementwise, so the same bits; the
    first sample off the map still raises with its time."""
    n = traj.time_s.size
    out = np.empty(n)
    for a in range(0, n, _CHUNK):
        b = min(a + _CHUNK, n)
        out[a:b] = sampler.sample(traj.lat_rad[a:b], traj.lon_rad[a:b], times_s=traj.time_s[a:b])[0]
    return out


def _output_index(sc: Scenario, n: int) -> np.ndarray:
    step = int(round(sc.simulation.output_interval_s / sc.step_s))
    return np.arange(0, n, step)


def ins_dataset(sc: Scenario, sim: Simulation) -> xr.Dataset:
    """The `time` part of result.nc: truth, RAPINS state and errors, the sea current (see README "Conventions")."""
    traj, nav, err, sensors = sim.traj, sim.nav, sim.err, sim.sensors
    ix = _output_index(sc, traj.time_s.size)
    deg = np.degrees
    ds = xr.Dataset(coords={"time": ("time", traj.time_s[ix], {"units": "s", "long_name": "time since mission start"})})

    def put(name, values, units, long_name):
        ds[name] = ("time", np.asarray(values, dtype=float), {"units": units, "long_name": long_name})

    put("lat_true", deg(traj.lat_rad[ix]), "degrees_north", "true latitude")
    put("lon_true", deg(traj.lon_rad[ix]), "degrees_east", "true longitude")
    put("vel_e_true", traj.vel_e[ix], "m s-1", "true east velocity")
    put("vel_n_true", traj.vel_n[ix], "m s-1", "true north velocity")
    put("heading_true", np.mod(deg(traj.heading_rad[ix]), 360.0), "degrees", "true heading, clockwise from north")
    put("lat_ins", deg(nav.lat[ix]), "degrees_north", "RAPINS latitude")
    put("lon_ins", deg(nav.lon[ix]), "degrees_east", "RAPINS longitude")
    put("vel_e_ins", nav.vel_e[ix], "m s-1", "RAPINS east velocity")
    put("vel_n_ins", nav.vel_n[ix], "m s-1", "RAPINS north velocity")
    put("azimuth_ins", np.mod(deg(nav.azimuth[ix]), 360.0), "degrees", "RAPINS platform azimuth K_C")
    put("err_north_ins", err["err_north"][ix], "m", "RAPINS north position error (computed - true)")
    put("err_east_ins", err["err_east"][ix], "m", "RAPINS east position error (computed - true)")
    put("err_vel_e_ins", err["err_vel_e"][ix], "m s-1", "RAPINS east velocity error")
    put("err_vel_n_ins", err["err_vel_n"][ix], "m s-1", "RAPINS north velocity error")
    put("err_pitch", err["err_pitch"][ix] / ARCSEC, "arcsec", "platform attitude error about x (pitch)")
    put("err_roll", err["err_roll"][ix] / ARCSEC, "arcsec", "platform attitude error about y (roll)")
    put("err_azimuth", err["err_azimuth"][ix] / ARCMIN, "arcmin", "platform azimuth error K_C - K")
    put("err_depth_ins", err["err_h"][ix] * -1.0, "m", "depth error of the vertical channel")
    put("current_e_true", sensors.current_e[ix], "m s-1", "sea current east (the log's error)")
    put("current_n_true", sensors.current_n[ix], "m s-1", "sea current north")
    return ds


ALIGNMENT_TRANSIENT_S = 15 * 60.0
"""The summary's attitude maxima "from 15 min" leave out the initial alignment transient: 15 min is > 13 time
constants 1/(zeta w_n) = 68 s of the 5 min damped loop (the initial tilt has decayed by e^-13), as the paper
comparison defines it (studies.paper); the whole-record maxima, which hold the initial tilt at t = 0, stay beside
them (docs/data_contract.md)."""


def _max_from(time_s, values, scale, t0_s):
    """max |values| / scale over time >= t0_s, or None when the record ends before t0_s."""
    keep = np.asarray(time_s) >= t0_s
    return float(np.max(np.abs(np.asarray(values)[keep])) / scale) if keep.any() else None


def ins_summary(sc: Scenario, seed: int, sim: Simulation) -> dict:
    """The `scenario`, `seed`, `duration_h`, `ins` and `damping` blocks of summary.json."""
    traj, err, gains = sim.traj, sim.err, sim.gains
    evaluate.require_finite("INS navigation error", traj.time_s, err["err_north"], err["err_east"], err["err_pitch"],
                            err["err_roll"], err["err_azimuth"])
    return {
        "scenario": sc.name,
        "seed": seed,
        "duration_h": sc.duration_h,
        "ins": {
            "position_error_m": evaluate.position_stats(err["err_north"], err["err_east"]),
            "drift_rate_nmi_per_h": evaluate.drift_rate_nmi_per_h(traj.time_s, err["err_north"], err["err_east"]),
            "drift_rate_24h_nmi_per_h": evaluate.drift_rate_nmi_per_h(traj.time_s, err["err_north"],
                                                                      err["err_east"], until_s=24 * HOUR),
            "pitch_error_arcsec_max": float(np.max(np.abs(err["err_pitch"])) / ARCSEC),
            "roll_error_arcsec_max": float(np.max(np.abs(err["err_roll"])) / ARCSEC),
            "azimuth_error_arcmin_max": float(np.max(np.abs(err["err_azimuth"])) / ARCMIN),
            "pitch_error_arcsec_max_from_15min": _max_from(traj.time_s, err["err_pitch"], ARCSEC,
                                                           ALIGNMENT_TRANSIENT_S),
            "roll_error_arcsec_max_from_15min": _max_from(traj.time_s, err["err_roll"], ARCSEC,
                                                          ALIGNMENT_TRANSIENT_S),
        },
        "damping": {"enabled": gains.enabled, "k1_per_s": gains.k1, "k2": gains.k2,
                    "natural_period_min": gains.natural_period_s / 60.0, "damping_ratio": gains.damping_ratio,
                    "azimuth_loop": gains.azimuth_loop,
                    "schuler_period_min": earth.schuler_period(float(traj.lat_rad[0])) / 60.0},
    }


def gravity_outputs(sc: Scenario, ds: xr.Dataset, sim: Simulation) -> tuple[xr.Dataset, dict]:
    """Gravity along the output grid and per measurement (`meas_time`), and the summary's `gravity` block."""
    traj, nav, env, meas = sim.traj, sim.nav, sim.env, sim.meas
    t_out = ds["time"].values
    ix = _output_index(sc, traj.time_s.size)
    dt = sc.step_s
    lat_t = np.interp(meas.time_s, traj.time_s, traj.lat_rad)
    lon_t = np.interp(meas.time_s, traj.time_s, traj.lon_rad)
    lat_i = np.interp(meas.time_s, traj.time_s, nav.lat)
    lon_i = np.interp(meas.time_s, traj.time_s, nav.lon)
    dg_true_meas = env.truth_dg.sample(lat_t, lon_t, times_s=meas.time_s)[0]
    dg_map_ins = env.map_sampler.sample(lat_i, lon_i, outside="flag", times_s=meas.time_s)[0]
    dg_map_true = env.map_sampler.sample(lat_t, lon_t, times_s=meas.time_s)[0]

    def put(name, values, units, long_name, dim="time"):
        ds[name] = (dim, np.asarray(values, dtype=float), {"units": units, "long_name": long_name})

    put("dg_true", sim.dg[ix] / MGAL, "mGal", "gravity anomaly at the true position")
    on_grid = np.full(t_out.size, np.nan)
    j = np.searchsorted(t_out, meas.time_s)
    hit = (j < t_out.size) & (np.abs(t_out[np.minimum(j, t_out.size - 1)] - meas.time_s) < 0.5 * dt)
    on_grid[j[hit]] = meas.dg_mgal[hit]
    put("dg_meas", on_grid, "mGal", "processed gravimeter anomaly at measurement times (NaN between)")
    put("dg_map_ins", env.map_sampler.sample(nav.lat[ix], nav.lon[ix], outside="flag")[0], "mGal",
        "map anomaly at the RAPINS position")
    put("xi_true", (sim.xi[ix] / ARCSEC) if sim.xi is not None else np.zeros(ix.size), "arcsec",
        "north-south deflection of the vertical at the true position")
    put("eta_true", (sim.eta[ix] / ARCSEC) if sim.eta is not None else np.zeros(ix.size), "arcsec",
        "east-west deflection of the vertical at the true position")
    ds = ds.assign_coords(meas_time=("meas_time", meas.time_s, {"units": "s", "long_name": "gravimeter "
                                                                "measurement time (delay compensated)"}))
    put("dg_meas_m", meas.dg_mgal, "mGal", "processed gravimeter anomaly", dim="meas_time")
    put("dg_true_m", dg_true_meas, "mGal", "true anomaly at the true position", dim="meas_time")
    put("dg_map_ins_m", dg_map_ins, "mGal", "map anomaly at the RAPINS position", dim="meas_time")
    put("dg_map_true_m", dg_map_true, "mGal", "map anomaly at the true position", dim="meas_time")
    resid = meas.dg_mgal - dg_true_meas
    summary = {
        "environment": env.description,
        "map_sigma_mgal": env.map_sigma_mgal,
        "gravimeter_sigma_mgal": meas.sigma_mgal,
        "n_measurements": int(meas.time_s.size),
        "meas_minus_true_mgal": {"mean": float(np.mean(resid)), "std": float(np.std(resid))},
        "map_minus_true_rms_mgal": float(np.sqrt(np.mean((dg_map_true - dg_true_meas) ** 2))),
        "truth_std_mgal": float(np.std(dg_true_meas)),
    }
    if env.source:
        summary["source"] = dict(env.source)
    if env.residual is not None:
        r = env.residual
        summary["residual"] = {"kind": r.kind, "sigma_mgal": r.sigma_mgal, "half_value_km": r.half_value_km,
                               "spacing_m": r.spacing_m, "resolved_fraction": r.resolved_fraction,
                               "synthesis_nodes": r.nodes, "synthesis_s": round(r.seconds, 4)}
    return ds, summary
