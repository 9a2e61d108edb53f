"""The `[fusion]` table of a scenario: what the fusion stage runs and with which settings.

Keys (units in the names; every key optional), with the reasons for the defaults in docs/fusion.md:

    epoch_s = 60.0                 fusion epoch (one error state per epoch), s; a multiple of simulation.step_s and
                                   >= measurement_interval_s
    lag_s = 3600.0                 window of the fixed-lag (online) smoother, s (>= epoch_s)
    batch_window_h = 24.0          window of the batch smoother on a long mission, h: a mission longer than 4
                                   windows (96 h) is solved in overlapping windows, in memory bounded by one
                                   window instead of growing with the mission; 0: never (docs/long_missions.md)
    robust = "huber"               robust kernel of the gravity factors: "huber" | "cauchy" | "none"
    robust_k = 1.345               kernel parameter, whitened-residual units (Huber 1.345: 95 % efficiency)
    measurement_interval_s = 60.0  thinning of the processed gravimeter output, s (a multiple of
                                   gravity.gravimeter.measurement_interval_s)
    estimators                     names from the estimator registry (mission.estimators): the factor graph's
                                   solvers (the default) and the baselines, on the same FusionProblem; an output
                                   name is accepted as an alias of its name; `solvers` is the older name (graph
                                   entries only)
    basin_search = "auto"          true | false | "auto": grid search of the initial position error first
    basin_auto_fraction = 0.25     "auto" runs it when the prior position sigma exceeds this x the field length
    basin_window_s = 7200.0        measurements used by the basin search, s
    initial_position_sigma_m       overrides the prior horizontal position sigma, m
    gravimeter_bias_sigma_mgal     prior sigma of the gravimeter bias, mGal (default: from the gravimeter spec)
    substeps = 1                   pieces per epoch in the exact discretization of the error model (1 and 3 agree
                                   to 0.1 % in RMS and NEES on the 24 h survey; 3 costs 0.6 s more)
    map_error_model = "spatial"    "spatial": the map error as a field of nodes over the track's corridor, estimated
                                   in the graph; "temporal": a Gauss-Markov state in time along the track (0.1's)
    map_filter = "wiener"          "wiener": the map Wiener-filtered against its own error before use (the map's
                                   short-wavelength content on a flat field is largely error, gravity.wiener);
                                   "none": the map as it is
    gravimeter_noise = "inflated"  the processed gravimeter noise in the measurement model: "inflated": white, its
                                   variance inflated for its correlation time over measurement_interval_s;
                                   "shaping": the processing filter's N lags as shaping-filter states of the error
                                   state (estimation.gravimeter_noise, docs/fusion.md "Noise budget")
    noise_levels = "information"   how the budget's correlated terms become white noise per reading:
                                   "information": the equivalent-information level for the position
                                   (estimation.noise_levels.information_levels, docs/fusion.md; the offset
                                   the solver fits has the variance it reports); "zero_frequency": variance x
                                   (correlation time / measurement interval), conservative for the position
    map_node_spacing_km            node spacing, km (default: the map error's 1/e distance / 2)
    map_node_parents = 12          earlier nodes each node's prior factor conditions on (Vecchia)
    map_node_stencil = "cubic"     reading of the node field: "cubic" (Catmull-Rom, 4 x 4 nodes) | "linear" (2 x 2)
    map_node_min_length_km = 5.0   map-error components correlated over less than this join the white noise budget
    map_corridor_max_km = 20.0     cap of the node corridor's radius (3 x the INS-alone position sigma), km
    map_screening = true           blunder screening of the map (gravity.screening): nodes their neighbours do not
                                   predict are replaced and their prediction variance carried as noise
    map_screening_z = 4.0          screening threshold, leave-one-out residual / local robust scale (Gaussian
                                   two-sided 6e-5; false flags on clean maps: docs/robustness.md)
    reading_screening = true       screening of the processed gravimeter readings (gravity.screening): readings
                                   their neighbours do not predict are left out of the fusion
    reading_screening_z = 5.0      its threshold, residual / local robust scale (its false flags and misses:
                                   docs/robustness.md)
    monitor = true                 the consistency monitor (windowed normalized-innovation test, estimation.monitor)
    monitor_block_s = 600.0        innovations are summed over blocks of this length, s (>= 2 x the gravimeter
                                   noise correlation time, ~5 min)
    monitor_window_blocks = 6      blocks per test window (1 h)
    monitor_false_alarm = 0.01     design false-alarm probability per window
    monitor_adapt = true           on an alert, scale the measurement variances by the window's noise ratio
    integrity_risk = 1e-3          per-epoch probability that the horizontal error exceeds the protection level
    integrity = true               the false-fix check (estimation.integrity): a grid posterior of a horizontal offset
                                   of the solution per window; a departure falls back to it, an ambiguity inflates the
                                   covariance; both are alerts (summary `integrity`, result.nc `integrity_alert_*`)
    integrity_window_s = 7200.0    its window, s (centred for the batch, trailing for the online solution)
    integrity_alpha = 1e-3         false-alarm probability of its departure test per window, and the level of the
                                   verification of the departure from the INS (likelihood ratio > -ln alpha)
    integrity_verify_window_s = 28800.0  span of that likelihood ratio, s (8 h: on the abyssal plain a single hour
                                   never verifies a good fix, 8 h do on most runs, docs/false_fix.md)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rapins_grav.errors import InputError
from rapins_grav.estimation.gravimeter_noise import GRAVIMETER_NOISE_MODELS
from rapins_grav.estimation.noise_levels import NOISE_LEVELS
from rapins_grav.estimation.problem import ROBUST_KERNELS
from rapins_grav.fields import Field, check_value
from rapins_grav.mission import estimators as registry
from rapins_grav.units import EARTH_KM, MGAL_LIMIT

SOLVERS = registry.graph_names()      # the default: the factor graph's solvers (names from mission.estimators)


@dataclass(frozen=True)
class FusionConfig:
    """The validated `[fusion]` table (SI: seconds, metres, mGal)."""

    epoch_s: float = 60.0
    lag_s: float = 3600.0
    batch_window_h: float = 24.0
    robust: str = "huber"
    robust_k: float = 1.345
    measurement_interval_s: float = 60.0
    solvers: tuple = SOLVERS                 # the factor-graph solvers among `estimators`
    estimators: tuple = SOLVERS
    basin_search: object = "auto"            # True | False | "auto"
    basin_auto_fraction: float = 0.25
    basin_window_s: float = 7200.0
    initial_position_sigma_m: float | None = None
    gravimeter_bias_sigma_mgal: float | None = None
    substeps: int = 1
    map_error_model: str = "spatial"
    map_filter: str = "wiener"
    gravimeter_noise: str = "inflated"
    noise_levels: str = "information"
    map_node_spacing_km: float | None = None
    map_node_parents: int = 12
    map_node_stencil: str = "cubic"
    map_node_min_length_km: float = 5.0
    map_corridor_max_km: float = 20.0
    map_screening: bool = True
    map_screening_z: float = 4.0
    reading_screening: bool = True
    reading_screening_z: float = 5.0
    monitor: bool = True
    monitor_block_s: float = 600.0
    monitor_window_blocks: int = 6
    monitor_false_alarm: float = 0.01
    monitor_adapt: bool = True
    integrity_risk: float = 1e-3
    integrity: bool = True
    integrity_window_s: float = 7200.0
    integrity_alpha: float = 1e-3
    integrity_verify_window_s: float = 28800.0

    def integrity_config(self, causal: bool):
        """The estimation layer's IntegrityConfig for the batch (centred windows) or a causal solution."""
        from rapins_grav.estimation.integrity import IntegrityConfig

        return IntegrityConfig(window_s=self.integrity_window_s, stride_s=0.5 * self.integrity_window_s,
                               alpha=self.integrity_alpha,
                               protection_k=math.sqrt(-2.0 * math.log(self.integrity_risk)), causal=causal)

    def monitor_config(self):
        """The estimation layer's MonitorConfig, or None when the monitor is off."""
        from rapins_grav.estimation.monitor import MonitorConfig

        return MonitorConfig(self.monitor_block_s, self.monitor_window_blocks, self.monitor_false_alarm,
                             self.monitor_adapt) if self.monitor else None


