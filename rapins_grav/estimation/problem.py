"""The generic fusion problem: a linear error-state model plus scalar gravity-map measurements.

The state x_k is the error state at fusion epoch k (error = INS computed - true). It evolves linearly,

    x_{k+1} = Phi_k x_k + w_k,   w_k ~ N(0, Q_k),   x_0 ~ N(prior_mean, prior_cov).

Two entries of x are the horizontal position errors in metres: north ``x[i_north]`` and east ``x[i_east]``. A
gravimeter gives scalar measurements z_j (mGal), each attached to a fusion epoch k_j; their model, h(x) and its
Jacobian, is `estimation.measurement_model` (its module docstring holds the equation). ``c_j`` = ``meas_linear``
(mGal per state unit) is its linear part. With a ``map_field`` (`estimation.map_field.MapErrorField`) the map error
is a field of N scalar node variables (mGal) besides the epoch states, read at a reference position ``node_ref``;
without one, any map-error model lives in the state; `estimation.map_error.model_of` gives the problem's map-error
model, which the solvers call. ``map_sample(lat, lon) -> (value_mgal, d_dnorth_mgal_per_m,
d_deast_mgal_per_m)`` is a vectorized sampler of the gravity anomaly map (radians in); it raises InputError outside
the map.

This module holds the data and its validation, plus the helpers every solver shares: the true position implied by
an error, the chain-rule factors of the map's Jacobian, a map sampler that survives points outside the map, and
the normalization and whitening of the states.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError

ROBUST_KERNELS = ("none", "huber", "cauchy")


@dataclass(frozen=True)
class FusionProblem:
    """Everything the smoothers, the PCRB and the basin search need. Units: s, m, mGal, rad; state units as the
    error model defines them (``x[i_north]``, ``x[i_east]`` in m). Arrays are coerced to float64 (``meas_epoch`` to
    int) and validated on construction; a bad field raises InputError naming the field."""

    epoch_time_s: np.ndarray        # (K,) s since mission start, strictly increasing
    transition: np.ndarray          # (K-1, n, n) Phi_k, epoch k -> k+1
    process_cov: np.ndarray         # (K-1, n, n) Q_k, symmetric PSD (may be singular)
    prior_mean: np.ndarray          # (n,)
    prior_cov: np.ndarray           # (n, n) symmetric PSD
    meas_epoch: np.ndarray          # (M,) int, epoch index of each gravity measurement, nondecreasing
    meas_time_s: np.ndarray         # (M,) s
    meas_value_mgal: np.ndarray     # (M,) measured gravity anomaly, mGal
    meas_lat_ins_rad: np.ndarray    # (M,) INS latitude at measurement time, rad
    meas_lon_ins_rad: np.ndarray    # (M,) INS longitude at measurement time, rad
    meas_linear: np.ndarray         # (M, n) c_j, mGal per state unit
    meas_sigma_mgal: np.ndarray     # (M,) > 0
    i_north: int
    i_east: int
    map_sample: Callable
    robust: str = "huber"           # "none" | "huber" | "cauchy"
    robust_k: float = 1.345         # kernel parameter, in units of whitened residual
    state_names: tuple = ()
    map_field: object = None        # MapErrorField: map-error nodes (spatial model), or None
    node_ref: np.ndarray | None = None   # (M, 2) lat, lon (rad) where the nodes are read (None: the estimate)
    meas_grad_var: float = 0.0      # mGal^2 per m^2 of position variance: the map error's gradient times the
                                    #   position error, as noise (added as meas_grad_var * trace(P_pos) per row)

    def __post_init__(self):
        f = lambda name, dtype=float: object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        for name in ("epoch_time_s", "transition", "process_cov", "prior_mean", "prior_cov", "meas_time_s",
                     "meas_value_mgal", "meas_lat_ins_rad", "meas_lon_ins_rad", "meas_linear", "meas_sigma_mgal"):
            try:
                f(name)
            except (TypeError, ValueError) as exc:
                raise InputError(f"FusionProblem field must be a numeric array ({exc}).", key=name) from None
        try:
            epochs = np.asarray(self.meas_epoch)
            if epochs.size and not np.all(np.equal(np.mod(epochs, 1), 0)):
                raise ValueError("not integers")
            f("meas_epoch", np.int64)
        except (TypeError, ValueError):
            raise InputError("FusionProblem field must be an array of integer epoch indices.",
                             key="meas_epoch") from None
        object.__setattr__(self, "state_names", tuple(self.state_names))
        validate(self)

    @property
    def n_states(self) -> int:
        """n, the number of epoch states."""
        return int(self.prior_mean.shape[0])

    @property
    def n_epochs(self) -> int:
        """K, the number of fusion epochs."""
        return int(self.epoch_time_s.shape[0])

    @property
    def n_meas(self) -> int:
        """M, the number of gravity measurements."""
        return int(self.meas_value_mgal.shape[0])

    @property
    def n_nodes(self) -> int:
        """Map-error nodes of the spatial model (0 without a map field)."""
        return 0 if self.map_field is None else int(self.map_field.n_nodes)

    @property
    def node_scale_mgal(self) -> float:
        """The map-error nodes' normalization in the solvers, mGal: the field's prior sigma (1 without a field)."""
        return 1.0 if self.map_field is None else float(self.map_field.cov.sigma_mgal)


@dataclass(frozen=True)
class FusionSolution:
    """A smoother's answer. ``mean`` is the estimated error state (INS - true), so the corrected position is the
    INS position minus ``mean[:, i_north]``/``mean[:, i_east]`` (converted to angles). ``pos_cov`` in m^2."""

    epoch_time_s: np.ndarray        # (K,)
    mean: np.ndarray                # (K, n) estimated error state
    pos_cov: np.ndarray             # (K, 2, 2) marginal covariance of (x[i_north], x[i_east]), m^2
    var: np.ndarray                 # (K, n) marginal variances of all states
    iterations: int
    converged: bool
    message: str                    # "" or what went wrong, with the epoch
    timing_s: float
    update_time_s: np.ndarray | None = None   # fixed-lag only: (K,) wall time of each smoother update, s
    node_mean_mgal: np.ndarray | None = None  # spatial model: (N,) estimated map error at the nodes, mGal
    node_sd_mgal: np.ndarray | None = None    # (N,) its marginal sigma, mGal
    node_posterior: object | None = None      # estimation.node_posterior.NodePosterior when asked for, or None
    monitor: dict | None = None               # the consistency monitor's summary (estimation.monitor)
    monitor_flag: np.ndarray | None = None    # (K,) 1 inside an alert's time span
    monitor_scale: np.ndarray | None = None   # (K,) measurement-variance factor lambda applied at each epoch
    integrity: dict | None = None             # the false-fix check's summary (estimation.integrity)
    integrity_flag: np.ndarray | None = None  # (K,) int8: 0 none, 1 departure (fallback applied), 2 ambiguous


def _fail(key: str, what: str):
    raise InputError(f"FusionProblem field {what}.", key=key)


def validate(p: FusionProblem) -> None:
    """Check shapes, finiteness and ranges of a FusionProblem.

    Parameters
    ----------
    p : FusionProblem

    Raises
    ------
    InputError
        One sentence naming the field that is wrong.
    """
    if p.epoch_time_s.ndim != 1 or p.epoch_time_s.shape[0] < 1:
        _fail("epoch_time_s", "must be a 1-D array with at least one epoch")
    k_ep = p.epoch_time_s.shape[0]
    if p.prior_mean.ndim != 1 or p.prior_mean.shape[0] < 1:
        _fail("prior_mean", "must be a 1-D array of the n states")
    n = p.prior_mean.shape[0]
    if p.prior_cov.shape != (n, n):
        _fail("prior_cov", f"must have shape ({n}, {n}) to match prior_mean, got {p.prior_cov.shape}")
    if p.transition.shape != (k_ep - 1, n, n):
        _fail("transition", f"must have shape ({k_ep - 1}, {n}, {n}) for {k_ep} epochs, got {p.transition.shape}")
    if p.process_cov.shape != (k_ep - 1, n, n):
        _fail("process_cov", f"must have shape ({k_ep - 1}, {n}, {n}) for {k_ep} epochs, got {p.process_cov.shape}")
    m = p.meas_value_mgal.shape[0] if p.meas_value_mgal.ndim == 1 else -1
    if m < 0:
        _fail("meas_value_mgal", "must be a 1-D array")
    for name in ("meas_epoch", "meas_time_s", "meas_lat_ins_rad", "meas_lon_ins_rad", "meas_sigma_mgal"):
        if getattr(p, name).shape != (m,):
            _fail(name, f"must have shape ({m},) like meas_value_mgal, got {getattr(p, name).shape}")
    if p.meas_linear.shape != (m, n):
        _fail("meas_linear", f"must have shape ({m}, {n}), got {p.meas_linear.shape}")
    for name in ("epoch_time_s", "transition", "process_cov", "prior_mean", "prior_cov", "meas_time_s",
                 "meas_value_mgal", "meas_lat_ins_rad", "meas_lon_ins_rad", "meas_linear", "meas_sigma_mgal"):
        arr = getattr(p, name)
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            _fail(name, f"must be finite, found {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    if k_ep > 1 and np.any(np.diff(p.epoch_time_s) <= 0):
        _fail("epoch_time_s", "must be strictly increasing")
    if m:
        if np.any(p.meas_sigma_mgal <= 0):
            j = int(np.argmax(p.meas_sigma_mgal <= 0))
            _fail("meas_sigma_mgal", f"must be > 0 mGal, found {p.meas_sigma_mgal[j]} at measurement {j} "
                  f"(t = {p.meas_time_s[j]:.1f} s)")
        if p.meas_epoch.min() < 0 or p.meas_epoch.max() >= k_ep:
            _fail("meas_epoch", f"must index the {k_ep} epochs (0..{k_ep - 1})")
        if np.any(np.diff(p.meas_epoch) < 0):
            _fail("meas_epoch", "must be nondecreasing (measurements in time order)")
        if np.any(np.abs(p.meas_lat_ins_rad) >= np.pi / 2):
            _fail("meas_lat_ins_rad", "must be a latitude in radians strictly between -pi/2 and pi/2")
    if not (isinstance(p.i_north, (int, np.integer)) and 0 <= p.i_north < n):
        _fail("i_north", f"must be a state index in 0..{n - 1}")
    if not (isinstance(p.i_east, (int, np.integer)) and 0 <= p.i_east < n) or p.i_east == p.i_north:
        _fail("i_east", f"must be a state index in 0..{n - 1} different from i_north")
    if not callable(p.map_sample):
        _fail("map_sample", "must be a callable (lat_rad, lon_rad) -> (value, d_dnorth, d_deast)")
    if p.robust not in ROBUST_KERNELS:
        _fail("robust", f"must be one of {ROBUST_KERNELS}, got {p.robust!r}")
    if not (np.isfinite(p.robust_k) and p.robust_k > 0):
        _fail("robust_k", f"must be a positive number of whitened-residual units, got {p.robust_k}")
    if p.state_names and len(p.state_names) != n:
        _fail("state_names", f"must name all {n} states or be empty")
    if p.map_field is not None and not (hasattr(p.map_field, "interpolate") and p.map_field.n_nodes >= 1):
        _fail("map_field", "must be a MapErrorField with at least one node, or None")
    if p.node_ref is not None and (np.shape(p.node_ref) != (m, 2) or not np.all(np.isfinite(p.node_ref))):
        _fail("node_ref", f"must be None or finite (lat, lon) in radians of shape ({m}, 2)")
    if not (np.isfinite(p.meas_grad_var) and p.meas_grad_var >= 0):
        _fail("meas_grad_var", f"must be a non-negative variance rate, got {p.meas_grad_var}")
    s = np.sqrt(np.clip(np.diag(p.prior_cov), 0.0, None))
    s = np.where(s > 1e-12 * max(float(s.max()), 1e-300), s, max(float(s.max()), 1.0))
    _check_sym_psd(p.prior_cov[None], "prior_cov", s)
    if k_ep > 1:
        _check_sym_psd(p.process_cov, "process_cov", s)


CHECK_CHUNK = 4096   # matrices per batch in `_check_sym_psd`: its temporaries stay bounded for any mission length


def _check_sym_psd(a: np.ndarray, key: str, scale: np.ndarray) -> None:
    """Symmetric and positive semidefinite, judged on a / (s_i s_j) with s the prior sigmas (so that states in very
    different units do not mask each other, and a state without noise, an exact zero row, is fine). The matrices
    are judged CHECK_CHUNK at a time (each on its own: the same verdict and message as all at once)."""
    K = a.shape[0]
    asym, lo, hi = np.empty(K), np.empty(K), np.empty(K)
    for i in range(0, K, CHECK_CHUNK):
        c = a[i:i + CHECK_CHUNK]
        mx = np.maximum(np.abs(c).max(axis=(1, 2)), 1e-300)
        asym[i:i + CHECK_CHUNK] = np.abs(c - np.swapaxes(c, 1, 2)).max(axis=(1, 2)) / mx
        an = c / (scale[None, :, None] * scale[None, None, :])
        lam = np.linalg.eigvalsh(0.5 * (an + np.swapaxes(an, 1, 2)))
        lo[i:i + CHECK_CHUNK], hi[i:i + CHECK_CHUNK] = lam[:, 0], lam[:, -1]
    if np.any(asym > 1e-8):
        _fail(key, f"must be symmetric (relative asymmetry {asym.max():.1e} at index {int(np.argmax(asym))})")
    tol = 1e-8 * np.maximum(1.0, hi)
    if np.any(lo < -tol):
        k = int(np.argmin(lo / tol))
        _fail(key, f"must be positive semidefinite (eigenvalue {lo[k]:.2e} of the prior-normalized matrix at "
              f"index {k})")


# ----------------------------------------------------------------------------------------------------------------
# Helpers shared by the solvers.


def sample_map_safe(map_sample: Callable, lat: np.ndarray, lon: np.ndarray):
    """Sample the map at many points; points outside the map do not abort the call.

    One vectorized call when every point is inside. Otherwise one call flagging the points outside when the sampler
    takes ``outside="flag"`` (`gravity.interp.MapSampler.sample`: the same values inside, elementwise), else the batch
    is split in halves recursively (O(B log M) calls for B outside points: many calls and temporaries when a large
    part of the batch is off the map, as an integrity grid late in a long mission). Non-finite returned values count
    as outside too.

    Parameters
    ----------
    map_sample : callable
        (lat, lon) -> (value mGal, d_dnorth, d_deast mGal/m), e.g. `MapSampler.sample`.
    lat, lon : np.ndarray
        Points, in the unit `map_sample` takes (rad for `MapSampler.sample`).

    Returns
    -------
    value, d_dnorth, d_deast : np.ndarray
        The samples (mGal, mGal/m), the shape of `lat`, NaN where not inside.
    inside : np.ndarray of bool
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    shape = lat.shape
    try:  # the common case: every point inside, one call and no book-keeping
        v, dn, de = (np.asarray(a, dtype=float) for a in map_sample(lat, lon))
        if v.shape == shape and dn.shape == shape and de.shape == shape:
            inside = np.isfinite(v) & np.isfinite(dn) & np.isfinite(de)
            if inside.all():
                return v, dn, de, inside
    except InputError:
        pass
    try:
        flagged = map_sample(lat, lon, outside="flag")
    except (TypeError, InputError):   # a sampler without the flag
        flagged = None
    if flagged is not None and len(flagged) == 4:
        v, dn, de, ok = (np.asarray(a) for a in flagged)
        if v.shape == dn.shape == de.shape == ok.shape == shape:
            inside = ok.astype(bool) & np.isfinite(v) & np.isfinite(dn) & np.isfinite(de)
            return (np.where(inside, v, np.nan), np.where(inside, dn, np.nan), np.where(inside, de, np.nan),
                    inside)
    lat = lat.ravel()
    lon = lon.ravel()
    out = np.full((3, lat.size), np.nan)

    def rec(lo: int, hi: int):
        if hi <= lo:
            return
        try:
            v, dn, de = map_sample(lat[lo:hi], lon[lo:hi])
        except InputError:
            if hi - lo == 1:
                return
            mid = (lo + hi) // 2
            rec(lo, mid)
            rec(mid, hi)
            return
        out[0, lo:hi] = np.broadcast_to(np.asarray(v, dtype=float).ravel(), (hi - lo,))
        out[1, lo:hi] = np.broadcast_to(np.asarray(dn, dtype=float).ravel(), (hi - lo,))
        out[2, lo:hi] = np.broadcast_to(np.asarray(de, dtype=float).ravel(), (hi - lo,))

    rec(0, lat.size)
    inside = np.all(np.isfinite(out), axis=0)
    out[:, ~inside] = np.nan
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape), inside.reshape(shape)


