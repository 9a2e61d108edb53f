"""The scenario parsed once into typed objects (mission.scenario): every SCHEMA key has its typed field, the
settings of a run are computed once, the stages below `mission/` read no scenario dict, and the estimators read no
truth (issue 19, items 1 and 8)."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.gravity.faults import FaultConfig
from rapins_grav.ins.damping import DampingSpec
from rapins_grav.ins.specs import AccelerometerSpec, DepthGaugeSpec, GyroSpec, InitialErrors, LogSpec
from rapins_grav.mission.config import SCHEMA, load_scenario
from rapins_grav.mission.scenario import OutputSpec, Scenario, SimulationSpec, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"


@pytest.mark.parametrize("section, cls", [
    (("simulation",), SimulationSpec), (("initial_errors",), InitialErrors), (("gyro", "level"), GyroSpec),
    (("gyro", "rate"), GyroSpec), (("accelerometer",), AccelerometerSpec), (("log",), LogSpec),
    (("depth_gauge",), DepthGaugeSpec), (("damping",), DampingSpec), (("output",), OutputSpec),
    (("faults",), FaultConfig),
])
def test_every_schema_key_is_a_typed_field(section, cls):
    """One key, one field: the typed object of a section has exactly the section's keys (and their defaults)."""
    schema = SCHEMA
    for part in section:
        schema = schema[part]
    assert set(schema) == {f.name for f in dataclasses.fields(cls)}
    obj = parse_scenario(load_scenario(SURVEY))
    for f in dataclasses.fields(cls):
        default = schema[f.name].default
        if not isinstance(default, list) and f.default is not dataclasses.MISSING and "tuple" not in str(f.type):
            assert f.default == default, (section, f.name)
    assert obj.table == {k: v for k, v in load_scenario(SURVEY).items() if not k.startswith("_")}


def test_every_fusion_key_is_checked_once_with_the_config_default():
    """FUSION_SCHEMA checks every [fusion] key but the estimator choices and basin_search (fusion_config's own), with
    FusionConfig's defaults."""
    from rapins_grav.mission.fusion_config import FUSION_SCHEMA, FusionConfig

    fields = {f.name: f.default for f in dataclasses.fields(FusionConfig)}
    assert set(FUSION_SCHEMA) == set(fields) - {"estimators", "solvers", "basin_search"}
    assert {k: spec.default for k, spec in FUSION_SCHEMA.items()} == {k: fields[k] for k in FUSION_SCHEMA}


def test_every_gravimeter_key_is_checked_with_the_config_default():
    from rapins_grav.gravity.gravimeter import GRAVIMETER_SCHEMA, GravimeterConfig

    fields = {f.name: f.default for f in dataclasses.fields(GravimeterConfig)}
    assert {k: spec.default for k, spec in GRAVIMETER_SCHEMA.items()} == fields
    GravimeterConfig().validate("<defaults>")


def test_every_gravity_key_is_checked_once_with_its_default():
    """GRAVITY_SCHEMA checks every [gravity] key of GravityConfig (the gravimeter table has its own schema; the model
    region's keys are GridRequest's), and a minimal table gets the schema's defaults; a default of None (map_product,
    residual_model) is chosen by the kind of field."""
    from rapins_grav.gravity.environment import GRAVITY_SCHEMA, KEYS, MODEL_KEYS, GravityConfig, gravity_config

    fields = {f.name: f.default for f in dataclasses.fields(GravityConfig)}
    assert set(GRAVITY_SCHEMA) == set(fields) - {"gravimeter"}
    assert KEYS == set(GRAVITY_SCHEMA) | set(MODEL_KEYS[1:]) | {"gravimeter"}
    gc = gravity_config({"area": "abyssal_plain"}, str(SURVEY))
    for key, spec in GRAVITY_SCHEMA.items():
        if spec.default is not None:
            assert getattr(gc, key) == spec.default, key
    assert (gc.map_product, gc.residual_model) == ("from_truth", "none")
    with pytest.raises(InputError, match=r"map resolution in 0\.1\.\.10 arcmin") as e:
        gravity_config({"area": "abyssal_plain", "map_resolution_arcmin": 0.05}, str(SURVEY))
    assert e.value.key == "gravity.map_resolution_arcmin"


def test_scenario_carries_the_file_and_the_typed_sections():
    cfg = load_scenario(SURVEY, ["gyro.level.bias_deg_per_h=[0.01, -0.02]", "accelerometer.bias_ug=30"])
    sc = parse_scenario(cfg)
    assert isinstance(sc, Scenario) and sc.source == str(SURVEY) and parse_scenario(sc) is sc
    assert sc.sensors.gyro_level.bias_deg_per_h == (0.01, -0.02)
    assert sc.sensors.accelerometer.bias_ug == (30.0, 30.0, 30.0)
    assert sc.route.speed_m_s == cfg["route"]["speed_m_s"] and sc.route.plan.t_end >= sc.duration_s
    assert sc.step_s == cfg["simulation"]["step_s"] and sc.gravity is not None and sc.fusion is not None
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.duration_h = 1.0


