"""The map error as a spatial random field: nodes on a coarse grid over the track's corridor, a sparse Gaussian
prior (Vecchia's approximation), and bicubic (Catmull-Rom) interpolation of the correction at any point.

A map's error e(p) = map(p) - truth(p) is a field in space: two passes over the same ground see the same error and
neighbouring lines see correlated errors. Here e is represented by scalar node variables n_i (mGal) on a regular
lat/lon grid of spacing h (metres at the reference latitude), read at a point by Catmull-Rom interpolation over
the 4 x 4 nodes around p's cell: e(p) ~= sum_i w_i(p) n_i. The interpolant is C1, so the correction's gradient
(which enters the measurement's position Jacobian) is continuous; with bilinear weights its jumps at cell edges
can make Gauss-Newton cycle between two points (docs/consistency.md).

Prior. The nodes are a zero-mean Gaussian vector whose covariance has the target's sigma and correlation length
(`CovarianceModel`). Its sparse form is Vecchia's (1988) factorization in the nodes' creation order:
p(n) = prod_k p(n_k | n_P(k)), with P(k) the (at most `n_parents`) nearest earlier nodes and each conditional exact
for the prior covariance, n_k = b_k . n_P(k) + sqrt(d_k) u_k. Each factor touches a node and its parents, so the
graph stays sparse; the implied covariance ((I - B)^T D^-1 (I - B))^-1 is checked against the target
(`implied_covariance`, tests). Nodes are created in the order the INS track first reaches their neighbourhood, so a
fixed-lag smoother can add them causally with the same factors.

A Gaussian covariance exp(-(r/L)^2) itself has no usable sparse form: it is so smooth that the node covariance at
L/3 spacing has a condition number of ~2e14, and its Vecchia factors with 12 parents miss the node variance
(docs/consistency.md). The prior therefore replaces each Gaussian component by a second-order Markov (Matern-3/2)
component of the same sigma and the same 1/e distance (`sparse_surrogate`): rougher at short range (correlation
0.84 instead of 0.90 one node apart), heavier-tailed beyond 2 L; with 12 parents its implied node sigma is within
2 % and its 1/e distance within 3 % of the target's.

Interpolation error. Reading a field of correlation length L from nodes h apart misses part of its variance between
the nodes; its mean variance over a cell (`interpolation_error_variance`) belongs in the white noise budget of the
measurements, correlated over about one cell. For the Gaussian map error at h = L/2 it is 0.046 sigma (bilinear
weights: 0.12 sigma; bilinear at L/3: 0.054 sigma).

Units: rad for lat/lon, m for distances, mGal for the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import radii

HALF_VALUE_X_MARKOV2 = 1.6783469900166608    # root of (1 + x) exp(-x) = 1/2
KINDS = ("gaussian", "markov2", "matern52")
X_EFOLD_MATERN52 = 2.904629975029914        # root of (1 + x + x^2/3) exp(-x) = 1/e


@dataclass(frozen=True)
class CovarianceModel:
    """Isotropic covariance of a map error, a sum of components (kind, sigma_mgal, length_m):

    "gaussian": sigma^2 exp(-(r / L)^2), L the 1/e distance (the map products' error model, `gravity.maps`);
    "markov2":  sigma^2 (1 + r/a) exp(-r/a), a = L / 1.678 with L the half-value distance (the synthetic fields');
    "matern52": sigma^2 (1 + r/a + r^2/(3 a^2)) exp(-r/a), a = L / 2.905 with L the 1/e distance;
    plus an optional tabulated part `table` = (r_m, c_mgal2) (e.g. a Wiener-filtered map's error, `gravity.wiener`),
    read by linear interpolation and zero beyond its last lag.
    """

    components: tuple = ()
    table: tuple = ()

    def __post_init__(self):
        if self.table:
            r, c = (np.asarray(a, dtype=float) for a in self.table)
            if r.ndim != 1 or r.shape != c.shape or r.size < 2 or r[0] != 0 or np.any(np.diff(r) <= 0) \
                    or not np.all(np.isfinite(c)) or c[0] <= 0:
                raise InputError("a tabulated covariance needs increasing lags from 0 and a positive C(0)",
                                 key="map_error_model")
            object.__setattr__(self, "table", (r, c))
        comps = tuple((str(k), float(s), float(ln)) for k, s, ln in self.components)
        for kind, sigma, length in comps:
            if kind not in KINDS:
                raise InputError(f"covariance kind must be one of {KINDS}, got {kind!r}", key="map_error_model")
            if not (math.isfinite(sigma) and sigma >= 0 and math.isfinite(length) and length > 0):
                raise InputError(f"covariance component needs sigma >= 0 and length > 0, got {sigma}, {length}",
                                 key="map_error_model")
        if sum(s * s for _, s, _ in comps) + (float(self.table[1][0]) if self.table else 0.0) <= 0:
            raise InputError("the map-error covariance has no variance", key="map_error_model")
        object.__setattr__(self, "components", comps)

    def __call__(self, r_m) -> np.ndarray:
        r = np.abs(np.asarray(r_m, dtype=float))
        out = np.zeros_like(r)
        for kind, sigma, length in self.components:
            if kind == "gaussian":
                out += sigma * sigma * np.exp(-(r / length) ** 2)
            elif kind == "markov2":
                x = r * HALF_VALUE_X_MARKOV2 / length
                out += sigma * sigma * (1.0 + x) * np.exp(-x)
            else:
                x = r * X_EFOLD_MATERN52 / length
                out += sigma * sigma * (1.0 + x + x * x / 3.0) * np.exp(-x)
        if self.table:
            out += np.interp(r, self.table[0], self.table[1], right=0.0)
        return out

    @property
    def sigma_mgal(self) -> float:
        """The map error's standard deviation sqrt(C(0)), mGal."""
        return float(math.sqrt(self(0.0)))

    @property
    def gradient_variance(self) -> float:
        """Variance of the field's derivative along any horizontal axis, -C''(0), mGal^2/m^2."""
        g = 0.0
        if self.components:
            h = 1e-3 * min(ln for _, _, ln in self.components)
            g += float(-(CovarianceModel(self.components)(h) - 2.0 * CovarianceModel(self.components)(0.0)
                         + CovarianceModel(self.components)(-h)) / (h * h))
        if self.table:   # C(r) ~ C0 - g r^2 / 2 over the first lag of the table
            r1 = float(self.table[0][1])
            g += 2.0 * float(self.table[1][0] - self.table[1][1]) / (r1 * r1)
        return g

    @property
    def e_folding_m(self) -> float:
        """Distance at which the correlation falls to 1/e, m."""
        c0 = float(self(0.0))
        lo, hi = 0.0, max([ln for _, _, ln in self.components] + ([float(self.table[0][1])] if self.table else []))
        while float(self(hi)) > c0 / math.e:
            hi *= 2.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if float(self(mid)) > c0 / math.e else (lo, mid)
        return 0.5 * (lo + hi)


X_EFOLD_MARKOV2 = 2.1461932206205825       # root of (1 + x) exp(-x) = 1/e


def sparse_surrogate(cov: CovarianceModel) -> CovarianceModel:
    """The prior actually factorized: each Gaussian component (and a tabulated part) replaced by a second-order
    Markov one with the same sigma and 1/e distance (its half-value distance is L * 1.678 / 2.146).

    Parameters
    ----------
    cov : CovarianceModel
        The target covariance; its markov2 and matern52 components are kept as they are.
    """
    comps = [(("markov2", s, ln * HALF_VALUE_X_MARKOV2 / X_EFOLD_MARKOV2) if k == "gaussian" else (k, s, ln))
             for k, s, ln in cov.components]
    if cov.table:
        tab = CovarianceModel(table=cov.table)
        comps.append(("markov2", tab.sigma_mgal, tab.e_folding_m * HALF_VALUE_X_MARKOV2 / X_EFOLD_MARKOV2))
    return CovarianceModel(tuple(comps))


def gaussian_covariance(sigma_mgal: float, corr_m: float) -> CovarianceModel:
    """The map products' error model, C(r) = sigma^2 exp(-(r / L)^2).

    Parameters
    ----------
    sigma_mgal, corr_m : float
        sigma, mGal, and L, the 1/e distance, m.
    """
    return CovarianceModel((("gaussian", sigma_mgal, corr_m),))


@dataclass(frozen=True)
class MapErrorField:
    """Map-error nodes and their sparse prior. Node k is the k-th created (the INS track's first-reach order).

    Attributes
    ----------
    cov, prior_cov : CovarianceModel
        The target (the map's error model) and the one the Vecchia factors are exact for (`sparse_surrogate`).
    lat0_rad, lon0_rad : float
        Grid origin (node (0, 0)), rad.
    dlat_rad, dlon_rad : float
        Grid spacing, rad; `spacing_m` is the spacing h at lat0, m.
    node_ij : np.ndarray (N, 2) of int
        Grid indices of the nodes; `node_lat_rad`, `node_lon_rad` (N,) their positions, rad.
    node_ne_m : np.ndarray (N, 2)
        Local north/east coordinates, m (for distances).
    parents : np.ndarray (N, m) of int
        Earlier nodes each node is conditioned on (-1: none).
    coef : np.ndarray (N, m)
        Conditional-mean coefficients b_k; `cond_sd_mgal` (N,) the conditional sigmas sqrt(d_k), mGal.
    first_index : np.ndarray (N,) of int
        Index of the first track point whose corridor reached the node.
    index_grid : np.ndarray of int
        Dense (i - i_min, j - j_min) -> node id lookup over the nodes' bounding box (-1: no node).
    stencil : str
        "cubic": Catmull-Rom over 4 x 4 nodes; "linear": bilinear over 2 x 2.
    """

    cov: CovarianceModel            # the target (the map's error model)
    prior_cov: CovarianceModel      # the one the Vecchia factors are exact for (`sparse_surrogate(cov)`)
    lat0_rad: float
    lon0_rad: float
    dlat_rad: float
    dlon_rad: float
    spacing_m: float
    node_ij: np.ndarray
    node_lat_rad: np.ndarray
    node_lon_rad: np.ndarray
    node_ne_m: np.ndarray
    parents: np.ndarray
    coef: np.ndarray
    cond_sd_mgal: np.ndarray
    first_index: np.ndarray
    index_grid: np.ndarray
    i_min: int
    j_min: int
    stencil: str = "cubic"          # "cubic": Catmull-Rom over 4 x 4 nodes; "linear": bilinear over 2 x 2
    scale: np.ndarray | None = None  # (N,) node sigma / prior_cov's sigma of a nonstationary prior (`with_node_scale`)

    @property
    def n_nodes(self) -> int:
        """The number of nodes."""
        return int(self.node_ij.shape[0])

    def interpolate(self, lat_rad, lon_rad):
        """The interpolation stencil at points; S = 16 (Catmull-Rom) or 4 (bilinear), in one compiled call
        (`map_field_kernel.stencil_kernel`: a few points cost about what one numpy operation does).

        Parameters
        ----------
        lat_rad, lon_rad : array_like (M,)
            Positions, rad.

        Returns
        -------
        ids, w : np.ndarray (M, S)
            Stencil nodes and weights (dimensionless); outside the nodes (a stencil node missing) 0 and 0.
        dw_dnorth, dw_deast : np.ndarray (M, S)
            The weights' gradients, 1/m.
        inside : np.ndarray (M,) of bool
            False outside the nodes.
        """
        from rapins_grav.estimation.map_field_kernel import stencil_kernel

        lat = np.ascontiguousarray(lat_rad, dtype=float).ravel()
        lon = np.ascontiguousarray(lon_rad, dtype=float).ravel()
        n = STENCILS[self.stencil][1].size
        m = lat.size
        ids = np.empty((m, n * n), dtype=np.int64)
        w, dn, de = np.empty((m, n * n)), np.empty((m, n * n)), np.empty((m, n * n))
        inside = np.empty(m, dtype=bool)
        r_m, r_n = radii(lat)
        stencil_kernel(lat, lon, self.lat0_rad, self.lon0_rad, self.dlat_rad, self.dlon_rad, self.stencil == "cubic",
                       self.index_grid, self.i_min, self.j_min, r_m, r_n, np.cos(lat), ids, w, dn, de, inside)
        return ids, w, dn, de, inside


def _catmull_rom(t: np.ndarray):
    """Catmull-Rom weights (M, 4) of nodes -1, 0, 1, 2 at fractions t in [0, 1), and their t-derivatives."""
    t = t[:, None]
    t2, t3 = t * t, t * t * t
    w = np.concatenate([0.5 * (-t3 + 2 * t2 - t), 0.5 * (3 * t3 - 5 * t2 + 2), 0.5 * (-3 * t3 + 4 * t2 + t),
                        0.5 * (t3 - t2)], axis=1)
    d = np.concatenate([0.5 * (-3 * t2 + 4 * t - 1), 0.5 * (9 * t2 - 10 * t), 0.5 * (-9 * t2 + 8 * t + 1),
                        0.5 * (3 * t2 - 2 * t)], axis=1)
    return w, d


def _linear(t: np.ndarray):
    """Linear weights (M, 2) of nodes 0, 1 at fractions t in [0, 1), and their t-derivatives."""
    t = t[:, None]
    return np.concatenate([1.0 - t, t], axis=1), np.concatenate([-np.ones_like(t), np.ones_like(t)], axis=1)


STENCILS = {"cubic": (_catmull_rom, np.arange(-1, 3)), "linear": (_linear, np.arange(0, 2))}


def _local_ne(lat, lon, lat0, lon0):
    r_m, r_n = radii(lat)
    return np.column_stack([(lat - lat0) * r_m, (lon - lon0) * r_n * np.cos(lat)])


def build_field(track_lat_rad, track_lon_rad, radius_m, cov: CovarianceModel, spacing_m: float, *,
                n_parents: int = 12, stencil: str = "cubic") -> MapErrorField:
    """Nodes within `radius_m` (+ 3 spacings, so the 4 x 4 stencil of every point inside the corridor is complete) of
    the track points (in time order), created in the order the track first reaches them, with the Vecchia prior.

    Parameters
    ----------
    track_lat_rad, track_lon_rad : array_like (M,)
        INS positions, rad (finite, non-empty).
    radius_m : float or array_like (M,)
        Corridor radius, m.
    cov : CovarianceModel
        The map error's covariance (its `sparse_surrogate` is factorized).
    spacing_m : float
        Node spacing, m.
    n_parents, stencil : int, str
        Vecchia parents per node; "cubic" or "linear" (see `MapErrorField`).

    Returns
    -------
    MapErrorField
    """
    lat = np.asarray(track_lat_rad, dtype=float).ravel()
    lon = np.asarray(track_lon_rad, dtype=float).ravel()
    if lat.size == 0 or not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise InputError("the map-error field needs a finite, non-empty track", key="map_field")
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise InputError(f"node spacing must be a positive number of metres, got {spacing_m}", key="map_field")
    rad = np.broadcast_to(np.asarray(radius_m, dtype=float), lat.shape)
    lat0, lon0 = float(lat[0]), float(lon[0])
    r_m0, r_n0 = radii(lat0)
    dlat = spacing_m / float(r_m0)
    dlon = spacing_m / (float(r_n0) * math.cos(lat0))
    reach = rad + 3.0 * spacing_m       # the 4 x 4 stencil's corner nodes lie up to 2.83 h from the point
    # candidate nodes of every point: the index box of its reach, then the distance test (vectorized per point)
    r_m, r_n = radii(lat)
    di = np.ceil(reach / (r_m * dlat)).astype(np.int64)
    dj = np.ceil(reach / (r_n * np.cos(lat) * dlon)).astype(np.int64)
    ci = np.rint((lat - lat0) / dlat).astype(np.int64)
    cj = np.rint((lon - lon0) / dlon).astype(np.int64)
    # thin the track to points h/2 apart along it (a skipped point is within h/4 of a kept one: margin h/4)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(lat) * r_m[1:], np.diff(lon) * r_n[1:] * np.cos(lat[1:])))])
    keep = np.flatnonzero(np.diff(np.floor(s / (0.5 * spacing_m)), prepend=-1.0) > 0)
    keep = np.union1d(keep, [lat.size - 1])
    first = {}
    for p in keep:
        ii, jj = np.meshgrid(np.arange(ci[p] - di[p] - 1, ci[p] + di[p] + 2),
                             np.arange(cj[p] - dj[p] - 1, cj[p] + dj[p] + 2), indexing="ij")
        ne = _local_ne(lat0 + ii.ravel() * dlat, lon0 + jj.ravel() * dlon, lat[p], lon[p])
        near = np.hypot(ne[:, 0], ne[:, 1]) <= reach[p] + 0.25 * spacing_m
        for a, b in zip(ii.ravel()[near], jj.ravel()[near]):
            first.setdefault((int(a), int(b)), int(p))
    keys = sorted(first, key=lambda ij: (first[ij], ij))
    node_ij = np.array(keys, dtype=np.int64).reshape(-1, 2)
    node_lat = lat0 + node_ij[:, 0] * dlat
    node_lon = lon0 + node_ij[:, 1] * dlon
    ne = _local_ne(node_lat, node_lon, lat0, lon0)
    prior_cov = sparse_surrogate(cov)
    parents, coef, sd = vecchia(ne, prior_cov, n_parents)
    i_min, j_min = node_ij.min(axis=0)
    grid = -np.ones((node_ij[:, 0].max() - i_min + 1, node_ij[:, 1].max() - j_min + 1), dtype=np.int64)
    grid[node_ij[:, 0] - i_min, node_ij[:, 1] - j_min] = np.arange(node_ij.shape[0])
    return MapErrorField(cov, prior_cov, lat0, lon0, dlat, dlon, float(spacing_m), node_ij, node_lat, node_lon, ne, parents,
                         coef, sd, np.array([first[k] for k in keys], dtype=np.int64), grid, int(i_min), int(j_min),
                         stencil)


def vecchia(ne_m: np.ndarray, cov: CovarianceModel, n_parents: int):
    """Vecchia factors of nodes in their given order: for node k the (at most n_parents) nearest earlier nodes P(k),
    b_k = C_PP^-1 C_Pk and d_k = C_kk - C_kP b_k.

    Parameters
    ----------
    ne_m : np.ndarray (N, 2)
        Local north/east coordinates, m.
    cov : CovarianceModel
    n_parents : int
        m, the most parents per node.

    Returns
    -------
    parents, coef, sd : np.ndarray (N, m) of int, (N, m), (N,)
        The parents' ids (-1 padded), b_k (dimensionless) and sqrt(d_k) (mGal).
    """
    n = ne_m.shape[0]
    m = max(0, int(n_parents))
    parents = -np.ones((n, m), dtype=np.int64)
    coef = np.zeros((n, m))
    sd = np.empty(n)
    c0 = float(cov(0.0))
    tree = cKDTree(ne_m) if n else None
    for k in range(n):
        cand = []
        if k and m:
            want = min(n, 4 * m + 8)
            while True:
                dist, idx = tree.query(ne_m[k], k=want)
                idx = np.atleast_1d(idx)
                cand = [int(i) for i in idx if i < k][:m]
                if len(cand) >= min(m, k) or want >= n:
                    break
                want = min(n, 2 * want)
        if cand:
            P = np.array(cand)
            d_pp = np.hypot(*(ne_m[P][:, None, :] - ne_m[P][None, :, :]).transpose(2, 0, 1))
            c_pp = cov(d_pp) + 1e-10 * c0 * np.eye(P.size)
            c_pk = cov(np.hypot(*(ne_m[P] - ne_m[k]).T))
            b = np.linalg.solve(c_pp, c_pk)
            parents[k, :P.size] = P
            coef[k, :P.size] = b
            sd[k] = math.sqrt(max(c0 - float(c_pk @ b), 1e-12 * c0))
        else:
            sd[k] = math.sqrt(c0)
    return parents, coef, sd


def with_node_scale(field: MapErrorField, scale) -> MapErrorField:
    """The field with the nonstationary prior n_k = r_k u_k, u the stock (stationary) node field and r_k = `scale`
    (N,) its per-node sigma ratio s(p_k) / sigma (dimensionless, > 0): Vecchia coefficients b_ki r_k / r_i and
    conditional sigmas r_k sqrt(d_k). Implied covariance C'(k, l) = r_k r_l C(k, l). With every r_k = 1 the factors are
    the stock ones to the bit."""
    r = np.asarray(scale, dtype=float).ravel()
    if r.shape != (field.n_nodes,) or not np.all(np.isfinite(r) & (r > 0)):
        raise InputError(f"a node scale needs {field.n_nodes} positive finite values", key="map_field")
    ok = field.parents >= 0
    coef = np.where(ok, field.coef * r[:, None] / r[np.where(ok, field.parents, 0)], 0.0)
    return replace(field, coef=coef, cond_sd_mgal=field.cond_sd_mgal * r, scale=r)


def scaled_conditional(field: MapErrorField, i: int, par: np.ndarray, coef: np.ndarray, sd: float):
    """A conditional (coefficients on `par`, sigma mGal) of node i computed under the stationary prior, in the field's
    nonstationary prior (`with_node_scale`): b r_i / r_par, sd r_i; unchanged without a scale."""
    if field.scale is None:
        return coef, sd
    r = field.scale
    return coef * r[i] / r[par], sd * float(r[i])


def prior_precision(field: MapErrorField) -> np.ndarray:
    """Dense precision matrix implied by the Vecchia factors (for checks; O(N^2) memory).

    Parameters
    ----------
    field : MapErrorField
        The node field with its parents, coefficients and conditional sigmas (mGal).

    Returns
    -------
    np.ndarray (N, N)
        A^T D^-1 A with A = I - (the parents' coefficients) and D the conditional variances, 1/mGal^2.
    """
    n = field.n_nodes
    a = np.eye(n)
    rows = np.repeat(np.arange(n), field.parents.shape[1])
    cols = field.parents.ravel()
    ok = cols >= 0
    a[rows[ok], cols[ok]] -= field.coef.ravel()[ok]
    a /= field.cond_sd_mgal[:, None]
    return a.T @ a


def implied_covariance(field: MapErrorField) -> np.ndarray:
    """Dense covariance (N, N) of the nodes under their sparse prior, mGal^2: the inverse of `prior_precision` (to
    compare with the target covariance).

    Parameters
    ----------
    field : MapErrorField
    """
    return np.linalg.inv(prior_precision(field))


def interpolation_error_variance(cov: CovarianceModel, spacing_m: float, n: int = 20, stencil: str = "cubic"
                                 ) -> float:
    """Mean over a cell of the variance of (field - its interpolant from the stencil's node values): the prior
    error of reading the node field between the nodes.

    Parameters
    ----------
    cov : CovarianceModel
    spacing_m : float
        Spacing of the square node grid, m.
    n, stencil : int, str
        Evaluation points per cell side; "cubic" or "linear".

    Returns
    -------
    float
        The mean variance, mGal^2.
    """
    kernel, off = STENCILS[stencil]
    t = (np.arange(n) + 0.5) / n
    fu, fv = np.meshgrid(t, t, indexing="ij")
    fu, fv = fu.ravel(), fv.ravel()
    wu, wv = kernel(fu)[0], kernel(fv)[0]
    w = (wu[:, :, None] * wv[:, None, :]).reshape(-1, off.size ** 2)
    cu, cv = np.meshgrid(off, off, indexing="ij")
    corners = np.column_stack([cu.ravel(), cv.ravel()]).astype(float) * spacing_m
    p = np.column_stack([fu, fv]) * spacing_m
    c_pc = cov(np.hypot(*(p[:, None, :] - corners[None, :, :]).transpose(2, 0, 1)))
    c_cc = cov(np.hypot(*(corners[:, None, :] - corners[None, :, :]).transpose(2, 0, 1)))
    var = float(cov(0.0)) - 2 * np.sum(w * c_pc, axis=1) + np.einsum("mi,ij,mj->m", w, c_cc, w)
    return float(np.mean(var))
