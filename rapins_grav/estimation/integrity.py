"""Integrity against false fixes: a multiple-hypothesis grid check of a solution, window by window.

A false fix is a wrong position whose predicted measurements fit about as well as the true one's: where the field
carries little information, or repeats itself, the cost of a Gauss-Newton smoother has several minima and the
smoother reports the one it descended into with the curvature of that minimum as its covariance. Its innovations
look consistent (the residuals of a wrong fit are small), so an innovation monitor cannot see it. What can see it
is a posterior that is not Gaussian by construction: a grid over the horizontal offset.

For each window of the track (``window_s`` long, every ``stride_s``), the check asks how well the solution's own
track, shifted by an offset s = (north, east), explains the window's gravity measurements:

  * candidate error track x_k(s) = x_k + s on the position states, x the solution's error estimate with its
    nuisance states (gravimeter bias, a temporal map-error state) set to zero: they are marginalized instead;
  * residuals r_j(s) = z_j - map(true position of x_j(s)) - c_j . x_j(s), and their covariance
    C = diag(sigma_j^2) + C_map(|p_i - p_j|) + sigma_b^2 1 1^T: the white measurement noise, the map error's
    spatial covariance between the measurement points (independent of s: the shift moves all points together and
    the covariance is stationary) and the unknown constant part (bias) of the gravimeter;
  * prior: the INS alone, e_c(s) = x_c + s ~ N(0, P_ins,c) at the window's reference epoch c (its centre; the last
    epoch for a causal check), P_ins propagated from the problem's prior without any measurement;
  * log posterior lp(s) = -chi^2(s)/2 + log prior on a grid that spans s = 0 and +-4 sigma of the INS prior, then
    its local maxima refined by Gauss-Newton on s and each one summarized as a Gaussian mode (mean s_m, covariance
    from the curvature, weight from the height and the volume): a mixture of hypotheses.

The solution's mode is the one refined from s = 0. Two tests:

  * departure: lp(best mode) - lp(0) > -ln(alpha), the likelihood-ratio test of "the solution is where the window's
    posterior puts its mass" at false-alarm probability alpha for a Gaussian posterior (2 degrees of freedom:
    P(chi2_2 > -2 ln alpha) = alpha). The window's posterior uses less information than the smoother (one window
    and the INS), and the smoother's estimate of a consistent solution refines it, so the difference has at most
    the window posterior's covariance: the test is conservative. On a departure the solution falls back to the
    window's posterior: the mixture mean and its covariance (in a weak field that is the INS, so the fallback
    does no harm).
  * ambiguity: another mode holds at least ``mode_ratio`` of the solution mode's weight and lies outside the
    solution's protection level. The mean is kept and the covariance becomes the mixture's second moment about the
    solution (plus the solution's own), so the protection level covers the other mode.

Either is an alert on the window's epochs.

The second check, solution separation against the INS alone (`verify_departure`), is in estimation.departure
with its reasoning. `check_integrity` runs both. The checks read no truth. Units: m, mGal, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution, jacobian_scales, sample_map_safe, \
    true_position
from rapins_grav.estimation.departure import ins_position_covariance, verify_departure

NO_ALERT, DEPARTURE, AMBIGUOUS, UNVERIFIED = 0, 1, 2, 3      # the codes of `integrity_alert_*` per epoch


@dataclass(frozen=True)
class IntegrityConfig:
    """Settings of the multiple-hypothesis check.

    Parameters
    ----------
    window_s : float
        Length of a window of measurements, s. Long enough to cross the field's features (2 h at 5 m/s: 36 km, more
        than the correlation lengths of 10-30 km of the areas), short enough that the INS error changes little
        within it relative to the field's length scale (the damped INS drifts by about 1 km/h).
    stride_s : float
        Spacing of the windows, s; each epoch takes the window whose reference epoch is nearest (centred windows)
        or the last window that ends at or after it (causal).
    alpha : float
        False-alarm probability of the departure test per window for a consistent solution.
    mode_ratio : float
        A second mode of at least this fraction of the solution mode's weight is a competing hypothesis.
    protection_k : float
        The protection level's factor (k sigma of the major axis) a competing mode must lie beyond to alert.
    grid_spacing_m : float
        Target spacing of the offset grid, m (the grid has 41-101 points a side; the modes are refined off-grid).
    causal : bool
        Trailing windows that end at the epochs they judge (for a causal, online solution); otherwise centred.
    """

    window_s: float = 7200.0
    stride_s: float = 3600.0
    alpha: float = 1e-3
    mode_ratio: float = 0.1
    protection_k: float = 3.717       # sqrt(-2 ln 1e-3): the HPL factor at an integrity risk of 1e-3
    grid_spacing_m: float = 750.0
    causal: bool = False

    def __post_init__(self):
        for name in ("window_s", "stride_s", "alpha", "mode_ratio", "protection_k", "grid_spacing_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise InputError(f"expected a positive number, got {v!r}", key=f"integrity.{name}")
        if not self.alpha < 1 or not self.mode_ratio <= 1:
            raise InputError("alpha must be < 1 and mode_ratio <= 1", key="integrity")


@dataclass(frozen=True)
class IntegrityResult:
    """The checked solution and the check's findings.

    Attributes
    ----------
    solution : FusionSolution
        With the fallback's mean and the inflated covariances applied (pos_cov, var of the position states).
    alert : np.ndarray (K,) of int8
        Per epoch: NO_ALERT, DEPARTURE or AMBIGUOUS.
    windows : dict
        Per-window arrays: start_s, end_s (s), kind, log_ratio, modes, shift_north_m, shift_east_m (m).
    """

    solution: FusionSolution
    alert: np.ndarray
    windows: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The false-fix check's summary for summary.json (alert, windows by kind, separations in m)."""
        kinds = np.asarray(self.windows.get("kind", []), dtype=int)
        return {"alert": bool(np.any(self.alert > 0)),
                "alerted_epoch_fraction": float(np.mean(self.alert > 0)) if self.alert.size else 0.0,
                "windows": int(kinds.size), "departure_windows": int(np.sum(kinds == DEPARTURE)),
                "ambiguous_windows": int(np.sum(kinds == AMBIGUOUS)),
                "max_log_ratio": float(np.max(self.windows["log_ratio"])) if kinds.size else 0.0}