def test_a_per_axis_list_of_the_wrong_length_names_its_key():
    with pytest.raises(InputError, match=r"'gyro\.level\.bias_deg_per_h'.*expected 2 values, got 3") as err:
        parse_scenario(load_scenario(SURVEY, ["gyro.level.bias_deg_per_h=[1.0, 2.0, 3.0]"]))
    assert str(SURVEY) in str(err.value)


def _counting_script():
    spec = importlib.util.spec_from_file_location("count_config_use", ROOT / "tools" / "count_config_use.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_no_stage_below_the_parse_reads_the_scenario_dict():
    """No function takes the whole scenario dict outside the parse (mission/config.py, mission/scenario.py), none in
    ins/, gravity/ or estimation/; the step and the file name are read from the dict at the parse only."""
    res = _counting_script().count(ROOT / "rapins_grav")
    parse = ("rapins_grav/mission/config.py", "rapins_grav/mission/scenario.py")
    assert [r for r in res["whole"] if not r.startswith(parse)] == []
    assert all(r.startswith(parse) for r in res["step_s"] + res["_source"]), (res["step_s"], res["_source"])
    # no TOML table reaches ins/ or estimation/ (the [route] table is read by mission/route_table.py)
    assert [r for r in res["sub"] if r.startswith(("rapins_grav/ins/", "rapins_grav/estimation/"))] == []
    assert [r.split(":")[0] for r in res["calls"]["gravity_config"]] == ["rapins_grav/mission/scenario.py"]


class _NoTruth:
    """Stands for the truth: any attribute read is a failure (the estimators must not read it)."""

    def __getattr__(self, name):
        raise AssertionError(f"an estimator read the truth: traj.{name}")


class _MapOnly:
    """The environment without its true field: reading it is a failure (the map, its attributes and the residual's
    model statistics, gravity.residual.ResidualStats, are what the navigator is told)."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        if name.startswith("truth"):
            raise AssertionError(f"an estimator read the true field: env.{name}")
        return getattr(self._env, name)


def test_one_run_computes_each_setting_once_and_the_estimators_read_no_truth(monkeypatch):
    """gravity_config, fusion_config and damping_gains run once per run; the fusion stage runs every estimator
    (factor graph and baselines) with the truth trajectory and the true field hidden, and hands the truth to the
    evaluation only."""
    import rapins_grav.gravity.environment as env_mod
    import rapins_grav.ins.damping as damping_mod
    import rapins_grav.mission.fusion as fusion_mod
    import rapins_grav.mission.fusion_config as fc_mod
    import rapins_grav.mission.run as run_mod
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.progress import Progress

    calls = {"gravity_config": 0, "fusion_config": 0, "damping_gains": 0}

    def counted(mod, name):
        real = getattr(mod, name)

        def wrapper(*a, **k):
            calls[name] += 1
            return real(*a, **k)
        monkeypatch.setattr(mod, name, wrapper)

    counted(env_mod, "gravity_config")
    counted(fc_mod, "fusion_config")
    counted(damping_mod, "damping_gains")
    monkeypatch.setattr(run_mod, "damping_gains", damping_mod.damping_gains)
    cfg = load_scenario(SURVEY, ["duration_h=1.5", 'fusion.estimators=["batch", "online", "ekf"]',
                                 "fusion.integrity=false"])
    sc = check_scenario(cfg)
    sim = run_mod.simulate(sc, 3, Progress(stages=run_mod.run_stages(sc), enabled=False), {})
    seen = {}

    def evaluation(parts, fc, sols, amb, *, traj, **kw):
        seen.update(sols=sols, traj=traj)
        import xarray as xr

        return xr.Dataset(), {}
    monkeypatch.setattr(fusion_mod, "evaluate_fusion", evaluation)
    fusion_mod.run_fusion(sc, traj=_NoTruth(), nav=sim.nav, gains=sim.gains, env=_MapOnly(sim.env), meas=sim.meas)
    assert calls == {"gravity_config": 1, "fusion_config": 1, "damping_gains": 1}, calls
    assert set(seen["sols"]) == {"batch", "online", "ekf"} and isinstance(seen["traj"], _NoTruth)
    for name, sol in seen["sols"].items():
        assert sol.mean.size and np.all(np.isfinite(sol.mean)), name
