"""Area presets: the region, the truth-grid spacing, the seed and the kind of synthetic gravity field.

An area file is TOML with these top-level keys (units in the key names):

    name            = "philippine_sea_rough"   # optional, defaults to the file stem
    description     = "..."                     # optional, free text
    lat_min_deg     = 28.6                      # geodetic latitude bounds of the truth grid, degrees
    lat_max_deg     = 31.4
    lon_min_deg     = 133.4                     # longitude bounds, degrees (east positive; may exceed 180)
    lon_max_deg     = 136.6
    truth_spacing_m = 250.0                     # optional, default 250 m; keep it <= 1/4 of the finest map cell
    seed            = 1                         # integer >= 0: the field is a deterministic function of it

    [field]
    kind = "spectral" | "geological"
    ...                                         # parameters of the kind, see below

Spectral fields (`kind = "spectral"`), a stationary Gaussian random field of the gravity anomaly:

    model = "markov2"  (default): sigma_mgal, correlation_length_km
        covariance C(r) = sigma^2 (1 + r/L) exp(-r/L) (second-order Markov, Jordan 1972 / Moritz), where
        `correlation_length_km` is the *half-value distance* r_half: C(r_half) = sigma^2 / 2, so
        L = r_half / 1.678347 (the root of (1 + x) e^-x = 1/2).
    model = "power_law": sigma_mgal, spectral_slope, rolloff_length_km
        PSD(k) proportional to (1 + (k L_r)^2)^(-spectral_slope/2), a power law k^-slope above 1/L_r, flat below;
        slope > 2 for finite variance; scaled to sigma_mgal.
    transition_km = 50 (default) and [[field.zones]]: zones along longitude, each an override of the parameters
        above (and of `model`); every zone but the last gives `lon_max_deg`, its eastern boundary. Neighbouring
        zones blend with a raised-cosine weight over `transition_km` centred on the boundary, so the field (one
        white-noise realization shaped by each zone's spectrum) changes its roughness smoothly.

Geological fields (`kind = "geological"`): a synthetic sea floor at `mean_depth_m` (default 5000) made of fractal
roughness (`roughness_rms_m`, `roughness_slope`, `roughness_rolloff_km`: the power-law PSD above, for the height),
seamounts and an optional ridge; the anomaly at the sea surface is that of the density contrast
`crust_density_kg_m3 - water_density_kg_m3` (defaults 2800 - 1030) of the topography relative to the mean depth
(Parker 1973, `parker_terms` terms, default 4).

    [[field.seamounts]]  lat_deg, lon_deg, height_m, radius_km, shape = "gaussian" | "cone"
    [field.chain]        from_lat_deg, from_lon_deg, to_lat_deg, to_lon_deg, count, height_min_m, height_max_m,
                         radius_min_km, radius_max_km, jitter_km (0), shape ("gaussian"): `count` seamounts evenly
                         along the segment, heights/radii/offsets drawn from the area seed
    [field.ridge]        from_lat_deg, from_lon_deg, to_lat_deg, to_lon_deg, height_m, width_km

Seamount shapes: "gaussian" h(r) = H exp(-(r/R)^2) (R: the 1/e radius); "cone" h(r) = H max(0, 1 - r/R) (R: base
radius). Ridge cross-section h(d) = H exp(-(d/W)^2), d the distance to the segment.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import radii
from rapins_grav.units import DEG, EARTH_KM, MGAL_LIMIT

def _maps_dir() -> Path:
    """The area presets: maps/ of the source tree (editable install), else the copy a wheel installs under
    <prefix>/share/rapins-grav/maps (pyproject [tool.setuptools.data-files]), so Dask workers find them too."""
    import sys

    repo = Path(__file__).resolve().parents[2] / "maps"
    installed = Path(sys.prefix) / "share" / "rapins-grav" / "maps"
    return repo if repo.is_dir() or not installed.is_dir() else installed


MAPS_DIR = _maps_dir()
DEFAULT_TRUTH_SPACING_M = 250.0
MAX_TRUTH_POINTS = 60_000_000        # about 0.5 GB per float64 variable on the padded grid: refuse beyond
HALF_VALUE_X_MARKOV2 = 1.6783469900166608   # root of (1 + x) exp(-x) = 1/2


@dataclass(frozen=True)
class AreaSpec:
    """A validated area preset (`maps/*.toml`).

    Attributes
    ----------
    name : str
        The area's name.
    source : str
        The file it was read from.
    lat_min_deg, lat_max_deg, lon_min_deg, lon_max_deg : float
        The box, degrees (as in the file).
    truth_spacing_m : float
        Spacing of the truth grid, m.
    seed : int
        Seed of the synthetic field.
    field : dict
        The validated `[field]` table with every default filled in (plain dicts, lists, floats, ints, str).
    """

    name: str
    source: str
    lat_min_deg: float
    lat_max_deg: float
    lon_min_deg: float
    lon_max_deg: float
    truth_spacing_m: float
    seed: int
    field: dict


# ---------------------------------------------------------------------------------------------------------------
# small typed getters: each raises InputError(file, key) with one sentence


class _Table:
    """A TOML table being validated: tracks which keys were read so unknown keys can be reported."""

    def __init__(self, data, source: str, prefix: str):
        self.source = source
        self.prefix = prefix
        if not isinstance(data, dict):
            raise InputError(f"expected a table, got {type(data).__name__}.", file=source, key=prefix or None)
        self.data = data
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        """The dotted name of key `k` in this table (``prefix.k``, or `k` at the top level), as error
        messages give it."""
        return f"{self.prefix}.{k}" if self.prefix else k

    def err(self, k: str, msg: str) -> InputError:
        """An InputError naming the file and the dotted key of `k`, with the one sentence `msg` (returned,
        for the caller to raise)."""
        return InputError(msg, file=self.source, key=self.key(k))

    def has(self, k: str) -> bool:
        """Whether key `k` is present; unlike the getters it does not mark the key as read (`finish` still
        reports it if nothing reads it)."""
        return k in self.data

    def raw(self, k: str, default=None):
        """The value of key `k` as TOML gave it, of any type and unchecked (or `default` when absent),
        marked as read."""
        self.used.add(k)
        return self.data.get(k, default)

    def float(self, k: str, default=None, *, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
        """The finite number at key `k` in the key's own unit, or `default` when absent (None: required); refused
        below `lo` / above `hi` (`lo_open` / `hi_open` exclude the bound itself)."""
        self.used.add(k)
        if k not in self.data:
            if default is None:
                raise self.err(k, "is required (a number).")
            return float(default)
        v = self.data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(k, f"expected a number, got {v!r}.")
        v = float(v)
        if not math.isfinite(v):
            raise self.err(k, f"expected a finite number, got {v!r}.")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.err(k, f"expected a value {'>' if lo_open else '>='} {lo:g}, got {v:g}.")
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise self.err(k, f"expected a value {'<' if hi_open else '<='} {hi:g}, got {v:g}.")
        return v

    def int(self, k: str, default=None, *, lo=None, hi=None) -> int:
        """The integer at key `k` (a bool is refused), or `default` when absent (None: required); refused outside
        [`lo`, `hi`]."""
        self.used.add(k)
        if k not in self.data:
            if default is None:
                raise self.err(k, "is required (an integer).")
            return int(default)
        v = self.data[k]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(k, f"expected an integer, got {v!r}.")
        if lo is not None and v < lo:
            raise self.err(k, f"expected an integer >= {lo}, got {v}.")
        if hi is not None and v > hi:
            raise self.err(k, f"expected an integer <= {hi}, got {v}.")
        return v

    def str(self, k: str, default=None, *, choices=None) -> str:
        """The string at key `k`, or `default` when absent (None: required); refused if not one of `choices`
        (when given)."""
        self.used.add(k)
        if k not in self.data:
            if default is None:
                raise self.err(k, "is required (a string).")
            return default
        v = self.data[k]
        if not isinstance(v, str):
            raise self.err(k, f"expected a string, got {v!r}.")
        if choices is not None and v not in choices:
            raise self.err(k, f"expected one of {', '.join(repr(c) for c in choices)}, got {v!r}.")
        return v

    def table(self, k: str) -> "_Table":
        """The sub-table at key `k` (which must exist) as a `_Table` whose keys are named
        `<this key>.<k>.<key>`; InputError if it is not a table."""
        self.used.add(k)
        return _Table(self.data[k], self.source, self.key(k))

    def tables(self, k: str) -> list["_Table"]:
        """The non-empty array of tables at key `k` (which must exist), each a `_Table` whose keys are
        named `<k>[i].<key>`; InputError otherwise."""
        self.used.add(k)
        v = self.data[k]
        if not isinstance(v, list) or not v:
            raise self.err(k, "expected a non-empty array of tables.")
        return [_Table(item, self.source, f"{self.key(k)}[{i}]") for i, item in enumerate(v)]

    def finish(self) -> None:
        """Reject keys that were never read (typos, keys of another kind)."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.err(unknown[0], "is not a known key here"
                           + (f" (allowed: {', '.join(sorted(self.used))})." if self.used else "."))


