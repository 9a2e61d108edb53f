"""The velocity-damping and azimuth-loop gains of the RAPINS navigator (see ins.rapins for the equations), in a module
of their own so that a scenario's damping is checked without importing the navigator's numba kernels."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rapins_grav.ins import earth
from rapins_grav.units import HOUR


@dataclass(frozen=True)
class DampingSpec:
    """The velocity-damping and azimuth-loop settings of the navigator.

    Attributes
    ----------
    enabled : bool
        Velocity damping on (the Schuler loop damped to `natural_period_min`).
    natural_period_min : float
        Damped natural period T_n, min (at most the Schuler period).
    damping_ratio : float
        Damping ratio zeta of the damped loop.
    azimuth_loop : bool
        Gyrocompass-type azimuth correction from the log.
    azimuth_time_constant_h : float
        Time constant of the azimuth loop, h.
    """

    enabled: bool = False
    natural_period_min: float = 5.0
    damping_ratio: float = 0.707
    azimuth_loop: bool = False
    azimuth_time_constant_h: float = 2.0


@dataclass(frozen=True)
class DampingGains:
    """Velocity-damping and azimuth-loop gains of the navigator (docs/physics.md, velocity damping).

    Attributes
    ----------
    enabled : bool
        Velocity damping by the relative log on.
    k1 : float
        Gain of the velocity difference in the velocity equations, 1/s.
    k2 : float
        Gain of the velocity difference in the platform commands, dimensionless (k2 = (T_s / T_n)^2 - 1).
    azimuth_loop : bool
        Gyrocompass-type azimuth correction on.
    azimuth_time_constant_s : float
        Time constant T_K of the azimuth loop, s.
    natural_period_s : float
        Damped natural period T_n, s.
    damping_ratio : float
        Damping ratio zeta, dimensionless.
    """

    enabled: bool
    k1: float
    k2: float
    azimuth_loop: bool
    azimuth_time_constant_s: float
    natural_period_s: float
    damping_ratio: float


def check_damping(spec: DampingSpec, lat_rad: float, source: str = "<scenario>") -> None:
    """Refuse a damped natural period longer than the Schuler period (k2 would be negative).

    Parameters
    ----------
    spec : DampingSpec
    lat_rad : float
        Latitude at which the Schuler period is taken, rad.
    source : str
        The scenario file, for the message.

    Raises
    ------
    InputError
        Naming `source` and `damping.natural_period_min`, when damping is on and the period is too long.
    """
    from rapins_grav.errors import InputError

    t_s = earth.schuler_period(lat_rad)
    t_n = spec.natural_period_min * 60.0
    if spec.enabled and t_n > t_s * (1 + 1e-9):
        raise InputError(f"the damped natural period must not exceed the Schuler period {t_s / 60:.1f} min "
                         f"(k2 would be negative), got {t_n / 60:g} min", file=source,
                         key="damping.natural_period_min")


def damping_gains(spec: DampingSpec, lat_rad: float, source: str = "<scenario>") -> DampingGains:
    """The navigator's damping gains from the damped natural period T_n and the damping ratio zeta.

    Notes: k2 = (T_s / T_n)^2 - 1, k1 = 2 zeta w_n with w_n = 2 pi / T_n and T_s the Schuler period at `lat_rad`.

    Parameters
    ----------
    spec : DampingSpec
    lat_rad : float
        Latitude, rad.
    source : str
        The scenario file, for the message of `check_damping` (InputError when the period is too long).

    Returns
    -------
    DampingGains
    """
    check_damping(spec, lat_rad, source)
    t_s = earth.schuler_period(lat_rad)
    t_n = spec.natural_period_min * 60.0
    w_n = 2.0 * math.pi / t_n
    k2 = max((t_s / t_n) ** 2 - 1.0, 0.0)
    k1 = 2.0 * spec.damping_ratio * w_n
    return DampingGains(bool(spec.enabled), k1, k2, bool(spec.azimuth_loop),
                        spec.azimuth_time_constant_h * HOUR, t_n, spec.damping_ratio)
