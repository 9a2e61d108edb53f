"""Extended Kalman filter on the full error state, in the manner of SITAN.

Source: L. D. Hostetler and R. D. Andreas, "Nonlinear Kalman filtering techniques for terrain-aided navigation",
IEEE Trans. Automatic Control 28(3), 1983 (SITAN, Sandia Inertial Terrain-Aided Navigation: an error-state EKF whose
terrain measurement is linearized by a local plane fit, "stochastic linearization").

Model: exactly the problem's linear error dynamics x_{k+1} = Phi_k x_k + w_k (Q_k), prior N(prior_mean, prior_cov),
and its scalar gravity measurements z_j = map(true position for x) + c_j . x + v_j, processed one at a time
(sequential scalar updates, Joseph form) at their epochs, each linearized at the current estimate:

  * ``linearization="gradient"``: the map value and its analytic gradient at the estimated true position
    (the chain-rule factors of ``problem.jacobian_scales`` included: for a map linear in latitude/longitude the
    filter equals a Kalman filter exactly);
  * ``linearization="plane"`` (SITAN): the map is sampled on a 5 x 5 stencil of half-width
    a = clip(fit_sigmas * sd_max, min_fit_m, max_fit_m) around the estimate (sd_max the largest horizontal position
    standard deviation of the filter), a plane is fitted by least squares, and its value and slopes at the centre
    are used; the fit's residual variance (the map's non-planarity over the uncertainty region) is added to the
    measurement variance, which keeps the filter from over-trusting a linearization over a rough field while the
    uncertainty is large. On a planar map the fit is exact and both options coincide.

``gate_sigma``: an innovation whose magnitude exceeds gate_sigma * sqrt(S) is rejected (SITAN's residual test);
None disables the gate. Measurements outside the map are skipped (counted in the message).
Output: the filtered (causal) mean and covariance of all states at each epoch after its measurements.
Assumptions: the linearization holds within the position uncertainty (the EKF diverges from an initial error
beyond about a correlation length of the field; SITAN used a bank of filters for acquisition); Gaussian noise.
"""

from __future__ import annotations

import time

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution, jacobian_scales, sample_map_safe, \
    true_position

LINEARIZATIONS = ("gradient", "plane")

_U = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
_SN, _SE = (a.ravel() for a in np.meshgrid(_U, _U, indexing="ij"))
_PLANE_BASIS = np.stack([np.ones(25), _SN, _SE], axis=1)
_PINV = np.linalg.pinv(_PLANE_BASIS)                     # (3, 25) least-squares plane on the unit stencil


def ekf(problem: FusionProblem, *, linearization: str = "gradient", fit_sigmas: float = 1.0,
        min_fit_m: float = 50.0, max_fit_m: float = 5000.0, gate_sigma: float | None = None) -> FusionSolution:
    """SITAN-style EKF (module docstring).

    Parameters
    ----------
    problem : FusionProblem
        The linearized fusion problem (its gravity measurements, mGal, and error-state model).
    linearization : {"gradient", "plane"}
        The map's local linearization: its gradient at the estimate, or a least-squares plane over a stencil.
    fit_sigmas : float
        The plane-fit stencil's half-width in filter standard deviations of the horizontal position.
    min_fit_m, max_fit_m : float
        The bounds of the stencil's half-width, m.
    gate_sigma : float or None
        The innovation gate in sigmas (None: off).

    Returns
    -------
    FusionSolution
        All states filtered (causal); ``iterations`` = the number of measurements used.
    """
    t_start = time.perf_counter()
    p = problem
    _check_options(linearization, fit_sigmas, min_fit_m, max_fit_m, gate_sigma)
    K, n = p.n_epochs, p.n_states
    i_n, i_e = p.i_north, p.i_east
    x = p.prior_mean.astype(float).copy()
    P = p.prior_cov.astype(float).copy()
    mean = np.empty((K, n))
    cov = np.empty((K, n, n))
    bounds = np.searchsorted(p.meas_epoch, np.arange(K + 1))
    eye = np.eye(n)
    used = gated = outside = 0
    first_bad = None
    for k in range(K):
        if k:
            x = p.transition[k - 1] @ x
            P = p.transition[k - 1] @ P @ p.transition[k - 1].T + p.process_cov[k - 1]
            P = 0.5 * (P + P.T)
        for j in range(bounds[k], bounds[k + 1]):
            lin = _linearize(p, j, x, P, linearization, fit_sigmas, min_fit_m, max_fit_m)
            if lin is None:
                outside += 1
                first_bad = k if first_bad is None else first_bad
                continue
            step = _update(p, j, x, P, lin, gate_sigma, eye)
            if step is None:
                gated += 1
                continue
            x, P = step
            used += 1
        mean[k] = x
        cov[k] = P
    notes = []
    if outside:
        notes.append(f"{outside} measurement(s) were outside the map at the estimate and skipped (first at epoch "
                     f"{first_bad}, t = {p.epoch_time_s[first_bad]:.0f} s)")
    if gated:
        notes.append(f"{gated} measurement(s) rejected by the {gate_sigma:g}-sigma innovation gate")
    ij = [i_n, i_e]
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=mean, pos_cov=cov[:, ij][:, :, ij],
                          var=np.einsum("kii->ki", cov), iterations=used, converged=True, message="; ".join(notes),
                          timing_s=time.perf_counter() - t_start)