# ---------------------------------------------------------------------------------------------------------------
# the [field] table

_SPECTRAL_PARAMS = {
    "markov2": ("sigma_mgal", "correlation_length_km"),
    "power_law": ("sigma_mgal", "spectral_slope", "rolloff_length_km"),
}


def _spectral_params(t: _Table, base: dict | None) -> dict:
    """Validate one set of spectral parameters; keys missing in a zone are inherited from `base`."""
    base = base or {}
    model = t.str("model", base.get("model", "markov2"), choices=tuple(_SPECTRAL_PARAMS))
    out = {"model": model}
    for k in _SPECTRAL_PARAMS[model]:
        if k in ("correlation_length_km", "rolloff_length_km"):
            out[k] = t.float(k, base.get(k), lo=0.0, lo_open=True, hi=EARTH_KM)
        elif k == "spectral_slope":
            out[k] = t.float(k, base.get(k), lo=2.0, lo_open=True, hi=12.0)
        else:
            out[k] = t.float(k, base.get(k), lo=0.0, hi=MGAL_LIMIT)
    return out


def _validate_spectral(t: _Table, lon_min: float, lon_max: float, lat0: float) -> dict:
    has_zones = t.has("zones")
    if has_zones:
        # base parameters are optional defaults for the zones; validate what is there
        base = {}
        model = t.str("model", "markov2", choices=tuple(_SPECTRAL_PARAMS))
        base["model"] = model
        for k in _SPECTRAL_PARAMS[model]:
            if t.has(k):
                lo_open = k != "sigma_mgal"
                lo = 2.0 if k == "spectral_slope" else 0.0
                hi = 12.0 if k == "spectral_slope" else MGAL_LIMIT if k == "sigma_mgal" else EARTH_KM
                base[k] = t.float(k, lo=lo, lo_open=lo_open, hi=hi)
        transition_km = t.float("transition_km", 50.0, lo=0.0, lo_open=True)
        zones = []
        prev = -math.inf
        zt = t.tables("zones")
        for i, z in enumerate(zt):
            p = _spectral_params(z, base)
            if i < len(zt) - 1:
                b = z.float("lon_max_deg")
                if b <= prev:
                    raise z.err("lon_max_deg", f"zone boundaries must increase eastward, got {b:g} after {prev:g}.")
                if not lon_min < b < lon_max:
                    raise z.err("lon_max_deg", f"expected a boundary inside the area ({lon_min:g}..{lon_max:g}), "
                                f"got {b:g}.")
                width_deg = transition_km * 1e3 / (6.3781e6 * math.cos(math.radians(lat0))) * 180 / math.pi
                if b - prev < width_deg:
                    raise z.err("lon_max_deg", f"zones must be wider than transition_km = {transition_km:g} km.")
                p["lon_max_deg"] = b
                prev = b
            elif z.has("lon_max_deg"):
                raise z.err("lon_max_deg", "the last zone extends to the eastern edge and takes no lon_max_deg.")
            z.finish()
            zones.append(p)
        return {"kind": "spectral", **base, "transition_km": transition_km, "zones": zones}
    return {"kind": "spectral", **_spectral_params(t, None)}


