"""The CLI explains itself: every option and argument of every command has a help text, and `map show` states its
colour scaling (extend arrows, the percentile) and names the variable and its units on the colour bar."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import xarray as xr

from rapins_grav.cli.main import build_parser


def _walk(parser, path=("rapins-grav",)):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, path + (name,))
        elif not isinstance(action, argparse._HelpAction):
            yield " ".join(path), action


def test_every_option_has_help():
    missing = [f"{cmd}: {'/'.join(a.option_strings) or a.dest}" for cmd, a in _walk(build_parser())
               if not (a.help and a.help.strip()) and a.help != argparse.SUPPRESS]
    assert not missing, "options without help: " + "; ".join(missing)


def test_map_show_colour_limits_and_extend():
    from rapins_grav.cli.map import _colour_limits

    v = np.r_[np.linspace(-50, 50, 999), -106.0]     # one trench value far beyond the rest
    lim, extend, vmin, vmax = _colour_limits(v, 99.5)
    assert lim < 106.0 and extend == "both" and vmin == -106.0 and vmax == 50.0   # clipped: arrows
    lim, extend, *_ = _colour_limits(v, 100.0)
    assert lim == 106.0 and extend == "neither"


def test_map_show_labels_the_variable_and_titles_the_area(tmp_path, monkeypatch):
    from rapins_grav.cli import map as cli_map

    lat, lon = np.linspace(29, 30, 21), np.linspace(134, 135, 21)
    ds = xr.Dataset({"dg": (("lat", "lon"), np.random.default_rng(0).normal(0, 20, (21, 21)),
                            {"units": "mGal", "long_name": "gravity anomaly (map product)"})},
                    coords={"lat": lat, "lon": lon},
                    attrs={"provenance_area": "philippine_sea_rough", "resolution_arcmin": 1.0, "map_error_mgal": 2.0})
    f = tmp_path / "m.nc"
    ds.to_netcdf(f)
    labels = {}
    import matplotlib.figure

    real = matplotlib.figure.Figure.colorbar

    def spy(self, mappable, **kw):
        labels.update(kw)
        return real(self, mappable, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "colorbar", spy)
    out = tmp_path / "m.png"
    assert build_parser().parse_args(["map", "show", str(f), "--out", str(out)]).func(
        build_parser().parse_args(["map", "show", str(f), "--out", str(out)])) == 0
    assert out.is_file()
    assert "dg: gravity anomaly (map product) [mGal]" in labels["label"] and "P99.5" in labels["label"]
    assert labels["extend"] in ("min", "max", "both")
    title = cli_map._title(xr.open_dataset(f), str(f))
    assert "philippine_sea_rough" in title and "1' map" in title


@pytest.mark.parametrize("bad", ["20", "101"])
def test_map_show_rejects_a_percentile_outside_50_100(tmp_path, bad):
    from rapins_grav.cli.main import main

    lat, lon = np.linspace(29, 30, 5), np.linspace(134, 135, 5)
    xr.Dataset({"dg": (("lat", "lon"), np.zeros((5, 5)), {"units": "mGal"})},
               coords={"lat": lat, "lon": lon}).to_netcdf(tmp_path / "m.nc")
    assert main(["map", "show", str(tmp_path / "m.nc"), "--out", str(tmp_path / "m.png"),
                 "--clip-percentile", bad]) == 2
