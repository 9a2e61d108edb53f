"""Bounded memory for long missions: the online solution's forward filter keeps the map-error nodes of its
retirement time only (estimation.fixed_lag.NODE_RETIRE_S), its buffers grow with its live block, and the fixed-lag
smoother's peak memory does not grow with the mission's length beyond its per-epoch outputs.

The problems are small synthetic ones (tests/test_map_field.py's revisit problem: a line passed north, a 3 h loop,
the line passed south; and a straight line of map-error nodes for the memory growth)."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from rapins_grav.estimation import forward as fw
from rapins_grav.estimation import map_field as mf
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag
from rapins_grav.estimation.problem import FusionProblem

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_model  # noqa: E402
from test_map_field import _revisit_problem  # noqa: E402


class _Recorder(fw.ForwardFilter):
    """A ForwardFilter that records the most nodes it held at once (`max_live`) and remembers its last instance."""

    last = None

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.max_live = 0
        _Recorder.last = self

    def add_nodes(self, ids):
        super().add_nodes(ids)
        self.max_live = max(self.max_live, int(np.sum(self.col >= 0)))


@pytest.fixture
def recorder(monkeypatch):
    import rapins_grav.estimation.fixed_lag as fl

    monkeypatch.setattr(fl, "ForwardFilter", _Recorder)
    return _Recorder


def test_forward_filter_buffers_grow_without_changing_a_number(monkeypatch):
    """Buffers that start at one node column and double as nodes join give the numbers of buffers sized for every
    node of the field to rounding (the growth copies the live block; BLAS rounds differently on another row
    stride, ~1e-16, which the recursion carries to ~1e-10)."""
    p, _, _, field = _revisit_problem(1, True)
    ids, w, _, _, inside = field.interpolate(p.meas_lat_ins_rad, p.meas_lon_ins_rad)
    H = np.zeros((p.n_meas, p.n_states))
    H[:, :2] = np.random.default_rng(3).normal(0.0, 2e-3, (p.n_meas, 2))
    H[:, 4] = 1.0
    monkeypatch.setattr(fw.ForwardFilter, "CAPACITY", field.n_nodes)
    whole = fw.filtered_covariance(p, H, ids, -w)
    monkeypatch.setattr(fw.ForwardFilter, "CAPACITY", 1)
    grown = fw.filtered_covariance(p, H, ids, -w)
    scale = np.sqrt(np.einsum("kii->ki", whole))
    np.testing.assert_allclose(grown / (scale[:, :, None] * scale[:, None, :]),
                               whole / (scale[:, :, None] * scale[:, None, :]), rtol=0, atol=1e-9)


def test_online_filter_keeps_every_node_of_a_mission_shorter_than_its_retirement_time(recorder):
    """A 6 h mission (shorter than the default day) gives exactly the solution of a filter that never retires."""
    p, _, _, _ = _revisit_problem(2, True)
    default = smooth_fixed_lag(p, lag_s=1800.0)
    never = smooth_fixed_lag(p, lag_s=1800.0, node_retire_s=1e12)
    assert recorder.last.reentries == 0
    for name in ("mean", "pos_cov", "var", "node_mean_mgal", "node_sd_mgal"):
        np.testing.assert_array_equal(getattr(default, name), getattr(never, name), err_msg=name)


def test_retired_nodes_reenter_with_their_marginal_and_the_filter_stays_small(recorder):
    """Retirement after 30 min (an extreme setting for a 6 h mission): the line's nodes leave during the 3 h loop
    and re-enter with the marginal they kept on the way back, the filter's live block is a fraction of the nodes the
    track touched, and the solution keeps its errors (to 1 % of their RMS, measured 0.3 %); its sigmas lose the
    information the returning nodes' correlation carried (measured up to 1.4x) but are never much smaller."""
    p, x, _, _ = _revisit_problem(3, True)
    keep = smooth_fixed_lag(p, lag_s=1800.0, node_retire_s=1e12)
    live_keep = recorder.last.max_live
    touched = int(np.sum(recorder.last.col != -1))
    short = smooth_fixed_lag(p, lag_s=1800.0, node_retire_s=1800.0)
    ff = recorder.last
    assert ff.reentries > 0
    assert np.all(ff.kept_var[ff.col == -2] > 0)
    assert ff.max_live < 0.6 * live_keep
    assert touched == live_keep                      # (without retirement every touched node stays)
    err_keep = keep.mean[:, :2] - x[:, :2]
    err_short = short.mean[:, :2] - x[:, :2]
    rms_keep = float(np.sqrt(np.mean(err_keep ** 2)))
    assert float(np.sqrt(np.mean((err_short - err_keep) ** 2))) < 0.01 * rms_keep
    ratio = np.sqrt(short.pos_cov[:, 0, 0] / keep.pos_cov[:, 0, 0])
    assert ratio.min() > 0.8 and ratio.max() < 2.0
    assert ratio.max() > 1.05                        # (the retirement did act on the covariance)
    assert short.node_posterior is None and np.all(np.isfinite(short.node_sd_mgal))