def _latlon(t: _Table, prefix: str = "") -> tuple[float, float]:
    return (t.float(prefix + "lat_deg", lo=-89.0, hi=89.0), t.float(prefix + "lon_deg", lo=-180.0, hi=360.0))


def _validate_geological(t: _Table) -> dict:
    out = {"kind": "geological"}
    out["mean_depth_m"] = depth = t.float("mean_depth_m", 5000.0, lo=500.0, hi=11000.0)
    out["crust_density_kg_m3"] = t.float("crust_density_kg_m3", 2800.0, lo=1500.0, hi=3500.0)
    out["water_density_kg_m3"] = t.float("water_density_kg_m3", 1030.0, lo=1000.0, hi=1100.0)
    out["roughness_rms_m"] = t.float("roughness_rms_m", 100.0, lo=0.0, hi=0.2 * depth)
    out["roughness_slope"] = t.float("roughness_slope", 4.0, lo=2.0, lo_open=True, hi=12.0)
    out["roughness_rolloff_km"] = t.float("roughness_rolloff_km", 10.0, lo=0.0, lo_open=True)
    out["parker_terms"] = t.int("parker_terms", 4, lo=1, hi=12)
    max_h = depth - 500.0    # summits stay >= 500 m below the sea surface (the series converges for h < depth)

    def height(tt: _Table, k: str) -> float:
        return tt.float(k, lo=0.0, lo_open=True, hi=max_h)

    seamounts = []
    if t.has("seamounts"):
        for s in t.tables("seamounts"):
            lat, lon = _latlon(s)
            seamounts.append({"lat_deg": lat, "lon_deg": lon, "height_m": height(s, "height_m"),
                              "radius_km": s.float("radius_km", lo=0.0, lo_open=True),
                              "shape": s.str("shape", "gaussian", choices=("gaussian", "cone"))})
            s.finish()
    out["seamounts"] = seamounts
    if t.has("chain"):
        c = t.table("chain")
        f_lat, f_lon = _latlon(c, "from_")
        t_lat, t_lon = _latlon(c, "to_")
        ch = {"from_lat_deg": f_lat, "from_lon_deg": f_lon, "to_lat_deg": t_lat, "to_lon_deg": t_lon,
              "count": c.int("count", lo=1, hi=500),
              "height_min_m": height(c, "height_min_m"), "height_max_m": height(c, "height_max_m"),
              "radius_min_km": c.float("radius_min_km", lo=0.0, lo_open=True),
              "radius_max_km": c.float("radius_max_km", lo=0.0, lo_open=True),
              "jitter_km": c.float("jitter_km", 0.0, lo=0.0),
              "shape": c.str("shape", "gaussian", choices=("gaussian", "cone"))}
        if ch["height_max_m"] < ch["height_min_m"]:
            raise c.err("height_max_m", "must be >= height_min_m.")
        if ch["radius_max_km"] < ch["radius_min_km"]:
            raise c.err("radius_max_km", "must be >= radius_min_km.")
        c.finish()
        out["chain"] = ch
    if t.has("ridge"):
        r = t.table("ridge")
        f_lat, f_lon = _latlon(r, "from_")
        t_lat, t_lon = _latlon(r, "to_")
        out["ridge"] = {"from_lat_deg": f_lat, "from_lon_deg": f_lon, "to_lat_deg": t_lat, "to_lon_deg": t_lon,
                        "height_m": height(r, "height_m"), "width_km": r.float("width_km", lo=0.0, lo_open=True)}
        r.finish()
    return out


