"""The online smoother's gravity rows (`estimation.fixed_lag`): a set of measurements evaluated at given states in
one vectorized call of the map-error model, weighted by the robust kernel, in the absolute form both the smoother
and its forward filter take, the measurement subset that call reads, and the window of rows still in the smoother
that the smoother relinearizes where their linearization has gone stale."""

from __future__ import annotations

import gtsam
import numpy as np

from rapins_grav.estimation.fixed_lag_engine import container
from rapins_grav.estimation.graph import Normalized
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.problem import FusionProblem, robust_weight, true_position


class Rows:
    """Gravity rows evaluated at given states, vectorized: the predicted value h, the whitened residual r, the
    normalized rows a (epoch state) and an (stencil nodes `ids`), validity, and the IRLS-weighted rows in absolute
    form (aw, anw, bw: sqrt(w) (A u - r)) that both the smoother and the monitor's filter take. `lam` multiplies
    the measurement variances (the monitor's adaptation); `sub`: the rows' `Subset` at y_rows if the caller has
    it."""

    def __init__(self, nz: Normalized, js: np.ndarray, y_rows: np.ndarray, nodes, lam=1.0,
                 extra_var=0.0, sub: Subset | None = None):
        p = nz.p
        self.js = js
        sub = Subset(p, js, y_rows * nz.s) if sub is None else sub
        x = sub.x
        self.sig = np.sqrt(p.meas_sigma_mgal[js] ** 2 * lam + extra_var)   # (lam, extra_var: scalars or per row)
        h, jac, ids, jn, inside = model_of(p).evaluate(sub, x, nodes.mgal)
        inside = inside & np.all(nodes.key[ids] >= 0, axis=1)
        self.ids, self.node_val = ids, nodes.value[ids]
        self.an = jn * nz.s_node / self.sig[:, None]
        self.h = h
        self.r = (h - p.meas_value_mgal[js]) / self.sig
        self.a = jac * nz.s[None, :] / self.sig[:, None]
        self.inside = inside
        self.y = y_rows
        rr = np.where(inside, self.r, 0.0)
        sw = np.sqrt(robust_weight(rr, p.robust, p.robust_k)) * inside
        self.aw = self.a * sw[:, None]
        self.bw = sw * (np.einsum("mi,mi->m", self.a, y_rows) - rr)
        self.anw = self.an * sw[:, None]
        self.bw = self.bw + np.sum(self.anw * self.node_val, axis=1)

    def factors(self, nz: Normalized, ks: np.ndarray, nodes, zeros) -> list:
        """The weighted rows as LinearContainerFactors, for the inside rows (the map-error model's row factors)."""
        model = model_of(nz.p)
        out = []
        for m in np.flatnonzero(self.inside):
            f, dims = model.row_factor(nz, int(ks[m]), self.aw[m], self.anw[m], self.bw[m:m + 1], self.ids[m],
                                       nodes.key, zeros)
            out.append(container(f, dims, zeros))
        return out

    def take(self, idx: np.ndarray) -> "Rows":
        """The rows at `idx`, every per-row array indexed alike."""
        sub = Rows.__new__(Rows)
        for name in ("js", "sig", "h", "r", "a", "inside", "y", "aw", "bw", "ids", "an", "node_val", "anw"):
            v = getattr(self, name)
            setattr(sub, name, None if v is None else v[idx])
        return sub


class Subset:
    """Measurements `js` of a problem with the fields the measurement model reads (no validation, no copy of the
    model); map-error nodes are read at the linearization point (the true position implied by x)."""

    def __init__(self, p: FusionProblem, js: np.ndarray, x: np.ndarray):
        self.x = x                              # the states the rows are evaluated at (engineering units)
        self.meas_lat_ins_rad = p.meas_lat_ins_rad[js]
        self.meas_lon_ins_rad = p.meas_lon_ins_rad[js]
        self.meas_linear = p.meas_linear[js]
        self.map_sample, self.map_field, self.i_north, self.i_east = p.map_sample, p.map_field, p.i_north, p.i_east
        self.node_ref = p.node_ref[js] if p.node_ref is not None else np.column_stack(
            true_position(self.meas_lat_ins_rad, self.meas_lon_ins_rad, x[:, p.i_north], x[:, p.i_east]))

    def stencil(self, model) -> np.ndarray:
        """The nodes the rows read at their node reference, flattened; with a field, its interpolation there is
        kept (`StencilAt`) for the rows' evaluation, which reads the same reference again."""
        ref = self.node_ref
        if self.map_field is None:
            return model.node_rows_at(ref[:, 0], ref[:, 1])[0].ravel()
        st = self.map_field.interpolate(ref[:, 0], ref[:, 1])
        self.map_field = StencilAt(self.map_field, ref, st)
        return st[0].ravel()


class StencilAt:
    """A map-error field whose interpolation at one reference (M, 2) was computed already: `interpolate` there
    returns it (the same arrays), anywhere else asks the field; every other attribute is the field's."""

    def __init__(self, field, ref: np.ndarray, stencil: tuple):
        self._field, self._ref, self._stencil = field, ref, stencil

    def interpolate(self, lat_rad, lon_rad):
        ref = self._ref
        if np.array_equal(lat_rad, ref[:, 0]) and np.array_equal(lon_rad, ref[:, 1]):
            return self._stencil
        return self._field.interpolate(lat_rad, lon_rad)

    def __getattr__(self, name):
        return getattr(self._field, name)