def _line_problem(K: int, seed: int = 5) -> FusionProblem:
    """A straight eastward line at 5 m/s, one gravity row per 60 s epoch, map-error nodes along it: a node is
    touched for ~20 min and never again."""
    rng = np.random.default_rng(seed)
    dt, speed = 60.0, 5.0
    phi1, q1 = cv_model(dt, q_v=1e-6, q_b=1e-7)
    sd = np.array([200.0, 200.0, 0.02, 0.02, 1.0])
    t = np.arange(K) * dt
    lat = np.full(K, LAT0)
    lon = LON0 + speed * t / (R0 * math.cos(LAT0))
    mp = AnalyticMap("waves")
    z = mp(lat, lon)[0] + rng.normal(0.0, 0.5, K)
    c = np.zeros((K, 5))
    c[:, 4] = 1.0
    field = mf.build_field(lat, lon, 1000.0, mf.gaussian_covariance(2.0, 6e3), 3000.0)
    return FusionProblem(epoch_time_s=t, transition=np.repeat(phi1[None], K - 1, 0),
                         process_cov=np.repeat(q1[None], K - 1, 0), prior_mean=np.zeros(5),
                         prior_cov=np.diag(sd ** 2), meas_epoch=np.arange(K), meas_time_s=t, meas_value_mgal=z,
                         meas_lat_ins_rad=lat, meas_lon_ins_rad=lon, meas_linear=c, meas_sigma_mgal=np.full(K, 0.5),
                         i_north=0, i_east=1, map_sample=mp, robust="none", map_field=field)


def _smoother_peak_bytes(p: FusionProblem, **kw) -> int:
    """Peak of the memory allocated while the fixed-lag smoother runs (tracemalloc, which numpy reports to),
    beyond what was allocated before it (the problem)."""
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        smooth_fixed_lag(p, lag_s=1800.0, **kw)
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def test_fixed_lag_peak_memory_is_linear_in_outputs_only(recorder):
    """Twice the mission (600 -> 1200 epochs, 50 -> 100 km of line, every node touched once): with nodes retiring
    after 1 h the smoother's live filter block does not grow, and its peak memory grows by less than its per-epoch
    outputs and book-keeping (< 4 kB per epoch: the (K, n) means and variances, the update times, the engine's
    linearization points); a filter that keeps every node grows by more than that."""
    short, long_ = _line_problem(600), _line_problem(1200)
    a = _smoother_peak_bytes(short, node_retire_s=3600.0)
    live_a = recorder.last.max_live
    b = _smoother_peak_bytes(long_, node_retire_s=3600.0)
    live_b = recorder.last.max_live
    assert live_b <= live_a + 8
    assert (b - a) / 600 < 4096
    c = _smoother_peak_bytes(long_, node_retire_s=1e12)
    assert recorder.last.max_live > 1.8 * live_a
    assert c - b > 0.5 * (b - a)


