"""One checker of configuration values: a key's type, finiteness, bounds and choices (`Field`, `check_value`).

The scenario's sections are checked with it: those of mission.config.SCHEMA, the [fusion] table
(mission.fusion_config.FUSION_SCHEMA), the [gravity] table (gravity.environment.GRAVITY_SCHEMA), the
[gravity.gravimeter] table (gravity.gravimeter.GRAVIMETER_SCHEMA) and the [route] table (mission.route_table); an
error is one InputError naming the file and the dotted key. A leaf module (standard library only), so that every
layer uses the same checker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rapins_grav.errors import InputError


@dataclass(frozen=True)
class Field:
    """One configuration key: its type, default, lower bound and allowed values."""

    kind: type | tuple            # float, int, bool, str, or (float, list) for "scalar or per-axis list"
    default: Any
    minimum: float | None = None  # inclusive lower bound
    exclusive_min: bool = False   # the bound is exclusive (> minimum)
    maximum: float | None = None  # inclusive upper bound
    choices: tuple | None = None
    doc: str = ""
    range_text: str = ""          # how a value out of the bounds is refused: "expected <range_text>, got <value>"


NONNEG = dict(minimum=0.0)
POS = dict(minimum=0.0, exclusive_min=True)
AXES = (float, list)


def SIGNED(limit: float) -> dict:
    """-limit <= value <= limit: a bound for signed values far beyond any physical case, so that an absurd finite
    value is an input error rather than an overflow deep in the simulation."""
    return dict(minimum=-limit, maximum=limit)


def _num_text(x: float | int) -> str:
    """A bound as the message writes it."""
    return f"{x:g}" if isinstance(x, float) else str(x)


def check_value(value: Any, spec: Field, key: str, source: str) -> Any:
    """`value` of the dotted key `key` checked against `spec` (type, finite, bounds, choices) and converted (an
    integer to a float where a number is expected); one InputError naming `source` and `key` otherwise."""
    kind = spec.kind
    if kind == AXES:
        if isinstance(value, list):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise InputError("expected a number or a list of numbers", file=source, key=key)
            if not all(math.isfinite(v) for v in value):
                raise InputError(f"expected finite numbers, got {toml_text(value)}", file=source, key=key)
            return [float(v) for v in value]
        kind = float
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"expected a number, got {value!r}", file=source, key=key)
        if not math.isfinite(value):
            raise InputError(f"expected a finite number, got {toml_text(value)}", file=source, key=key)
        value = float(value)
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"expected an integer, got {value!r}", file=source, key=key)
    elif kind is bool:
        if not isinstance(value, bool):
            raise InputError(f"expected true or false, got {value!r}", file=source, key=key)
    elif kind is str:
        if not isinstance(value, str):
            raise InputError(f"expected a string, got {value!r}", file=source, key=key)
    if spec.range_text and isinstance(value, (int, float)):
        below = spec.minimum is not None and (value < spec.minimum or (spec.exclusive_min and value <= spec.minimum))
        if below or (spec.maximum is not None and value > spec.maximum):
            raise InputError(f"expected {spec.range_text}, got {value!r}", file=source, key=key)
    if spec.minimum is not None and isinstance(value, (int, float)):
        if value < spec.minimum or (spec.exclusive_min and value <= spec.minimum):
            rel = ">" if spec.exclusive_min else ">="
            raise InputError(f"expected a value {rel} {_num_text(spec.minimum)}, got {value!r}", file=source,
                             key=key)
    if spec.maximum is not None and isinstance(value, (int, float)) and value > spec.maximum:
        raise InputError(f"expected a value <= {_num_text(spec.maximum)}, got {value!r}", file=source, key=key)
    if spec.choices is not None and value not in spec.choices:
        raise InputError(f"expected one of {', '.join(map(str, spec.choices))}, got {value!r}", file=source, key=key)
    return value


def toml_text(value: Any) -> str:
    """A float as the user writes it in TOML (nan, inf, -inf); anything else as repr."""
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, list):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    return repr(value)
