"""rapins-grav: gravity-aided passive navigation with a rate azimuth platform INS (RAPINS).

The public API, one concept per module (see README "Using it as a library"):

    load_scenario, run_scenario, write_outputs          scenario -> run -> result.nc / summary.json / figures
    parse_scenario, Scenario                            the checked, typed scenario (a run's input)
    build_trajectory, Trajectory                        truth motion on the WGS84 ellipsoid
    realize_sensor_errors, SensorErrors                 gyro, accelerometer, log, depth-gauge errors
    navigate, damping_gains, navigation_errors          the nonlinear RAPINS navigator (seed paper eqs. 1-6)
    error_model                                         the linear error model (eqs. 9-11), Van Loan
    load_area, synthesize_truth, make_map, read_grid,   gravity fields, maps, real grids, bicubic look-ups
    MapSampler
    GravimeterConfig, read_gravimeter, process_gravimeter
    FusionProblem, smooth_batch, smooth_fixed_lag,      the GTSAM factor graph, bounds, consistency
    pcrb_filter, pcrb_smoother, nees, basin_search
    check_integrity, IntegrityConfig                    false-fix checks (grid posterior, solution separation)
    read_recorded_track, RecordedTrack, write_mgd77t,   recorded tracks (MGD77T, CSV, NetCDF) and the truth
    motion_from_fixes                                   motion through recorded fixes
    run_sweep, load_sweep                               Monte Carlo sweeps (local processes or Dask)
    InputError                                          the one exception for bad input
"""

import importlib
import importlib.util

from rapins_grav.files import numba_cache_fallback

numba_cache_fallback()  # before numba is first imported: a read-only install and home must not fail

from rapins_grav.version import __version__  # noqa: E402

# Every public name and the module it lives in. The modules are imported when a name is first used (PEP 562), so
# `import rapins_grav` (and every CLI command that needs none of them: --version, --help, a bad-input message) stays
# free of gtsam, numba, xarray, matplotlib and scipy.signal. The numba cache fallback above still runs first: any
# rapins_grav submodule is imported through this package.
_WHERE = {
    "load_scenario": "rapins_grav.mission.config", "InputError": "rapins_grav.errors",
    "parse_scenario": "rapins_grav.mission.scenario", "Scenario": "rapins_grav.mission.scenario",
    "write_outputs": "rapins_grav.mission.outputs", "RunResult": "rapins_grav.mission.run",
    "run_scenario": "rapins_grav.mission.run", "load_sweep": "rapins_grav.studies.sweep",
    "run_sweep": "rapins_grav.studies.sweep", "basin_search": "rapins_grav.estimation.ambiguity",
    "nees": "rapins_grav.estimation.pcrb", "pcrb_filter": "rapins_grav.estimation.pcrb",
    "pcrb_smoother": "rapins_grav.estimation.pcrb", "FusionProblem": "rapins_grav.estimation.problem",
    "FusionSolution": "rapins_grav.estimation.problem", "smooth_batch": "rapins_grav.estimation.batch",
    "smooth_fixed_lag": "rapins_grav.estimation.fixed_lag", "load_area": "rapins_grav.gravity.area",
    "synthesize_truth": "rapins_grav.gravity.field", "GravimeterConfig": "rapins_grav.gravity.gravimeter",
    "process_gravimeter": "rapins_grav.gravity.gravimeter", "read_gravimeter": "rapins_grav.gravity.gravimeter",
    "read_grid": "rapins_grav.gravity.grids", "MapSampler": "rapins_grav.gravity.interp",
    "make_map": "rapins_grav.gravity.maps", "read_map": "rapins_grav.gravity.maps",
    "damping_gains": "rapins_grav.ins.damping", "navigate": "rapins_grav.ins.rapins",
    "navigation_errors": "rapins_grav.ins.rapins", "SensorErrors": "rapins_grav.ins.sensors",
    "realize_sensor_errors": "rapins_grav.ins.sensors", "Trajectory": "rapins_grav.ins.trajectory",
    "build_trajectory": "rapins_grav.ins.route_plan", "check_integrity": "rapins_grav.estimation.integrity",
    "IntegrityConfig": "rapins_grav.estimation.integrity",
    "read_recorded_track": "rapins_grav.gravity.track_files", "RecordedTrack": "rapins_grav.gravity.recorded",
    "write_mgd77t": "rapins_grav.gravity.mgd77t", "motion_from_fixes": "rapins_grav.ins.recorded_motion",
}
_MODULES = {"earth": "rapins_grav.ins.earth", "error_model": "rapins_grav.ins.error_model",
            "units": "rapins_grav.units"}

__all__ = [
    "__version__", "earth", "error_model", "units", "load_scenario", "parse_scenario", "Scenario", "InputError",
    "write_outputs", "RunResult",
    "run_scenario", "load_sweep", "run_sweep", "basin_search", "nees", "pcrb_filter", "pcrb_smoother",
    "FusionProblem", "FusionSolution", "smooth_batch", "smooth_fixed_lag", "load_area", "synthesize_truth",
    "GravimeterConfig", "process_gravimeter", "read_gravimeter", "read_grid", "MapSampler", "make_map", "read_map",
    "damping_gains", "navigate", "navigation_errors", "SensorErrors", "realize_sensor_errors", "Trajectory",
    "build_trajectory", "check_integrity", "IntegrityConfig", "read_recorded_track", "RecordedTrack", "write_mgd77t",
    "motion_from_fixes",
]


def __getattr__(name: str):
    """A public name, imported from its module on first use (then kept in the package's namespace)."""
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(_MODULES[name])
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f"{__name__}.{name}")   # a subpackage, as the eager import used to bind
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
