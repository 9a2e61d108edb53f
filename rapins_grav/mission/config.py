"""Scenario files: TOML with unit-suffixed keys, defaults, validation and `--set` overrides.

A scenario is a TOML table. Sections that this module knows are checked against SCHEMA (unknown key, wrong type,
out-of-range value -> InputError naming the file and the dotted key). The sections whose parsers live with their
models (`route`: ins.route_plan, `gravity`: gravity.environment, `fusion`: mission.fusion_config) are passed through
here and validated by `mission.scenario.parse_scenario` with the same file name, which also makes the typed objects
every stage reads. The result of `load_scenario` stays a plain dict so that `--set` and sweeps work on dotted keys.
"""

from __future__ import annotations

import copy
import math
import operator
import tomllib
from pathlib import Path
from typing import Any

from rapins_grav.errors import InputError
from rapins_grav.fields import AXES, NONNEG, POS, SIGNED, Field, check_value, toml_text  # noqa: F401 (re-exported)
from rapins_grav.files import read_text

SEED_LIMIT = 2**63  # seeds are 0 <= seed < 2**63 (stored as int64 in result.nc)


EARTH_M = 2.0e7          # half the Earth's circumference: no position error can be larger
  # a scalar for every axis, or a list with one value per axis

_GYRO = {
    "bias_deg_per_h": Field(AXES, 0.0, doc="deterministic constant drift (signed), deg/h"),
    "bias_sigma_deg_per_h": Field(float, 0.0, **NONNEG, doc="random-constant drift, 1 sigma, deg/h"),
    "markov_sigma_deg_per_h": Field(float, 0.0, **NONNEG, doc="first-order Markov drift, 1 sigma, deg/h"),
    "markov_tau_h": Field(float, 1.0, **POS, doc="Markov correlation time, h"),
    "random_walk_deg_per_h_per_sqrt_h": Field(float, 0.0, **NONNEG, doc="Wiener drift rate"),
    "arw_deg_per_sqrt_h": Field(float, 0.0, **NONNEG, doc="angle random walk (white rate noise density)"),
    "scale_factor_ppm": Field(AXES, 0.0, doc="deterministic scale-factor error (signed), ppm"),
    "scale_factor_sigma_ppm": Field(float, 0.0, **NONNEG, doc="random-constant scale-factor error, 1 sigma"),
}

