"""The state layout (ins.state_layout), the map-error model interface (estimation.map_error) and the measurement
model's one home (estimation.measurement_model): the layout is the error model's, the two map-error models give the
measurement model's rows and the bounds' recursions, and no module indexes the state by a constant of its own."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from rapins_grav.estimation import map_error as me
from rapins_grav.estimation.forward import filtered_covariance
from rapins_grav.estimation.measurement_model import predict_measurements, predict_spatial
from rapins_grav.estimation.pcrb import pcrb_filter
from rapins_grav.ins import error_model
from rapins_grav.ins.state_layout import INS, StateLayout

from test_map_field import _revisit_problem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_ins_layout_is_the_error_models_state():
    """The INS layout names the error model's 24 states in its order, its blocks tile the vector without gaps, the
    single-state indices are the named ones, and the map-error block is appended after them."""
    assert INS.names == error_model.STATE_NAMES and INS.units == error_model.STATE_UNITS and INS.size == 24
    stop = 0
    for name, names, _ in INS.blocks:
        sl = INS.block(name)
        assert sl.start == stop and sl.stop - sl.start == len(names)
        assert INS.names[sl] == names
        stop = sl.stop
    assert stop == INS.size
    for attr, name in (("north", "dN"), ("east", "dE"), ("vel_e", "dVE"), ("vel_n", "dVN"), ("bgrav", "bgrav")):
        assert getattr(INS, attr) == INS.index(name)
    assert INS.map_error == slice(24, 24) and INS.ins_states == slice(0, 24)
    t = me.TEMPORAL_LAYOUT
    assert t.names[:24] == INS.names and t.emap == t.index("emap") == 24 and t.size == 25
    assert me.SPATIAL_LAYOUT == INS
    with pytest.raises(ValueError, match="unique"):
        INS.with_map_error(("dN",), ("m",))
    with pytest.raises(ValueError, match="units"):
        StateLayout((("a", ("x", "y"), ("m",)),))


def test_temporal_extension_is_a_stationary_gauss_markov_state():
    """TemporalMapError.extend puts the INS blocks in place and makes emap a first-order Gauss-Markov state with
    a = exp(-dt / tau) whose variance, started at sigma^2, stays sigma^2."""
    rng = np.random.default_rng(0)
    K, sig, tau = 6, 2.5, 900.0
    t = np.cumsum(rng.uniform(30.0, 90.0, K))
    phi_ins = rng.normal(size=(K - 1, 24, 24))
    q_ins = rng.normal(size=(K - 1, 24, 24))
    p0_ins = rng.normal(size=(24, 24))
    phi, q, p0 = me.TemporalMapError(sig, tau).extend(t, phi_ins, q_ins, p0_ins)
    ins, e = INS.ins_states, me.TEMPORAL_LAYOUT.emap
    np.testing.assert_array_equal(phi[:, ins, ins], phi_ins)
    np.testing.assert_array_equal(q[:, ins, ins], q_ins)
    np.testing.assert_array_equal(p0[ins, ins], p0_ins)
    assert not np.any(phi[:, ins, e]) and not np.any(phi[:, e, ins]) and not np.any(p0[ins, e])
    np.testing.assert_allclose(phi[:, e, e], np.exp(-np.diff(t) / tau), rtol=1e-15)
    var = p0[e, e]
    for k in range(K - 1):
        var = phi[k, e, e] ** 2 * var + q[k, e, e]
        assert var == pytest.approx(sig ** 2, rel=1e-12)


@pytest.mark.parametrize("spatial", [False, True])
def test_map_error_models_evaluate_the_measurement_model(spatial):
    """model_of picks the model by the problem; its evaluate is the measurement model's h(x) and Jacobian, with node
    rows of width 0 without map-error nodes."""
    p, x, _, field = _revisit_problem(0, spatial)
    model = me.model_of(p)
    assert isinstance(model, me.SpatialMapError if spatial else me.TemporalMapError)
    assert model.n_nodes == p.n_nodes and model.node_scale == p.node_scale_mgal
    x_meas = np.zeros((p.n_meas, p.n_states))
    x_meas[:, :2] = x[p.meas_epoch, :2] + 30.0
    nodes = np.linspace(-1.0, 1.0, p.n_nodes)
    h, jac, ids, jn, inside = model.evaluate(p, x_meas, nodes)
    if spatial:
        ref = predict_spatial(p, x_meas, nodes)
        for a, b in zip((h, jac, ids, jn, inside), ref):
            np.testing.assert_array_equal(a, b)
        assert ids.shape == (p.n_meas, 16) and model.node_reference(p.meas_lat_ins_rad, p.meas_lon_ins_rad)
    else:
        ref = predict_measurements(p, x_meas)
        for a, b in zip((h, jac, inside), ref):
            np.testing.assert_array_equal(a, b)
        assert ids.shape == jn.shape == (p.n_meas, 0) and model.node_reference(None, None) == {}
        assert model.block_s(3600.0) == 0.0


def test_zero_width_node_rows_give_the_information_form_bound():
    """The covariance-form filter fed node rows of width 0 (the temporal model through the same code as the spatial
    one) gives the information-form filtering PCRB of the same rows, to 1e-6."""
    p, x, _, _ = _revisit_problem(1, False)
    H = predict_measurements(p, np.column_stack([x[p.meas_epoch, :5], np.zeros(p.n_meas)]))[1]
    model = me.model_of(p)
    ids, h_n, inside = model.node_rows_at(p.meas_lat_ins_rad, p.meas_lon_ins_rad)
    assert inside.all() and ids.shape == (p.n_meas, 0)
    a = filtered_covariance(p, H, ids, h_n)
    b = pcrb_filter(p, H)
    np.testing.assert_allclose(a[:, :2, :2], b[:, :2, :2], rtol=1e-6)
    np.testing.assert_allclose(model.bound_filter(p, H, ids, h_n), b, rtol=0, atol=0)
    assert math.isfinite(float(np.sum(a)))


def test_no_state_index_constants_outside_the_layout():
    """No module defines or reads its own state-index constants (IDX, I_N, I_EMAP, N24, ...): the layout is the one
    place that knows the order."""
    pat = re.compile(r"\bIDX\[|\bI_(N|E|VE|VN|BGRAV|EMAP)\b|\bN24\b|\[:24\b|\[:25\b")
    hits = [f"{f.relative_to(ROOT)}:{i}" for f in sorted((ROOT / "rapins_grav").rglob("*.py"))
            for i, line in enumerate(f.read_text().splitlines(), 1) if pat.search(line)]
    assert not hits, hits