def true_position(lat_ins, lon_ins, err_north_m, err_east_m):
    """Position implied by the INS position and a horizontal error (error = INS - true).

    Parameters
    ----------
    lat_ins, lon_ins : array_like
        INS position, rad.
    err_north_m, err_east_m : array_like
        Horizontal error (INS - true), m.

    Returns
    -------
    (lat, lon) : the true position, rad.
    """
    r_m, r_n = radii(lat_ins)
    return lat_ins - err_north_m / r_m, lon_ins - err_east_m / (r_n * np.cos(lat_ins))


def jacobian_scales(lat_ins, lat_pt):
    """Exact chain-rule factors d(north distance at the sample point)/d(x_north) and the same for east.

    The map returns derivatives per metre *at the sample point*; the measurement moves the point by x/R(lat_ins), so
    dh/dx_north = -d_dnorth * R_M(lat_pt)/R_M(lat_ins) and dh/dx_east = -d_deast * R_N(lat_pt) cos(lat_pt) /
    (R_N(lat_ins) cos(lat_ins)). Both ratios are 1 to within ~1e-3 for offsets of ~10 km; keeping them makes the
    model exactly linear when the map is linear in (lat, lon).

    Parameters
    ----------
    lat_ins, lat_pt : np.ndarray
        Latitude of the INS position and of the sample point, rad.

    Returns
    -------
    north, east : np.ndarray
        R_M(lat_pt) / R_M(lat_ins) and R_N(lat_pt) cos(lat_pt) / (R_N(lat_ins) cos(lat_ins)), dimensionless.
    """
    rm_i, rn_i = radii(lat_ins)
    rm_p, rn_p = radii(lat_pt)
    return rm_p / rm_i, (rn_p * np.cos(lat_pt)) / (rn_i * np.cos(lat_ins))


