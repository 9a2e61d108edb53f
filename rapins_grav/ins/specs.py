"""The INS layer's typed settings: the sensors' error specifications and the navigator's initial errors.

Field names carry their units, as the scenario keys do (mission.scenario builds these objects from a scenario's
[gyro], [accelerometer], [log], [depth_gauge] and [initial_errors] tables); nothing in `ins/` reads a table.
Per-axis values are tuples with one value per axis. This module needs the standard library only, so that a
scenario is checked without the simulator's imports.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GyroSpec:
    """The errors of one gyro class (the two integrating level gyros x, y, or the rate gyro z).

    Attributes
    ----------
    bias_deg_per_h : tuple of float
        Deterministic constant drift (signed) per axis, deg/h.
    bias_sigma_deg_per_h : float
        Random-constant drift, 1 sigma, deg/h.
    markov_sigma_deg_per_h : float
        First-order Gauss-Markov drift, 1 sigma, deg/h.
    markov_tau_h : float
        Its correlation time, h.
    random_walk_deg_per_h_per_sqrt_h : float
        Wiener (rate random walk) drift, deg/h/sqrt(h).
    arw_deg_per_sqrt_h : float
        Angle random walk (white rate noise density), deg/sqrt(h).
    scale_factor_ppm : tuple of float
        Deterministic scale-factor error (signed) per axis, ppm.
    scale_factor_sigma_ppm : float
        Random-constant scale-factor error, 1 sigma, ppm.
    """

    bias_deg_per_h: tuple[float, ...] = (0.0,)
    bias_sigma_deg_per_h: float = 0.0
    markov_sigma_deg_per_h: float = 0.0
    markov_tau_h: float = 1.0
    random_walk_deg_per_h_per_sqrt_h: float = 0.0
    arw_deg_per_sqrt_h: float = 0.0
    scale_factor_ppm: tuple[float, ...] = (0.0,)
    scale_factor_sigma_ppm: float = 0.0


@dataclass(frozen=True)
class AccelerometerSpec:
    """The errors of the three accelerometers (x, y, z).

    Attributes
    ----------
    bias_ug : tuple of float
        Deterministic bias (signed) per axis, ug.
    bias_sigma_ug : float
        Random-constant bias, 1 sigma, ug.
    random_walk_ug_per_sqrt_h : float
        Bias random walk, ug/sqrt(h).
    vrw_ug_per_sqrt_hz : float
        White noise density (velocity random walk), ug/sqrt(Hz).
    scale_factor_ppm : tuple of float
        Deterministic scale-factor error (signed) per axis, ppm.
    scale_factor_sigma_ppm : float
        Random-constant scale-factor error, 1 sigma, ppm.
    """

    bias_ug: tuple[float, ...] = (0.0, 0.0, 0.0)
    bias_sigma_ug: float = 0.0
    random_walk_ug_per_sqrt_h: float = 0.0
    vrw_ug_per_sqrt_hz: float = 0.0
    scale_factor_ppm: tuple[float, ...] = (0.0, 0.0, 0.0)
    scale_factor_sigma_ppm: float = 0.0


@dataclass(frozen=True)
class LogSpec:
    """The errors of the relative (water-speed) log: the sea current, its scale factor and its noise.

    Attributes
    ----------
    current_mean_e_m_s, current_mean_n_m_s : float
        Mean sea current east and north, m/s.
    current_sigma_m_s : float
        2-D Gauss-Markov current, 1 sigma per axis, m/s.
    current_corr_length_km : float
        Correlation length L of the current, km (correlation time L / cruise speed).
    tidal_amplitude_m_s : float
        M2 (12.42 h) tidal current amplitude, m/s.
    scale_factor_ppm, scale_factor_sigma_ppm : float
        Deterministic and random-constant (1 sigma) scale-factor error, ppm.
    noise_m_s : float
        White noise at the navigator step, per axis, m/s.
    """

    current_mean_e_m_s: float = 0.0
    current_mean_n_m_s: float = 0.0
    current_sigma_m_s: float = 0.0
    current_corr_length_km: float = 100.0
    tidal_amplitude_m_s: float = 0.0
    scale_factor_ppm: float = 0.0
    scale_factor_sigma_ppm: float = 0.0
    noise_m_s: float = 0.0


@dataclass(frozen=True)
class DepthGaugeSpec:
    """The depth gauge and the vertical channel's loop.

    Attributes
    ----------
    noise_m : float
        White noise of the reading, m.
    bias_m : float
        Constant bias of the reading, m.
    loop_period_s : float
        Natural period of the vertical-channel loop, s.
    """

    noise_m: float = 0.1
    bias_m: float = 0.0
    loop_period_s: float = 300.0


@dataclass(frozen=True)
class SensorSpec:
    """Every sensor's error specification.

    Attributes
    ----------
    gyro_level, gyro_rate : GyroSpec
        The two level gyros and the rate (azimuth) gyro.
    accelerometer : AccelerometerSpec
    log : LogSpec
        The relative log (and the sea current it sees).
    depth_gauge : DepthGaugeSpec
    """

    gyro_level: GyroSpec
    gyro_rate: GyroSpec
    accelerometer: AccelerometerSpec
    log: LogSpec
    depth_gauge: DepthGaugeSpec


@dataclass(frozen=True)
class InitialErrors:
    """The navigator's errors at the start (computed - true).

    Attributes
    ----------
    pitch_arcsec, roll_arcsec : float
        Platform tilt about x and y, arcsec.
    azimuth_deg : float
        Platform azimuth error, deg.
    north_m, east_m : float
        Position error, m.
    north_sigma_m, east_sigma_m : float
        The navigator's 1-sigma knowledge of the position at the start, m (the fusion prior).
    vel_e_m_s, vel_n_m_s : float
        Velocity error, m/s.
    """

    pitch_arcsec: float = 0.0
    roll_arcsec: float = 0.0
    azimuth_deg: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    north_sigma_m: float = 0.0
    east_sigma_m: float = 0.0
    vel_e_m_s: float = 0.0
    vel_n_m_s: float = 0.0
