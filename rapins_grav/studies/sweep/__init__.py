"""Monte Carlo sweeps over parameter grids: local worker processes or a Dask cluster, resumable, atomic outputs.

A sweep file (TOML) names a base scenario, a grid of dotted scenario keys and the number of runs per grid point:

    name = "resolution_sweep"                       # optional (default: the file's stem)
    base = "../scenarios/survey_lawnmower.toml"     # relative to the sweep file
    runs = 20                                       # runs per grid point (the CLI's --runs overrides it)
    seed = 20240501                                 # root entropy of numpy.random.SeedSequence
    common_seeds = false                            # true: run r uses the same seed at every grid point

    [grid]                                          # dotted keys -> lists of values (the Cartesian product)
    "gravity.map_resolution_arcmin" = [0.25, 0.5, 1, 2, 5]
    "gravity.area" = ["abyssal_plain", "seamount_chain"]

    [set]                                           # fixed overrides applied to every point (before the grid)
    duration_h = 6.0
    "route.line_count" = 3

Nested tables work too (`[grid.gravity] map_resolution_arcmin = [...]` is the same key). Values are TOML values.

Seeds: run r of grid point p (C order of the product, keys in file order) runs with the seed
``SeedSequence(seed, spawn_key=(p, r))`` -- exactly ``SeedSequence(seed).spawn(P)[p].spawn(R)[r]`` for any P > p,
R > r -- so a run's numbers do not depend on the number of runs, the worker count, the engine or the order of
completion. With ``common_seeds = true`` the key is ``(r,)``: common random numbers across grid points, which
removes the run-to-run scatter from the differences between points (e.g. between map resolutions).

Output folder DIR:
    DIR/sweep.json           the sweep definition (a rerun with a different definition into DIR is refused)
    DIR/runs/pPPPP_rRRRR.json one record per finished run (written atomically): ok, or failed with its error
    DIR/sweep.nc             xarray Dataset, dims (<one per grid key>, run, estimator)
    DIR/sweep.csv            one row per run
    DIR/resolution_effect.png when gravity.map_resolution_arcmin is swept
    DIR/complete.json        written last, when the sweep has finished (removed while a sweep runs into DIR)

An interrupted sweep is resumed by running the same command again: runs with a record are not redone (failed runs
neither, unless --retry-failed); temporaries an interrupted sweep left behind are removed. Faults (`pool`): the
local workers die with the sweep's main process (even after kill -9); a run whose worker dies (killed, out of
memory) is run again once in a new worker, then recorded as failed ("WorkerLost"), and the sweep goes on; on Dask
the scheduler reschedules it and records KilledWorker. `rapins-grav sweep` exits with status 3 when runs failed. Every dict in the run summary that has a `position_error_m` block (ins, fused,
online, tercom, pmf, ...) is collected as an "estimator".
"""

from rapins_grav.studies.sweep.execution import SweepOutcome, connect_dask, run_one, run_sweep  # noqa: E402
from rapins_grav.studies.sweep.figures import plot_resolution_effect  # noqa: E402
from rapins_grav.studies.sweep.records import read_records, summary_figures  # noqa: E402
from rapins_grav.studies.sweep.reduce import collect, write_results  # noqa: E402
from rapins_grav.studies.sweep.spec import (  # noqa: E402
    SweepSpec, load_sweep, point_overrides, run_seed, toml_value, validate_sweep)

__all__ = ["SweepSpec", "SweepOutcome", "load_sweep", "validate_sweep", "point_overrides", "run_seed", "run_one",
           "summary_figures", "run_sweep", "collect", "write_results", "plot_resolution_effect", "read_records",
           "connect_dask", "toml_value"]