# ---------------------------------------------------------------------------------------------------------------


def area_from_dict(data: dict, source: str = "<dict>", default_name: str = "area") -> AreaSpec:
    """Validate a parsed area table (as read from a `maps/*.toml` file) into an AreaSpec.

    Parameters
    ----------
    data : dict
        The parsed TOML table (region in degrees, truth spacing in m, seed, the `[field]` table).
    source : str, optional
        File named in an error message.
    default_name : str, optional
        The area's name when the table gives none.

    Returns
    -------
    AreaSpec
        The validated area.

    Raises
    ------
    InputError
        One sentence naming `source` and the bad key.
    """
    t = _Table(data, source, "")
    name = t.str("name", default_name)
    t.str("description", "")
    lat_min = t.float("lat_min_deg", lo=-89.0, hi=89.0)
    lat_max = t.float("lat_max_deg", lo=-89.0, hi=89.0)
    if lat_max <= lat_min:
        raise t.err("lat_max_deg", f"expected lat_max_deg > lat_min_deg = {lat_min:g}, got {lat_max:g}.")
    lon_min = t.float("lon_min_deg", lo=-180.0, hi=360.0)
    lon_max = t.float("lon_max_deg", lo=-180.0, hi=360.0)
    if lon_max <= lon_min:
        raise t.err("lon_max_deg", f"expected lon_max_deg > lon_min_deg = {lon_min:g}, got {lon_max:g}.")
    if lon_max - lon_min > 60.0 or lat_max - lat_min > 60.0:
        raise t.err("lon_max_deg" if lon_max - lon_min > 60.0 else "lat_max_deg",
                    "the planar field model needs an area no larger than 60 degrees on a side.")
    spacing = t.float("truth_spacing_m", DEFAULT_TRUTH_SPACING_M, lo=1.0, hi=20000.0)
    seed = t.int("seed", lo=0)
    lat0 = 0.5 * (lat_min + lat_max)
    # grid size check (rough: spherical radius) so a typo cannot ask for terabytes
    ny = (lat_max - lat_min) * math.pi / 180 * 6.36e6 / spacing
    nx = (lon_max - lon_min) * math.pi / 180 * 6.38e6 * math.cos(math.radians(lat0)) / spacing
    if nx * ny > MAX_TRUTH_POINTS:
        raise t.err("truth_spacing_m", f"the truth grid would have {nx * ny:.3g} points (limit "
                    f"{MAX_TRUTH_POINTS:.0e}); use a coarser spacing or a smaller area.")
    if nx < 8 or ny < 8:
        raise t.err("truth_spacing_m", f"the truth grid would have fewer than 8 points on a side "
                    f"({nx:.1f} x {ny:.1f}); use a finer spacing or a larger area.")
    if not t.has("field"):
        raise t.err("field", "is required (a [field] table with kind = \"spectral\" or \"geological\").")
    ft = t.table("field")
    kind = ft.str("kind", choices=("spectral", "geological"))
    field = _validate_spectral(ft, lon_min, lon_max, lat0) if kind == "spectral" else _validate_geological(ft)
    ft.finish()
    t.finish()
    return AreaSpec(name=name, source=source, lat_min_deg=lat_min, lat_max_deg=lat_max, lon_min_deg=lon_min,
                    lon_max_deg=lon_max, truth_spacing_m=spacing, seed=seed, field=field)


