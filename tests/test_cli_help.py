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
    from rapins_grav.cli.map_show import _colour_limits

    v = np.r_[np.linspace(-50, 50, 999), -106.0]     # one trench value far beyond the rest
    lim, extend, vmin, vmax = _colour_limits(v, 99.5)
    assert lim < 106.0 and extend == "both" and vmin == -106.0 and vmax == 50.0   # clipped: arrows
    lim, extend, *_ = _colour_limits(v, 100.0)
    assert lim == 106.0 and extend == "neither"


def test_map_show_labels_the_variable_and_titles_the_area(tmp_path, monkeypatch):
    from rapins_grav.cli import map_show as cli_map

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


def test_end_of_run_table_has_environment_bound_ratio_and_gain(capsys):
    from rapins_grav.cli.main import _print_summary

    pe = lambda r: {"rms": r, "max": 2 * r, "final": 1.5 * r}  # noqa: E731
    summary = {"scenario": "s", "seed": 1, "duration_h": 24.0,
               "ins": {"position_error_m": pe(2000.0), "drift_rate_nmi_per_h": 0.1, "pitch_error_arcsec_max": 30.0,
                       "roll_error_arcsec_max": 30.0, "azimuth_error_arcmin_max": 40.0},
               "gravity": {"environment": "area philippine_sea_rough, map 1' with 2 mGal error",
                           "truth_std_mgal": 29.3, "map_minus_true_rms_mgal": 2.3,
                           "meas_minus_true_mgal": {"mean": 1.8, "std": 1.1}},
               "batch": {"position_error_m": pe(250.0), "pcrb_m_rms": 200.0, "nees_mean": 1.5},
               "online": None, "timing_s": {"total_run": 12.0}}
    _print_summary(summary, "out/x")
    out = capsys.readouterr().out
    assert "area philippine_sea_rough, map 1' with 2 mGal error" in out
    row = next(line for line in out.splitlines() if "[batch]" in line).split()
    assert row[-8:] == ["250", "500", "375", "200", "1.25", "1.50", "8.0", "x"]   # rms max final PCRB ratio NEES gain
    assert "rms/PCRB" in out and "gain" in out
