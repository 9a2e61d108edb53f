"""The `[fusion]` table of a scenario: what the fusion stage runs and with which settings.

Keys (units in the names; every key optional), with the reasons for the defaults in docs/fusion.md:

    epoch_s = 60.0                 fusion epoch (one error state per epoch), s; a multiple of simulation.step_s and
                                   >= measurement_interval_s
    lag_s = 3600.0                 window of the fixed-lag (online) smoother, s (>= epoch_s)
    robust = "huber"               robust kernel of the gravity factors: "huber" | "cauchy" | "none"
    robust_k = 1.345               kernel parameter, whitened-residual units (Huber 1.345: 95 % efficiency)
    measurement_interval_s = 60.0  thinning of the processed gravimeter output, s (a multiple of
                                   gravity.gravimeter.measurement_interval_s)
    estimators = ["batch", "online"]  factor graph ("batch", "online") and baselines ("tercom", "iccp", "pmf",
                                   "ekf") on the same FusionProblem; `solvers` is the older name (graph entries only)
    basin_search = "auto"          true | false | "auto": grid search of the initial position error first
    basin_auto_fraction = 0.25     "auto" runs it when the prior position sigma exceeds this x the field length
    basin_window_s = 7200.0        measurements used by the basin search, s
    initial_position_sigma_m       overrides the prior horizontal position sigma, m
    gravimeter_bias_sigma_mgal     prior sigma of the gravimeter bias, mGal (default: from the gravimeter spec)
    substeps = 3                   pieces per epoch in the exact discretization of the error model
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import ROBUST_KERNELS

SOLVERS = ("batch", "online")
BASELINES = ("tercom", "iccp", "pmf", "ekf")
ESTIMATORS = SOLVERS + BASELINES


@dataclass(frozen=True)
class FusionConfig:
    """The validated `[fusion]` table (SI: seconds, metres, mGal)."""

    epoch_s: float = 60.0
    lag_s: float = 3600.0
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
    substeps: int = 3


_POSITIVE = ("epoch_s", "lag_s", "robust_k", "measurement_interval_s", "basin_auto_fraction", "basin_window_s",
             "initial_position_sigma_m", "gravimeter_bias_sigma_mgal")


def _distinct_choices(value, allowed: tuple, source: str, key: str) -> list:
    """A string or a non-empty list of distinct names from `allowed`; InputError naming `key` otherwise."""
    chosen = [value] if isinstance(value, str) else value
    if not isinstance(chosen, list) or not chosen or any(x not in allowed for x in chosen) \
            or len(set(chosen)) != len(chosen):
        raise InputError(f"expected a non-empty list of distinct {key.split('.')[-1]} from {list(allowed)}, got "
                         f"{value!r}", file=source, key=key)
    return chosen


def fusion_config(table: dict, source: str, *, step_s: float, gravimeter_interval_s: float) -> FusionConfig:
    """Validate the `[fusion]` table; InputError(file=source, key='fusion.<key>') on the first bad entry."""
    if not isinstance(table, dict):
        raise InputError("expected a table", file=source, key="fusion")
    known = set(FusionConfig.__dataclass_fields__)
    for key in table:
        if key not in known:
            raise InputError(f"unknown key (known here: {', '.join(sorted(known))})", file=source,
                             key=f"fusion.{key}")
    out = {}
    for key in _POSITIVE:
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"expected a number, got {v!r}", file=source, key=f"fusion.{key}")
        if v <= 0:
            raise InputError(f"expected a positive number, got {v!r}", file=source, key=f"fusion.{key}")
        out[key] = float(v)
    if "robust" in table:
        if table["robust"] not in ROBUST_KERNELS:
            raise InputError(f"expected one of {', '.join(ROBUST_KERNELS)}, got {table['robust']!r}", file=source,
                             key="fusion.robust")
        out["robust"] = table["robust"]
    # `solvers` (the factor graph's two) is the older name of `estimators` (any of ESTIMATORS)
    for key, allowed in (("solvers", SOLVERS), ("estimators", ESTIMATORS)):
        if key in table:
            chosen = _distinct_choices(table[key], allowed, source, f"fusion.{key}")
            out["estimators"] = tuple(x for x in ESTIMATORS if x in chosen)
            out["solvers"] = tuple(x for x in SOLVERS if x in chosen)
    if "basin_search" in table:
        b = table["basin_search"]
        if not (isinstance(b, bool) or b == "auto"):
            raise InputError(f"expected true, false or \"auto\", got {b!r}", file=source, key="fusion.basin_search")
        out["basin_search"] = b
    if "substeps" in table:
        v = table["substeps"]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 60:
            raise InputError(f"expected an integer from 1 to 60, got {v!r}", file=source, key="fusion.substeps")
        out["substeps"] = v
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
    if fc.epoch_s < fc.measurement_interval_s:
        raise InputError(f"the fusion epoch ({fc.epoch_s:g} s) is shorter than the measurement interval "
                         f"({fc.measurement_interval_s:g} s): epochs without a measurement; expected epoch_s >= "
                         f"measurement_interval_s", file=source, key="fusion.epoch_s")
    if fc.lag_s < fc.epoch_s:
        raise InputError(f"expected a lag of at least one epoch ({fc.epoch_s:g} s), got {fc.lag_s:g} s",
                         file=source, key="fusion.lag_s")
    return fc