def robust_weight(r_white: np.ndarray, kernel: str, k: float) -> np.ndarray:
    """IRLS weight w(r) = rho'(r)/r of the robust kernel on whitened residuals (the same weights GTSAM uses).

    Parameters
    ----------
    r_white : np.ndarray
        Whitened residuals (dimensionless).
    kernel : str
        "none" | "huber" | "cauchy".
    k : float
        The kernel's parameter, in whitened-residual units.
    """
    a = np.abs(r_white)
    if kernel == "none":
        return np.ones_like(a)
    if kernel == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (a / k) ** 2)
    raise InputError(f"robust kernel must be one of {ROBUST_KERNELS}, got {kernel!r}.", key="robust")


def robust_loss(r_white: np.ndarray, kernel: str, k: float) -> np.ndarray:
    """The robust kernel's loss rho(r) (0.5 r^2 for least squares).

    Parameters
    ----------
    r_white, kernel, k
        As in `robust_weight`.

    Returns
    -------
    np.ndarray
        rho at each residual, dimensionless, the shape of `r_white`.
    """
    a = np.abs(r_white)
    if kernel == "none":
        return 0.5 * a**2
    if kernel == "huber":
        return np.where(a <= k, 0.5 * a**2, k * a - 0.5 * k**2)
    if kernel == "cauchy":
        return 0.5 * k**2 * np.log1p((a / k) ** 2)
    raise InputError(f"robust kernel must be one of {ROBUST_KERNELS}, got {kernel!r}.", key="robust")