SCHEMA: dict[str, Any] = {
    "name": Field(str, "scenario"),
    "description": Field(str, ""),
    "duration_h": Field(float, 24.0, **POS),
    "simulation": {
        "step_s": Field(float, 1.0, **POS, doc="navigator integration step"),
        "output_interval_s": Field(float, 60.0, **POS, doc="sampling of result.nc"),
        "seed": Field(int, 0, **NONNEG, maximum=SEED_LIMIT - 1),
    },
    "initial_errors": {   # bounds: a level error within +-90 deg, azimuth +-180 deg, the Earth, the route's speed
        "pitch_arcsec": Field(float, 0.0, **SIGNED(324_000.0)), "roll_arcsec": Field(float, 0.0, **SIGNED(324_000.0)),
        "azimuth_deg": Field(float, 0.0, **SIGNED(180.0)),
        "north_m": Field(float, 0.0, **SIGNED(EARTH_M)), "east_m": Field(float, 0.0, **SIGNED(EARTH_M)),
        "north_sigma_m": Field(float, 0.0, minimum=0.0, maximum=EARTH_M),
        "east_sigma_m": Field(float, 0.0, minimum=0.0, maximum=EARTH_M),
        "vel_e_m_s": Field(float, 0.0, **SIGNED(100.0)), "vel_n_m_s": Field(float, 0.0, **SIGNED(100.0)),
    },
    "gyro": {"level": dict(_GYRO), "rate": dict(_GYRO)},
    "accelerometer": {
        "bias_ug": Field(AXES, 0.0, doc="deterministic bias (signed), ug; scalar or [x, y, z]"),
        "bias_sigma_ug": Field(float, 0.0, **NONNEG),
        "random_walk_ug_per_sqrt_h": Field(float, 0.0, **NONNEG),
        "vrw_ug_per_sqrt_hz": Field(float, 0.0, **NONNEG, doc="white noise density"),
        "scale_factor_ppm": Field(AXES, 0.0),
        "scale_factor_sigma_ppm": Field(float, 0.0, **NONNEG),
    },
    "log": {
        "current_mean_e_m_s": Field(float, 0.0), "current_mean_n_m_s": Field(float, 0.0),
        "current_sigma_m_s": Field(float, 0.0, **NONNEG, doc="2-D Gauss-Markov current, 1 sigma per axis"),
        "current_corr_length_km": Field(float, 100.0, **POS, doc="tau = L / mean speed"),
        "tidal_amplitude_m_s": Field(float, 0.0, **NONNEG, doc="M2 (12.42 h) tidal current amplitude"),
        "scale_factor_ppm": Field(float, 0.0), "scale_factor_sigma_ppm": Field(float, 0.0, **NONNEG),
        "noise_m_s": Field(float, 0.0, **NONNEG, doc="white noise at the navigator step, per axis"),
    },
    "depth_gauge": {
        "noise_m": Field(float, 0.1, **NONNEG), "bias_m": Field(float, 0.0),
        "loop_period_s": Field(float, 300.0, **POS, doc="vertical-channel loop natural period"),
    },
    "damping": {
        "enabled": Field(bool, False),
        "natural_period_min": Field(float, 5.0, **POS, doc="damped natural period, <= Schuler period"),
        "damping_ratio": Field(float, 0.707, **POS),
        "azimuth_loop": Field(bool, False, doc="gyrocompass-type azimuth correction from the log"),
        "azimuth_time_constant_h": Field(float, 2.0, **POS),
    },
    "output": {
        "figures": Field(bool, True),
        "map_posterior": Field(bool, False, doc="write map_posterior.nc (the map corrected by the fused run)"),
    },
    "faults": {   # fault injection (gravity.faults): the truth stays clean, the map or the readings are corrupted
        "map_blunder_fraction": Field(float, 0.0, **NONNEG, doc="fraction of the map's nodes off by a blunder"),
        "map_blunder_mgal": Field(float, 20.0, **NONNEG, doc="blunder size (random sign), mGal"),
        "gravimeter_outlier_fraction": Field(float, 0.0, **NONNEG, doc="fraction of processed readings off"),
        "gravimeter_outlier_mgal": Field(float, 20.0, **NONNEG, doc="outlier size (random sign), mGal"),
    },
    # parsed with their models (mission.scenario.parse_scenario)
    "route": None,
    "gravity": None,
    "fusion": None,
}


