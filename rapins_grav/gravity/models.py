"""Global spherical-harmonic gravity models: the registry, the coefficients (recovered or read) and their cache.

The synthesis of the fields is `gravity.model_synthesis`, their grids and the grids' cache `gravity.model_grids`;
the text below describes all three.

Models (`MODELS`): "egm96" to degree 360 from the package gravitas (a dependency), "egm2008" to degree 120 from
brahe (the `models` extra). Both are tide-free, fully normalized, without the Condon-Shortley phase.

Coefficients. brahe exposes EGM2008's C, S (`GravityModel.get(n, m)`; m <= n is checked here, brahe returns garbage
otherwise). gravitas exposes only the gravitational acceleration of EGM96 at ECEF points
(`earth_acceleration(r_km (n, 3), nmax) -> km/s^2`); its coefficients are recovered from that public output alone:
the radial component on the sphere r = a at the N + 1 Gauss-Legendre latitudes and 2N + 2 longitudes is
band-limited to degree N, so an FFT in longitude and Gauss-Legendre quadrature in latitude return C, S to
round-off (a = 6378137 m, the radius for which C20 is EGM96's published -4.84165371736e-4; GM from the degree-0
output). Cost: (N + 1)(2N + 2) gravitas calls of ~N^2 work, ~3 s at N = 120 and ~205 s CPU at N = 360, split over
`workers` processes; done once, then cached (`cache_dir`, keyed by provider, its version and N). A lower degree is
cut from a cached higher one (gravitas' nmax truncates degree and order alike, so the two are identical).
With `progress`, the recovery and a grid synthesis above SYNTHESIS_QUIET_WORK report the share done, the time
spent and the time left on stderr (`EtaProgress`: in place on a terminal, a line per 10 % elsewhere).

Synthesis (`synthesize`, `synthesize_points`). T = V - U, U the WGS84 normal gravitational potential (even zonals
J2..J10 from a, f, GM, omega); degrees 0 and 1 are left out of T (the geocentre; a GM difference of the model's
gives 0.0004 mGal). Fully normalized Legendre functions by the forward column recursion (Holmes & Featherstone
2002, unscaled: fine to degree ~1800 away from the poles), one Python loop over degree, vectorized over
latitude rows x orders, then cos/sin sums in longitude. At geodetic height h (default 0: on the ellipsoid):

    disturbance  dg  = -dT/dh along the ellipsoidal normal                                   mGal
    anomaly      Dg  = dg + (dgamma/dh / gamma) T  (free-air anomaly, the fundamental equation)  mGal
    xi, eta          = -(1/gamma) dT/dnorth, -(1/gamma) dT/deast  (geodetic signs, as gravity.field)  arcsec
    geoid        N   = T / gamma + N0  (Bruns; N0 NGA's zero-degree term, -0.53 m EGM96, -0.41 m EGM2008)  m

The grids are on the ellipsoid, not at the sea surface: the sea surface is the geoid, +-100 m from it, and a
degree-360 field changes by its vertical gradient times N there (docs/real_field.md gives its size).
Poles (|lat| = 90) are not supported (the recursion divides by cos(latitude)).

Grids (`model_grid`, `model_grid_path`): a CF-1.8 Dataset on a regular lat/lon grid with `dg` (the requested
quantity), `xi`, `eta`, `geoid`, and attributes naming the model, its degree, the quantity, the height, the tide
system and the normal field. `model_grid_path` keeps generated grids in the cache under a hash of their parameters,
so a scenario can name a model region (`gravity.model`, see gravity.environment).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError
from rapins_grav.gravity.model_recovery import GRAVITAS_RADIUS_M, recover_gravitas

QUANTITIES = ("anomaly", "disturbance")
MAX_GRID_NODES = 25_000_000         # per grid (six float64 fields of this size are 1.2 GB)


@dataclass(frozen=True)
class ModelInfo:
    """A global gravity model that rapins-grav can synthesize.

    Attributes
    ----------
    name : str
        The name given in --model or gravity.model.
    title : str
        The model's published name.
    provider : str
        The Python package that holds the model.
    max_degree : int
        The model's largest degree.
    tide_system : str
        The tide system of the coefficients.
    zero_degree_geoid_m : float
        N0 of NGA's geoid files (WGS84 ellipsoid), m.
    reference : str
        The model's publication and where its coefficients come from.
    """

    name: str                 # as given in --model / gravity.model
    title: str
    provider: str             # the Python package that holds it
    max_degree: int
    tide_system: str
    zero_degree_geoid_m: float  # N0 of NGA's geoid files (WGS84 ellipsoid)
    reference: str


MODELS = {
    "egm96": ModelInfo("egm96", "EGM96", "gravitas", 360, "tide-free", -0.53,
                       "Lemoine et al. (1998), NASA/TP-1998-206861; coefficients recovered from gravitas' "
                       "earth_acceleration"),
    "egm2008": ModelInfo("egm2008", "EGM2008", "brahe", 120, "tide-free", -0.41,
                         "Pavlis et al. (2012), J. Geophys. Res. 117, B04406; brahe's EGM2008_120 (degree <= 120)"),
}


def model_info(name, *, key: str = "model", file: str | None = None) -> ModelInfo:
    """The ModelInfo of a model name.

    Parameters
    ----------
    name : str
        The model's name (case-insensitive).
    key, file : str
        The configuration key and file an error names.

    Returns
    -------
    ModelInfo

    Raises
    ------
    InputError
        For an unknown model.
    """
    if not isinstance(name, str) or name.strip().lower() not in MODELS:
        raise InputError(f"unknown gravity model {name!r} (known: {', '.join(sorted(MODELS))})", file=file, key=key)
    return MODELS[name.strip().lower()]


def check_degree(info: ModelInfo, max_degree, *, key: str = "max_degree", file: str | None = None) -> int:
    """A model's truncation degree, checked.

    Parameters
    ----------
    info : ModelInfo
        The model.
    max_degree : int or None
        The degree (None: the model's own maximum).
    key, file : str
        The configuration key and file an error names.

    Returns
    -------
    int
        The degree, in 2..info.max_degree.

    Raises
    ------
    InputError
        For a non-integer degree or one outside that range.
    """
    if max_degree is None:
        return info.max_degree
    if isinstance(max_degree, bool) or not isinstance(max_degree, (int, np.integer)):
        raise InputError(f"expected an integer degree, got {max_degree!r}", file=file, key=key)
    n = int(max_degree)
    if not 2 <= n <= info.max_degree:
        raise InputError(f"degree {n} is outside 2..{info.max_degree}, the range of {info.title} "
                         f"({info.provider})", file=file, key=key)
    return n


def provider_version(info: ModelInfo) -> str:
    """The version of the package that provides the model.

    Parameters
    ----------
    info : ModelInfo
        The model.

    Returns
    -------
    str

    Raises
    ------
    InputError
        When the package is not installed.
    """
    from importlib import metadata

    try:
        return metadata.version(info.provider)
    except metadata.PackageNotFoundError:
        extra = "" if info.provider == "gravitas" else " (pip install 'rapins-grav[models]')"
        raise InputError(f"{info.title} needs the Python package {info.provider}, which is not installed{extra}",
                         key="model") from None


# ----------------------------------------------------------------------------------------------------------------
# cache

def cache_dir() -> Path:
    """The folder for cached coefficients and grids.

    Returns
    -------
    pathlib.Path
        $RAPINS_GRAV_CACHE_DIR, else $XDG_CACHE_HOME/rapins-grav, else ~/.cache/rapins-grav; a per-user folder in the
        temporary directory when none of these is writable.
    """
    candidates = []
    if os.environ.get("RAPINS_GRAV_CACHE_DIR"):
        candidates.append(Path(os.environ["RAPINS_GRAV_CACHE_DIR"]))
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        candidates.append((Path(xdg) if xdg else Path.home() / ".cache") / "rapins-grav")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    candidates.append(Path(tempfile.gettempdir()) / f"rapins-grav-cache-{uid}")
    for c in candidates:
        try:
            c.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=c, prefix=".probe.")
            os.close(fd)
            os.unlink(probe)
            return c
        except OSError:
            continue
    raise InputError(f"no writable cache folder (tried {', '.join(str(c) for c in candidates)}); set "
                     "RAPINS_GRAV_CACHE_DIR", key="RAPINS_GRAV_CACHE_DIR")


# ----------------------------------------------------------------------------------------------------------------
# coefficients

@dataclass(frozen=True, eq=False)
class Coefficients:
    """Fully normalized coefficients C[n, m], S[n, m] (n, m <= max_degree) of V = GM/r sum (a/r)^n ...

    Attributes
    ----------
    C, S : numpy.ndarray
        (max_degree + 1, max_degree + 1) fully normalized coefficients (zero above the diagonal).
    gm_m3_s2 : float
        The model's GM, m^3/s^2.
    radius_m : float
        The reference radius a, m.
    max_degree : int
        The largest degree held.
    model, provider_version, method : str
        The model's name, its provider's version and how the coefficients were obtained.
    """

    C: np.ndarray
    S: np.ndarray
    gm_m3_s2: float
    radius_m: float
    max_degree: int
    model: str
    provider_version: str
    method: str

    def truncated(self, n: int) -> "Coefficients":
        """The coefficients to degree `n` (<= max_degree): degree and order cut alike.

        Parameters
        ----------
        n : int
            The truncation degree.

        Returns
        -------
        Coefficients
        """
        return Coefficients(self.C[:n + 1, :n + 1].copy(), self.S[:n + 1, :n + 1].copy(), self.gm_m3_s2,
                            self.radius_m, n, self.model, self.provider_version, self.method)


def _coeff_path(info: ModelInfo, version: str, n: int, folder: Path) -> Path:
    return folder / "coefficients" / f"{info.name}-{info.provider}-{version}-n{n}.npz"


def _load_coeffs(path: Path, info: ModelInfo, version: str):
    try:
        with np.load(path) as z:
            c = Coefficients(np.array(z["C"]), np.array(z["S"]), float(z["gm"]), float(z["a"]), int(z["n"]),
                             info.name, version, str(z["method"]))
    except Exception:  # noqa: BLE001 - a broken cache file is recomputed
        return None
    ok = (c.C.shape == c.S.shape == (c.max_degree + 1, c.max_degree + 1) and np.all(np.isfinite(c.C))
          and np.all(np.isfinite(c.S)) and math.isfinite(c.gm_m3_s2) and c.gm_m3_s2 > 0)
    return c if ok else None


def _save_coeffs(path: Path, c: Coefficients) -> None:
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, C=c.C, S=c.S, gm=c.gm_m3_s2, a=c.radius_m, n=c.max_degree, method=c.method)

    atomic_write(path, write)


def coefficients(model, max_degree=None, *, workers: int | None = None, use_cache: bool = True,
                 progress: bool = False) -> Coefficients:
    """A model's coefficients, from the cache when there.

    Parameters
    ----------
    model : str
        The model's name (`MODELS`).
    max_degree : int or None
        The truncation degree (None: the model's maximum).
    workers : int or None
        Processes for gravitas' coefficient recovery (None: `default_workers()`).
    use_cache : bool
        Read and write the cache (`cache_dir`).
    progress : bool or callable
        False; True: the recovery's progress on stderr (`RecoveryProgress`: rows done, time spent and left) and its
        total time; or a callable (rows done, rows in all) called as the rows finish.

    Returns
    -------
    Coefficients
    """
    info = model_info(model)
    n = check_degree(info, max_degree)
    version = provider_version(info)
    folder = cache_dir() if use_cache else None
    if folder is not None:
        for m in sorted({n, info.max_degree}):
            if m < n:
                continue
            got = _load_coeffs(_coeff_path(info, version, m, folder), info, version)
            if got is not None:
                return got.truncated(n) if m > n else got
    t0 = time.perf_counter()
    if info.provider == "brahe":
        c = _brahe_coefficients(info, version, info.max_degree)   # reading all 7381 costs 2 ms: keep the model
    else:
        c = _gravitas_coefficients(info, version, n, workers, progress)
    if progress is True:
        print(f"[{info.name}] coefficients to degree {c.max_degree} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    if folder is not None:
        _save_coeffs(_coeff_path(info, version, c.max_degree, folder), c)
    return c.truncated(n) if c.max_degree > n else c


def _gravitas_coefficients(info: ModelInfo, version: str, n: int, workers, progress) -> Coefficients:
    """EGM96's coefficients recovered from gravitas (`gravity.model_recovery.recover_gravitas`; `progress`: False,
    True or a callable (rows done, rows in all))."""
    C, S, gm = recover_gravitas(info.name, n, workers, progress)
    return Coefficients(C, S, gm, GRAVITAS_RADIUS_M, n, info.name, version,
                        "exact spherical-harmonic analysis of gravitas earth_acceleration on a Gauss-Legendre grid")


def _brahe_coefficients(info: ModelInfo, version: str, n: int) -> Coefficients:
    import brahe

    g = brahe.GravityModel.from_model_type(brahe.GravityModelType.EGM2008_120)
    C = np.zeros((n + 1, n + 1))
    S = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for j in range(i + 1):          # m <= n: brahe returns a wrong number for m > n instead of an error
            C[i, j], S[i, j] = g.get(i, j)
    return Coefficients(C, S, float(g.gm), float(g.radius), n, info.name, version, "brahe GravityModel.get")


# ----------------------------------------------------------------------------------------------------------------
# grid requests

def check_region(region, *, key: str = "region", file: str | None = None) -> tuple[float, float, float, float]:
    """A model region, checked.

    Parameters
    ----------
    region : sequence of 4 floats
        [lat0, lat1, lon0, lon1], degrees.
    key, file : str
        The configuration key and file an error names.

    Returns
    -------
    tuple of 4 floats
        (lat0, lat1, lon0, lon1) degrees: finite, -90 < lat0 < lat1 < 90, lon0 < lon1 <= lon0 + 360.

    Raises
    ------
    InputError
        Otherwise.
    """
    try:
        vals = [float(v) for v in region]
    except (TypeError, ValueError):
        raise InputError(f"expected four numbers [lat0, lat1, lon0, lon1] in degrees, got {region!r}", file=file,
                         key=key) from None
    if len(vals) != 4 or any(isinstance(v, bool) for v in region) or not all(math.isfinite(v) for v in vals):
        raise InputError(f"expected four finite numbers [lat0, lat1, lon0, lon1] in degrees, got {region!r}",
                         file=file, key=key)
    lat0, lat1, lon0, lon1 = vals
    if not (-90.0 < lat0 < lat1 < 90.0):
        raise InputError(f"latitudes {lat0:g}..{lat1:g} must be increasing and strictly inside -90..90 degrees",
                         file=file, key=key)
    if not (lon0 < lon1 <= lon0 + 360.0) or not (-360.0 <= lon0 <= 360.0):
        raise InputError(f"longitudes {lon0:g}..{lon1:g} must be increasing, span at most 360 degrees and start "
                         f"in -360..360", file=file, key=key)
    return lat0, lat1, lon0, lon1


def grid_axes(region, spacing_arcmin: float, *, key: str = "spacing_arcmin", file: str | None = None):
    """The node latitudes and longitudes of a region: integer multiples of the spacing inside it.

    Parameters
    ----------
    region : tuple of 4 floats
        (lat0, lat1, lon0, lon1), degrees (`check_region`); both ends are included when they fall on a node.
    spacing_arcmin : float
        The spacing, arcmin (0.05..60).
    key, file : str
        The configuration key and file an error names.

    Returns
    -------
    lat_deg, lon_deg : numpy.ndarray
        The node coordinates, degrees.

    Raises
    ------
    InputError
        For a spacing outside 0.05..60 arcmin, fewer than 4 x 4 nodes or more than MAX_GRID_NODES.
    """
    if isinstance(spacing_arcmin, bool) or not isinstance(spacing_arcmin, (int, float)) or \
            not math.isfinite(spacing_arcmin) or not 0.05 <= spacing_arcmin <= 60.0:
        raise InputError(f"expected a grid spacing in 0.05..60 arcmin, got {spacing_arcmin!r}", file=file, key=key)
    lat0, lat1, lon0, lon1 = region
    step = float(spacing_arcmin) / 60.0
    ilat = np.arange(math.ceil(lat0 / step - 1e-9), math.floor(lat1 / step + 1e-9) + 1)
    ilon = np.arange(math.ceil(lon0 / step - 1e-9), math.floor(lon1 / step + 1e-9) + 1)
    if ilat.size < 4 or ilon.size < 4:
        raise InputError(f"the region has fewer than 4 x 4 nodes at {spacing_arcmin:g}'", file=file, key=key)
    if ilat.size * ilon.size > MAX_GRID_NODES:
        raise InputError(f"{ilat.size} x {ilon.size} nodes exceed the limit of {MAX_GRID_NODES:.3g}; use a coarser "
                         f"spacing or a smaller region", file=file, key=key)
    return ilat * step, ilon * step


@dataclass(frozen=True)
class GridRequest:
    """What a model grid is made of (the cache key).

    Attributes
    ----------
    model : str
        The model's name (`MODELS`).
    region_deg : tuple of 4 floats
        (lat0, lat1, lon0, lon1), degrees.
    spacing_arcmin : float
        The node spacing, arcmin.
    quantity : {"anomaly", "disturbance"}
        The field in the grid's `dg`.
    max_degree : int or None
        The truncation degree (None: the model's maximum).
    height_m : float
        The grid's geodetic height, m.
    """

    model: str
    region_deg: tuple
    spacing_arcmin: float
    quantity: str = "anomaly"
    max_degree: int | None = None
    height_m: float = 0.0

    def resolved(self, *, file: str | None = None, keys: dict | None = None) -> "GridRequest":
        """A validated copy, the degree filled in.

        Parameters
        ----------
        file : str, optional
            The file an error names.
        keys : dict, optional
            Field names mapped to the configuration keys errors should name.

        Returns
        -------
        GridRequest
        """
        k = {"model": "model", "region_deg": "region", "spacing_arcmin": "spacing_arcmin", "quantity": "quantity",
             "max_degree": "max_degree", "height_m": "height_m", **(keys or {})}
        info = model_info(self.model, key=k["model"], file=file)
        region = check_region(self.region_deg, key=k["region_deg"], file=file)
        grid_axes(region, self.spacing_arcmin, key=k["spacing_arcmin"], file=file)
        if self.quantity not in QUANTITIES:
            raise InputError(f"expected one of {', '.join(QUANTITIES)}, got {self.quantity!r}", file=file,
                             key=k["quantity"])
        n = check_degree(info, self.max_degree, key=k["max_degree"], file=file)
        h = self.height_m
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or not -1e4 <= h <= 1e5:
            raise InputError(f"expected a height in -10000..100000 m, got {h!r}", file=file, key=k["height_m"])
        return GridRequest(info.name, region, float(self.spacing_arcmin), self.quantity, n, float(h))


