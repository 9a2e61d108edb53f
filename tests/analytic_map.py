"""Shared by the fusion-core and baseline tests: an analytic 2-D anomaly with exact gradients (AnalyticMap) and a
constant-velocity error model (cv_model).

f(n, e) on a local flat grid n = (lat - LAT0) R0, e = (lon - LON0) R0 cos LAT0 (m), in mGal, with the exact
derivatives per metre north/east at the sample point that a real map sampler reports. kind:
  'waves'  six plane waves, wavelengths 8-20 km, amplitudes 6-12 mGal;
  'plane'  linear in lat/lon (the measurement model is then exactly linear);
  'flat'   a constant (no information);
  'ridge'  even in n: A exp(-n^2 / 2 s^2) times waves along e (a track along n = +s sees the same field as one
           along n = -s: a two-mode ambiguity).
extent_m: beyond |n| or |e| > extent the map raises InputError, as a real map does outside its coverage.
"""

from __future__ import annotations

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError

LAT0 = np.deg2rad(30.0)
LON0 = np.deg2rad(140.0)
R0 = 6.371e6


class AnalyticMap:
    def __init__(self, kind="waves", extent_m=np.inf, seed=7):
        self.kind = kind
        self.extent = extent_m
        rng = np.random.default_rng(seed)
        n_w = 6
        lam = rng.uniform(8e3, 20e3, n_w)                  # wavelengths, m
        ang = rng.uniform(0, np.pi, n_w)
        self.kv = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)   # (n_w, 2) rad/m
        self.amp = rng.uniform(6.0, 12.0, n_w)             # mGal
        self.ph = rng.uniform(0, 2 * np.pi, n_w)
        self.g_plane = np.array([4e-3, -3e-3])             # mGal/m (4 and -3 mGal/km)
        self.ridge_s = 3000.0

    def local(self, lat, lon):
        return (lat - LAT0) * R0, (lon - LON0) * R0 * np.cos(LAT0)

    def __call__(self, lat, lon):
        lat = np.asarray(lat, float)
        lon = np.asarray(lon, float)
        n, e = self.local(lat, lon)
        if np.any(np.abs(n) > self.extent) or np.any(np.abs(e) > self.extent):
            raise InputError("position outside the synthetic map.", key="map")
        if self.kind == "waves":
            arg = n[..., None] * self.kv[:, 0] + e[..., None] * self.kv[:, 1] + self.ph
            v = np.sum(self.amp * np.sin(arg), -1)
            dfn = np.sum(self.amp * self.kv[:, 0] * np.cos(arg), -1)
            dfe = np.sum(self.amp * self.kv[:, 1] * np.cos(arg), -1)
        elif self.kind == "plane":
            v = 10.0 + self.g_plane[0] * n + self.g_plane[1] * e
            dfn = np.full_like(n, self.g_plane[0])
            dfe = np.full_like(n, self.g_plane[1])
        elif self.kind == "ridge":
            s = self.ridge_s
            g = 30.0 * np.exp(-0.5 * (n / s) ** 2)
            k1, k2 = 2 * np.pi / 9e3, 2 * np.pi / 14e3
            he = 1.0 + 0.5 * np.sin(k1 * e) + 0.4 * np.cos(k2 * e + 1.0)
            dhe = 0.5 * k1 * np.cos(k1 * e) - 0.4 * k2 * np.sin(k2 * e + 1.0)
            v, dfn, dfe = g * he, -n / s**2 * g * he, g * dhe
        else:
            v, dfn, dfe = np.full_like(n, 5.0), np.zeros_like(n), np.zeros_like(n)
        r_m, r_n = radii(lat)
        # chain rule from the local grid to metres north/east at the sample point
        return v, dfn * R0 / r_m, dfe * R0 * np.cos(LAT0) / (r_n * np.cos(lat))

    def plane_H(self, lat_i):
        """Exact Jacobian of the planar map's value w.r.t. (x_north, x_east) at INS latitude lat_i."""
        r_m, r_n = radii(lat_i)
        return -self.g_plane[0] * R0 / r_m, -self.g_plane[1] * R0 * np.cos(LAT0) / (r_n * np.cos(lat_i))


def cv_model(dt, q_v=2e-6, q_b=1e-5):
    """[dN, dE, dVn, dVe, bias]: constant-velocity position error with white acceleration noise q_v (m^2/s^3) and a
    random-walk gravimeter bias q_b (mGal^2/s); exact discretization."""
    phi = np.eye(5)
    phi[0, 2] = phi[1, 3] = dt
    q = np.zeros((5, 5))
    for i, j in ((0, 2), (1, 3)):
        q[i, i] = q_v * dt**3 / 3
        q[i, j] = q[j, i] = q_v * dt**2 / 2
        q[j, j] = q_v * dt
    q[4, 4] = q_b * dt
    return phi, q


def cv_errors(rng, phi, q, sd, K):
    """(K, n) error states of the model (phi, q): x_0 ~ N(0, diag(sd^2)), then x_{k+1} = phi x_k + N(0, q)."""
    x = np.empty((K, phi.shape[0]))
    x[0] = rng.normal(0, sd)
    lam, vec = np.linalg.eigh(q)
    L = vec * np.sqrt(np.clip(lam, 0, None))
    for k in range(K - 1):
        x[k + 1] = phi @ x[k] + L @ rng.standard_normal(phi.shape[0])
    return x
