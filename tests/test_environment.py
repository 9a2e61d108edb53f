"""Deflections of the vertical derived from a real (lat/lon) anomaly grid, as used when a grid is the map."""

import numpy as np
import pytest

from rapins_grav.gravity.area import load_area
from rapins_grav.gravity.real_environment import deflections_of_grid
from rapins_grav.gravity.field import synthesize_truth


@pytest.fixture(scope="module")
def truth():
    return synthesize_truth(load_area("philippine_sea_rough"), spacing_m=1000.0)


def test_grid_deflections_match_the_fields_own(truth):
    """Two independent computations: the synthetic field's deflections (from its padded periodic spectrum) and the
    FFT of the cropped grid after resampling to equal metric spacing (mirror padding, as for a user's grid). They
    differ only through the unknown field outside the grid, so the interior agrees to ~6-8 % RMS (measured); a
    flipped sign or a wrong spacing would give >= 100 %."""
    xi, eta = deflections_of_grid(truth["dg"])
    interior = dict(lat=slice(29.2, 30.8), lon=slice(134.0, 136.0))
    for mine, ref in ((xi, truth["xi"]), (eta, truth["eta"])):
        ref = ref.interp(lat=mine["lat"], lon=mine["lon"]).sel(**interior)
        d = mine.sel(**interior) - ref
        rel = float(np.sqrt((d**2).mean() / (ref**2).mean()))
        assert rel < 0.12
        assert mine.attrs["units"] == "arcsec"
