"""The wavelengths a real map omits, as part of a run's truth: a Gaussian random field over the track's corridor.

A real grid (a global model's, or a file's) is the navigator's map; the truth is that grid plus this residual.
Two spectra (`ResidualSpec.kind`):

- "tscherning_rapp": the anomaly degree variances of Tscherning & Rapp (1974, OSU report 208), model 4, beyond the
  map's maximum degree N: c_n = A (n - 1) / ((n - 2)(n + B)) s^(n + 2) for n > N, with A = 425.28 mGal^2, B = 24,
  s = 0.999617 = (R_B / R)^2, R = 6371 km (a Bjerhammar sphere 1.2 km below the surface). With c_2 = 7.5 mGal^2 the
  degree variances sum to the 1795 mGal^2 point anomaly variance of that report (a test checks it). Beyond
  degree 360 they hold 25.2 mGal rms (tests), a global average over land and sea; `sigma_mgal` rescales them.
- "markov2": C(r) = sigma^2 (1 + r/a) exp(-r/a), a = half-value distance / 1.678 (the synthetic areas' model).

Planar synthesis. The field lives on the local plane of gravity.field (x = R_N(lat0) cos(lat0) dlon,
y = R_M(lat0) dlat, lat0 the corridor's centre). The isotropic 2-D spectrum of degree variances is
P(k) = 2 pi R^2 c_n / (n + 1/2) at k = (n + 1/2) / R (c_n spread over an annulus of width 1/R, so that
sigma^2 = int P k dk / 2 pi = sum c_n); the markov2 one is 6 pi a^2 sigma^2 / (1 + k^2 a^2)^(5/2). White noise from
`default_rng(seed)` is shaped by sqrt(P) on a periodic grid and the discrete spectrum is normalized to the variance
of the resolved band. Deflections come from the same FFT (T_hat = dg_hat / k), as for the synthetic areas.

Corridor only. The periodic domain is the bounding box of the track plus `CORRIDOR_MARGIN_KM`, enlarged to
`PAD_WAVELENGTHS` times the longest wavelength with power (tscherning_rapp: 2 pi R / (N + 1), 111 km at N = 360;
markov2: 3 half-value distances), so that this wavelength is resolved and the box does not see its own periodic
image. The spacing is the coarsest of 250 m .. 1 km that resolves 99.9 % of the variance; above
`MAX_NODES` nodes it is coarsened (the resolved fraction is recorded). Only the corridor box is kept.

Statistics for the fusion (`ResidualStats`): sigma and the half-value distance of the synthesized spectrum's
covariance, which the map-error model takes as a second-order Markov component (mission.measurement).

A realization is reproducible for a (seed, track bounding box) pair.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import normal_gravity_ellipsoid, radii
from rapins_grav.units import ARCSEC, DEG, KM, MGAL

TR_A_MGAL2 = 425.28
TR_B = 24.0
TR_S = 0.999617
TR_RADIUS_M = 6371e3
TR_C2_MGAL2 = 7.5
HALF_VALUE_X_MARKOV2 = 1.6783469900166608
KINDS = ("tscherning_rapp", "markov2")
CORRIDOR_MARGIN_KM = 15.0
PAD_WAVELENGTHS = 8.0
MAX_DOMAIN_KM = 2500.0        # the planar domain is not enlarged beyond this for the longest wavelength
MAX_NODES = 8_000_000
RESOLVED_FRACTION = 0.999
BAND_RATIO = 8               # degree ratio of a band's ends
BAND_SAMPLES = 8.0           # grid nodes per shortest wavelength of a coarse band
_FFT_WORKERS = 2


def tscherning_rapp_degree_variances(n) -> np.ndarray:
    """Anomaly degree variances of Tscherning & Rapp (1974) model 4 at the surface (R = 6371 km).

    Parameters
    ----------
    n : array_like of int
        Degrees.

    Returns
    -------
    ndarray
        c_n, mGal^2 (c_2 = 7.5, c_0 = c_1 = 0).
    """
    n = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = TR_A_MGAL2 * (n - 1.0) / ((n - 2.0) * (n + TR_B)) * TR_S ** (n + 2.0)
    return np.where(n >= 3, c, np.where(n == 2, TR_C2_MGAL2, 0.0))


@dataclass(frozen=True)
class ResidualSpec:
    """A residual spectrum: what the truth adds beneath a real grid.

    Attributes
    ----------
    kind : str
        "tscherning_rapp" (degree variances beyond the map's degree) or "markov2" (second-order Gauss-Markov).
    sigma_mgal : float or None
        Standard deviation, mGal (tscherning_rapp: None keeps the model's own).
    half_value_km : float or None
        Half-value distance of the covariance, km (markov2).
    max_degree : int or None
        The map's maximum degree (tscherning_rapp).

    Raises
    ------
    InputError
        An unknown kind or a missing parameter, naming the scenario key.
    """

    kind: str
    sigma_mgal: float | None = None
    half_value_km: float | None = None
    max_degree: int | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise InputError(f"expected one of {', '.join(KINDS)}, got {self.kind!r}", key="residual_model")
        if self.kind == "markov2" and not (self.sigma_mgal and self.sigma_mgal > 0 and self.half_value_km
                                           and self.half_value_km > 0):
            raise InputError("a markov2 residual needs sigma > 0 and a half-value distance > 0",
                             key="residual_sigma_mgal")
        if self.kind == "tscherning_rapp" and (self.max_degree is None or self.max_degree < 2):
            raise InputError("a tscherning_rapp residual needs the map's maximum degree", key="residual_model")


@dataclass(frozen=True)
class ResidualStats:
    """What the fusion and the summary are told about a synthesized residual (its resolved band).

    Attributes
    ----------
    kind : str
        "tscherning_rapp" or "markov2".
    sigma_mgal : float
        Standard deviation of the resolved band, mGal.
    half_value_km : float
        Distance at which its covariance falls to half the variance, km.
    spacing_m : float
        Finest synthesis spacing, m.
    resolved_fraction : float
        Fraction of the spectrum's variance the synthesis resolves (before any rescaling).
    nodes : int
        Nodes of the periodic synthesis grid.
    seconds : float
        Wall-clock time of the synthesis, s.
    """

    kind: str
    sigma_mgal: float
    half_value_km: float
    spacing_m: float
    resolved_fraction: float        # of the spectrum's variance (before any rescaling)
    nodes: int                      # of the periodic synthesis grid
    seconds: float


def _tr_degrees(spec: ResidualSpec, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    n = np.arange(spec.max_degree + 1, n_max + 1)
    return n, tscherning_rapp_degree_variances(n)


def _tr_total(spec: ResidualSpec) -> float:
    """Variance beyond degree N to degree 10^6 (the tail beyond is < 1e-100 of it), mGal^2."""
    return float(np.sum(_tr_degrees(spec, 1_000_000)[1]))


def resolved_variance_fraction(spec: ResidualSpec, spacing_m: float) -> float:
    """Fraction of the spectrum's variance at radial wavenumbers below the Nyquist wavenumber of a grid spacing.

    Parameters
    ----------
    spec : ResidualSpec
        The residual spectrum (markov2, or Tscherning-Rapp beyond the map's degree).
    spacing_m : float
        Grid spacing, m.

    Returns
    -------
    float
        Resolved fraction, 0..1.
    """
    k_ny = math.pi / spacing_m
    if spec.kind == "markov2":
        a = spec.half_value_km * KM / HALF_VALUE_X_MARKOV2
        return 1.0 - (1.0 + (k_ny * a) ** 2) ** -1.5        # int_0^k 3 a^2 x / (1 + a^2 x^2)^(5/2) dx
    n_ny = int(k_ny * TR_RADIUS_M)
    if n_ny <= spec.max_degree:
        return 0.0
    return float(np.sum(_tr_degrees(spec, n_ny)[1]) / _tr_total(spec))


def choose_spacing_m(spec: ResidualSpec) -> float:
    """The coarsest of 1000, 750, 500, 350 and 250 m that resolves RESOLVED_FRACTION of the variance (else 250 m).

    Parameters
    ----------
    spec : ResidualSpec
        The residual spectrum whose synthesis spacing is chosen.

    Returns
    -------
    float
        Synthesis spacing, m.
    """
    for s in (1000.0, 750.0, 500.0, 350.0, 250.0):
        if resolved_variance_fraction(spec, s) >= RESOLVED_FRACTION:
            return s
    return 250.0


def longest_wavelength_m(spec: ResidualSpec) -> float:
    """The longest wavelength with power: markov2, 3 half-value distances (where its correlation is 4 %);
    Tscherning-Rapp, that of the first degree beyond the map's.

    Parameters
    ----------
    spec : ResidualSpec
        The residual spectrum (markov2: its half-value distance; Tscherning-Rapp: the map's degree).

    Returns
    -------
    float
        Wavelength, m.
    """
    if spec.kind == "markov2":
        return 3.0 * spec.half_value_km * KM
    return 2.0 * math.pi * TR_RADIUS_M / (spec.max_degree + 1)


def psd(spec: ResidualSpec, k: np.ndarray) -> np.ndarray:
    """2-D power spectral density of the residual before normalization.

    Parameters
    ----------
    spec : ResidualSpec
        The residual spectrum to evaluate.
    k : ndarray
        Radial wavenumber, rad/m.

    Returns
    -------
    ndarray
        PSD, mGal^2 m^2, shaped like `k` (0 at the degrees the map holds).
    """
    k = np.asarray(k, dtype=float)
    if spec.kind == "markov2":
        a = spec.half_value_km * KM / HALF_VALUE_X_MARKOV2
        return 6.0 * math.pi * a * a * spec.sigma_mgal ** 2 / (1.0 + (k * a) ** 2) ** 2.5
    nu = k * TR_RADIUS_M - 0.5                      # degree n at k = (n + 1/2) / R, continuous
    c = tscherning_rapp_degree_variances(np.maximum(nu, 3.0))
    out = 2.0 * math.pi * TR_RADIUS_M ** 2 * c / np.maximum(nu + 0.5, 1.0)
    return np.where(nu > spec.max_degree + 0.5, out, 0.0)


def covariance(spec: ResidualSpec, r_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """Covariance of the resolved band at distances r, before a sigma rescaling (planar: sum c_n J0((n + 1/2) r / R)).

    Parameters
    ----------
    spec : ResidualSpec
        The residual's spectrum.
    r_m : array_like
        Distances, m.
    spacing_m : float
        Finest synthesis spacing, m (it ends the resolved band).

    Returns
    -------
    ndarray
        Covariance, mGal^2, shaped like `r_m`.
    """
    from scipy.special import j0

    r = np.asarray(r_m, dtype=float)
    if spec.kind == "markov2":
        a = spec.half_value_km * KM / HALF_VALUE_X_MARKOV2
        return spec.sigma_mgal ** 2 * (1.0 + r / a) * np.exp(-r / a)
    n, c = _tr_degrees(spec, int(math.pi / spacing_m * TR_RADIUS_M))
    out = np.zeros(r.shape)
    for i0 in range(0, n.size, 2000):
        nn, cc = n[i0:i0 + 2000], c[i0:i0 + 2000]
        out += np.sum(cc[None, :] * j0((nn[None, :] + 0.5) * r.ravel()[:, None] / TR_RADIUS_M), axis=1).reshape(
            r.shape)
    return out


def half_value_distance_km(spec: ResidualSpec, spacing_m: float) -> float:
    """Distance at which the resolved band's covariance falls to half its variance.

    Parameters
    ----------
    spec : ResidualSpec
        The residual spectrum (markov2: its own half-value distance is returned).
    spacing_m : float
        Finest synthesis spacing, m (it bounds the resolved band).

    Returns
    -------
    float
        Half-value distance, km.
    """
    if spec.kind == "markov2":
        return float(spec.half_value_km)
    r = np.concatenate([[0.0], np.geomspace(spacing_m / 20.0, 4.0 * longest_wavelength_m(spec), 400)])
    cov = covariance(spec, r, spacing_m)
    below = np.nonzero(cov <= 0.5 * cov[0])[0]
    if below.size == 0:
        return float(r[-1] / KM)
    i = int(below[0])
    # linear interpolation between the two samples around the half value
    f = (cov[i - 1] - 0.5 * cov[0]) / (cov[i - 1] - cov[i])
    return float((r[i - 1] + f * (r[i] - r[i - 1])) / KM)


def bands(spec: ResidualSpec, spacing_m: float) -> list[tuple[float, float, float, float]]:
    """The synthesis bands. Degree variances are split into bands a factor BAND_RATIO apart in degree, each on the
    coarsest grid that samples its shortest wavelength BAND_SAMPLES times (never finer than `spacing_m`) over a domain
    of PAD_WAVELENGTHS of its longest one; a markov2 residual is one band.

    Parameters
    ----------
    spec : ResidualSpec
        The residual's spectrum.
    spacing_m : float
        Finest spacing, m.

    Returns
    -------
    list of tuple
        Per band (k_lo, k_hi) in rad/m, its grid spacing in m and its longest wavelength in m.
    """
    k_ny = math.pi / spacing_m
    if spec.kind == "markov2":
        return [(0.0, k_ny, spacing_m, longest_wavelength_m(spec))]
    out = []
    n_lo = spec.max_degree + 1
    while True:
        k_lo = n_lo / TR_RADIUS_M                  # degree n holds the annulus n/R <= k < (n + 1)/R
        if k_lo >= k_ny:
            break
        k_hi = min(BAND_RATIO * n_lo / TR_RADIUS_M, k_ny)
        h = max(spacing_m, 2.0 * math.pi / k_hi / BAND_SAMPLES) if k_hi < k_ny else spacing_m
        out.append((k_lo, k_hi, h, 2.0 * math.pi / k_lo))
        if k_hi >= k_ny:
            break
        n_lo *= BAND_RATIO
    return out


def _band_field(spec, k_lo, k_hi, h, lam, box_y, box_x, target, rng, deflections):
    """One band on a periodic grid of spacing h whose domain holds the box plus lam, and >= PAD_WAVELENGTHS lam;
    returns the box part (dg [mGal], xi, eta [rad * gamma]) and the node count."""
    ext_y = max(box_y + lam, min(PAD_WAVELENGTHS * lam, MAX_DOMAIN_KM * KM))
    ext_x = max(box_x + lam, min(PAD_WAVELENGTHS * lam, MAX_DOMAIN_KM * KM))
    while (ext_y / h) * (ext_x / h) > MAX_NODES:
        h *= 1.25
    shape = (sfft.next_fast_len(int(math.ceil(ext_y / h)) + 1, real=True),
             sfft.next_fast_len(int(math.ceil(ext_x / h)) + 1, real=True))
    ny, nx = int(math.ceil(box_y / h)) + 3, int(math.ceil(box_x / h)) + 3   # covers the finest band's box
    ky = 2.0 * np.pi * sfft.fftfreq(shape[0], h)[:, None]
    kx = 2.0 * np.pi * sfft.rfftfreq(shape[1], h)[None, :]
    k = np.hypot(ky, kx)
    p = np.where((k >= k_lo) & (k < k_hi) & (k <= math.pi / h), psd(spec, k), 0.0)
    p[0, 0] = 0.0
    w = np.full(p.shape[1], 2.0)
    w[0] = 1.0
    if shape[1] % 2 == 0:
        w[-1] = 1.0
    var = float(np.sum(p * w[None, :])) / (shape[0] * shape[1])
    if not var > 0:
        raise InputError(f"the residual's band {k_lo * TR_RADIUS_M:.0f}..{k_hi * TR_RADIUS_M:.0f} has no power on a "
                         f"{h:.0f} m grid", key="residual_model")
    hat = sfft.rfft2(rng.standard_normal(shape), workers=_FFT_WORKERS)
    hat *= np.sqrt(p * (target / var))
    del p
    crop = (slice(0, ny), slice(0, nx))
    out = {"dg": sfft.irfft2(hat, s=shape, workers=_FFT_WORKERS)[crop].copy()}
    if deflections:
        k[0, 0] = 1.0
        hat *= MGAL / k
        for name, kd in (("xi", ky), ("eta", kx)):
            out[name] = -sfft.irfft2(1j * kd * hat, s=shape, workers=_FFT_WORKERS)[crop]   # = -dT/dy, -dT/dx
    return out, h, shape[0] * shape[1]


def synthesize_residual(spec: ResidualSpec, lat_rad, lon_rad, *, seed, deflections: bool = True,
                        margin_km: float = CORRIDOR_MARGIN_KM) -> tuple[xr.Dataset, ResidualStats]:
    """The residual field over the corridor of a track (coarser bands read onto the finest band's grid, bicubic).

    Parameters
    ----------
    spec : ResidualSpec
        The residual's spectrum.
    lat_rad, lon_rad : array_like
        The track, rad.
    seed, deflections, margin_km
        Anything `numpy.random.default_rng` accepts; also the deflections; margin around the track's box, km.

    Returns
    -------
    field : xarray.Dataset
        dg (mGal) and, with `deflections`, xi and eta (arcsec) on ascending "lat", "lon" (degrees), box plus margin.
    stats : ResidualStats
        What the fusion and the summary are told about it.
    """
    from rapins_grav.gravity.interp import MapSampler

    t0 = time.perf_counter()
    lat = np.degrees(np.asarray(lat_rad, dtype=float).ravel())
    lon = np.degrees(np.unwrap(np.asarray(lon_rad, dtype=float).ravel()))
    if lat.size == 0 or not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise InputError("the track for the residual is empty or not finite", key="route")
    lat0 = 0.5 * (lat.min() + lat.max()) * DEG
    r_m, r_n = radii(lat0)
    my, mx = float(r_m) * DEG, float(r_n * math.cos(lat0)) * DEG        # metres per degree
    box_y = (lat.max() - lat.min()) * my + 2.0 * margin_km * KM
    box_x = (lon.max() - lon.min()) * mx + 2.0 * margin_km * KM
    spacing = choose_spacing_m(spec)
    band_list = bands(spec, spacing)
    frac = resolved_variance_fraction(spec, spacing)
    full = spec.sigma_mgal ** 2 if spec.kind == "markov2" or spec.sigma_mgal is not None else _tr_total(spec)
    scale2 = full / (spec.sigma_mgal ** 2 if spec.kind == "markov2" else _tr_total(spec))
    rng = np.random.default_rng(seed)
    names = ("dg", "xi", "eta") if deflections else ("dg",)
    fine = band_list[-1][2]
    ny, nx = int(math.ceil(box_y / fine)) + 1, int(math.ceil(box_x / fine)) + 1
    lat_ax = lat.min() - margin_km * KM / my + fine / my * np.arange(ny)
    lon_ax = lon.min() - margin_km * KM / mx + fine / mx * np.arange(nx)
    total = {n: np.zeros((ny, nx)) for n in names}
    nodes = 0
    for k_lo, k_hi, h, lam in band_list:
        if spec.kind == "markov2":
            target = full * frac
        else:
            n = np.arange(math.ceil(k_lo * TR_RADIUS_M - 1e-9), math.ceil(k_hi * TR_RADIUS_M - 1e-9))
            target = float(np.sum(tscherning_rapp_degree_variances(n[n > spec.max_degree]))) * scale2
        out, h, nn = _band_field(spec, k_lo, k_hi, h, lam, box_y, box_x, target, rng, deflections)
        nodes += nn
        if h == fine:
            for n in names:
                total[n] += out[n][:ny, :nx]
            continue
        b_lat = lat.min() - margin_km * KM / my + h / my * np.arange(out["dg"].shape[0])
        b_lon = lon.min() - margin_km * KM / mx + h / mx * np.arange(out["dg"].shape[1])
        LA, LO = np.meshgrid(np.radians(lat_ax), np.radians(lon_ax), indexing="ij")
        for n in names:
            da = xr.DataArray(out[n], dims=("lat", "lon"), coords={"lat": b_lat, "lon": b_lon})
            total[n] += MapSampler.from_dataarray(da, name="residual band").sample(LA, LO)[0]
    if not all(np.all(np.isfinite(v)) for v in total.values()):
        raise InputError("the residual synthesis gave non-finite values", key="residual_model")
    gamma = normal_gravity_ellipsoid(np.radians(lat_ax))[:, None]
    coords = {"lat": ("lat", lat_ax, {"units": "degrees_north"}), "lon": ("lon", lon_ax, {"units": "degrees_east"})}
    data = {"dg": (("lat", "lon"), total["dg"], {"units": "mGal", "long_name": "residual gravity anomaly"})}
    for n in names[1:]:
        data[n] = (("lat", "lon"), total[n] / gamma / ARCSEC, {"units": "arcsec",
                                                               "long_name": f"residual deflection {n}"})
    sig = math.sqrt(full * frac)
    hvd = half_value_distance_km(spec, spacing)
    stats = ResidualStats(spec.kind, sig, hvd, fine, frac, nodes, time.perf_counter() - t0)
    attrs = {"residual_kind": spec.kind, "residual_sigma_mgal": sig, "residual_half_value_km": hvd,
             "residual_spacing_m": fine, "residual_resolved_fraction": frac, "residual_nodes": nodes,
             "residual_bands": len(band_list),
             "residual_max_degree": -1 if spec.max_degree is None else int(spec.max_degree),
             "projection": "local plane at the corridor's centre latitude (gravity.field)"}
    return xr.Dataset(data, coords=coords, attrs=attrs), stats