def _local_distances(lat, lon):
    """Pairwise distances (M, M), m, on a local sphere: the map error's covariance needs no better over a window."""
    r = 6.371e6
    y = lat * r
    x = lon * r * np.cos(np.mean(lat))
    return np.hypot(y[:, None] - y[None, :], x[:, None] - x[None, :])


class _Window:
    """The residual model of one window: chi^2(s) for offsets s (G, 2) with one vectorized map call."""

    def __init__(self, p: FusionProblem, x_meas: np.ndarray, j: np.ndarray, C: np.ndarray):
        self.p = p
        self.j = j
        self.x = x_meas                     # (Mw, n), nuisance states zeroed
        self.Linv = np.linalg.inv(np.linalg.cholesky(C))   # whitening, once per window
        self.lin = np.einsum("mi,mi->m", p.meas_linear[j], x_meas)
        self.cn = p.meas_linear[j, p.i_north]
        self.ce = p.meas_linear[j, p.i_east]
        self.z = p.meas_value_mgal[j]
        self.lat = p.meas_lat_ins_rad[j]
        self.lon = p.meas_lon_ins_rad[j]

    def residuals(self, s: np.ndarray):
        """Residuals of the window's measurements for trial horizontal offsets.

        Parameters
        ----------
        s : np.ndarray (G, 2)
            Offsets (north, east) of the error state, m.

        Returns
        -------
        r : np.ndarray (G, Mw)
            Measured minus predicted gravity anomaly, mGal.
        ok : np.ndarray (G,) of bool
            Whether every point of the window lies on the map.
        (dn, de, lat_pt) : tuple of np.ndarray (G, Mw)
            The map's derivatives there (mGal/m) and the sample points' latitude (rad).
        """
        en = self.x[None, :, self.p.i_north] + s[:, 0:1]
        ee = self.x[None, :, self.p.i_east] + s[:, 1:2]
        lat_pt, lon_pt = true_position(self.lat[None, :], self.lon[None, :], en, ee)
        v, dn, de, inside = sample_map_safe(self.p.map_sample, lat_pt.ravel(), lon_pt.ravel())
        shape = en.shape
        v, dn, de, inside = (a.reshape(shape) for a in (v, dn, de, inside))
        h = v + self.lin[None, :] + self.cn[None, :] * s[:, 0:1] + self.ce[None, :] * s[:, 1:2]
        return self.z[None, :] - h, np.all(inside, axis=1), (dn, de, lat_pt)

    def chi2(self, s: np.ndarray):
        """chi^2 of the window for trial offsets s (G, 2), m, whitened by the window's covariance: (G,), inf where
        the window leaves the map."""
        r, ok, _ = self.residuals(s)
        return self._whitened_chi2(r, ok)

    def _whitened_chi2(self, r: np.ndarray, ok: np.ndarray):
        w = self.Linv @ np.where(np.isfinite(r), r, 0.0).T                 # (Mw, G)
        c2 = np.sum(w * w, axis=0)
        return np.where(ok, c2, np.inf)

    def chi2_grid(self, gn: np.ndarray, ge: np.ndarray):
        """`chi2` on the grid of offsets (gn[a], ge[b]), in the order of the (a, b) meshgrid's rows: (A * B,).

        The sample points of a north offset share their latitude and those of an east offset their longitude, so
        the map is read as a tensor product (`MapSampler.sample_outer`: values only, the row and column weights
        once) where the sampler offers it; the same numbers as `chi2` on the meshgrid's points.
        """
        owner = getattr(self.p.map_sample, "__self__", None)
        if not _has_tensor_lookup(owner):
            return self.chi2(np.stack(np.meshgrid(gn, ge, indexing="ij"), axis=-1).reshape(-1, 2))
        lat_ins, lon_ins = self.lat[None, :], self.lon[None, :]
        zn, ze = np.zeros((1, self.lat.size)), np.zeros((1, self.lat.size))
        en = self.x[None, :, self.p.i_north] + gn[:, None]                # (A, Mw)
        ee = self.x[None, :, self.p.i_east] + ge[:, None]                 # (B, Mw)
        lat_pt, _ = true_position(lat_ins, lon_ins, en, zn)
        _, lon_pt = true_position(lat_ins, lon_ins, ze, ee)
        v, inside = owner.sample_outer(lat_pt, lon_pt)                    # (A, B, Mw)
        h = v + self.lin + (self.cn * gn[:, None])[:, None, :] + (self.ce * ge[:, None])[None, :, :]
        r = (self.z - h).reshape(-1, self.lat.size)
        return self._whitened_chi2(r, np.all(inside, axis=2).ravel())

    def gauss_newton(self, s0: np.ndarray, prior_info: np.ndarray, prior_mean: np.ndarray, iterations: int = 12,
                     step_max: float = np.inf):
        """Refine one mode of lp(s) = -chi^2/2 - (s - m)^T Pinv (s - m)/2 by Gauss-Newton.

        Parameters
        ----------
        s0 : np.ndarray (2,)
            The start (north, east offset), m.
        prior_info, prior_mean : np.ndarray (2, 2), (2,)
            Pinv, 1/m^2, and m, m, of the offset's prior.
        iterations : int
            Most Gauss-Newton steps (it stops earlier when a step is below 0.5 m).
        step_max : float
            Longest step, m, so that a start stays in its own basin.

        Returns
        -------
        s : np.ndarray (2,)
            The mode, m.
        lp : float
            lp(s) there (-inf when the window left the map or the system is singular).
        cov : np.ndarray (2, 2) or None
            The inverse Gauss-Newton Hessian, m^2.
        """
        s = np.array(s0, dtype=float)
        for _ in range(iterations):
            r, ok, (dn, de, lat_pt) = self.residuals(s[None, :])
            if not ok[0]:
                return s, -np.inf, None
            sn, se = jacobian_scales(self.lat, lat_pt[0])
            J = -np.column_stack([self.cn - dn[0] * sn, self.ce - de[0] * se])   # d r / d s  (Mw, 2)
            Jw = self.Linv @ J
            rw = self.Linv @ r[0]
            H = Jw.T @ Jw + prior_info
            g = Jw.T @ rw + prior_info @ (s - prior_mean)
            try:
                step = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                return s, -np.inf, None
            norm = float(np.hypot(*step))
            if norm > step_max:
                step *= step_max / norm
            s = s + step
            if np.max(np.abs(step)) < 0.5:
                break
        c2 = self.chi2(s[None, :])[0]
        d = s - prior_mean
        lp = -0.5 * c2 - 0.5 * d @ prior_info @ d
        try:
            cov = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            return s, -np.inf, None
        return s, float(lp), 0.5 * (cov + cov.T)


