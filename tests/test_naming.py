"""One naming scheme for the estimators: the configuration's "batch" is the outputs' "fused" (result.nc *_fused,
summary.json `fused`, sweep.nc estimator `fused`), the configuration accepts "fused" as its alias, and every
estimator has one colour in the one palette."""

from __future__ import annotations

import pytest

from rapins_grav.errors import InputError
from rapins_grav.mission import palette
from rapins_grav.mission.evaluate import SOLUTION_NAMES
from rapins_grav.mission.fusion_config import ESTIMATORS, fusion_config


def test_palette_mapping_matches_the_outputs():
    assert set(palette.OUTPUT_NAME) == set(ESTIMATORS)
    for name, (block, suffix, _) in SOLUTION_NAMES.items():
        assert palette.output_name(name) == block and suffix == "_" + block
        assert palette.color(name) == palette.PALETTE[block]     # a config name and its output name share a colour
    assert palette.output_name("batch") == "fused" and palette.label("batch") == palette.label("fused")


@pytest.mark.parametrize("value", ["fused", ["fused", "online"], ["online", "fused", "pmf"]])
def test_config_accepts_fused_for_batch(value):
    fc = fusion_config({"estimators": value}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert "batch" in fc.estimators and "fused" not in fc.estimators and "batch" in fc.solvers


def test_batch_and_its_alias_together_are_a_duplicate():
    with pytest.raises(InputError, match="distinct"):
        fusion_config({"estimators": ["batch", "fused"]}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
