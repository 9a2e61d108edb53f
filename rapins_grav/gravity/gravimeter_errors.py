"""The gravimeter's error budget: what the INS errors and the platform's tilt do to the measured anomaly.

`gravity.gravimeter.process_gravimeter` corrects the reading with the INS's position and velocity (Eotvos, normal
gravity, vertical acceleration); `predicted_error_mgal` is the exact error those corrections make when the INS is
wrong, at the navigator steps, before the processing filter (`gravimeter.apply_processing_filter` brings it to the
measurement times). `tilt_effect_mgal` is the reading's error when the platform is tilted. Error = computed - true;
SI inside, mGal out.
"""

from __future__ import annotations

import numpy as np

from rapins_grav.ins.earth import eotvos, normal_gravity
from rapins_grav.units import MGAL

__all__ = ["predicted_error_mgal", "tilt_effect_mgal"]


def predicted_error_mgal(lat_true, lat_ins, h_true, h_ins, vel_e_true, vel_n_true, vel_e_ins, vel_n_ins, *,
                         vert_acc_true=None, vert_acc_ins=None) -> np.ndarray:
    """Deterministic error dg_meas - dg_true caused by the INS errors at the navigator steps (unfiltered).

    [E(ins) - E(true)] - [gamma(ins) - gamma(true)] + [a_U(true) - a_U(ins)], exact differences (no linearization):
    Eotvos error about 2 Omega cos(lat) dV_E (14.58 mGal per m/s, 7.50 mGal per knot at the equator), normal-gravity
    error about -0.81 sin(2 lat) mGal per km of north error, and +0.222 mGal per m of depth error below the ellipsoid
    (-0.309 mGal/m of height error above it). Apply `apply_processing_filter` to bring it to the measurement times.

    Parameters
    ----------
    lat_true, lat_ins : ndarray
        True and INS latitude, rad.
    h_true, h_ins : ndarray
        True and INS height, m.
    vel_e_true, vel_n_true, vel_e_ins, vel_n_ins : ndarray
        True and INS east and north velocity, m/s.
    vert_acc_true, vert_acc_ins : ndarray, optional
        True and INS vertical acceleration, m/s^2; a_U(true) stays in the measurement when the processing was not
        given `vert_acc_ins` (pass None).

    Returns
    -------
    ndarray
        The error, mGal.
    """
    lat_t, lat_i = np.asarray(lat_true, float), np.asarray(lat_ins, float)
    h_t, h_i = np.asarray(h_true, float), np.asarray(h_ins, float)
    # one call of normal_gravity (it calls boule) on the stacked true and INS positions
    g = normal_gravity(np.stack(np.broadcast_arrays(lat_i, lat_t)), np.stack(np.broadcast_arrays(h_i, h_t)))
    e_i = eotvos(lat_i, np.asarray(vel_e_ins, float), np.asarray(vel_n_ins, float), h_i)
    e_t = eotvos(lat_t, np.asarray(vel_e_true, float), np.asarray(vel_n_true, float), h_t)
    err = (e_i - e_t) - (g[0] - g[1])
    if vert_acc_true is not None:
        err = err + np.asarray(vert_acc_true, float)
    if vert_acc_ins is not None:
        err = err - np.asarray(vert_acc_ins, float)
    return err / MGAL


def tilt_effect_mgal(tilt_rad, horiz_accel_m_s2, f_up_m_s2=9.81) -> np.ndarray:
    """Tilt effect on the reading, f_z - f_U, for a platform tilted by theta toward the horizontal acceleration.

    The navigator's f_z = f_U cos(theta) + a_h sin(theta), so the effect is exactly a_h sin(theta) - f_U (1 -
    cos(theta)), about a_h theta - g theta^2 / 2. The first term dominates (10 arcsec at 0.1 m/s^2: 0.485 mGal); the
    second is 0.0012 mGal at 10 arcsec and always lowers the reading, so the error budget's magnitude is at worst
    |a_h theta| + g theta^2 / 2 (a_h and theta of opposite signs).

    Parameters
    ----------
    tilt_rad : array_like
        Tilt theta, rad.
    horiz_accel_m_s2 : array_like
        Horizontal acceleration a_h along the tilt, m/s^2.
    f_up_m_s2 : float, optional
        Vertical specific force f_U, m/s^2.

    Returns
    -------
    ndarray
        The effect, mGal.
    """
    th = np.asarray(tilt_rad, dtype=float)
    return (np.asarray(horiz_accel_m_s2, float) * np.sin(th) - f_up_m_s2 * 2.0 * np.sin(0.5 * th) ** 2) / MGAL
