"""The checks of a scenario that need no simulation (`check_scenario`), kept apart from the simulator so that a bad
scenario is refused at once: this module and what it imports at module level need numpy only (no numba,
scipy.signal, xarray, gtsam or matplotlib); a [gravity] table with a map file reads that file (xarray, netCDF4)
to check that the route stays on it.
"""

from __future__ import annotations

from rapins_grav.mission.scenario import MAX_CHECK_POINTS, Scenario, check_coverage, parse_scenario  # noqa: F401


def check_scenario(cfg: dict | Scenario) -> Scenario:
    """Every check of a scenario that needs no simulation, by the user's keys (one InputError naming the file and
    the key): `mission.scenario.parse_scenario` and the map's coverage of the planned route (`check_coverage`).
    Returns the Scenario. `run_scenario` makes them before anything else; a sweep makes them for every grid point
    before its first run."""
    sc = parse_scenario(cfg)
    check_coverage(sc)
    return sc
