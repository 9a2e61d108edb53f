"""Colours and labels of every line in the package's figures: the estimators' from the registry
(`mission.estimators`), and those of the true track, the INS alone, the bound lines and flagged map nodes.

`color` and `label` take an estimator's configuration or output name or alias (`batch`, fused). `PALETTE` and
`LABELS` are the same tables as dicts keyed by output name, made when this module is imported (an estimator registered later
is found by `color` and `label`)."""

from __future__ import annotations

from rapins_grav.mission import estimators

# the lines that are not estimators
OTHER_COLORS = {"truth": "k", "ins": "tab:orange", "bound": "k", "flagged": "m"}
OTHER_LABELS = {"truth": "truth", "ins": "INS alone"}

PALETTE = {**OTHER_COLORS, **{e.output: e.color for e in estimators.registered()}}
# one label per estimator, in every figure, table and report of the package (the README's demo table, too)
LABELS = {**OTHER_LABELS, **{e.output: e.label for e in estimators.registered()}}


def output_name(name: str) -> str:
    """The output name (result.nc suffix, summary block, sweep.nc estimator) of a configuration or output name."""
    e = estimators.find(name)
    return e.output if e is not None else name


def color(name: str, default: str = "0.4") -> str:
    """Colour of an estimator (configuration or output name) or of another line ("truth", "ins", "bound")."""
    e = estimators.find(name)
    return e.color if e is not None else OTHER_COLORS.get(name, default)


def label(name: str) -> str:
    """Legend label of an estimator (configuration or output name), of the true track or of the INS alone."""
    e = estimators.find(name)
    return e.label if e is not None else OTHER_LABELS.get(name, name)


def linestyle(name: str) -> str:
    """Line style of an estimator (configuration or output name); solid for the others."""
    e = estimators.find(name)
    return e.linestyle if e is not None else "-"