class Window:
    """The gravity rows still in the smoother, as arrays over their first `size` entries: factor slot, epoch,
    measurement and their linearization (value h, rows a and an, point y and node values nv, sigma, nodes ids)."""

    FIELDS = ("slot", "k", "j", "h", "a", "y", "sig", "an", "nv", "ids")

    def __init__(self):
        self.n_relin = 0
        self.size = 0
        self.k = None                        # the arrays are made at the first rows (their widths are the rows')

    def _reserve(self, rows: Rows, need: int):
        """Room for `need` rows shaped as `rows` (capacity doubled, the first `size` entries kept)."""
        cap = 0 if self.k is None else self.k.shape[0]
        if need <= cap:
            return
        new = max(64, 2 * cap, need)
        n, s = rows.a.shape[1], rows.ids.shape[1]
        shapes = {"slot": ((), np.int64), "k": ((), np.int64), "j": ((), np.int64), "h": ((), float),
                  "a": ((n,), float), "y": ((n,), float), "sig": ((), float), "an": ((s,), float),
                  "nv": ((s,), float), "ids": ((s,), np.int64)}
        for name in self.FIELDS:
            tail, dtype = shapes[name]
            arr = np.zeros((new,) + tail, dtype=dtype)
            if cap:
                arr[:self.size] = getattr(self, name)[:self.size]
            setattr(self, name, arr)

    def add(self, smoother, rows: Rows, ks: np.ndarray):
        """Record the inside rows of `rows` (epochs `ks`) with their factor slots in the smoother."""
        keep = np.flatnonzero(rows.inside)
        if not keep.size:
            return
        slots = list(smoother.getISAM2Result().getNewFactorsIndices())[-keep.size:]
        self._reserve(rows, self.size + keep.size)
        at = slice(self.size, self.size + keep.size)
        sel = slice(None) if keep.size == rows.inside.size else keep     # (every row inside: no copies)
        self.slot[at] = slots
        self.k[at] = ks[sel]
        for name, v in (("j", rows.js), ("h", rows.h), ("a", rows.a), ("y", rows.y), ("sig", rows.sig),
                        ("an", rows.an), ("nv", rows.node_val), ("ids", rows.ids)):
            getattr(self, name)[at] = v[sel]
        self.size += keep.size

    def _keep(self, mask: np.ndarray):
        m = int(np.count_nonzero(mask))
        for name in self.FIELDS:
            arr = getattr(self, name)
            arr[:m] = arr[:self.size][mask]
        self.size = m

    def forget_before(self, p: FusionProblem, stamp, t_oldest: float):
        """Drop the rows whose epoch has been marginalized (they are part of the marginal factor now)."""
        ks = self.k[:self.size] if self.size else ()
        if self.size and stamp(p.epoch_time_s[ks.min()]) < t_oldest:   # (stamp is monotonic: any row to drop)
            self._keep(np.array([stamp(p.epoch_time_s[k]) >= t_oldest for k in ks]))

    def relinearize(self, smoother, nz: Normalized, nodes, tol: float, grad_tol: float, recent: int,
                    zeros) -> bool:
        """Replace the rows of the last `recent` epochs whose linearization at the current estimate is off by more
        than tol sigma in value or by more than grad_tol (relative) in the position gradient."""
        if not self.size:
            return False
        p = nz.p
        ks_all = self.k[:self.size]
        cand = np.flatnonzero(ks_all >= ks_all.max() - recent)
        ks = ks_all[cand]
        uk, inv = np.unique(ks, return_inverse=True)
        y_now = smoother.estimate_rows(uk.tolist())[inv]
        js = self.j[cand]
        sig = self.sig[cand]
        ids = self.ids[cand]
        nodes.read(smoother, ids.ravel())
        rows = Rows(nz, js, y_now, nodes, lam=(sig / p.meas_sigma_mgal[js]) ** 2)  # the sigma they had
        a_old = self.a[cand]
        h_lin = self.h[cand] + np.einsum("mi,mi->m", a_old, y_now - self.y[cand]) * sig
        dn = nodes.value[ids] - self.nv[cand]
        h_lin = h_lin + np.sum(self.an[cand] * dn, axis=1) * sig
        err = np.abs(rows.h - h_lin) / sig
        ij = [p.i_north, p.i_east]
        gerr = np.hypot(*(rows.a[:, ij] - a_old[:, ij]).T) / np.maximum(np.hypot(*a_old[:, ij].T), 1e-12)
        stale = rows.inside & ((err > tol) | (gerr > grad_tol))
        if not stale.any():
            return False
        idx = np.flatnonzero(stale)
        self.n_relin += idx.size
        sub = rows.take(idx)
        graph = gtsam.NonlinearFactorGraph()
        for f in sub.factors(nz, ks[idx], nodes, zeros):
            graph.add(f)
        smoother.update(graph, gtsam.Values(), {}, self.slot[cand[idx]].tolist())
        drop = np.zeros(self.size, dtype=bool)
        drop[cand[idx]] = True
        self._keep(~drop)
        self.add(smoother, sub, ks[idx])
        return True
