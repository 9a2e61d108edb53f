"""Predicted accuracy of a scenario without simulating its sensors: the filtering and smoothing PCRB of the model a
run would solve, along the scenario's route, with its sensors and its map.

A run linearizes the error model along the INS track and takes the map gradient at the true track (`mission.
evaluate.position_bounds`). The bound needs neither the sensor errors nor the INS: here the error model is
linearized along the truth (`ins.rapins.ideal_output`: the error-free navigator's position, velocity, heading,
specific force and rate-gyro reading), the gravimeter's measurement times come from its processing chain
(`gravity.gravimeter.apply_processing_filter`, linear: no reading needed) and the rest is the run's own code:
`measurement.build_problem` (noise budget, Wiener-filtered map, map-error nodes), `true_jacobian` and the
`estimation.pcrb` recursions. The map is the one the run with the same seed would carry (its error realization
from the seed's map stream), made without the truth's deflections, which only force a run's INS
(`build_environment(map_only=True)`). The difference to a run's bound is the INS-versus-true linearization point of the
error model and of the node corridor (docs/planning.md gives its size). A planned route is sampled only where the
bound reads it, at the epochs and the processed readings (`bound_track`), not at every navigator step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.mission import estimators
from rapins_grav.mission.config import check_seed
from rapins_grav.mission.scenario import Scenario, parse_scenario


def bound_names() -> dict:
    """summary block -> (bound, result.nc suffix) of the factor graph's solvers (mission.estimators), as a run's
    summary and result.nc name them: the batch smoother's smoothing and the online solver's filtering bound."""
    return {e.output: (e.bound, e.suffix) for e in estimators.registered() if e.graph}


@dataclass(frozen=True)
class Prediction:
    """The predicted bounds of one scenario: (K,) epochs, (K, 2, 2) north/east covariance bounds in m^2."""

    scenario: Scenario
    seed: int
    epoch_time_s: np.ndarray
    lat_rad: np.ndarray           # true position at the epochs
    lon_rad: np.ndarray
    heading_rad: np.ndarray
    filtering: np.ndarray
    smoothing: np.ndarray
    noise: dict
    timing_s: dict
    internals: dict = field(default_factory=dict, repr=False)    # traj, env, parts, gc

    @property
    def sigma_filtering_m(self) -> np.ndarray:
        return np.sqrt(self.filtering[:, 0, 0] + self.filtering[:, 1, 1])

    @property
    def sigma_smoothing_m(self) -> np.ndarray:
        return np.sqrt(self.smoothing[:, 0, 0] + self.smoothing[:, 1, 1])


def bound_stats(sigma_m: np.ndarray) -> dict:
    """rms, max, final of a horizontal sigma series, m."""
    s = np.asarray(sigma_m, float)
    return {"rms": float(np.sqrt(np.mean(s ** 2))), "max": float(s.max()), "final": float(s[-1])}


def predict_scenario(cfg: dict | Scenario, *, seed: int | None = None, env=None, traj=None) -> Prediction:
    """The predicted PCRB of scenario `cfg` (a Scenario, or a configuration resolved by `load_scenario`, parsed here
    once) for run `seed` (default simulation.seed): its map is that of run `seed` unless `env` (a
    GravityEnvironment) is given; `traj` (an ins.trajectory.Trajectory) overrides the route's planned track.
    BLAS runs on one thread, as in a run (`mission.run.run_scenario`)."""
    import scipy.linalg  # noqa: F401 - loaded first: threadpool_limits reaches the BLAS libraries loaded when it
    from threadpoolctl import threadpool_limits   # is entered (scipy's left at two threads spin on a loaded machine)

    with threadpool_limits(limits=1, user_api="blas"):
        return _predict(parse_scenario(cfg), seed, env, traj)


class _Stages:
    """Wall and CPU seconds (this process's, `time.process_time`) of consecutive stages."""

    def __init__(self):
        self.wall, self.cpu = {}, {}
        self._t = (time.perf_counter(), time.process_time())

    def done(self, name: str) -> None:
        now = (time.perf_counter(), time.process_time())
        self.wall[name], self.cpu[name] = now[0] - self._t[0], now[1] - self._t[1]
        self._t = now

    def totals(self) -> dict:
        """{stage: wall s, "total": their sum, "cpu": {stage: CPU s, "total": ...}}."""
        out = dict(self.wall, total=sum(self.wall.values()))
        out["cpu"] = dict(self.cpu, total=sum(self.cpu.values()))
        return out


def track_stride(sc: Scenario, times_s: np.ndarray, meas_time_s: np.ndarray) -> int:
    """Navigator steps between the samples of the track a bound reads: the largest stride (in steps of
    simulation.step_s) whose grid holds every fusion epoch, every boundary of the epochs' `fusion.substeps` pieces
    (`ins.error_model.epoch_transitions` reads the track there), every processed gravimeter time `meas_time_s` (the
    rows are interpolated there) and the last sample (the mission's duration); 1 if the pieces or a reading fall
    between steps.

    Parameters
    ----------
    sc : Scenario
        The scenario (its step, [fusion] epoch and substeps).
    times_s : np.ndarray
        The navigator's sample times, s (`ins.trajectory.sample_times`).
    meas_time_s : np.ndarray
        The processed gravimeter output times, s.

    Returns
    -------
    int
        The stride, >= 1.
    """
    dt, fc = sc.step_s, sc.fusion
    every = int(round(fc.epoch_s / dt))
    k = np.rint(np.asarray(meas_time_s, float) / dt).astype(np.int64)
    if every % fc.substeps or not np.allclose(k * dt, meas_time_s, rtol=0.0, atol=1e-6 * dt):
        return 1
    return max(1, math.gcd(every // fc.substeps, times_s.size - 1, *np.unique(k).tolist()))


def bound_track(sc: Scenario):
    """(truth trajectory, processed gravimeter times s, stride) of a bound along the scenario's route: a planned
    route sampled only every `track_stride` steps (its positions and velocities in closed form, the longitude's
    midpoint integration over the longer step within a few mm of the run's), a recorded one at every step
    (`mission.recorded_route.route_trajectory`: the records' filter runs at the step)."""
    from rapins_grav.gravity.gravimeter_filter import apply_processing_filter
    from rapins_grav.ins.trajectory import sample_plan, sample_times
    from rapins_grav.mission.recorded_route import RecordedRoute, route_trajectory

    if isinstance(sc.route, RecordedRoute):
        traj = route_trajectory(sc)[0]
        return traj, apply_processing_filter(traj.time_s, np.zeros(traj.time_s.size), sc.gravity.gravimeter)[0], 1
    t = sample_times(sc.step_s, sc.duration_s, sc.source)   # (the processing filter's times need the step only)
    tm = apply_processing_filter(t, np.zeros(t.size), sc.gravity.gravimeter)[0]
    stride = track_stride(sc, t, tm)
    return sample_plan(sc.route.plan, t[::stride], sc.source), tm, stride


def _predict(sc: Scenario, seed, env, traj) -> Prediction:
    from rapins_grav.gravity.environment import build_environment
    from rapins_grav.gravity.gravimeter import GravimeterMeasurements
    from rapins_grav.gravity.gravimeter_filter import apply_processing_filter
    from rapins_grav.ins.rapins import damping_gains, ideal_output
    from rapins_grav.estimation.pcrb_backward import bounds
    from rapins_grav.ins.state_layout import INS
    from rapins_grav.mission.measurement import build_problem, true_jacobian
    from rapins_grav.mission.run import map_seed

    src = sc.source
    for table, value in (("gravity", sc.gravity), ("fusion", sc.fusion)):
        if value is None:
            raise InputError(f"a prediction needs a [{table}] table (the bound is that of the fusion's gravity "
                             f"measurements)", file=src, key=table)
    seed = sc.simulation.seed if seed is None else check_seed(seed, "--seed")
    clock = _Stages()
    if traj is None:   # the planned track (a prediction is made before the mission), or the recorded one
        traj, tm, stride = bound_track(sc)
    else:
        tm, stride = apply_processing_filter(traj.time_s, np.zeros(traj.time_s.size), sc.gravity.gravimeter)[0], 1
    gains = damping_gains(sc.damping, float(traj.lat_rad[0]), src)
    gc = sc.gravity
    clock.done("trajectory")
    if env is None:
        env = build_environment(gc, map_seed(seed), src, map_only=True)
    clock.done("map")
    nav = ideal_output(traj)
    if tm.size == 0:
        raise InputError("the mission is too short for the gravimeter filter start-up", file=src, key="duration_h")
    try:
        z = env.map_sampler.sample(np.interp(tm, traj.time_s, traj.lat_rad),
                                   np.interp(tm, traj.time_s, np.unwrap(traj.lon_rad)), times_s=tm)[0]
    except InputError as exc:
        raise InputError(f"the gravity map does not cover the route: {exc}", file=src, key="route") from None
    meas = GravimeterMeasurements(tm, z, float(gc.gravimeter.noise_mgal), 0.0)
    parts = build_problem(sc, nav=nav, env=env, meas=meas, gains=gains,
                          nav_step_s=None if stride == 1 else stride * sc.step_s)
    clock.done("problem")
    H, ids, hn = true_jacobian(parts, traj, env)
    p = parts.problem
    filt, smooth = bounds(p, H, ids, hn, states=INS.horizontal)
    clock.done("bounds")
    timing = clock.totals()
    ix = parts.epoch_index
    return Prediction(sc, seed, p.epoch_time_s.copy(), traj.lat_rad[ix], traj.lon_rad[ix], traj.heading_rad[ix],
                      filt, smooth, parts.noise, timing, {"traj": traj, "env": env, "parts": parts, "gc": gc})


def prediction_summary(pred: Prediction) -> dict:
    """summary.json of a prediction: the bounds in a run's key names (`batch`: smoothing, `online`: filtering;
    `pcrb_m_rms` and `pcrb_m` {rms, max, final}), the noise budget and the timing (wall s per stage, and the
    process's CPU s per stage under `cpu`)."""
    out = {"scenario": pred.scenario.name, "seed": pred.seed, "duration_h": pred.scenario.duration_h,
           "kind": "prediction (PCRB along the true route, no sensors simulated)"}
    for block, (what, _) in bound_names().items():
        sig = pred.sigma_smoothing_m if what == "smoothing" else pred.sigma_filtering_m
        st = bound_stats(sig)
        out[block] = {"pcrb_m_rms": st["rms"], "pcrb_m": st, "bound": f"{what} PCRB"}
    out["fusion"] = {"noise": pred.noise, "n_epochs": int(pred.epoch_time_s.size)}
    out["timing_s"] = {k: ({c: round(x, 4) for c, x in v.items()} if isinstance(v, dict) else round(v, 4))
                       for k, v in pred.timing_s.items()}
    return out


def prediction_dataset(pred: Prediction) -> xr.Dataset:
    """bound.nc: on `epoch_time` (s), the true position (degrees) and the bounds in result.nc's names
    (pcrb_north/east_batch: smoothing, _online: filtering, m; pcrb_cov_ne_*: m^2; pcrb_horizontal_*: m)."""
    ds = xr.Dataset(coords={"epoch_time": ("epoch_time", pred.epoch_time_s, {"units": "s", "long_name":
                                                                            "fusion epoch time since start"})})

    def put(name, values, units, long_name):
        ds[name] = ("epoch_time", np.asarray(values, float), {"units": units, "long_name": long_name})

    put("lat_true", np.degrees(pred.lat_rad), "degrees_north", "true latitude")
    put("lon_true", np.degrees(pred.lon_rad), "degrees_east", "true longitude")
    for block, (what, suf) in bound_names().items():
        b = pred.smoothing if what == "smoothing" else pred.filtering
        put("pcrb_north" + suf, np.sqrt(b[:, 0, 0]), "m", f"posterior Cramer-Rao bound, north ({what})")
        put("pcrb_east" + suf, np.sqrt(b[:, 1, 1]), "m", f"posterior Cramer-Rao bound, east ({what})")
        put("pcrb_cov_ne" + suf, b[:, 0, 1], "m2", f"north-east covariance bound ({what})")
        put("pcrb_horizontal" + suf, np.sqrt(b[:, 0, 0] + b[:, 1, 1]), "m", f"horizontal bound sqrt(trace) ({what})")
    ds.attrs.update({"title": f"rapins-grav prediction of scenario {pred.scenario.name}",
                     "scenario": pred.scenario.name,
                     "seed": pred.seed, "Conventions": "CF-1.8"})
    return ds


def write_prediction(pred: Prediction, out_dir, *, figures: bool = True) -> list[Path]:
    """summary.json, bound.nc and (if `figures`) prediction.png into out_dir (each written atomically)."""
    from rapins_grav.mission.outputs import write_json, write_netcdf

    out = Path(out_dir)
    written = [out / "bound.nc", out / "summary.json"]
    write_netcdf(prediction_dataset(pred), written[0])
    write_json(prediction_summary(pred), written[1])
    if figures:
        from rapins_grav.mission.information_figures import prediction_figure

        written.append(prediction_figure(pred, out / "prediction.png"))
    return written
