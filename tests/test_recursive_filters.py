"""The simulator's recursive filters (ins.recursive_filters) give scipy.signal's bits: the Gauss-Markov recursion
against lfilter, the gravimeter's sections against sosfilt and sosfilt_zi, for the filters the scenarios use and
for signals that exercise the sign and the scale of every term. A run's start-up does not import scipy.signal."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from rapins_grav.gravity.gravimeter import GravimeterConfig
from rapins_grav.gravity.gravimeter_filter import filter_sos
from rapins_grav.ins.recursive_filters import ar1, sosfilt, sosfilt_zi

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("a", [0.0, 0.5, np.exp(-1.0 / 3600.0), np.exp(-60.0 / 60.0), 0.999999])
def test_ar1_is_lfilter_bit_for_bit(a):
    rng = np.random.default_rng(7)
    for u in (rng.standard_normal(20000) * 1e-5, rng.standard_normal(500) * 1e3, np.zeros(3), np.ones(1)):
        assert np.array_equal(ar1(u, a), signal.lfilter([1.0], [1.0, -a], u))


@pytest.mark.parametrize("order,tau_s,dt_s", [(1, 120.0, 1.0), (2, 120.0, 1.0), (3, 60.0, 0.5), (4, 300.0, 2.0)])
def test_sections_are_sosfilt_bit_for_bit(order, tau_s, dt_s):
    cfg = GravimeterConfig(filter_order=order, filter_time_constant_s=tau_s)
    sos = filter_sos(cfg, dt_s)
    assert np.array_equal(sosfilt_zi(sos), signal.sosfilt_zi(sos))
    rng = np.random.default_rng(order)
    x = 9.8 + rng.standard_normal(30000) * 17.0
    zi = signal.sosfilt_zi(sos) * x[0]
    y_ref, _ = signal.sosfilt(sos, x, zi=zi)
    assert np.array_equal(sosfilt(sos, x, sosfilt_zi(sos) * x[0]), y_ref)
    imp = np.zeros(5000)
    imp[0] = 1.0
    assert np.array_equal(sosfilt(sos, imp), signal.sosfilt(sos, imp))
    assert not np.array_equal(sosfilt(sos, x), x)          # it filters


def test_a_run_does_not_import_scipy_signal():
    code = ("import sys; from rapins_grav.mission.run import run_scenario; "
            "from rapins_grav.mission.config import load_scenario; "
            "run_scenario(load_scenario('scenarios/survey_lawnmower.toml', ['duration_h=1', 'fusion.solvers=[\"online\"]', 'output.figures=false']))"
            "; print('scipy.signal' in sys.modules, 'scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]
