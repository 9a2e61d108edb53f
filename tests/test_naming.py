"""One naming scheme for the estimators: one name from the configuration to the outputs (result.nc *_batch,
summary.json `batch`, sweep.nc estimator `batch`), the configuration accepts the batch smoother's data-contract-1
name fused as its alias, and every
estimator has one colour in the one palette."""

from __future__ import annotations

import pytest

from rapins_grav.errors import InputError
from rapins_grav.mission import estimators, palette
from rapins_grav.mission.fusion_config import fusion_config


def test_palette_mapping_matches_the_outputs():
    for e in estimators.registered():
        assert palette.output_name(e.name) == e.output and e.suffix == "_" + e.output
        assert palette.color(e.name) == palette.color(e.output) == e.color   # a config name and its output name
        assert estimators.resolve(e.output) == e.name
    assert palette.output_name("batch") == "batch" and palette.label("batch") == palette.label("batch")


@pytest.mark.parametrize("value", ["fused", ["fused", "online"], ["online", "fused", "pmf"]])  # keep: fused
def test_config_accepts_fused_for_batch(value):
    fc = fusion_config({"estimators": value}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert "batch" in fc.estimators and "fused" not in fc.estimators and "batch" in fc.solvers  # keep: fused


def test_batch_and_its_alias_together_are_a_duplicate():
    with pytest.raises(InputError, match="distinct"):
        fusion_config({"estimators": ["batch", "fused"]}, "s.toml",  # keep: fused
                      step_s=1.0, gravimeter_interval_s=30.0)


def test_one_label_per_estimator_everywhere():
    """Issue 16: one estimator was "batch smoother", "batch" and "batch (factor graph)", the INS "INS only" and
    "INS alone". The labels live in palette.LABELS (unique), and no module of the package spells an old variant."""
    import re
    from pathlib import Path

    labels = list(palette.LABELS.values())
    assert len(set(labels)) == len(labels)
    assert palette.label("ins") == "INS alone" and palette.label("batch") == "batch smoother"
    old = re.compile(r"INS only|batch \(factor graph\)|fixed-lag \(factor graph\)")
    root = Path(palette.__file__).resolve().parents[1]
    hits = [f"{p.relative_to(root)}:{i}" for p in root.rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if old.search(line)]
    assert not hits, hits


def test_screening_window_holds_every_flagged_node():
    """map_screening.png: flagged nodes outside the stored map subset widen the window (issue 16: the title said
    6 nodes replaced and none was in the picture)."""
    import numpy as np
    import xarray as xr

    from rapins_grav.mission.figures import screening_window

    ds = xr.Dataset({"lat_true": ("time", np.linspace(30.0, 30.2, 5)), "lon_true": ("time", np.full(5, 135.0)),
                     "map_lat": ("map_lat", np.linspace(29.9, 30.3, 9)),
                     "map_lon": ("map_lon", np.linspace(134.9, 135.1, 9)),
                     "screen_lat": ("screen", [29.1, 31.4]), "screen_lon": ("screen", [133.5, 136.2]),
                     "blunder_lat": ("blunder", [30.0]), "blunder_lon": ("blunder", [137.0])})
    x0, x1, y0, y1 = screening_window(ds)
    for la, lo in ((29.1, 133.5), (31.4, 136.2), (30.0, 137.0), (29.9, 134.9), (30.3, 135.1)):
        assert x0 < lo < x1 and y0 < la < y1, (la, lo)
    # without flagged nodes the window is the map subset (plus the margin)
    x0, x1, y0, y1 = screening_window(ds.drop_vars(["screen_lat", "screen_lon", "blunder_lat", "blunder_lon"]))
    assert 134.88 < x0 < 134.9 and 135.1 < x1 < 135.12