def _has_tensor_lookup(sampler) -> bool:
    """Whether a map sampler (the owner of a problem's bound ``map_sample``) has `MapSampler.sample_outer`, and
    every part of a sum has it too."""
    return hasattr(sampler, "sample_outer") and all(_has_tensor_lookup(q) for q in getattr(sampler, "parts", ()))


def _local_maxima(lp: np.ndarray, keep_within: float, n_max: int):
    """Grid indices of the 3 x 3 local maxima of lp within keep_within of its maximum, best first."""
    pad = np.pad(lp, 1, constant_values=-np.inf)
    core = pad[1:-1, 1:-1]
    is_max = np.ones_like(core, dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                is_max &= core >= pad[1 + di:pad.shape[0] - 1 + di, 1 + dj:pad.shape[1] - 1 + dj]
    is_max &= np.isfinite(core) & (core >= np.max(core) - keep_within)
    idx = np.argwhere(is_max)
    order = np.argsort(-core[is_max])
    return idx[order][:n_max]


def _window_modes(win: _Window, x_c: np.ndarray, P_ins: np.ndarray, cfg: IntegrityConfig):
    """The modes (s (m, 2), covariance (m, 2, 2), log weight (m,)) of one window; mode 0 is the solution's."""
    sig = np.sqrt(np.diag(P_ins))
    lo = np.minimum(0.0, -x_c - 4 * sig)
    hi = np.maximum(0.0, -x_c + 4 * sig)
    n = np.clip(np.ceil((hi - lo) / cfg.grid_spacing_m).astype(int) + 1, 41, 101)
    gn, ge = np.linspace(lo[0], hi[0], n[0]), np.linspace(lo[1], hi[1], n[1])
    S = np.stack(np.meshgrid(gn, ge, indexing="ij"), axis=-1).reshape(-1, 2)
    info = np.linalg.inv(P_ins)
    m = -x_c                                     # the prior's mean of the offset: the INS position
    d = S - m
    lp = -0.5 * win.chi2_grid(gn, ge) - 0.5 * np.einsum("gi,ij,gj->g", d, info, d)
    lp = lp.reshape(n[0], n[1])
    # the grid is coarse against a sharp likelihood: every local maximum is a candidate, refined off the grid
    starts = [np.zeros(2)] + [np.array([gn[i], ge[j]]) for i, j in _local_maxima(lp, np.inf, 8)]
    step_max = 2.0 * max(gn[1] - gn[0], ge[1] - ge[0])
    modes = []
    for s0 in starts:
        s, val, cov = win.gauss_newton(s0, info, m, step_max=step_max)
        if cov is None or not np.isfinite(val):
            if not modes:            # the solution's own mode must exist: fall back to the grid point at s0
                val = float(-0.5 * win.chi2(s0[None, :])[0] - 0.5 * (s0 - m) @ info @ (s0 - m))
                s, cov = s0, np.diag([cfg.grid_spacing_m ** 2] * 2)
            else:
                continue
        dup = False
        for k, (s2, cov2, _) in enumerate(modes):
            dd = s - s2
            if dd @ np.linalg.solve(cov2 + cov, dd) < 9.0:       # the same mode (within 3 sigma)
                dup = True
                if k > 0 and val > modes[k][2]:
                    modes[k] = (s, cov, val)
                break
        if not dup:
            modes.append((s, cov, val))
    s_m = np.array([mm[0] for mm in modes])
    c_m = np.array([mm[1] for mm in modes])
    lp_m = np.array([mm[2] for mm in modes])
    logw = lp_m + 0.5 * np.log(np.maximum(np.linalg.det(c_m), 1e-300))
    lp0 = float(-0.5 * win.chi2(np.zeros((1, 2)))[0] - 0.5 * m @ info @ m)
    return s_m, c_m, logw, lp_m, lp0


def _windows(t: np.ndarray, cfg: IntegrityConfig):
    """(start, end, reference time) of each window over the epoch times t."""
    t0, t1 = float(t[0]), float(t[-1])
    W = min(cfg.window_s, t1 - t0)
    out = []
    if cfg.causal:
        end = t0 + W
        while True:
            out.append((end - W, end, end))
            if end >= t1:
                break
            end = min(end + cfg.stride_s, t1)
    else:
        n = max(1, int(math.ceil((t1 - t0 - W) / cfg.stride_s)) + 1)
        starts = np.linspace(t0, t1 - W, n)
        out = [(a, a + W, a + 0.5 * W) for a in starts]
    return out


def _judge_window(p, x, j, x_c, P_ins_c, P_sol_c, map_cov, nuisance_sigma_mgal, cfg: IntegrityConfig):
    """One window's verdict: (kind, log ratio, number of modes, shift (2,), covariance to add (2, 2))."""
    C = np.diag(p.meas_sigma_mgal[j] ** 2) + nuisance_sigma_mgal ** 2
    if map_cov is not None:
        C = C + np.asarray(map_cov(_local_distances(p.meas_lat_ins_rad[j], p.meas_lon_ins_rad[j])))
    C = 0.5 * (C + C.T) + 1e-9 * np.eye(j.size)
    win = _Window(p, x[p.meas_epoch[j]], j, C)
    s_m, c_m, logw, lp_m, lp0 = _window_modes(win, x_c, P_ins_c, cfg)
    lr = float(np.max(lp_m) - lp0)
    w_n = np.exp(logw - np.max(logw))
    w_n /= w_n.sum()
    if lr > -math.log(cfg.alpha):        # the solution is outside the window posterior's high-density region
        shift = w_n @ s_m
        d = s_m - shift
        mix = np.einsum("m,mij->ij", w_n, c_m + np.einsum("mi,mj->mij", d, d))
        return DEPARTURE, lr, len(s_m), shift, mix
    if len(s_m) > 1:
        lam = np.linalg.eigvalsh(P_sol_c)[-1]
        far = np.sqrt(np.sum(s_m ** 2, axis=1)) > cfg.protection_k * math.sqrt(max(lam, 0.0))
        rival = (w_n >= cfg.mode_ratio * w_n[0]) & far
        rival[0] = False
        if rival.any():                  # a competing hypothesis beyond the protection level
            mix = np.einsum("m,mij->ij", w_n, c_m + np.einsum("mi,mj->mij", s_m, s_m))
            return AMBIGUOUS, lr, len(s_m), np.zeros(2), mix
    return NO_ALERT, lr, len(s_m), np.zeros(2), None


def check_solution(p: FusionProblem, sol: FusionSolution, *, map_cov=None, nuisance_states=(),
                   nuisance_sigma_mgal: float = 0.0, cfg: IntegrityConfig = IntegrityConfig(),
                   ins_cov: np.ndarray | None = None) -> IntegrityResult:
    """Check a solution window by window against a grid posterior of a horizontal offset (module docstring).

    Parameters
    ----------
    p : FusionProblem
        The problem the solution solved.
    sol : FusionSolution
        The solution: its mean (K, n) error states and its position covariance (K, 2, 2), m^2.
    map_cov : callable or None
        The map error's isotropic covariance, C(r_m) -> mGal^2 (`estimation.map_field.CovarianceModel`), or None.
    nuisance_states : sequence of int
        State indices set to zero in the candidates and marginalized instead (the gravimeter bias; a temporal
        map-error state, which `map_cov` replaces).
    nuisance_sigma_mgal : float
        Sigma of the constant (over a window) part of the measurement error these states stood for, mGal.
    cfg : IntegrityConfig
    ins_cov : (K, 2, 2) array or None
        The INS-alone horizontal covariance, m^2 (default: `ins_position_covariance(p)`).

    Returns
    -------
    IntegrityResult
    """
    K = p.n_epochs
    alert = np.zeros(K, dtype=np.int8)
    if not np.all(np.isfinite(sol.mean)) or p.n_meas == 0:
        res = IntegrityResult(sol, alert, {"start_s": np.array([]), "end_s": np.array([]), "kind": np.array([]),
                                           "log_ratio": np.array([])})
        return replace(res, solution=replace(sol, integrity=res.summary(), integrity_flag=alert))
    P_ins = ins_position_covariance(p) if ins_cov is None else ins_cov
    t = p.epoch_time_s
    x = sol.mean.copy()
    nuis = [int(i) for i in nuisance_states]
    x[:, nuis] = 0.0
    ij = [p.i_north, p.i_east]
    mean = sol.mean.copy()
    pos_cov = sol.pos_cov.copy()
    rec = {k: [] for k in ("start_s", "end_s", "kind", "log_ratio", "modes", "shift_north_m", "shift_east_m")}
    wins = _windows(t, cfg)
    ref_t = np.array([w[2] for w in wins])
    # which window judges each epoch
    if cfg.causal:
        owner = np.clip(np.searchsorted(ref_t, t, side="left"), 0, len(wins) - 1)
    else:   # the nearest window centre (the first on a tie), without a (K, windows) matrix
        hi = np.clip(np.searchsorted(ref_t, t, side="left"), 0, len(wins) - 1)
        lo = np.maximum(hi - 1, 0)
        owner = np.where(np.abs(t - ref_t[lo]) <= np.abs(t - ref_t[hi]), lo, hi)
    for w, (a, b, tr) in enumerate(wins):
        j = np.flatnonzero((p.meas_time_s >= a) & (p.meas_time_s <= b))
        kind, lr, nmodes, shift = NO_ALERT, 0.0, 0, np.zeros(2)
        mine = owner == w
        if j.size >= 10 and mine.any():
            c = int(np.argmin(np.abs(t - tr)))
            kind, lr, nmodes, shift, mix = _judge_window(p, x, j, x[c, ij], P_ins[c], sol.pos_cov[c], map_cov,
                                                         nuisance_sigma_mgal, cfg)
            if kind == DEPARTURE:
                mean[np.ix_(mine, ij)] += shift
            if kind != NO_ALERT:
                pos_cov[mine] = mix[None] + sol.pos_cov[mine]
            alert[mine] = kind
        for key, val in (("start_s", a), ("end_s", b), ("kind", kind), ("log_ratio", lr), ("modes", nmodes),
                         ("shift_north_m", float(shift[0])), ("shift_east_m", float(shift[1]))):
            rec[key].append(val)
    var = sol.var.copy()
    var[:, p.i_north] = pos_cov[:, 0, 0]
    var[:, p.i_east] = pos_cov[:, 1, 1]
    res = IntegrityResult(sol, alert, {k: np.asarray(v) for k, v in rec.items()})
    out = replace(sol, mean=mean, pos_cov=pos_cov, var=var, integrity=res.summary(), integrity_flag=alert)
    return replace(res, solution=out)


def check_integrity(p: FusionProblem, p_temporal: FusionProblem, sol: FusionSolution, *, map_cov=None,
                    nuisance_states=(), nuisance_sigma_mgal: float = 0.0, cfg: IntegrityConfig = IntegrityConfig(),
                    verify_window_s: float = 8 * 3600.0, cache: dict | None = None) -> FusionSolution:
    """Both checks of the module on one solution: the multiple-hypothesis grid check (`check_solution`), then the
    solution separation against the INS (`verify_departure`) on its result.

    Parameters
    ----------
    p : FusionProblem
        The problem the solution solved.
    p_temporal : FusionProblem
        The same problem with the map error as a state in time (what `verify_departure` needs).
    sol : FusionSolution
    map_cov, nuisance_states, nuisance_sigma_mgal, cfg
        As in `check_solution`.
    verify_window_s : float
        Span of the likelihood ratio (`verify_departure`), s.
    cache : dict, optional
        Shared by the solutions of one problem: it keeps the INS-alone covariance and the INS track's gravity cost.

    Returns
    -------
    FusionSolution
        With its mean and covariance as the checks left them, ``integrity`` (the summary; its ``alert`` is the
        run's) and ``integrity_flag`` (K,) per epoch: 0 none, 1 departure, 2 ambiguous, 3 unverified (the first
        ones win over the last).
    """
    cache = {} if cache is None else cache
    if "ins_cov" not in cache:
        cache["ins_cov"] = ins_position_covariance(p)
    res = check_solution(p, sol, map_cov=map_cov, nuisance_states=nuisance_states,
                         nuisance_sigma_mgal=nuisance_sigma_mgal, cfg=cfg, ins_cov=cache["ins_cov"])
    out, unver, lam, fb, ins_cost = verify_departure(
        p_temporal, res.solution, window_s=verify_window_s, alpha=cfg.alpha, protection_k=cfg.protection_k,
        causal=cfg.causal, ins_cost=cache.get("ins_cost"), ins_cov=cache["ins_cov"])
    if not cfg.causal:         # a causal check pins the INS track at the solution's own sigma: not shared
        cache["ins_cost"] = ins_cost
    flag = np.where(res.alert > 0, res.alert, np.where(unver, UNVERIFIED, NO_ALERT)).astype(np.int8)
    summ = dict(res.summary())
    # the run's alert: a window found a departure or a rival mode, a departure from the INS fell back, or the
    # solution's departure is still unverified at the end (epochs unverified early on, while the evidence builds up,
    # carry their inflated covariance and their flag, not a run alert)
    alert = bool(np.any(res.alert > 0) or np.any(fb) or unver[-1])
    summ.update(alert=alert, alerted_epoch_fraction=float(np.mean(flag > 0)),
                unverified_epoch_fraction=float(np.mean(unver)), fallback_epoch_fraction=float(np.mean(fb)),
                log_likelihood_ratio_min=float(np.min(lam)), log_likelihood_ratio_final=float(lam[-1]),
                verify_threshold=float(-math.log(cfg.alpha)))
    return replace(out, integrity=summ, integrity_flag=flag)