def _check_options(linearization, fit_sigmas, min_fit_m, max_fit_m, gate_sigma) -> None:
    """InputError naming the option unless the filter's options are valid."""
    if linearization not in LINEARIZATIONS:
        raise InputError(f"linearization must be one of {LINEARIZATIONS}, got {linearization!r}.",
                         key="linearization")
    for name, val in (("fit_sigmas", fit_sigmas), ("min_fit_m", min_fit_m), ("max_fit_m", max_fit_m)):
        if not (np.isfinite(val) and val > 0):
            raise InputError(f"{name} must be a positive number, got {val}.", key=name)
    if min_fit_m > max_fit_m:
        raise InputError(f"min_fit_m = {min_fit_m} m must not exceed max_fit_m = {max_fit_m} m.", key="min_fit_m")
    if gate_sigma is not None and not (np.isfinite(gate_sigma) and gate_sigma > 0):
        raise InputError(f"gate_sigma must be a positive number or None, got {gate_sigma}.", key="gate_sigma")


def _linearize(p, j, x, P, linearization, fit_sigmas, min_fit_m, max_fit_m):
    """The map's linearization for measurement j at the estimate (x, P): (map value mGal, its north and east slopes
    mGal/m, their scales to the error state, the plane fit's residual variance mGal^2), or None off the map."""
    i_n, i_e = p.i_north, p.i_east
    lat_i = p.meas_lat_ins_rad[j:j + 1]
    lon_i = p.meas_lon_ins_rad[j:j + 1]
    lat, lon = true_position(lat_i, lon_i, x[i_n], x[i_e])
    extra_var = 0.0
    if linearization == "gradient":
        v, dn, de, ins = sample_map_safe(p.map_sample, lat, lon)
        ok = bool(ins[0])
        v, dn, de = float(v[0]), float(dn[0]), float(de[0])
    else:
        sd = float(np.sqrt(max(P[i_n, i_n], P[i_e, i_e], 0.0)))
        a = float(np.clip(fit_sigmas * sd, min_fit_m, max_fit_m))
        # stencil offsets of the error state (north, east) -> sample points; slopes per metre of position
        lat_s, lon_s = true_position(lat_i, lon_i, x[i_n] - a * _SN, x[i_e] - a * _SE)
        vs, _, _, ins = sample_map_safe(p.map_sample, lat_s, lon_s)
        ok = bool(np.all(ins))
        if ok:
            coef = _PINV @ vs
            resid = vs - _PLANE_BASIS @ coef
            extra_var = float(resid @ resid) / (25 - 3)
            v, dn, de = float(coef[0]), float(coef[1]) / a, float(coef[2]) / a
    if not ok:
        return None
    if linearization == "gradient":
        sn, se = jacobian_scales(lat_i, lat)
        sn, se = float(sn[0]), float(se[0])
    else:
        sn = se = 1.0          # the plane's slopes are already per metre of the error state
    return v, dn, de, sn, se, extra_var


def _update(p, j, x, P, lin, gate_sigma, eye):
    """The Kalman update (Joseph form) of (x, P) by measurement j with the map linearization `lin`, or None when the
    innovation gate rejects it."""
    v, dn, de, sn, se, extra_var = lin
    H = p.meas_linear[j].copy()
    H[p.i_north] -= dn * sn
    H[p.i_east] -= de * se
    r2 = float(p.meas_sigma_mgal[j]) ** 2 + extra_var
    innov = float(p.meas_value_mgal[j]) - (v + float(p.meas_linear[j] @ x))
    PH = P @ H
    S = float(H @ PH) + r2
    if gate_sigma is not None and innov * innov > gate_sigma**2 * S:
        return None
    G = PH / S
    x = x + G * innov
    IKH = eye - np.outer(G, H)
    P = IKH @ P @ IKH.T + r2 * np.outer(G, G)
    P = 0.5 * (P + P.T)
    return x, P