def resolve_area_path(name_or_path: str) -> Path:
    """The file of an area: a preset name ("abyssal_plain") is `maps/abyssal_plain.toml` of the repository; anything
    with a suffix or a folder is taken as a path.

    Parameters
    ----------
    name_or_path : str
        Preset name or path.

    Returns
    -------
    pathlib.Path
        The area file (not checked to exist).
    """
    p = Path(name_or_path)
    if p.suffix or len(p.parts) > 1:
        return p
    return MAPS_DIR / f"{name_or_path}.toml"


def load_area(name_or_path: str) -> AreaSpec:
    """Load and validate an area preset by name (from maps/) or from a TOML path.

    Parameters
    ----------
    name_or_path : str
        Preset name or path (see `resolve_area_path`).

    Returns
    -------
    AreaSpec
        The area, validated by `area_from_dict`.

    Raises
    ------
    InputError
        A missing, unreadable or invalid file, or a bad key (one sentence naming the file and the key).
    """
    path = resolve_area_path(str(name_or_path))
    if not path.is_file():
        presets = sorted(q.stem for q in MAPS_DIR.glob("*.toml")) if MAPS_DIR.is_dir() else []
        raise InputError(f"no such area file (presets: {', '.join(presets) or 'none'}).", file=str(path))
    from rapins_grav.files import read_text

    try:
        data = tomllib.loads(read_text(path, "area TOML file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc}).", file=str(path)) from None
    return area_from_dict(data, source=str(path), default_name=path.stem)

# the truth grid of an area (gravity.field synthesizes the field on it; the scenario check needs only its axes)


def truth_grid(area: AreaSpec, spacing_m: float):
    """The planar truth grid of an area at a given spacing, covering its box.

    Parameters
    ----------
    area : AreaSpec
        The area (its box in degrees).
    spacing_m : float
        Node spacing, m, equal north and east at the box's central latitude.

    Returns
    -------
    lat, lon : ndarray
        Node latitudes and longitudes, degrees, ascending (the last row and column may overshoot the box by less
        than one spacing).
    lat0 : float
        Central latitude of the box, rad.
    my, mx : float
        Metres per radian of latitude (R_M) and of longitude (R_N cos lat0) at lat0.
    """
    lat0 = 0.5 * (area.lat_min_deg + area.lat_max_deg) * DEG
    r_m, r_n = radii(lat0)
    my, mx = float(r_m), float(r_n * math.cos(lat0))
    dlat, dlon = spacing_m / my / DEG, spacing_m / mx / DEG
    # enough points to cover the box (the last row/column may overshoot the max by < one spacing)
    ny = int(math.ceil((area.lat_max_deg - area.lat_min_deg) / dlat - 1e-9)) + 1
    nx = int(math.ceil((area.lon_max_deg - area.lon_min_deg) / dlon - 1e-9)) + 1
    lat = area.lat_min_deg + dlat * np.arange(ny)
    lon = area.lon_min_deg + dlon * np.arange(nx)
    return lat, lon, lat0, my, mx


def truth_axes(area: AreaSpec) -> tuple[np.ndarray, np.ndarray]:
    """The axes of `gravity.field.synthesize_truth(area)` at the area's own spacing, without the field.

    Parameters
    ----------
    area : AreaSpec
        The area.

    Returns
    -------
    lat, lon : ndarray
        Node latitudes and longitudes, degrees, ascending.
    """
    lat, lon = truth_grid(area, float(area.truth_spacing_m))[:2]
    return lat, lon
