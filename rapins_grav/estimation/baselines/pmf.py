"""Point-mass filter (PMF): a grid Bayesian filter over the horizontal position error.

Sources: R. S. Bucy and K. D. Senne, "Digital synthesis of non-linear filters", Automatica 7, 1971 (the point-mass
approximation of the Bayesian recursion); N. Bergman, L. Ljung and F. Gustafsson, "Terrain navigation using
Bayesian statistics", IEEE Control Systems 19(3), 1999 (the PMF for terrain navigation, grid adaptation; it
reaches the posterior Cramer-Rao bound after convergence).

State: the horizontal error e_k = (x[i_north], x[i_east]) in m, on an N x N grid of points e = c + A (i - h, j - h)
(h = (N-1)/2; A a 2x2 matrix: spacing along the posterior's principal axes, so an elongated posterior is resolved).

Prediction k -> k+1 (``process_noise``):
  * "conditional" (default): the horizontal error is not Markov by itself: the RAPINS error model drives it through
    strongly time-correlated states (the velocity error from the sea current through the damped log, the azimuth
    error times speed, the platform tilts). The other states x_o are carried as a linear-Gaussian model conditioned
    on the horizontal error, x_o | e ~ N(a + B (e - m_e), P_o|e), with B and P_o|e from a Kalman filter over all n
    states whose horizontal block is replaced by the grid's moments after each update (the Kalman update of x_o for a
    posterior of e that the grid supplies: a + B (m_e+ - m_e-), P_o|e + B P_ee+ B^T, exact when the measurements
    depend on e only and the posterior is Gaussian). Then, exactly for this model,
        e_{k+1} | e_k ~ N(M e_k + s, Phi_eo P_o|e Phi_eo^T + Q_ee),  M = Phi_ee + Phi_eo B,
        s = Phi_eo (a - B m_e):
    the grid points move by the affine map (c, A) -> (M c + s, M A) (exact for point masses: the predicted mean
    drift of the correlated part), then the mass is convolved with the one-epoch conditional covariance. This is the
    marginalized (Rao-Blackwellized) point-mass filter with one global, position-independent conditional model
    (the linear-regression form) instead of one Kalman filter per grid point: V. Smidl and M. Gasperin,
    "Rao-Blackwellized point mass filter for reliable state estimation", Proc. FUSION 2013; the PMF itself after
    Bergman, Ljung and Gustafsson (1999), whose terrain-navigation PMF likewise moves the grid with the dead-reckoned
    drift and convolves with the conditional process noise;
  * "marginal": the grid moves with the reference error (the prior mean propagated, a known drift), and the
    mass is convolved with Q_h = [P_{k+1} - P_k]_h, the growth of the open-loop horizontal covariance (clipped to
    PSD): a memoryless random walk with the model's marginal error growth. On the 24 h RAPINS survey it diverges
    (kept for comparison);
  * "block": as "marginal" with Q_h the position block of Q_k (right for a position random walk; far too small
    when the error grows through a velocity error);
  * ``velocity_sigma_m_s`` given: as "marginal" with a random velocity held over each step, Q_h = (sigma_v dt)^2 I.
The convolution is done in the Fourier domain with the exact Gaussian multiplier exp(-w^T Q_idx w / 2) on a
zero-padded grid, so the discrete variance grows by exactly Q (a sampled kernel does not when its sigma is below a
cell).

Measurement update, z_j at its epoch: likelihood N(d_j(e); bias, sigma_j^2), d_j = z_j - h_j(e) with the other states
at the reference (``common.residuals``). Bias (``bias``):
  * "marginal" (default): an additive Gaussian bias b (gravimeter bias plus the linear terms of the unestimated
    states) is marginalized analytically: every grid point carries the conditional mean and variance of b given
    its position (a scalar Kalman filter per point, Rao-Blackwellized); the convolution mixes them by moment
    matching (exact for a jointly Gaussian posterior). The prior sigma defaults to the open-loop variance of
    c_j[other] . x[other] at the first measurement; the random-walk rate (``bias_rate``) to "process": the one-epoch
    growth c_o Q_k c_o^T / dt_k averaged over the measurements, or "marginal": the mean growth rate of the open-loop
    variance over the mission. "marginal" is far too small for a stationary time-correlated term (the RAPINS map
    error state: 2 mGal, tau ~ 30 min, has no variance growth at all) and made the filter overconfident: on the 24 h
    survey it is the main cause of the divergence (override: ``bias_sigma_mgal``, ``bias_rw_mgal2_s``);
  * "none": no bias.
Points whose sample falls outside the map get the worst likelihood of the inside points (uninformative, but not
preferred).

Grid adaptation: after each epoch's update the grid is re-centred on the mean and re-spaced when the mean has moved
more than h/4 cells, or the posterior's spread differs from the target (``n_sigma`` standard deviations over the half-width)
by more than a factor of two, or mass reaches the edge: new spacing along the principal axes max(n_sigma sd / h,
``grid_step_m``), the mass (and the bias moments) resampled by bilinear interpolation of the density.
``grid_step_m`` is the finest spacing the grid may take (it should resolve the map: <= correlation length / 3).

Output: the filtered (causal) mean and covariance of the grid at every epoch; other states mean 0, var NaN.
Known limitation (tests/test_baselines.py, xfail): on a mirror-symmetric map the two modes' weights do not stay
equal as they should; one mode dies within 15-60 epochs. Not yet understood (grid re-spacing/resampling suspected).
Assumptions: the posterior fits in n_sigma standard deviations of the grid (a multimodal posterior does, since the
spread includes all modes, at a coarser spacing); in the measurement the other states are at the reference, their
effect on z being absorbed by the bias (so the conditional model of x_o learns from the grid's horizontal posterior
only, not from z directly, and the bias is not correlated with the velocity error that moves the grid); one
regression B for all grid points (a per-point Kalman filter would be the full Rao-Blackwellized PMF).
Measured (24 h survey_lawnmower, seed 1, 1441 epochs, 61 x 61 grid, ~3 s): 430 m rms, NEES 0.96; with the old
"marginal" prediction and bias rate 6020 m, NEES 194 (INS alone 2629 m).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.estimation.baselines.common import (
    horizontal_solution,
    need_measurements,
    open_loop_cov,
    other_linear,
    positive,
    reference,
    residuals,
)
from rapins_grav.estimation.baselines.pmf_diffusion import _convolve, _convolve_moments, fft_length

PROCESS_NOISE = ("conditional", "marginal", "block")
BIAS_MODES = ("marginal", "none")
BIAS_RATES = ("process", "marginal")


@dataclass(frozen=True)
class PMFGrid:
    """The point-mass filter's final grid.

    Attributes
    ----------
    points_m : numpy.ndarray
        (N, N, 2) the grid points' horizontal error (north, east), m.
    mass : numpy.ndarray
        (N, N) the probability mass, summing to 1.
    bias_mean_mgal, bias_var_mgal2 : numpy.ndarray
        (N, N) the per-point conditional bias mean (mGal) and variance (mGal^2); zeros when bias="none".
    """

    points_m: np.ndarray
    mass: np.ndarray
    bias_mean_mgal: np.ndarray
    bias_var_mgal2: np.ndarray


def pmf(problem: FusionProblem, *, grid_points: int = 61, n_sigma: float = 4.0, grid_step_m: float = 25.0,
        max_step_m: float | None = None,
        process_noise: str = "conditional", velocity_sigma_m_s: float | None = None, bias: str = "marginal",
        bias_sigma_mgal: float | None = None, bias_rw_mgal2_s: float | None = None, bias_rate: str = "process",
        fft: str = "fast", return_grid: bool = False):
    """Point-mass filter over the horizontal error (see the module docstring).

    Parameters
    ----------
    problem : FusionProblem
        The linearized fusion problem (its gravity measurements, mGal, and error-state model).
    grid_points : int
        N, the number of grid points per axis (odd, >= 11).
    n_sigma : float
        The grid's half-width in posterior standard deviations.
    grid_step_m : float
        The finest allowed grid spacing, m.
    max_step_m : float or None
        The coarsest allowed grid spacing, m (None: unbounded). A multimodal posterior with narrow modes needs it:
        its spread sets a coarse spacing that cannot resolve the modes (then raise grid_points so that the grid
        still spans the modes).
    process_noise : {"conditional", "marginal", "block"}
        The prediction model; ``velocity_sigma_m_s`` (m/s) overrides it with a velocity random walk.
    bias : {"marginal", "none"}
        Whether an additive measurement bias is marginalized per grid point.
    bias_sigma_mgal, bias_rw_mgal2_s : float or None
        The bias's prior sigma (mGal) and random-walk rate (mGal^2/s); None: from the error model.
    bias_rate : {"process", "marginal"}
        The default rate: "process" (c_o Q_k c_o^T per epoch) or "marginal" (open-loop growth).
    fft : {"fast", "minimal"}
        The diffusion's transform length (`fft_length`): an odd length with prime factors 3, 5, 7, or the padded
        grid's own (the earlier one, for comparison).
    return_grid : bool
        Also return the final grid.

    Returns
    -------
    FusionSolution or (FusionSolution, PMFGrid)
        The filtered solution (``iterations`` = number of grid adaptations), with the final PMFGrid if
        ``return_grid``.
    """
    t_start = time.perf_counter()
    p = problem
    n_sigma, grid_step_m, step_max, velocity_sigma_m_s = _checked_options(
        p, grid_points, n_sigma, grid_step_m, max_step_m, process_noise, velocity_sigma_m_s, bias,
        bias_sigma_mgal, bias_rw_mgal2_s, bias_rate)
    fft_length(int(grid_points), 1, fft)            # checks `fft`
    N = int(grid_points)
    h = (N - 1) // 2
    ih = [p.i_north, p.i_east]
    x_ref = reference(p)
    lin_o = other_linear(p, x_ref)
    ref_h = x_ref[:, ih]
    P_ol = open_loop_cov(p)
    Qh = _horizontal_process_noise(p, P_ol[:, ih][:, :, ih], ih, velocity_sigma_m_s, process_noise)
    # "conditional": Kalman filter over all states (horizontal block from the grid), see the module docstring
    cond = process_noise == "conditional" and velocity_sigma_m_s is None
    io = np.setdiff1d(np.arange(p.n_states), ih)
    blocks = _Blocks(ih, io)
    x_g = p.prior_mean.astype(float).copy()
    P_g = p.prior_cov.astype(float).copy()
    use_bias = bias == "marginal"
    b_var0, q_b = _bias_model(p, P_ol, ih, bias_sigma_mgal, bias_rw_mgal2_s, bias_rate) if use_bias else (0.0, 0.0)
    kidx, c, A, w, mb, pb = _initial_grid(p, ih, N, h, n_sigma, grid_step_m, step_max, b_var0)

    run = _filter_epochs(p, kidx, c, A, w, mb, pb, x_g, P_g, blocks, ref_h, Qh, lin_o, cond, use_bias, q_b,
                         n_sigma, h, grid_step_m, step_max, fft)
    mean_out, cov_out, n_regrid, n_out, first_out, c, A, w, mb, pb = run
    notes = []
    if n_out:
        notes.append(f"{n_out} gravity measurement(s) sampled outside the map for part of the grid (first at epoch "
                     f"{first_out}, t = {p.epoch_time_s[first_out]:.0f} s)")
    sol = horizontal_solution(p, x_ref, mean_out, cov_out, n_regrid, True, "; ".join(notes),
                              time.perf_counter() - t_start)
    if return_grid:
        return sol, PMFGrid(points_m=c + kidx @ A.T, mass=w, bias_mean_mgal=mb, bias_var_mgal2=pb)
    return sol


def _filter_epochs(p, kidx, c, A, w, mb, pb, x_g, P_g, blocks, ref_h, Qh, lin_o, cond, use_bias, q_b, n_sigma, h,
                   grid_step_m, step_max, fft):
    """The filter's recursion over the epochs from the initial grid (c, A, w, mb, pb) and all-state filter (x_g,
    P_g; its horizontal and other blocks `blocks`): the horizontal mean (K, 2) m and covariance (K, 2, 2) m^2, the
    number of grid adaptations, of measurements partly outside the map and the first epoch of one (or None), and the
    final grid (c, A, w, mb, pb)."""
    K = p.n_epochs
    mean_out = np.empty((K, 2))
    cov_out = np.empty((K, 2, 2))
    bounds = np.searchsorted(p.meas_epoch, np.arange(K + 1))
    n_regrid = 0
    n_out = 0
    first_out = None
    for k in range(K):
        if k:
            if cond:
                c, A, Q_step, x_g, P_g = _conditional_prediction(p, k, c, A, x_g, P_g, blocks)
            else:
                c = c + (ref_h[k] - ref_h[k - 1])
                Q_step = Qh[k - 1]
            dtk = float(p.epoch_time_s[k] - p.epoch_time_s[k - 1])
            w, mb, pb = _diffuse(w, mb, pb, A, Q_step, use_bias, q_b * dtk, fft)
        lo, hi = bounds[k], bounds[k + 1]
        if hi > lo:
            w, mb, pb, k_out = _measurement_update(p, lo, hi, c + kidx @ A.T, lin_o, w, mb, pb, use_bias)
            if k_out:
                n_out += k_out
                if first_out is None:
                    first_out = k
        pts = c + kidx @ A.T
        m, P = _moments(w, pts)
        mean_out[k] = m
        cov_out[k] = P
        if cond:
            _condition_others(x_g, P_g, m, P, blocks)
        A_new = _grid_matrix(P, n_sigma, h, grid_step_m, step_max)
        if _needs_regrid(w, c, A, m, A_new, h, step_max):
            w, mb, pb = _resample(w, mb, pb, c, A, m, A_new, kidx, h, use_bias)
            c, A = m.copy(), A_new
            n_regrid += 1
    return mean_out, cov_out, n_regrid, n_out, first_out, c, A, w, mb, pb


def _checked_options(p, grid_points, n_sigma, grid_step_m, max_step_m, process_noise, velocity_sigma_m_s, bias,
                     bias_sigma_mgal, bias_rw_mgal2_s, bias_rate):
    """The filter's options checked (InputError naming the option otherwise): (n_sigma, grid_step_m, the coarsest
    spacing in m (inf when unbounded), velocity_sigma_m_s)."""
    if not (isinstance(grid_points, (int, np.integer)) and grid_points >= 11 and grid_points % 2 == 1):
        raise InputError(f"grid_points must be an odd integer >= 11, got {grid_points!r}.", key="grid_points")
    n_sigma = positive("n_sigma", n_sigma)
    grid_step_m = positive("grid_step_m", grid_step_m)
    max_step_m = positive("max_step_m", max_step_m, allow_none=True)
    if max_step_m is not None and max_step_m < grid_step_m:
        raise InputError(f"max_step_m = {max_step_m} m must not be below grid_step_m = {grid_step_m} m.",
                         key="max_step_m")
    step_max = np.inf if max_step_m is None else max_step_m
    velocity_sigma_m_s = positive("velocity_sigma_m_s", velocity_sigma_m_s, allow_none=True)
    if process_noise not in PROCESS_NOISE:
        raise InputError(f"process_noise must be one of {PROCESS_NOISE}, got {process_noise!r}.", key="process_noise")
    if bias not in BIAS_MODES:
        raise InputError(f"bias must be one of {BIAS_MODES}, got {bias!r}.", key="bias")
    if bias_rate not in BIAS_RATES:
        raise InputError(f"bias_rate must be one of {BIAS_RATES}, got {bias_rate!r}.", key="bias_rate")
    for name, val in (("bias_sigma_mgal", bias_sigma_mgal), ("bias_rw_mgal2_s", bias_rw_mgal2_s)):
        if val is not None and not (np.isfinite(val) and val >= 0):
            raise InputError(f"{name} must be >= 0, got {val}.", key=name)
    need_measurements(p, "the point-mass filter")
    return n_sigma, grid_step_m, step_max, velocity_sigma_m_s


def _horizontal_process_noise(p, P_h, ih, velocity_sigma_m_s, process_noise):
    """The process noise of the horizontal error for the non-conditional predictions, (K-1, 2, 2) m^2: a velocity
    random walk, the position block of Q_k ("block") or the growth of the open-loop covariance P_h ("marginal")."""
    if velocity_sigma_m_s is not None:
        dt = np.diff(p.epoch_time_s)
        return (velocity_sigma_m_s * dt)[:, None, None] ** 2 * np.eye(2)
    if process_noise == "block":
        return p.process_cov[:, ih][:, :, ih]
    return _psd(P_h[1:] - P_h[:-1])


def _bias_model(p, P_ol, ih, bias_sigma_mgal, bias_rw_mgal2_s, bias_rate):
    """The marginalized bias's prior variance (mGal^2) and random-walk rate (mGal^2/s), from the options or from the
    open-loop covariance P_ol of the linear terms of the states other than the horizontal error."""
    K = p.n_epochs
    c_o = p.meas_linear.copy()
    c_o[:, ih] = 0.0
    v_lin = np.einsum("mi,mij,mj->m", c_o, P_ol[p.meas_epoch], c_o)
    b_var0 = float(v_lin[0]) if bias_sigma_mgal is None else float(bias_sigma_mgal) ** 2
    if bias_rw_mgal2_s is not None:
        q_b = float(bias_rw_mgal2_s)
    elif bias_rate == "process" and K > 1:
        # one-epoch growth of the bias: c_o Q_k c_o^T per epoch, averaged over the measurements (a stationary
        # Gauss-Markov map error of variance s^2 and correlation time tau gives its short-term rate 2 s^2/tau)
        kq = np.minimum(p.meas_epoch, K - 2)
        q_b = float(np.mean(np.einsum("mi,mij,mj->m", c_o, p.process_cov[kq], c_o)
                            / np.diff(p.epoch_time_s)[kq]))
    else:
        span = float(p.meas_time_s[-1] - p.meas_time_s[0])
        q_b = max(0.0, float(v_lin[-1] - v_lin[0]) / span) if span > 0 else 0.0
    return b_var0, q_b


def _initial_grid(p, ih, N, h, n_sigma, grid_step_m, step_max, b_var0):
    """The grid from the prior: index offsets (N, N, 2), centre (2,) m, spacing matrix A (2, 2) m, the prior's mass
    (N, N) and the per-point bias mean (mGal) and variance (mGal^2)."""
    kk = np.arange(N) - h
    ki, kj = np.meshgrid(kk, kk, indexing="ij")
    kidx = np.stack([ki, kj], axis=-1).astype(float)           # (N, N, 2) index offsets
    c = p.prior_mean[ih].astype(float).copy()
    A = _grid_matrix(p.prior_cov[ih][:, ih], n_sigma, h, grid_step_m, step_max)
    pts = c + kidx @ A.T
    P0 = p.prior_cov[ih][:, ih]
    dev = pts - c
    lam0 = np.linalg.eigvalsh(P0)
    if lam0[0] <= 0:
        raise InputError("the point-mass filter needs a positive-definite prior covariance of the horizontal "
                         "position errors.", key="prior_cov")
    logw = -0.5 * np.einsum("abi,ij,abj->ab", dev, np.linalg.inv(P0), dev)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    return kidx, c, A, w, np.zeros((N, N)), np.full((N, N), b_var0)


def _conditional_prediction(p, k, c, A, x_g, P_g, blocks):
    """The "conditional" prediction k-1 -> k: the grid (c, A) moved by the conditional mean's affine map, the
    one-epoch conditional covariance (2, 2) m^2, and the all-state Kalman filter (x_g, P_g) predicted."""
    Phi, Qk = p.transition[k - 1], p.process_cov[k - 1]
    ih, io = blocks.ih, blocks.io
    B, P_oc = _regression(P_g, blocks)
    Phi_eo = Phi[blocks.eo]
    M = Phi[blocks.ee] + Phi_eo @ B
    s = Phi_eo @ (x_g[io] - B @ x_g[ih])
    Q_step = _psd(Phi_eo @ P_oc @ Phi_eo.T + Qk[blocks.ee])
    c, A = M @ c + s, M @ A                 # the grid moves with the conditional mean (exact)
    x_g = Phi @ x_g
    P_g = Phi @ P_g @ Phi.T + Qk
    P_g = 0.5 * (P_g + P_g.T)
    return c, A, Q_step, x_g, P_g


def _diffuse(w, mb, pb, A, Q_step, use_bias, bias_growth_mgal2, fft="fast"):
    """The mass w convolved with the step's covariance Q_step (m^2) on the grid of spacing A (with the bias moments
    mixed, and the bias variance grown by bias_growth_mgal2, when the bias is marginalized)."""
    Qi = np.linalg.solve(A, np.linalg.solve(A, Q_step).T)      # A^-1 Q A^-T
    if use_bias:
        w, mb, pb = _convolve_moments(w, mb, pb, Qi, fft)
        pb = pb + bias_growth_mgal2
    else:
        w = _convolve(w, Qi, fft)
        w = np.clip(w, 0.0, None)
        w /= w.sum()
    return w, mb, pb


def _measurement_update(p, lo, hi, pts, lin_o, w, mb, pb, use_bias):
    """Bayes' rule for the measurements lo..hi-1 of one epoch at the grid points pts (N, N, 2) m: the mass and the
    bias moments updated, and the number of measurements sampled outside the map for part of the grid."""
    sel = np.arange(lo, hi)
    d, inside = residuals(p, sel, pts[..., 0][..., None], pts[..., 1][..., None], lin_o)   # (N, N, m)
    n_out = int(np.sum(~np.all(inside, axis=(0, 1)))) if not np.all(inside) else 0
    for jj in range(hi - lo):
        sig2 = float(p.meas_sigma_mgal[lo + jj]) ** 2
        dj = d[..., jj]
        ins = inside[..., jj]
        if use_bias:
            nu = dj - mb
            s = pb + sig2
            ll = -0.5 * nu * nu / s - 0.5 * np.log(s)
            gain = pb / s
            mb = np.where(ins, mb + gain * nu, mb)
            pb = np.where(ins, pb - gain * pb, pb)
        else:
            ll = -0.5 * dj * dj / sig2
        if not np.any(ins):
            continue
        ll = np.where(ins, ll, np.min(ll[ins]))
        w = w * np.exp(ll - np.max(ll[w > 0]) if np.any(w > 0) else ll - ll.max())
        tot = w.sum()
        if not (np.isfinite(tot) and tot > 0):
            w = np.exp(ll - ll.max())
            tot = w.sum()
        w /= tot
    return w, mb, pb, n_out


def _condition_others(x_g, P_g, m, P, blocks):
    """Kalman update (in place) of the other states of (x_g, P_g) for the grid's posterior (m, P) of the horizontal
    error (x_o | e unchanged by the data)."""
    ih, io = blocks.ih, blocks.io
    B, P_oc = _regression(P_g, blocks)
    x_g[io] = x_g[io] + B @ (m - x_g[ih])
    x_g[ih] = m
    P_g[blocks.ee] = P
    P_g[blocks.oe] = B @ P
    P_g[blocks.eo] = (B @ P).T
    P_g[blocks.oo] = P_oc + B @ P @ B.T


def _needs_regrid(w, c, A, m, A_new, h, step_max) -> bool:
    """Whether the grid (c, A) is re-centred on the mean m and re-spaced to A_new: the mean moved more than h/4
    cells, the spread is off the target by more than a factor of two, or mass reaches an edge the grid may still
    grow past."""
    mu_idx = np.linalg.solve(A, m - c)
    rel = np.linalg.solve(A, A_new)
    sv = np.linalg.svd(rel, compute_uv=False)
    edge = w[0].sum() + w[-1].sum() + w[:, 0].sum() + w[:, -1].sum()
    can_grow = np.max(np.linalg.norm(A, axis=0)) < step_max * (1 - 1e-9)
    return bool(np.max(np.abs(mu_idx)) > h / 4 or sv.max() > 2.0 or sv.min() < 0.5 or (edge > 1e-4 and can_grow))


class _Blocks:
    """The state indices of the horizontal error (ih) and of the other states (io), and the open-mesh indices of
    the four blocks of a matrix over them (ee, eo, oe, oo), made once per filter."""

    def __init__(self, ih, io):
        self.ih, self.io = ih, io
        self.ee, self.eo = np.ix_(ih, ih), np.ix_(ih, io)
        self.oe, self.oo = np.ix_(io, ih), np.ix_(io, io)


def _regression(P: np.ndarray, blocks: _Blocks):
    """Linear regression of the other states on the horizontal error in a joint covariance P: B = P_oe P_ee^-1 and
    the conditional covariance P_o|e = P_oo - B P_eo (symmetrized)."""
    P_ee = P[blocks.ee]
    P_oe = P[blocks.oe]
    B = np.linalg.solve(P_ee, P_oe.T).T
    P_oc = P[blocks.oo] - B @ P_oe.T
    return B, 0.5 * (P_oc + P_oc.T)


def _psd(a: np.ndarray) -> np.ndarray:
    lam, vec = np.linalg.eigh(0.5 * (a + np.swapaxes(a, -1, -2)))
    return np.einsum("...ij,...j,...kj->...ik", vec, np.clip(lam, 0.0, None), vec)


def _grid_matrix(P: np.ndarray, n_sigma: float, h: int, step_min: float, step_max: float) -> np.ndarray:
    """A = V diag(s): axes along the principal axes of P, spacing s_i = n_sigma sqrt(lambda_i) / h clipped to
    [step_min, step_max]."""
    lam, vec = np.linalg.eigh(0.5 * (P + P.T))
    s = np.clip(n_sigma * np.sqrt(np.clip(lam, 0.0, None)) / h, step_min, step_max)
    return vec * s


def _moments(w: np.ndarray, pts: np.ndarray):
    m = np.einsum("ab,abi->i", w, pts)
    dv = pts - m
    P = np.einsum("ab,abi,abj->ij", w, dv, dv)
    return m, 0.5 * (P + P.T)


def _resample(w, mb, pb, c_old, A_old, c_new, A_new, kidx, h, use_bias):
    """Mass and bias moments on a new grid (c_new, A_new) by bilinear interpolation of the densities."""
    pts_new = c_new + kidx @ A_new.T
    idx_old = np.linalg.solve(A_old, (pts_new - c_old).reshape(-1, 2).T) + h          # (2, N*N)
    det_ratio = abs(np.linalg.det(A_new) / np.linalg.det(A_old))
    interp = lambda f: map_coordinates(f, idx_old, order=1, mode="constant", cval=0.0).reshape(w.shape)
    w_n = np.clip(interp(w), 0.0, None) * det_ratio
    tot = w_n.sum()
    if not (tot > 0):                       # the new grid misses the mass (cannot happen for the mean inside)
        return w, mb, pb
    if use_bias:
        m1 = interp(w * mb) * det_ratio
        m2 = interp(w * (pb + mb * mb)) * det_ratio
        tiny = w_n < 1e-300 * tot
        safe = np.where(tiny, 1.0, w_n)
        mb_g = float(np.sum(w * mb))
        pb_g = float(np.sum(w * (pb + mb * mb))) - mb_g**2
        mb_n = np.where(tiny, mb_g, m1 / safe)
        pb_n = np.maximum(np.where(tiny, pb_g, m2 / safe - mb_n**2), 1e-12 * max(pb_g, 1e-12))
    else:
        mb_n, pb_n = mb, pb
    return w_n / tot, mb_n, pb_n