MAP_ERROR_MODELS = ("spatial", "temporal")


def _pos(default, hi=math.inf, lo=0.0):
    """A positive number (> 0, and >= lo when lo > 0) up to `hi`: the bounds, far beyond any sensible setting, make
    an absurd finite value an input error, not an overflow or a memory blow-up in the estimators (time keys: at
    most the mission, see `fusion_config`)."""
    bound = dict(minimum=lo, exclusive_min=False) if lo > 0 else dict(minimum=0.0, exclusive_min=True)
    return Field(float, default, maximum=None if hi == math.inf else hi, **bound)


# The keys checked one by one, in the style of config.SCHEMA (by rapins_grav.fields.check_value); `estimators` /
# `solvers` and `basin_search` (a choice among names, or true | false | "auto") and the keys' joint conditions are
# checked in `fusion_config`. The defaults are FusionConfig's (tests/test_scenario.py checks they agree).
FUSION_SCHEMA = {
    "epoch_s": _pos(60.0), "lag_s": _pos(3600.0),
    "batch_window_h": Field(float, 24.0, minimum=0.0, maximum=1e5),   # 1e5 h: eleven years
    "robust": Field(str, "huber", choices=ROBUST_KERNELS), "robust_k": _pos(1.345, 1e3, 1e-3),
    "measurement_interval_s": _pos(60.0),
    "basin_auto_fraction": _pos(0.25), "basin_window_s": _pos(7200.0, 1e8, 1.0),   # 1e8 s: three years
    "initial_position_sigma_m": _pos(None, EARTH_KM * 1e3, 1e-3),
    "gravimeter_bias_sigma_mgal": _pos(None, MGAL_LIMIT, 1e-6),
    "substeps": Field(int, 1, minimum=1, maximum=60),
    "map_error_model": Field(str, "spatial", choices=MAP_ERROR_MODELS),
    "map_filter": Field(str, "wiener", choices=("wiener", "none")),
    "gravimeter_noise": Field(str, "inflated", choices=GRAVIMETER_NOISE_MODELS),
    "noise_levels": Field(str, "information", choices=NOISE_LEVELS),
    "map_node_spacing_km": _pos(None, 1000.0, 0.1), "map_node_parents": Field(int, 12, minimum=1, maximum=40),
    "map_node_stencil": Field(str, "cubic", choices=("cubic", "linear")),
    "map_node_min_length_km": _pos(5.0, EARTH_KM), "map_corridor_max_km": _pos(20.0, EARTH_KM),
    "map_screening": Field(bool, True), "map_screening_z": _pos(4.0, 1e6, 0.1),
    "reading_screening": Field(bool, True), "reading_screening_z": _pos(5.0, 1e6, 0.1),
    "monitor": Field(bool, True), "monitor_block_s": _pos(600.0, 1e8, 1.0),
    "monitor_window_blocks": Field(int, 6, minimum=1, maximum=1000),
    "monitor_false_alarm": Field(float, 0.01, minimum=1e-6, maximum=0.5), "monitor_adapt": Field(bool, True),
    "integrity_risk": Field(float, 1e-3, minimum=1e-12, maximum=0.5), "integrity": Field(bool, True),
    "integrity_window_s": _pos(7200.0, 1e8, 600.0), "integrity_alpha": Field(float, 1e-3, minimum=1e-9, maximum=0.5),
    "integrity_verify_window_s": _pos(28800.0, 1e8, 600.0),
}


