"""rapins-grav: gravity-aided passive navigation with a rate azimuth platform INS (RAPINS).

The public API, one concept per module (see README "Using it as a library"):

    load_scenario, run_scenario, write_outputs          scenario -> run -> result.nc / summary.json / figures
    build_trajectory, Trajectory                        truth motion on the WGS84 ellipsoid
    realize_sensor_errors, SensorErrors                 gyro, accelerometer, log, depth-gauge errors
    navigate, damping_gains, navigation_errors          the nonlinear RAPINS navigator (seed paper eqs. 1-6)
    error_model                                         the linear error model (eqs. 9-11), Van Loan
    load_area, synthesize_truth, make_map, read_grid,   gravity fields, maps, real grids, bicubic look-ups
    MapSampler
    GravimeterConfig, read_gravimeter, process_gravimeter
    FusionProblem, smooth_batch, smooth_fixed_lag,      the GTSAM factor graph, bounds, consistency
    pcrb_filter, pcrb_smoother, nees, basin_search
    run_sweep, load_sweep                               Monte Carlo sweeps (local processes or Dask)
    InputError                                          the one exception for bad input
"""

from rapins_grav.files import numba_cache_fallback  # noqa: E402

numba_cache_fallback()  # before numba is first imported: a read-only install and home must not fail

from rapins_grav.version import __version__  # noqa: E402

from rapins_grav.ins import earth  # noqa: E402,F401
from rapins_grav.ins import error_model  # noqa: E402,F401
from rapins_grav import units  # noqa: E402,F401
from rapins_grav.mission.config import load_scenario  # noqa: E402
from rapins_grav.errors import InputError  # noqa: E402
from rapins_grav.mission.outputs import write_outputs  # noqa: E402
from rapins_grav.mission.run import RunResult, run_scenario  # noqa: E402
from rapins_grav.studies.sweep import load_sweep, run_sweep  # noqa: E402
from rapins_grav.estimation.ambiguity import basin_search  # noqa: E402
from rapins_grav.estimation.pcrb import nees, pcrb_filter, pcrb_smoother  # noqa: E402
from rapins_grav.estimation.problem import FusionProblem, FusionSolution  # noqa: E402
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag  # noqa: E402
from rapins_grav.gravity.area import load_area  # noqa: E402
from rapins_grav.gravity.field import synthesize_truth  # noqa: E402
from rapins_grav.gravity.gravimeter import GravimeterConfig, process_gravimeter, read_gravimeter  # noqa: E402
from rapins_grav.gravity.grids import read_grid  # noqa: E402
from rapins_grav.gravity.interp import MapSampler  # noqa: E402
from rapins_grav.gravity.maps import make_map, read_map  # noqa: E402
from rapins_grav.ins.rapins import damping_gains, navigate, navigation_errors  # noqa: E402
from rapins_grav.ins.sensors import SensorErrors, realize_sensor_errors  # noqa: E402
from rapins_grav.ins.trajectory import Trajectory, build_trajectory  # noqa: E402

__all__ = [
    "__version__", "earth", "error_model", "units", "load_scenario", "InputError", "write_outputs", "RunResult",
    "run_scenario", "load_sweep", "run_sweep", "basin_search", "nees", "pcrb_filter", "pcrb_smoother",
    "FusionProblem", "FusionSolution", "smooth_batch", "smooth_fixed_lag", "load_area", "synthesize_truth",
    "GravimeterConfig", "process_gravimeter", "read_gravimeter", "read_grid", "MapSampler", "make_map", "read_map",
    "damping_gains", "navigate", "navigation_errors", "SensorErrors", "realize_sensor_errors", "Trajectory",
    "build_trajectory",
]
