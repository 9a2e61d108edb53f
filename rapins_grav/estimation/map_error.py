"""The map-error models: how the error of the navigation map enters a FusionProblem.

Two implementations of one interface (`MapErrorModel`), so that the solvers and the bounds call the model instead of
asking which one they hold:

* `TemporalMapError`: the map error, if modelled at all, lives in the state vector (``emap``, mGal, a first-order
  Gauss-Markov process in time with tau = 0.886 L / V: `temporal_state`); no map-error nodes. Its prior and
  process noise are the state's (`TemporalMapError.extend`), its measurement rows the -1 on ``emap`` of
  `measurement_model.measurement_linear`.
* `SpatialMapError`: the map error is a field of N scalar nodes (mGal) with a sparse Vecchia prior
  (`estimation.map_field.MapErrorField`), read by interpolation weights at a reference position; the nodes are
  extra unknowns next to the epoch states.

The interface, for a problem `p` and states `x_meas` (M, n) at its measurements:

* ``evaluate(p, x_meas, nodes_mgal)`` -> (h, H_x, node_ids (M, S), H_n (M, S), inside): the measurement function
  and its Jacobian (`estimation.measurement_model`); S = 0 without nodes, so the solvers' arithmetic on the node
  rows is the same code for both (it adds nothing when S = 0);
* ``node_reference(lat, lon)`` -> the FusionProblem fields that fix where the nodes are read (none without nodes);
  ``node_rows_at(lat, lon)`` -> (node_ids, H_n, inside): the rows on the nodes read there (the bounds' true track);
* ``node_scale`` (mGal), ``n_nodes``, ``block_s(lag_s)``: the nodes' normalization, count and the fixed-lag
  smoother's timestamp block;
* ``batch_factors(...)`` / ``row_factor(...)``: the gravity rows as GTSAM factors (per epoch without nodes, per
  measurement with them); ``eliminate(nz, graph, call)``: the batch system's ordering and factorization;
* ``bound_filter(p, H, ids, H_n)`` / ``bound_smoother(...)``: the filtering and smoothing PCRB (`estimation.pcrb`).

`model_of(p)` gives a problem's model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rapins_grav.estimation.measurement_model import GAUSS_TO_MARKOV, predict_measurements, predict_spatial
from rapins_grav.ins.state_layout import INS, StateLayout

TEMPORAL_LAYOUT = INS.with_map_error(("emap",), ("mGal",))   # the 24 error states and the map error in time
SPATIAL_LAYOUT = INS                                         # the nodes are not in the state vector


def temporal_state(cov, speed) -> tuple[float, float]:
    """Sigma (mGal) and correlation time (s) of the temporal map-error state: tau = 0.886 L / V.

    Parameters
    ----------
    cov : estimation.map_field.CovarianceModel or None
        The correlated map error (None: a nominal 1e-3 mGal, 10 km state).
    speed : float
        Vehicle speed, m/s.
    """
    sig_emap = max(cov.sigma_mgal, 1e-3) if cov is not None else 1e-3
    length = cov.e_folding_m if cov is not None else 10e3
    return sig_emap, GAUSS_TO_MARKOV * length / max(speed, 0.1)


class MapErrorModel(Protocol):
    """What the solvers and the bounds ask of a map-error model (see the module docstring)."""

    name: str
    layout: StateLayout
    n_nodes: int
    node_scale: float

    def evaluate(self, p, x_meas: np.ndarray, nodes_mgal: np.ndarray) -> tuple:
        """The measurement function and its Jacobians at given states (`estimation.measurement_model`).

        Parameters
        ----------
        p : FusionProblem
            The problem (its INS track at the measurements and, with nodes, their reference positions).
        x_meas : np.ndarray (M, n)
            Error states at the measurements, state (engineering) units.
        nodes_mgal : np.ndarray (N,)
            Map-error node values, mGal (N = 0 without nodes).

        Returns
        -------
        h : np.ndarray (M,)
            Predicted gravity anomaly, mGal.
        H_x : np.ndarray (M, n)
            dh/dx, mGal per state unit.
        node_ids : np.ndarray (M, S) of int
            The nodes each measurement reads (S = 0 without nodes).
        H_n : np.ndarray (M, S)
            dh/d(node), mGal per mGal.
        inside : np.ndarray (M,) of bool
            Whether the measurement lies on the map (and on the nodes).
        """

    def node_reference(self, lat_rad: np.ndarray, lon_rad: np.ndarray) -> dict:
        """The FusionProblem fields that fix where the nodes are read.

        Parameters
        ----------
        lat_rad, lon_rad : np.ndarray (M,)
            The measurements' reference positions, rad.

        Returns
        -------
        dict
            Field name -> value, for `dataclasses.replace` of the problem (empty without nodes).
        """

    def node_rows_at(self, lat_rad: np.ndarray, lon_rad: np.ndarray) -> tuple:
        """The measurement rows on the nodes read at given positions (the bounds' true track).

        Parameters
        ----------
        lat_rad, lon_rad : np.ndarray (M,)
            Positions, rad.

        Returns
        -------
        node_ids : np.ndarray (M, S) of int
        H_n : np.ndarray (M, S)
            dh/d(node), mGal per mGal.
        inside : np.ndarray (M,) of bool
            Whether each position lies on the nodes.
        """

    def block_s(self, lag_s: float) -> float:
        """The fixed-lag smoother's timestamp block.

        Parameters
        ----------
        lag_s : float
            The smoother's lag, s.

        Returns
        -------
        float
            The block, s: epochs in one block leave the window together (0: each on its own).
        """

    def batch_factors(self, nz, graph, aw, bw, ids, anw) -> None:
        """Add the batch smoother's IRLS-weighted, linearized gravity rows to `graph` (normalized units).

        Parameters
        ----------
        nz : estimation.graph.Normalized
            The problem in normalized unknowns (keys, per-epoch measurement slices).
        graph : gtsam.GaussianFactorGraph
            The linear graph to add to.
        aw : np.ndarray (M, n)
            Weighted rows on the measurements' epoch states.
        bw : np.ndarray (M,)
            Weighted right-hand sides (absolute form A y = b).
        ids, anw : np.ndarray (M, S)
            The nodes each row reads and the weighted rows on them.
        """

    def row_factor(self, nz, k: int, aw, anw, bw, ids, node_keys, zeros) -> tuple:
        """One weighted gravity row as a linear factor, for the fixed-lag smoother (normalized units).

        Parameters
        ----------
        nz : estimation.graph.Normalized
        k : int
            The row's epoch key.
        aw : np.ndarray (n,)
            The row on the epoch state.
        anw : np.ndarray (S,)
            The row on its nodes.
        bw : np.ndarray (1,)
            The right-hand side.
        ids : np.ndarray (S,) of int
            The nodes it reads.
        node_keys : np.ndarray (N,) of int
            The nodes' GTSAM keys.
        zeros : callable
            {key: dim} -> a gtsam.Values of zeros, the linearization point.

        Returns
        -------
        factor : gtsam.GaussianFactor
        dims : dict
            {key: dimension} of the factor's keys.
        """

    def eliminate(self, nz, graph, call):
        """Solve or factorize the batch smoother's linear system in the model's ordering and factorization.

        Parameters
        ----------
        nz : estimation.graph.Normalized
        graph : gtsam.GaussianFactorGraph
        call : callable
            ``graph.optimize`` or ``graph.eliminateMultifrontal``, called as ``call(ordering[, eliminate])``.

        Returns
        -------
        What `call` returns (a VectorValues or a GaussianBayesTree).
        """

    def bound_filter(self, p, H, ids, H_n, *, states=None) -> np.ndarray:
        """Filtering PCRB for rows at the true track (`estimation.pcrb`).

        Parameters
        ----------
        p : FusionProblem
        H : np.ndarray (M, n)
            Rows on the epoch states, mGal per state unit.
        ids, H_n : np.ndarray (M, S)
            Their nodes and rows on them, mGal per mGal (`node_rows_at`).
        states : sequence of int, optional
            Only this block of the states (e.g. `INS.horizontal`); default all n.

        Returns
        -------
        np.ndarray (K, d, d)
            The bound on the epoch states, state units squared; d = n, or len(states).
        """

    def bound_smoother(self, p, H, ids, H_n, *, states=None, window_h=None) -> np.ndarray:
        """Smoothing PCRB for rows at the true track (all measurements of the mission).

        Parameters
        ----------
        p, H, ids, H_n, states
            As in `bound_filter`.
        window_h : float, optional
            The batch smoother's window, h (`fusion.batch_window_h`; None: `windows.WINDOW_H`): a mission the
            batch solves in windows (`windowed_batch.windowed`) has its bound computed in windows too.

        Returns
        -------
        np.ndarray (K, d, d)
            The bound on the epoch states, state units squared.
        """


@dataclass(frozen=True)
class TemporalMapError:
    """The map error as a state in time (or not modelled): no map-error nodes.

    Attributes
    ----------
    sigma_mgal : float
        The state's sigma, mGal (only `extend` reads it).
    tau_s : float
        Its correlation time, s.
    """

    sigma_mgal: float = 1e-3
    tau_s: float = float("inf")
    name = "temporal"
    layout = TEMPORAL_LAYOUT
    n_nodes = 0
    node_scale = 1.0

    def extend(self, epoch_time_s, phi_ins, q_ins, p0_ins) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transition, process noise and prior of the INS layout's states extended by ``emap``.

        Parameters
        ----------
        epoch_time_s : np.ndarray (K,)
            s.
        phi_ins, q_ins : np.ndarray (K-1, n, n)
            The INS error model's epoch transitions (engineering units, n = INS.size, or more with the
            gravimeter-noise block of `estimation.gravimeter_noise`).
        p0_ins : np.ndarray (n, n)
            Its prior covariance.

        Returns
        -------
        (Phi (K-1, N, N), Q (K-1, N, N), P0 (N, N)), N = n + 1 (``layout.size`` for the INS states).
        """
        n_ins = np.shape(p0_ins)[0]   # INS.size, or more with the gravimeter-noise block: emap goes last
        n, e = n_ins + 1, n_ins
        K = np.size(epoch_time_s)
        a = np.exp(-np.diff(epoch_time_s) / self.tau_s)
        phi = np.zeros((K - 1, n, n))
        q = np.zeros((K - 1, n, n))
        phi[:, :n_ins, :n_ins] = phi_ins
        q[:, :n_ins, :n_ins] = q_ins
        phi[:, e, e] = a
        q[:, e, e] = self.sigma_mgal ** 2 * (1 - a * a)
        p0 = np.zeros((n, n))
        p0[:n_ins, :n_ins] = p0_ins
        p0[e, e] = self.sigma_mgal ** 2
        return phi, q, p0

    def evaluate(self, p, x_meas, nodes_mgal):
        """`MapErrorModel.evaluate` by `predict_measurements`: node_ids (M, 0) and H_n (M, 0) are
        empty."""
        h, jac, inside = predict_measurements(p, x_meas)
        m = h.shape[0]
        return h, jac, np.zeros((m, 0), dtype=np.int64), np.zeros((m, 0)), inside

    def node_reference(self, lat_rad, lon_rad) -> dict:
        """`MapErrorModel.node_reference`: no nodes to read, so no field to set
        (an empty dict)."""
        return {}

    def node_rows_at(self, lat_rad, lon_rad):
        """`MapErrorModel.node_rows_at`: no node rows, node_ids (M, 0), H_n (M, 0), and inside (M,)
        all True."""
        m = np.size(lat_rad)
        return np.zeros((m, 0), dtype=np.int64), np.zeros((m, 0)), np.ones(m, dtype=bool)

    def block_s(self, lag_s: float) -> float:
        """`MapErrorModel.block_s`: 0 s, no block (every epoch is marginalized on its own, whatever
        `lag_s`)."""
        return 0.0

    def batch_factors(self, nz, graph, aw, bw, ids, anw) -> None:
        """`MapErrorModel.batch_factors`: the weighted gravity rows aw (M, n), bw (M,) as one
        JacobianFactor per epoch (`ids`, `anw` are empty)."""
        import gtsam

        b = nz.bounds
        for k in np.flatnonzero(np.diff(b)):
            lo, hi = b[k], b[k + 1]
            graph.add(gtsam.JacobianFactor(int(k), aw[lo:hi], bw[lo:hi], gtsam.noiseModel.Unit.Create(int(hi - lo))))

    def row_factor(self, nz, k, aw, anw, bw, ids, node_keys, zeros):
        """`MapErrorModel.row_factor`: the row aw . y_k = bw as a JacobianFactor on epoch k alone,
        with {k: n}."""
        import gtsam

        return gtsam.JacobianFactor(k, aw[None, :], bw, gtsam.noiseModel.Unit.Create(1)), {k: nz.p.n_states}

    def eliminate(self, nz, graph, call):
        """`MapErrorModel.eliminate`: `call` in the epoch chain's natural order (its fill-in is minimal)
        with QR (the chain's Cholesky pivots fail)."""
        import gtsam

        return call(nz.ordering, gtsam.EliminateQR)

    def bound_filter(self, p, H, ids, H_n, *, states=None):
        """`MapErrorModel.bound_filter` by `pcrb.pcrb_filter`: (K, d, d), state units squared (`ids`,
        `H_n` are empty)."""
        from rapins_grav.estimation.pcrb import pcrb_filter

        return pcrb_filter(p, H, states=states)

    def bound_smoother(self, p, H, ids, H_n, *, states=None, window_h=None):
        """`MapErrorModel.bound_smoother` by `pcrb.pcrb_smoother` (checkpointed, memory-bounded; no window): (K, d, d),
        state units squared (`ids`, `H_n` are empty)."""
        from rapins_grav.estimation.pcrb import pcrb_smoother

        return pcrb_smoother(p, H, states=states)


@dataclass(frozen=True)
class SpatialMapError:
    """The map error as a field of nodes (`estimation.map_field.MapErrorField`) read by interpolation.

    Attributes
    ----------
    field : estimation.map_field.MapErrorField
    """

    field: object
    name = "spatial"
    layout = SPATIAL_LAYOUT

    @property
    def n_nodes(self) -> int:
        """The number of map-error nodes."""
        return int(self.field.n_nodes)

    @property
    def node_scale(self) -> float:
        """The nodes' normalization, mGal: the field's prior sigma (`FusionProblem.node_scale_mgal`)."""
        return float(self.field.cov.sigma_mgal)

    def evaluate(self, p, x_meas, nodes_mgal):
        """`MapErrorModel.evaluate` by `predict_spatial`: the nodes are read by interpolation weights at
        the problem's ``node_ref``."""
        return predict_spatial(p, x_meas, nodes_mgal)

    def node_reference(self, lat_rad, lon_rad) -> dict:
        """`MapErrorModel.node_reference`: the nodes are read at (lat_rad, lon_rad) (M,), rad, the
        ``node_ref`` field (M, 2)."""
        return {"node_ref": np.column_stack([lat_rad, lon_rad])}

    def node_rows_at(self, lat_rad, lon_rad):
        """`MapErrorModel.node_rows_at`: H_n (M, S) is minus the interpolation weights (the map error
        e = map - truth enters h with sign -1)."""
        ids, w, _, _, inside = self.field.interpolate(lat_rad, lon_rad)
        return ids, -w, inside

    def block_s(self, lag_s: float) -> float:
        """`MapErrorModel.block_s`: half the lag, s: the window's oldest epochs are marginalized
        together once per block (see `estimation.fixed_lag`)."""
        return 0.5 * lag_s

    def batch_factors(self, nz, graph, aw, bw, ids, anw) -> None:
        """`MapErrorModel.batch_factors`: one factor per measurement on its epoch and its stencil nodes
        (the factors are built once per set of stencils and refilled in place, `graph.RowFactors`)."""
        from rapins_grav.estimation.graph import RowFactors

        p = nz.p
        rf = getattr(nz, "_row_factors", None)
        if rf is None or not np.array_equal(rf[0], ids):      # the stencils fix the keys: build once per pass
            keys = [[int(p.meas_epoch[j])] + [int(nz.node_keys[i]) for i in ids[j]] for j in range(p.n_meas)]
            rf = (ids.copy(), RowFactors(keys, nz.zero_values()))
            nz._row_factors = rf
        graph.push_back(rf[1].linearize(np.concatenate([aw, anw], axis=1), bw))

    def row_factor(self, nz, k, aw, anw, bw, ids, node_keys, zeros):
        """`MapErrorModel.row_factor`: one row on epoch k (dimension n) and the nodes `ids` (dimension
        1 each), built without a Python callback (`fixed_lag_engine.one_row`)."""
        from rapins_grav.estimation.fixed_lag_engine import one_row

        n = nz.p.n_states
        keys = [k] + node_keys[ids].tolist()
        dims = {kk: (n if kk == k else 1) for kk in keys}
        return one_row(keys, (n,) + (1,) * ids.size, np.concatenate([aw, anw]), bw[0]), dims

    def eliminate(self, nz, graph, call):
        """`MapErrorModel.eliminate`: `call` in COLAMD order with GTSAM's default factorization (Cholesky
        where it can: faster than QR with map nodes), QR where Cholesky reports an indeterminate system."""
        import gtsam

        order = gtsam.Ordering.ColamdGaussianFactorGraph(graph)
        try:
            return call(order)
        except RuntimeError:
            return call(order, gtsam.EliminateQR)

    def bound_filter(self, p, H, ids, H_n, *, states=None):
        """`MapErrorModel.bound_filter` by `pcrb.pcrb_filter_spatial`: over the epoch states and the
        nodes met so far."""
        from rapins_grav.estimation.pcrb import pcrb_filter_spatial

        return pcrb_filter_spatial(p, H, ids, H_n, states=states)

    def bound_smoother(self, p, H, ids, H_n, *, states=None, window_h=None):
        """`MapErrorModel.bound_smoother` of the epoch states and the nodes: `pcrb.pcrb_smoother_spatial` (one
        GTSAM system), or in windows (`pcrb_windowed`) above the windowed batch's threshold."""
        from rapins_grav.estimation.windows import WINDOW_H, windowed

        window_h = WINDOW_H if window_h is None else float(window_h)
        if windowed(p, window_h):
            from rapins_grav.estimation.pcrb_windowed import pcrb_smoother_windowed

            return pcrb_smoother_windowed(p, H, ids, H_n, window_h=window_h, states=states)
        from rapins_grav.estimation.pcrb import pcrb_smoother_spatial

        return pcrb_smoother_spatial(p, H, ids, H_n, states=states)


def model_of(p) -> MapErrorModel:
    """The map-error model of a problem (the only place that asks which one it holds).

    Parameters
    ----------
    p : FusionProblem

    Returns
    -------
    MapErrorModel
        `SpatialMapError` of its ``map_field`` if it has one, else `TemporalMapError`.
    """
    return TemporalMapError() if p.map_field is None else SpatialMapError(p.map_field)