def _resolve(table: dict, schema: dict, prefix: str, source: str) -> dict:
    """Validate `table` against `schema`, filling defaults; returns a new dict."""
    if not isinstance(table, dict):
        raise InputError("expected a table", file=source, key=prefix.rstrip("."))
    out: dict[str, Any] = {}
    for key in table:
        if key not in schema:
            known = ", ".join(sorted(schema))
            raise InputError(f"unknown key (known here: {known})", file=source, key=prefix + key)
    for key, spec in schema.items():
        if spec is None:  # passthrough section
            if key in table:
                if not isinstance(table[key], dict):
                    raise InputError("expected a table", file=source, key=prefix + key)
                out[key] = copy.deepcopy(table[key])
            continue
        if isinstance(spec, dict):
            out[key] = _resolve(table.get(key, {}), spec, prefix + key + ".", source)
        else:
            out[key] = check_value(table[key], spec, prefix + key, source) if key in table \
                else copy.deepcopy(spec.default)
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """'a.b.c=value' -> (['a', 'b', 'c'], value); the value is read as a TOML value, else as a string."""
    if "=" not in text:
        raise InputError(f"--set expects dotted.key=value, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise InputError(f"--set expects dotted.key=value, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def _merge(old: Any, new: Any) -> Any:
    """`new` merged into `old`: tables merge key by key (recursively), anything else replaces; so does a table with
    another `kind` (route={kind="legs", ...} on a lawnmower route is a new route, not a lawnmower with legs)."""
    if isinstance(old, dict) and isinstance(new, dict) and not ("kind" in new and new["kind"] != old.get("kind")):
        out = dict(old)
        for k, v in new.items():
            out[k] = _merge(old.get(k), v)
        return out
    return copy.deepcopy(new)


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """Return a copy of `raw` with each 'dotted.key=value' set (tables are created as needed). A table value
    (e.g. gravity={map_file="g.nc"}) merges into the table there: its siblings (gravity.gravimeter) stay, unless
    it names another `kind` (then it replaces the table). Setting
    the key of one gravity field source (area, map_file, model) removes the other sources' keys, so that
    --set gravity.map_file=g.nc works on a scenario that names an area (gravity.environment.exclusive_sources)."""
    raw = copy.deepcopy(raw)
    for text in overrides or []:
        parts, value = parse_override(text)
        node = raw
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise InputError(f"cannot set {'.'.join(parts)}: {part} is not a table")
            node = nxt
        node[parts[-1]] = _merge(node.get(parts[-1]), value)
        set_keys = set(value) if parts == ["gravity"] and isinstance(value, dict) else \
            {parts[1]} if len(parts) == 2 and parts[0] == "gravity" else set()
        if set_keys and isinstance(raw.get("gravity"), dict):
            from rapins_grav.gravity.environment import exclusive_sources

            raw["gravity"] = exclusive_sources(raw["gravity"], set_keys)
    return raw


def _first_nonfinite(value: Any, key: str) -> tuple[str, Any] | None:
    """(key, value) of the first NaN or infinity in a value (tables and arrays of tables included), else None."""
    if isinstance(value, dict):
        for k, v in value.items():
            hit = _first_nonfinite(v, f"{key}.{k}" if key else k)
            if hit:
                return hit
    elif isinstance(value, list):
        for i, v in enumerate(value):
            hit = _first_nonfinite(v, f"{key}[{i}]" if isinstance(v, dict) else key)
            if hit:
                return hit if isinstance(v, dict) else (key, value)
    elif isinstance(value, float) and not math.isfinite(value):
        return key, value
    return None


def reject_nonfinite(table: dict, source: str) -> None:
    """InputError naming the first key (dotted, as written) whose value is or holds NaN or an infinity."""
    hit = _first_nonfinite({k: v for k, v in table.items() if not k.startswith("_")}, "")
    if hit:
        key, value = hit
        what = "finite numbers" if isinstance(value, list) else "a finite number"
        raise InputError(f"expected {what}, got {toml_text(value)}", file=source, key=key)


def check_seed(value: Any, key: str = "--seed", source: str | None = None) -> int:
    """A run seed: an integer with 0 <= seed < 2**63; InputError naming `key` otherwise."""
    try:
        seed = None if isinstance(value, bool) else operator.index(value)
    except TypeError:
        seed = None
    if seed is None or not 0 <= seed < SEED_LIMIT:
        raise InputError(f"expected an integer seed with 0 <= seed < 2**63, got {value!r}", file=source, key=key)
    return seed


def read_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing, unreadable, non-UTF-8 or malformed file is one clear InputError."""
    text = read_text(path, "TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"not valid TOML ({err})", file=str(path)) from None


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> dict:
    """Read, override and validate a scenario. Returns the resolved configuration (plain dict, defaults filled).

    Every number, also in the sections validated by `mission.scenario.parse_scenario`, must be finite. The resolved
    dict carries '_source' (the file name), which parse_scenario moves into `Scenario.source`.
    """
    source = str(path)
    raw = read_toml(path)
    if "base" in raw and "grid" in raw and "route" not in raw:   # the two keys every sweep file has
        raise InputError("is a sweep file (it has 'base' and [grid]), not a scenario: run it with `rapins-grav "
                         "sweep`", file=source)
    raw = apply_overrides(raw, overrides or [])
    cfg = _resolve(raw, SCHEMA, "", source)
    reject_nonfinite(cfg, source)
    if "route" not in cfg:
        raise InputError("missing the [route] table", file=source, key="route")
    cfg["_source"] = source
    return cfg