def propagate_mean(p: FusionProblem, x0: np.ndarray) -> np.ndarray:
    """Noise-free propagation x_{k+1} = Phi_k x_k of an initial error state.

    Parameters
    ----------
    p : FusionProblem
        Its `transition` (K-1, n, n) is used.
    x0 : np.ndarray (n,)
        The error state at the first epoch, state (engineering) units.

    Returns
    -------
    np.ndarray (K, n)
        The error state at every epoch, state units.
    """
    out = np.empty((p.n_epochs, p.n_states))
    out[0] = x0
    for k in range(p.n_epochs - 1):
        out[k + 1] = p.transition[k] @ out[k]
    return out


def state_scale(p: FusionProblem) -> np.ndarray:
    """Per-state scale s (prior standard deviation, floored) used to normalize the unknowns inside the solvers, so
    that states in rad, m, m/s and mGal have comparable magnitudes in the sparse factorization.

    Parameters
    ----------
    p : FusionProblem

    Returns
    -------
    np.ndarray (n,)
        s, state units: sqrt of the prior variances, floored at 1e-9 of the largest (1 if all are zero).
    """
    d = np.sqrt(np.clip(np.diag(p.prior_cov), 0.0, None))
    pos = d[d > 0]
    floor = 1e-9 * (pos.max() if pos.size else 1.0)
    return np.where(d > floor, d, max(floor, 1e-300) if pos.size else 1.0)


# Smallest eigenvalue kept when whitening a (normalized) covariance, relative to the prior variance 1 of each
# normalized state: a singular Q_k (an exactly constant state) becomes a process noise of 1e-8 prior variances per
# epoch (a 0.4 % sigma after 1441 epochs: negligible), conditioning the information matrix no worse than ~1e8.
# With 1e-10 the Bayes tree's marginals of the spatial model's map nodes failed as indeterminate (GTSAM computes
# their shortcuts by Cholesky).
COV_FLOOR = 1e-8


def whitening(cov: np.ndarray) -> np.ndarray:
    """W with W^T W = cov^{-1} (eigenvalues floored at COV_FLOOR * max(1, lambda_max)).

    Parameters
    ----------
    cov : np.ndarray (..., n, n)
        Symmetric positive semidefinite covariances (normalized units).

    Returns
    -------
    np.ndarray (..., n, n)
    """
    lam, vec = np.linalg.eigh(cov)
    floor = COV_FLOOR * np.maximum(1.0, lam[..., -1:])
    lam = np.maximum(lam, floor)
    return np.swapaxes(vec, -1, -2) / np.sqrt(lam)[..., :, None]
