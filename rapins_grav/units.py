"""Unit conversions to and from SI.

Everything inside rapins-grav is SI (metres, seconds, radians, m/s^2). Multiply a value in the named
unit by the constant to get SI; divide an SI value by it to get the named unit.
"""

import math

DEG = math.pi / 180.0            # rad per degree
ARCMIN = DEG / 60.0              # rad per arcminute
ARCSEC = DEG / 3600.0            # rad per arcsecond
HOUR = 3600.0                    # s per hour
DEG_PER_H = DEG / HOUR           # rad/s per (deg/h)
G0_STANDARD = 9.80665            # m/s^2 per g (standard gravity, used only for ug <-> m/s^2)
MICRO_G = 1e-6 * G0_STANDARD     # m/s^2 per ug
MGAL = 1e-5                      # m/s^2 per mGal
PPM = 1e-6                       # dimensionless per ppm
NMI = 1852.0                     # m per international nautical mile
KNOT = NMI / HOUR                # m/s per knot
KM = 1000.0                      # m per km

# Limits far beyond any physical case: an absurd finite setting is an input error, not an overflow in the numerics.
MGAL_LIMIT = 1e5                 # mGal (1 m/s^2, 200 x the largest anomalies on Earth): anomalies, errors, sigmas
EARTH_KM = 2e4                   # km, half the Earth's circumference: lengths and correlation distances
