"""The estimator registry: every estimator a run can hold, in one table.

Each entry (`Estimator`) names the estimator, the function that runs it on a run's problem, the kind of its
posterior Cramer-Rao bound, its label, colour and line style in every figure, its relative cost (the progress bar's
weight) and its output name. Every list of estimators in the package is derived from this table: the values
`fusion.estimators` accepts, the order the fusion stage runs them, the result.nc variables (suffix ``_<output>``),
the summary.json blocks, the sweep's estimator coordinate, the figures' lines and the reports' columns.

Naming: one name from the configuration to the outputs (data contract 2): `fusion.estimators = ["batch"]` writes
result.nc ``*_batch``, the summary.json block ``batch`` and the sweep.nc estimator ``batch``. An entry's aliases are
accepted in the configuration too (the batch smoother's fused, its output name in data contract 1); `resolve` maps
any of them to the name. See docs/data_contract.md.

Adding an estimator is one `register_estimator` call with a runner, a function of an `EstimatorInput` that returns
an `estimation.problem.FusionSolution` (the estimated error state INS - true per fusion epoch, m on the position
states, and its horizontal covariance, m^2); tests/test_estimator_registry.py registers the INS alone this way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:  # the registry is imported by mission.fusion_config: it imports no other mission module
    from rapins_grav.estimation.problem import FusionSolution

BOUND_KINDS = ("smoothing", "filtering", "none")


@dataclass(frozen=True)
class BasinStart:
    """The basin search's chosen start: the horizontal offset of the initial position error (m) and the posterior
    sigma inside the chosen basin (m); `ambiguous` when the search found a rival basin."""

    offset_north_m: float
    offset_east_m: float
    posterior_sigma_m: float
    ambiguous: bool


@dataclass(frozen=True)
class EstimatorInput:
    """What a runner gets: the run's problem (`parts`, a mission.measurement.ProblemParts: `parts.problem`, its
    temporal twin `parts.temporal`, the noise budget `parts.noise`), the validated `[fusion]` table (`fc`, a
    mission.fusion_config.FusionConfig), the basin search's start (None when it did not run) and
    `progress(fraction)` inside the estimator's progress stage (None without a bar); `node_posterior`: the factor
    graph's solvers also return the map-error nodes' posterior (output.map_posterior)."""

    parts: object
    fc: object
    start: BasinStart | None = None
    progress: Callable[[float], None] | None = None
    node_posterior: bool = False


@dataclass(frozen=True)
class Estimator:
    """One entry of the registry.

    Parameters
    ----------
    name : str
        The configuration's name (`fusion.estimators`).
    runner : callable
        ``runner(EstimatorInput) -> FusionSolution``.
    bound : {"smoothing", "filtering", "none"}
        Which posterior Cramer-Rao bound the evaluation puts beside it (pcrb_north/east_<output>, m): the smoothing
        bound (all measurements), the filtering bound (the measurements up to each epoch) or none (NaN).
    label, short_label : str
        Legend label in every figure; column head in the reports' tables (default: `label`).
    color, linestyle : str
        Matplotlib colour and line style in every figure.
    cost : (float, float)
        Relative cost, the progress bar's weight: (fixed s, s per fusion epoch) on the reference machine.
    output : str
        Output name (result.nc suffix ``_<output>``, summary.json block, sweep.nc estimator); default `name`.
    description : str
        Its name in messages and long names ("batch smoother"); default `label`.
    graph : bool
        A solver of the factor graph: it starts from the basin search, the false-fix check runs on it (when
        `fusion.integrity`), it writes protection level, alert and monitor variables, and it runs by default. The
        others (map-matching baselines, test estimators) get the summary keys `bound` and `estimator_time_s`.
    causal : bool
        The estimate at an epoch uses no later measurement (the false-fix check's trailing windows).
    stage, timing_key : str
        Progress-bar stage and timing_s key; default ``"estimator <name>"`` and ``"estimator_<name>"``.
    aliases : tuple of str
        Other names `fusion.estimators` accepts for it (an older output name).
    """

    name: str
    runner: Callable[[EstimatorInput], FusionSolution]
    bound: str = "filtering"
    label: str = ""
    color: str = "0.4"
    linestyle: str = "-"
    cost: tuple[float, float] = (0.0, 1e-3)
    output: str = ""
    short_label: str = ""
    description: str = ""
    graph: bool = False
    causal: bool = True
    stage: str = ""
    timing_key: str = ""
    aliases: tuple[str, ...] = ()

    def __post_init__(self):
        if self.bound not in BOUND_KINDS:
            raise ValueError(f"estimator {self.name!r}: bound must be one of {', '.join(BOUND_KINDS)}, "
                             f"got {self.bound!r}")
        def default(key, value):
            if not getattr(self, key):
                object.__setattr__(self, key, value)
        default("output", self.name)
        default("label", self.name)
        default("short_label", self.label)
        default("description", self.label)
        default("stage", f"estimator {self.name}")
        default("timing_key", f"estimator_{self.name}")

    @property
    def suffix(self) -> str:
        """Suffix of its result.nc variables (``err_north<suffix>``)."""
        return "_" + self.output


_REGISTRY: dict[str, Estimator] = {}
RESERVED = ("ins", "truth", "bound")   # output names of the INS alone, the true track and the bound lines


def register_estimator(entry: Estimator) -> Estimator:
    """Add `entry` to the registry (after the entries there); its name and output name must be new. Returns it."""
    taken = {n for e in _REGISTRY.values() for n in (e.name, e.output, *e.aliases)} | set(RESERVED)
    clash = [n for n in sorted({entry.name, entry.output, *entry.aliases}) if n in taken]
    if clash:
        raise ValueError(f"estimator name {clash[0]!r} is taken")
    _REGISTRY[entry.name] = entry
    return entry


def unregister_estimator(name: str) -> None:
    """Remove the entry `name` (a test's estimator) from the registry."""
    del _REGISTRY[name]


def registered() -> tuple[Estimator, ...]:
    """Every entry, in registration order (the order the fusion stage runs them and the outputs list them)."""
    return tuple(_REGISTRY.values())


def names() -> tuple[str, ...]:
    """The configuration names `fusion.estimators` accepts."""
    return tuple(_REGISTRY)


def graph_names() -> tuple[str, ...]:
    """The factor graph's solvers (the default of `fusion.estimators`; `fusion.solvers` accepts only these)."""
    return tuple(e.name for e in _REGISTRY.values() if e.graph)


def graph_outputs() -> tuple[str, ...]:
    """The output names of the factor graph's solvers (summary blocks always present, null when not run)."""
    return tuple(e.output for e in _REGISTRY.values() if e.graph)


def outputs() -> tuple[str, ...]:
    """The output names of every entry."""
    return tuple(e.output for e in _REGISTRY.values())


def resolve(name: str) -> str:
    """The configuration name of a configuration name, output name or alias; unknown names unchanged."""
    for e in _REGISTRY.values():
        if name == e.output or name in e.aliases:
            return e.name
    return name


def get(name: str) -> Estimator:
    """The entry of a configuration or output name; KeyError if there is none."""
    return _REGISTRY[resolve(name)]


def find(name: str) -> Estimator | None:
    """The entry of a configuration or output name, or None."""
    return _REGISTRY.get(resolve(name))


def run_order(chosen) -> tuple[Estimator, ...]:
    """The entries of the configuration or output names `chosen` in the order the fusion stage runs them: the
    factor graph's solvers first (their false-fix checks follow them), then the others, each in registry order."""
    keep = {resolve(n) for n in chosen}
    entries = [e for e in _REGISTRY.values() if e.name in keep]
    return tuple([e for e in entries if e.graph] + [e for e in entries if not e.graph])


def bound_owner(kind: str) -> Estimator:
    """The first factor-graph solver whose bound is `kind` ("smoothing": the batch smoother, "filtering": the
    fixed-lag smoother): the estimator a figure or report names a bound after."""
    return next(e for e in _REGISTRY.values() if e.graph and e.bound == kind)


# ---------------------------------------------------------------------------------------------------------------
# the runners of the package's estimators (heavy imports inside: GTSAM, the baselines)

def _batch(inp: EstimatorInput) -> FusionSolution:
    """The batch smoother (post-mission), from the basin search's offset when it ran."""
    from rapins_grav.estimation.batch import smooth_batch

    cb = None
    if inp.progress is not None:
        calls = [0]

        def cb(iteration, cost):  # the number of iterations is not known ahead: approach the end
            calls[0] += 1
            inp.progress(calls[0] / (calls[0] + 8.0))
    offset = None if inp.start is None else (inp.start.offset_north_m, inp.start.offset_east_m)
    return smooth_batch(inp.parts.problem, initial_offset=offset, max_iterations=40, cost_rtol=1e-9,
                        monitor=inp.fc.monitor_config(), progress=cb, node_posterior=inp.node_posterior,
                        window_h=inp.fc.batch_window_h)


def _online(inp: EstimatorInput) -> FusionSolution:
    """The fixed-lag smoother (online); after an unambiguous basin search it starts from the chosen basin."""
    from rapins_grav.estimation.fixed_lag import smooth_fixed_lag

    p = inp.parts.problem
    st = inp.start
    if st is not None and not st.ambiguous:
        i_n, i_e = p.i_north, p.i_east
        x0 = p.prior_mean.copy()
        x0[i_n] += st.offset_north_m
        x0[i_e] += st.offset_east_m
        p0 = p.prior_cov.copy()
        p0[i_n, :] = p0[:, i_n] = 0.0
        p0[i_e, :] = p0[:, i_e] = 0.0
        p0[i_n, i_n] = p0[i_e, i_e] = st.posterior_sigma_m ** 2
        p = replace(p, prior_mean=x0, prior_cov=p0)
    cb = None if inp.progress is None else (lambda k, n: inp.progress((k + 1) / max(n, 1)))
    return smooth_fixed_lag(p, lag_s=inp.fc.lag_s, monitor=inp.fc.monitor_config(), progress=cb,
                            node_posterior=inp.node_posterior)


# The classical baselines on the temporal twin of the problem (the map error as a state in time), with the defaults
# of docs/fusion.md ("Baselines").

def _tercom(inp: EstimatorInput) -> FusionSolution:
    from rapins_grav.estimation.baselines.tercom import tercom

    parts = inp.parts
    radius = max(3000.0, 3.0 * parts.prior_position_sigma_m)
    step = 100.0 if radius <= 6000.0 else radius / 60.0        # at most ~121 x 121 offsets
    return tercom(parts.temporal, window_s=3600.0, search_radius_m=radius, grid_step_m=step, track=True,
                  model_sigma_mgal=parts.noise["map_error_state_sigma_mgal"])


def _iccp(inp: EstimatorInput) -> FusionSolution:
    from rapins_grav.estimation.baselines.iccp import iccp

    return iccp(inp.parts.temporal, window_s=1800.0)


def _pmf(inp: EstimatorInput) -> FusionSolution:
    from rapins_grav.estimation.baselines.pmf import pmf

    return pmf(inp.parts.temporal)


def _ekf(inp: EstimatorInput) -> FusionSolution:
    from rapins_grav.estimation.baselines.ekf import ekf

    return ekf(inp.parts.temporal)


# The costs: from timing_s of summary.json on the 2-core reference machine (survey_lawnmower 8 h and 24 h, all six
# estimators at 8 h). Only the ratios matter (tests/test_progress.py checks the bar advances with the work).
for _entry in (
        Estimator("batch", _batch, bound="smoothing", label="batch smoother", short_label="batch", color="m",
                  cost=(0.4, 2.8e-3), graph=True, causal=False, stage="fusion: batch smoother",
                  timing_key="fusion_batch", aliases=("fused",)),  # keep: fused (data contract 1's name)
        Estimator("online", _online, bound="filtering", label="fixed-lag smoother", short_label="online",
                  color="tab:green", linestyle="--", cost=(0.0, 4.0e-3), graph=True,
                  stage="fusion: fixed-lag smoother", timing_key="fusion_online"),
        Estimator("tercom", _tercom, label="TERCOM", color="tab:blue", cost=(0.0, 1.5e-3),
                  description="TERCOM baseline"),
        Estimator("iccp", _iccp, label="ICCP", color="tab:cyan", cost=(0.0, 3.2e-3), description="ICCP baseline"),
        Estimator("pmf", _pmf, label="PMF", color="tab:red", cost=(0.0, 5.0e-3), description="PMF baseline"),
        Estimator("ekf", _ekf, label="EKF (SITAN)", short_label="EKF", color="tab:brown", cost=(0.0, 0.2e-3),
                  description="EKF baseline")):
    register_estimator(_entry)
del _entry