def _distinct_choices(value, allowed: tuple, source: str, key: str) -> list:
    """A string or a non-empty list of distinct names from `allowed`; InputError naming `key` otherwise."""
    chosen = [value] if isinstance(value, str) else value
    if not isinstance(chosen, list) or not chosen or any(x not in allowed for x in chosen) \
            or len(set(chosen)) != len(chosen):
        raise InputError(f"expected a non-empty list of distinct {key.split('.')[-1]} from {list(allowed)}, got "
                         f"{value!r}", file=source, key=key)
    return chosen


def fusion_config(table: dict, source: str, *, step_s: float, gravimeter_interval_s: float,
                  duration_s: float | None = None) -> FusionConfig:
    """Validate the `[fusion]` table; InputError(file=source, key='fusion.<key>') on the first bad entry. With
    `duration_s`, the epoch and the measurement interval must fit in the mission."""
    if not isinstance(table, dict):
        raise InputError("expected a table", file=source, key="fusion")
    known = set(FusionConfig.__dataclass_fields__)
    for key in table:
        if key not in known:
            raise InputError(f"unknown key (known here: {', '.join(sorted(known))})", file=source,
                             key=f"fusion.{key}")
    out = {key: check_value(table[key], spec, f"fusion.{key}", source) for key, spec in FUSION_SCHEMA.items()
           if key in table}
    # `solvers` (the factor graph's) is the older name of `estimators` (any registered estimator, mission.estimators)
    known = registry.names()
    for key, allowed in (("solvers", registry.graph_names()), ("estimators", known)):
        if key in table:
            value = table[key]   # an output name (`batch` for the batch smoother) is accepted for its name
            value = [registry.resolve(x) if isinstance(x, str) else x for x in value] \
                if isinstance(value, list) else registry.resolve(value) if isinstance(value, str) else value
            chosen = _distinct_choices(value, allowed, source, f"fusion.{key}")
            out["estimators"] = tuple(x for x in known if x in chosen)
            out["solvers"] = tuple(x for x in registry.graph_names() if x in chosen)
    if "basin_search" in table:
        b = table["basin_search"]
        if not (isinstance(b, bool) or b == "auto"):
            raise InputError(f"expected true, false or \"auto\", got {b!r}", file=source, key="fusion.basin_search")
        out["basin_search"] = b
    fc = FusionConfig(**out)

    def multiple(a, b):
        return abs(a / b - round(a / b)) < 1e-9 and round(a / b) >= 1

    if not multiple(fc.epoch_s, step_s):
        raise InputError(f"expected a multiple of simulation.step_s ({step_s:g} s), got {fc.epoch_s:g} s",
                         file=source, key="fusion.epoch_s")
    if not multiple(fc.measurement_interval_s, gravimeter_interval_s):
        raise InputError(f"expected a multiple of gravity.gravimeter.measurement_interval_s "
                         f"({gravimeter_interval_s:g} s), got {fc.measurement_interval_s:g} s", file=source,
                         key="fusion.measurement_interval_s")
    for name in ("epoch_s", "measurement_interval_s") if duration_s is not None else ():
        if getattr(fc, name) > duration_s:
            raise InputError(f"expected at most the mission duration ({duration_s:g} s), got {getattr(fc, name):g} s",
                             file=source, key=f"fusion.{name}")
    if fc.epoch_s < fc.measurement_interval_s:
        raise InputError(f"the fusion epoch ({fc.epoch_s:g} s) is shorter than the measurement interval "
                         f"({fc.measurement_interval_s:g} s): epochs without a measurement; expected epoch_s >= "
                         f"measurement_interval_s", file=source, key="fusion.epoch_s")
    if fc.lag_s < fc.epoch_s:
        raise InputError(f"expected a lag of at least one epoch ({fc.epoch_s:g} s), got {fc.lag_s:g} s",
                         file=source, key="fusion.lag_s")
    return fc