def test_streamed_temporal_twin_gives_the_departure_check_the_same_numbers():
    """The departure check's temporal twin assembled per epoch (mission.measurement.StreamedTemporal) gives the
    profiled gravity cost and the INS-alone covariance of the twin built whole, bit for bit."""
    from rapins_grav.estimation.departure import gravity_cost_along, ins_position_covariance
    from rapins_grav.ins.state_layout import INS
    from rapins_grav.mission.measurement import StreamedTemporal, _temporal_problem

    rng = np.random.default_rng(7)
    K, n = 300, INS.size
    t = np.arange(K) * 60.0
    phi = np.eye(n)[None] + rng.normal(0.0, 1e-3, (K - 1, n, n))
    g = rng.normal(0.0, 1e-2, (K - 1, n, n))
    q = np.einsum("kij,klj->kil", g, g)
    p0 = np.diag(rng.uniform(1.0, 100.0, n))
    mp = AnalyticMap("waves")
    lat = np.full(K, LAT0)
    lon = LON0 + 5.0 * t / (R0 * math.cos(LAT0))
    common = dict(epoch_time_s=t, meas_epoch=np.arange(K), meas_time_s=t, meas_value_mgal=mp(lat, lon)[0] + 0.3,
                  meas_lat_ins_rad=lat, meas_lon_ins_rad=lon, i_north=INS.north, i_east=INS.east, map_sample=mp,
                  robust="huber", robust_k=1.345)
    c = np.column_stack([rng.normal(0.0, 1e-3, (K, n)), -np.ones(K)])
    args = (common, phi, q, p0, c, 2.0, 2000.0, {"white_variance_mgal2": 0.25}, np.zeros(K))
    whole = _temporal_problem(*args)
    streamed = _temporal_problem(*args, streamed=True)
    assert isinstance(streamed, StreamedTemporal) and not isinstance(whole, StreamedTemporal)
    for k in (0, 17, K - 2):
        np.testing.assert_array_equal(streamed.transition[k], whole.transition[k])
        np.testing.assert_array_equal(streamed.process_cov[k], whole.process_cov[k])
    err = rng.normal(0.0, 50.0, (K, 2))
    for a, b in zip(gravity_cost_along(streamed, err, pin_sigma_m=5.0), gravity_cost_along(whole, err, pin_sigma_m=5.0)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ins_position_covariance(streamed), ins_position_covariance(whole))


def test_memory_bench_samples_the_run_and_draws_it(tmp_path, capsys):
    """`bench --memory --plot`: RSS samples through the run, the end of every stage of `run_stages` marked in
    order, the run's CPU time, a per-stage table, and the figure with its samples beside it as JSON."""
    import json

    from rapins_grav.cli.main import main
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.run import run_stages
    from rapins_grav.studies import bench_memory as bmem, benchmark as bm

    fig = tmp_path / "memory.png"
    scen = bm.SCENARIOS / "paper_damped.toml"
    assert main(["bench", "--memory", "--scenario", str(scen), "--hours", "0.5", "--interval-s", "0.05",
                 "--plot", str(fig)]) == 0
    out = capsys.readouterr().out
    assert "CPU s per mission hour" in out and "RAPINS navigator" in out and "RSS at its end" in out
    assert fig.stat().st_size > 10_000
    rec = json.loads(fig.with_suffix(".json").read_text())
    stages = [s for s, _ in run_stages(check_scenario(load_scenario(scen, ["duration_h=0.5"])))]
    assert [m[0] for m in rec["marks"]] == stages
    wall = [m[1] for m in rec["marks"]]
    assert wall == sorted(wall) and rec["run_cpu_s"] > 0
    assert all(m[3] > 0 for m in rec["marks"]) and max(m[3] for m in rec["marks"]) <= rec["peak_bytes"]
    rows = bmem.stage_memory(rec["marks"])
    assert abs(sum(r[1] for r in rows) - rec["marks"][-1][2]) < 1e-6


def test_map_samples_off_the_map_in_one_flagged_call_give_the_recursive_split():
    """`sample_map_safe` on a batch partly off the map (and on a NaN cell): one flagged call of the sampler gives,
    bit for bit, what the recursive split gives for a sampler without the flag."""
    import xarray as xr

    from rapins_grav.estimation.problem import sample_map_safe
    from rapins_grav.gravity.interp import MapSampler

    rng = np.random.default_rng(0)
    lat, lon = np.linspace(10, 12, 61), np.linspace(130, 133, 91)
    g = xr.DataArray(rng.normal(0, 20, (61, 91)), coords={"lat": lat, "lon": lon}, dims=("lat", "lon"))
    g[30, 40] = np.nan
    ms = MapSampler.from_dataarray(g, name="test map")
    la = np.radians(rng.uniform(9.5, 12.5, (50, 40)))
    lo = np.radians(rng.uniform(129.5, 133.5, (50, 40)))
    flagged = sample_map_safe(ms.sample, la, lo)
    split = sample_map_safe(lambda a, b: ms.sample(a, b), la, lo)       # no `outside`: the recursive split
    assert 0.3 < flagged[3].mean() < 0.9
    for a, b in zip(flagged, split):
        np.testing.assert_array_equal(a, b)
