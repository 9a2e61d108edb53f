"""Sensor error realizations: two integrating gyros (x, y) and the rate gyro (z), three accelerometers, the relative
log and the depth gauge. All arrays are sampled at the navigator step; SI units.

Platform frame (seed paper, Fig. 1): x starboard, y forward (the platform azimuth K equals the hull heading, since a
two-gimbal platform has no azimuth gimbal), z up. The log measures the velocity relative to the water along the hull
axes x, y, so the sea current is its error.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from rapins_grav.ins import processes as proc
from rapins_grav.ins.specs import GyroSpec, SensorSpec
from rapins_grav.units import DEG_PER_H, HOUR, KM, MICRO_G, PPM

# Fixed stream numbers: adding a stream never changes the others (SeedSequence spawn keys).
STREAMS = {"gyro": 0, "accel": 1, "log": 2, "depth": 3, "gravimeter": 4, "map": 5, "fusion": 6, "initial": 7,
           "map_faults": 8, "gravimeter_faults": 9, "residual": 10}



def stream(seed: int, name: str, *component: int) -> np.random.Generator:
    """The independent random stream `name` of run `seed` (reproducible from (scenario, seed)).

    Parameters
    ----------
    seed : int
        The run's seed, 0 <= seed < 2**63.
    name : str
        One of `STREAMS`.
    *component : int
        Optional sub-stream numbers (an axis, a process): ``SeedSequence(seed, spawn_key=(STREAMS[name],
        *component))``. Each process that draws one sample per time step has its own sub-stream, so its first k
        samples do not depend on how many samples the mission has (a shorter mission is the start of a longer one).

    Returns
    -------
    numpy.random.Generator
    """
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(STREAMS[name], *component)))


@dataclass(frozen=True)
class SensorErrors:
    """One realization of every sensor error along the mission, sampled at the n navigator steps.

    Attributes
    ----------
    gyro_drift : ndarray, shape (n, 3)
        Additive drift of gyros x, y, z (constant + Markov + Wiener + white), rad/s.
    gyro_bias : ndarray, shape (3,)
        The constant part of `gyro_drift` (deterministic + random constant), rad/s.
    gyro_scale : ndarray, shape (3,)
        Gyro scale-factor errors, dimensionless.
    accel_bias : ndarray, shape (n, 3)
        Additive accelerometer errors, m/s^2.
    accel_bias_const : ndarray, shape (3,)
        Their constant part, m/s^2.
    accel_scale : ndarray, shape (3,)
        Accelerometer scale-factor errors, dimensionless.
    current_e, current_n : ndarray, shape (n,)
        True sea current east and north (the relative log's error), m/s.
    log_scale : float
        Log scale-factor error, dimensionless.
    log_noise : ndarray, shape (n, 2)
        White noise on the log's x and y readings, m/s.
    depth_meas : ndarray, shape (n,)
        Depth-gauge reading, m, positive down.
    """

    gyro_drift: np.ndarray        # (n, 3) rad/s, additive drift of gyros x, y, z (bias + Markov + Wiener + white)
    gyro_bias: np.ndarray         # (3,) rad/s, the constant part of gyro_drift (deterministic + random constant)
    gyro_scale: np.ndarray        # (3,) scale-factor errors
    accel_bias: np.ndarray        # (n, 3) m/s^2, additive accelerometer errors
    accel_bias_const: np.ndarray  # (3,) m/s^2
    accel_scale: np.ndarray       # (3,)
    current_e: np.ndarray         # (n,) m/s, true sea current east (the log's error)
    current_n: np.ndarray         # (n,) m/s
    log_scale: float              # log scale-factor error
    log_noise: np.ndarray         # (n, 2) m/s, white noise on the log's x, y
    depth_meas: np.ndarray        # (n,) m, depth-gauge reading (positive down)


def _gyro_axis(spec: GyroSpec, bias: float, scale: float, dt: float, n: int, seed: int, axis: int
               ) -> tuple[np.ndarray, float, float]:
    # one sub-stream per process of the axis: (axis, 0) constants, (axis, 1) Markov, (axis, 2) Wiener, (axis, 3) ARW
    rng = stream(seed, "gyro", axis, 0)
    const = bias * DEG_PER_H + proc.random_constant(spec.bias_sigma_deg_per_h * DEG_PER_H, rng)
    sf = scale * PPM + proc.random_constant(spec.scale_factor_sigma_ppm * PPM, rng)
    drift = np.full(n, const)
    drift += proc.gauss_markov(spec.markov_sigma_deg_per_h * DEG_PER_H, spec.markov_tau_h * HOUR, dt, n,
                               stream(seed, "gyro", axis, 1))
    drift += proc.wiener(spec.random_walk_deg_per_h_per_sqrt_h * DEG_PER_H / np.sqrt(HOUR), dt, n,
                         stream(seed, "gyro", axis, 2))
    # angle random walk N (rad/sqrt(s)) is white rate noise of 1-sigma N / sqrt(dt) at step dt
    drift += proc.white(spec.arw_deg_per_sqrt_h * np.radians(1.0) / np.sqrt(HOUR) / np.sqrt(dt), n,
                        stream(seed, "gyro", axis, 3))
    return drift, const, sf


def realize_sensor_errors(spec: SensorSpec, time_s: np.ndarray, depth_true_m: np.ndarray, cruise_speed_m_s: float,
                          seed: int) -> SensorErrors:
    """Draw every sensor error of `spec` for run `seed` on the navigator time grid.

    Parameters
    ----------
    spec : SensorSpec
        The sensors' error specifications (ins.specs).
    time_s : numpy.ndarray
        (n,) uniform navigator times, s.
    depth_true_m : numpy.ndarray
        (n,) true depth, m (positive down): the depth gauge reads it.
    cruise_speed_m_s : float
        The route's cruise speed V, m/s: the correlation time of the current met by the vehicle is L / V, a
        property of the route, not of the mission's length.
    seed : int
        The run's seed. Every process draws from its own sub-stream (`stream`), so the errors of the first T hours
        are the same whatever the mission's duration.

    Returns
    -------
    SensorErrors
    """
    n = time_s.size
    dt = float(time_s[1] - time_s[0])
    drift = np.empty((n, 3))
    bias = np.empty(3)
    scale = np.empty(3)
    lv = spec.gyro_level
    for i in range(2):
        drift[:, i], bias[i], scale[i] = _gyro_axis(lv, lv.bias_deg_per_h[i], lv.scale_factor_ppm[i], dt, n, seed, i)
    rg = spec.gyro_rate
    drift[:, 2], bias[2], scale[2] = _gyro_axis(rg, rg.bias_deg_per_h[0], rg.scale_factor_ppm[0], dt, n, seed, 2)

    ac = spec.accelerometer
    accel = np.empty((n, 3))
    a_const = np.empty(3)
    a_scale = np.empty(3)
    for i in range(3):  # sub-streams (axis, 0) constants, (axis, 1) random walk, (axis, 2) velocity random walk
        rng = stream(seed, "accel", i, 0)
        a_const[i] = ac.bias_ug[i] * MICRO_G + proc.random_constant(ac.bias_sigma_ug * MICRO_G, rng)
        a_scale[i] = ac.scale_factor_ppm[i] * PPM + proc.random_constant(ac.scale_factor_sigma_ppm * PPM, rng)
        accel[:, i] = a_const[i]
        accel[:, i] += proc.wiener(ac.random_walk_ug_per_sqrt_h * MICRO_G / np.sqrt(HOUR), dt, n,
                                   stream(seed, "accel", i, 1))
        accel[:, i] += proc.white(ac.vrw_ug_per_sqrt_hz * MICRO_G / np.sqrt(dt), n, stream(seed, "accel", i, 2))

    lg = spec.log
    # Correlation time of the current met by the vehicle: tau = L / V (docs/physics.md: L ~ 100 km eddies, hours).
    tau_c = lg.current_corr_length_km * KM / max(cruise_speed_m_s, 0.1)
    cur = []
    for i, mean in enumerate((lg.current_mean_e_m_s, lg.current_mean_n_m_s)):  # sub-streams (axis, process)
        c = mean + proc.gauss_markov(lg.current_sigma_m_s, tau_c, dt, n, stream(seed, "log", i, 0))
        c += proc.sinusoid(lg.tidal_amplitude_m_s, 12.42 * HOUR, time_s, stream(seed, "log", i, 1))
        cur.append(c)
    log_sf = lg.scale_factor_ppm * PPM + proc.random_constant(lg.scale_factor_sigma_ppm * PPM,
                                                              stream(seed, "log", 2, 0))
    log_noise = np.column_stack([proc.white(lg.noise_m_s, n, stream(seed, "log", i, 2)) for i in range(2)])

    dg = spec.depth_gauge
    depth_meas = depth_true_m + dg.bias_m + proc.white(dg.noise_m, n, stream(seed, "depth", 0))
    return SensorErrors(drift, bias, scale, accel, a_const, a_scale, cur[0], cur[1], float(log_sf), log_noise,
                        depth_meas)
