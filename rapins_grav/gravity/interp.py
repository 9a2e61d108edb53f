"""Fast bicubic interpolation of a gravity grid, with the analytic gradient of the same interpolant.

Scheme: bicubic convolution (Keys 1981, a = -1/2, i.e. tensor-product Catmull-Rom). It interpolates the nodes, is
C1 everywhere (value and first derivatives continuous across cell edges), has a 4 x 4 node stencil (so a NaN node
spoils only the 16 cells around it, unlike a B-spline prefilter that spreads it over the grid) and reproduces
polynomials up to degree 2 in each coordinate exactly (so x*y, x^2, x^2*y^2 are exact). Interpolation error is
O(h^3). At the grid edges one ghost node is added on each side by Keys' boundary rule f[-1] = 3 f[0] - 3 f[1] + f[2]
(quadratic extrapolation, keeps the quadratic exactness); coverage is therefore the whole grid extent.

Longitudes: the grid keeps the continuous range that `grids.read_grid` returns; a query longitude in any
convention is mapped to lon0 + ((lon - lon0) mod 360). A grid spanning the full 360 degrees is treated as periodic.

The kernel and the ghost nodes are in `gravity.bicubic` (numba, cached on disk, single-threaded, releases the GIL);
this module maps geodetic positions to node indices and the index-unit derivatives to gradients per metre;
`benchmark_interp` times it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.bicubic import EDGE_TOL, bicubic, bicubic_geo, bicubic_outer, pad
from rapins_grav.ins.earth import radii

class MapSample(NamedTuple):
    """What `MapSampler.sample` returns; a tuple, so `value, dn, de = sampler.sample(...)` unpacks it.

    Attributes
    ----------
    value : ndarray
        The interpolated value, in the grid's units (mGal).
    d_dnorth_per_m, d_deast_per_m : ndarray
        Its gradient, grid units per METRE north and east; the properties `d_dnorth_per_km`, `d_deast_per_km` give
        it per km (the unit of `map sample`'s CSV and of tables, docs/conventions.md).
    """

    value: np.ndarray
    d_dnorth_per_m: np.ndarray
    d_deast_per_m: np.ndarray


class FlaggedMapSample(NamedTuple):
    """`MapSample` plus validity: the return of `sample(..., outside="flag")`.

    Attributes
    ----------
    value : ndarray
        The interpolated value, grid units (mGal); NaN where not valid.
    d_dnorth_per_m, d_deast_per_m : ndarray
        Its gradient per metre north and east (NaN where not valid).
    valid : ndarray of bool
        False where the point is outside the grid or its stencil touches a NaN node.
    """

    value: np.ndarray
    d_dnorth_per_m: np.ndarray
    d_deast_per_m: np.ndarray
    valid: np.ndarray


def _per_km(name: str) -> property:
    return property(lambda self: getattr(self, name) * 1e3, doc=f"{name} in units per km")


for _cls in (MapSample, FlaggedMapSample):   # the gradient per km, one definition for both
    _cls.d_dnorth_per_km = _per_km("d_dnorth_per_m")
    _cls.d_deast_per_km = _per_km("d_deast_per_m")


@dataclass(frozen=True, eq=False)
class MapSampler:
    """Bicubic (Catmull-Rom) sampler of a regular latitude/longitude grid.

    Build it once with `from_dataarray`, then call `sample(lat_rad, lon_rad)` (radians) or `sample_deg(lat_deg,
    lon_deg)` (degrees).

    Attributes
    ----------
    name : str
        Name used in error messages (the file).
    lat0_deg, lon0_deg : float
        First (south-west) node, degrees.
    dlat_deg, dlon_deg : float
        Node spacing, degrees.
    nlat, nlon : int
        Node counts.
    periodic : bool
        The grid spans 360 degrees of longitude.
    units : str
        Units of the values (normally "mGal").
    grid : ndarray
        Node values padded by 2 ghost nodes on each side (internal).
    """

    name: str
    lat0_deg: float
    dlat_deg: float
    nlat: int
    lon0_deg: float
    dlon_deg: float
    nlon: int
    periodic: bool
    units: str
    grid: np.ndarray = field(repr=False)

    @classmethod
    def from_dataarray(cls, da: xr.DataArray, *, name: str = "map") -> "MapSampler":
        """Sampler of a regular latitude/longitude grid.

        Parameters
        ----------
        da : xarray.DataArray
            Node values with dims "lat" and "lon" (degrees, ascending, regularly spaced); its `units` attribute is kept
            (normally mGal).
        name : str, optional
            Name used in error messages (the file).

        Returns
        -------
        MapSampler
            The sampler (a grid spanning 360 degrees of longitude is periodic).

        Raises
        ------
        InputError
            When `da` is not such a grid.
        """
        if set(da.dims) != {"lat", "lon"}:
            raise InputError(f"grid has dims {tuple(da.dims)}, expected ('lat', 'lon')", file=name)
        da = da.transpose("lat", "lon")
        lat = np.asarray(da["lat"].values, dtype=float)
        lon = np.asarray(da["lon"].values, dtype=float)
        if lat.size < 3 or lon.size < 3:
            raise InputError(f"grid is {lat.size} x {lon.size} nodes; bicubic sampling needs at least 3 x 3",
                             file=name)
        for nm, c in (("lat", lat), ("lon", lon)):
            d = np.diff(c)
            if np.any(d <= 0):
                raise InputError(f"coordinate '{nm}' is not strictly ascending", file=name)
            step = (c[-1] - c[0]) / (c.size - 1)
            if np.max(np.abs(d - step)) > 1e-6 * step + 1e-9:
                raise InputError(f"coordinate '{nm}' is not regularly spaced (steps {d.min():.6g}..{d.max():.6g} "
                                 f"deg)", file=name)
        dlat = (lat[-1] - lat[0]) / (lat.size - 1)
        dlon = (lon[-1] - lon[0]) / (lon.size - 1)
        values = np.asarray(da.values, dtype=float)
        periodic = False
        span = dlon * lon.size
        if abs(span - 360.0 - dlon) < 1e-6 * 360.0:  # gridline global grid with the seam column twice: drop one
            values = values[:, :-1]
            lon = lon[:-1]
            periodic = True
        elif abs(span - 360.0) < 1e-6 * 360.0:
            periodic = True
        return cls(name=name, lat0_deg=float(lat[0]), dlat_deg=float(dlat), nlat=int(lat.size),
                   lon0_deg=float(lon[0]), dlon_deg=float(dlon), nlon=int(lon.size), periodic=periodic,
                   units=str(da.attrs.get("units", "mGal")), grid=pad(values, periodic))

    def to_dataarray(self) -> xr.DataArray:
        """The grid's node values, without the ghost nodes.

        Returns
        -------
        xarray.DataArray
            Values with dims ("lat", "lon") in degrees, in the sampler's units.
        """
        lat = self.lat0_deg + self.dlat_deg * np.arange(self.nlat)
        lon = self.lon0_deg + self.dlon_deg * np.arange(self.nlon)
        return xr.DataArray(self.grid[2:-2, 2:-2].copy(), dims=("lat", "lon"), coords={"lat": lat, "lon": lon},
                            attrs={"units": self.units}, name="dg")

    # --- extent -------------------------------------------------------------------------------------------------
    @property
    def lat_max_deg(self) -> float:
        """Latitude of the northernmost node row, degrees.
        """
        return self.lat0_deg + (self.nlat - 1) * self.dlat_deg

    @property
    def lon_max_deg(self) -> float:
        """Longitude of the easternmost node column, degrees (for a periodic grid, the first column plus 360).
        """
        return self.lon0_deg + (self.nlon - (0 if self.periodic else 1)) * self.dlon_deg

    def _indices(self, lat_rad, lon_rad):
        lat_rad = np.asarray(lat_rad, dtype=float)
        with np.errstate(invalid="ignore"):
            implausible = np.abs(lat_rad) > 0.5 * np.pi * (1 + 1e-12)
        if implausible.any():
            bad = float(lat_rad.ravel()[int(np.argmax(implausible.ravel()))])
            raise InputError(f"latitude {bad:.6g} is not a latitude in radians (|lat| > pi/2): sample() and covers() "
                             f"take radians; for degrees use sample_deg() or np.radians()", file=self.name)
        lat_deg = np.degrees(lat_rad)
        lon_deg = np.degrees(np.asarray(lon_rad, dtype=float))
        lat_deg, lon_deg = np.broadcast_arrays(lat_deg, lon_deg)
        shape = lat_deg.shape
        u = ((lat_deg - self.lat0_deg) / self.dlat_deg).ravel()
        tol = EDGE_TOL * self.dlon_deg
        lon_m = np.mod(lon_deg - self.lon0_deg + tol, 360.0) - tol
        v = (lon_m / self.dlon_deg).ravel()
        return shape, lat_deg, lon_deg, np.ascontiguousarray(u), np.ascontiguousarray(v)

    def _eval(self, u, v):
        n = u.size
        f = np.empty(n)
        fu = np.empty(n)
        fv = np.empty(n)
        ok = np.empty(n, dtype=np.bool_)
        bicubic(self.grid, u, v, self.nlat, self.nlon, self.periodic, f, fu, fv, ok)
        return f, fu, fv, ok

    def sample(self, lat_rad, lon_rad, *, outside: str = "raise", times_s=None):
        """Value and gradient of the interpolant at geodetic positions given in RADIANS (`sample_deg` takes degrees).

        A latitude beyond +-pi/2 (degrees passed for radians) is refused with a message naming the unit expected.

        Parameters
        ----------
        lat_rad, lon_rad : array_like
            Geodetic latitude and longitude, rad (broadcast together).
        outside : {"raise", "flag"}, optional
            "raise": a point outside the grid, or whose stencil touches a NaN node, raises InputError naming the first
            such position (and its time with `times_s`); "flag": NaN there, and a fourth output `valid`.
        times_s : array_like, optional
            Times of the points, s, for the error message.

        Returns
        -------
        MapSample or FlaggedMapSample
            value in the grid's units (mGal); d_dnorth_per_m, d_deast_per_m: its gradient in those units per metre north
            and east on the WGS84 ellipsoid (d/dlat / R_M, d/dlon / (R_N cos lat)); `.d_dnorth_per_km`,
            `.d_deast_per_km` per km; with outside="flag" also `valid` (bool).
        """
        if outside not in ("raise", "flag"):
            raise ValueError(f"outside must be 'raise' or 'flag', not {outside!r}")
        lat_rad = np.asarray(lat_rad, dtype=float)
        lon_rad = np.asarray(lon_rad, dtype=float)
        shape = lat_rad.shape
        if lon_rad.shape != shape:
            lat_rad, lon_rad = np.broadcast_arrays(lat_rad, lon_rad)
            shape = lat_rad.shape
        lat = np.ascontiguousarray(lat_rad).ravel()
        lon = np.ascontiguousarray(lon_rad).ravel()
        n = lat.size
        f, fu, fv, lat_back = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        ok = np.empty(n, dtype=np.bool_)
        if bicubic_geo(self.grid, lat, lon, self.lat0_deg, self.dlat_deg, self.lon0_deg, self.dlon_deg, self.nlat,
                       self.nlon, self.periodic, f, fu, fv, ok, lat_back) >= 0:
            self._indices(lat_rad, lon_rad)             # raises the latitude's error
        if outside == "raise" and not ok.all():
            self._outside(int(np.argmin(ok)), lat_rad, lon_rad, times_s)
        r_m, r_n = radii(lat_back)
        dn = fu / (np.radians(self.dlat_deg) * r_m)
        de = fv / (np.radians(self.dlon_deg) * r_n * np.cos(lat_back))
        if outside == "flag":
            return FlaggedMapSample(f.reshape(shape), dn.reshape(shape), de.reshape(shape), ok.reshape(shape))
        return MapSample(f.reshape(shape), dn.reshape(shape), de.reshape(shape))

    def _outside(self, k: int, lat_rad, lon_rad, times_s):
        """Raise the InputError of point k (flat index) of `sample`: outside the grid or on a NaN node."""
        shape, lat_deg, lon_deg, u, v = self._indices(lat_rad, lon_rad)
        where = f"lat {lat_deg.ravel()[k]:.6f} deg, lon {lon_deg.ravel()[k]:.6f} deg"
        if times_s is not None:
            t = np.broadcast_to(np.asarray(times_s, dtype=float), shape).ravel()[k]
            where = f"t = {t:.3f} s, " + where
        inside = (-EDGE_TOL <= u[k] <= self.nlat - 1 + EDGE_TOL) and (
            -EDGE_TOL <= v[k] <= self.nlon - (0 if self.periodic else 1) + EDGE_TOL)
        why = "touches a NaN (no data) cell of" if inside else "is outside"
        raise InputError(
            f"position {where} {why} the map (lat {self.lat0_deg:.4f}..{self.lat_max_deg:.4f}, "
            f"lon {self.lon0_deg:.4f}..{self.lon_max_deg:.4f} deg)", file=self.name)

    def sample_outer(self, lat_rad, lon_rad):
        """The value alone (no gradient) at every pairing of lat_rad[a, m] with lon_rad[b, m]: the (A, B, M) points
        of a tensor-product set, e.g. M points shifted by a grid of north (A) and east (B) offsets. The values are
        those `sample` returns at the same points, to the last bit, at a fraction of its cost.

        Parameters
        ----------
        lat_rad : array_like, shape (A, M)
            Geodetic latitudes, rad.
        lon_rad : array_like, shape (B, M)
            Geodetic longitudes, rad.

        Returns
        -------
        value : ndarray, shape (A, B, M)
            The interpolated value, grid units (mGal); NaN where not valid.
        valid : ndarray of bool, shape (A, B, M)
            False where the point is outside the grid or its stencil touches a NaN node.
        """
        lat_rad, lon_rad = np.atleast_2d(lat_rad, lon_rad)
        if lat_rad.ndim != 2 or lon_rad.ndim != 2 or lat_rad.shape[1] != lon_rad.shape[1]:
            raise ValueError(f"sample_outer takes (A, M) latitudes and (B, M) longitudes, not {lat_rad.shape} and "
                             f"{lon_rad.shape}")
        _, _, _, u, _ = self._indices(lat_rad, np.zeros_like(lat_rad))
        _, _, _, _, v = self._indices(np.zeros_like(lon_rad), lon_rad)
        shape = (lat_rad.shape[0], lon_rad.shape[0], lat_rad.shape[1])
        f = np.empty(shape)
        ok = np.empty(shape, dtype=np.bool_)
        bicubic_outer(self.grid, u.reshape(lat_rad.shape), v.reshape(lon_rad.shape), self.nlat, self.nlon,
                      self.periodic, f, ok)
        return f, ok

    def sample_deg(self, lat_deg, lon_deg, *, outside: str = "raise", times_s=None):
        """`sample` at geodetic positions given in DEGREES.

        Parameters
        ----------
        lat_deg, lon_deg : array_like
            Geodetic latitude and longitude, degrees (broadcast together).
        outside : {"raise", "flag"}, optional
            As in `sample`.
        times_s : array_like, optional
            Times of the points, s, for the error message.

        Returns
        -------
        MapSample or FlaggedMapSample
            The same outputs as `sample`: value (mGal), gradient per metre north and east (`*_per_km` per km).
        """
        lat_deg = np.asarray(lat_deg, dtype=float)
        with np.errstate(invalid="ignore"):
            implausible = np.abs(lat_deg) > 90.0 * (1 + 1e-12)
        if implausible.any():
            bad = float(lat_deg.ravel()[int(np.argmax(implausible.ravel()))])
            raise InputError(f"latitude {bad:.6g} is not a latitude in degrees (|lat| > 90)", file=self.name)
        return self.sample(np.radians(lat_deg), np.radians(np.asarray(lon_deg, dtype=float)), outside=outside,
                           times_s=times_s)

    def covers(self, lat_rad, lon_rad) -> np.ndarray:
        """Where the interpolant is defined.

        Parameters
        ----------
        lat_rad, lon_rad : array_like
            Geodetic latitude and longitude, rad (broadcast together).

        Returns
        -------
        ndarray of bool
            True where the point is inside the grid and its bicubic stencil has no NaN node.
        """
        shape, _, _, u, v = self._indices(lat_rad, lon_rad)
        return self._eval(u, v)[3].reshape(shape)



@dataclass(frozen=True, eq=False)
class SumSampler:
    """The sum of samplers on different grids (e.g. a real grid plus a residual over the track's corridor).

    Values and gradients add; a point must be covered by every part (the first part that misses it raises).

    Attributes
    ----------
    parts : tuple
        The samplers (each with `sample` and `covers` as `MapSampler`'s).
    name : str
        Name used in error messages.
    """

    parts: tuple
    name: str = "sum"

    def sample(self, lat_rad, lon_rad, *, outside: str = "raise", times_s=None):
        """Value and gradient of the sum of the parts, as `MapSampler.sample`.

        Parameters
        ----------
        lat_rad, lon_rad : array_like
            Geodetic latitude and longitude, rad (broadcast together).
        outside : {"raise", "flag"}, optional
            "raise": a point a part does not cover raises InputError (the first such part's); "flag": NaN there and a
            `valid` output.
        times_s : array_like, optional
            Times of the points, s, named in the error message.

        Returns
        -------
        MapSample or FlaggedMapSample
            Value (mGal) and gradient (mGal per m north and east), summed over the parts.
        """
        outs = [p.sample(lat_rad, lon_rad, outside=outside, times_s=times_s) for p in self.parts]
        total = tuple(sum(o[i] for o in outs) for i in range(3))
        if outside == "flag":
            ok = outs[0][3]
            for o in outs[1:]:
                ok = ok & o[3]
            return FlaggedMapSample(*total, ok)
        return MapSample(*total)

    def sample_outer(self, lat_rad, lon_rad):
        """`MapSampler.sample_outer` of the sum (each part must have it): (A, M) latitudes and (B, M) longitudes,
        rad, paired as there; returns the parts' summed value (A, B, M), mGal, NaN where a part does not cover the
        point, and where every part covers it (bool)."""
        outs = [p.sample_outer(lat_rad, lon_rad) for p in self.parts]
        ok = outs[0][1]
        for o in outs[1:]:
            ok = ok & o[1]
        return sum(o[0] for o in outs), ok

    def covers(self, lat_rad, lon_rad) -> np.ndarray:
        """Where every part is defined.

        Parameters
        ----------
        lat_rad, lon_rad : array_like
            Geodetic latitude and longitude, rad.

        Returns
        -------
        ndarray of bool
            True where every part covers the point.
        """
        ok = self.parts[0].covers(lat_rad, lon_rad)
        for p in self.parts[1:]:
            ok = ok & p.covers(lat_rad, lon_rad)
        return ok


def warm() -> None:
    """Compile the bicubic kernels (or load them from numba's on-disk cache) with the argument types of
    `MapSampler.sample` and `MapSampler.sample_outer`, so that the first run after installation does not pay the
    compilation (the Makefile's install step runs it)."""
    lat = np.linspace(10.0, 10.1, 4)
    lon = np.linspace(125.0, 125.1, 4)
    da = xr.DataArray(np.zeros((4, 4)), dims=("lat", "lon"), coords={"lat": lat, "lon": lon})
    s = MapSampler.from_dataarray(da, name="warm-up")
    s.sample(np.radians([10.05]), np.radians([125.05]))
    s.sample_outer(np.radians([[10.05]]), np.radians([[125.05]]))


def benchmark_interp(n: int = 1_000_000, *, repeats: int = 3, seed: int = 0) -> float:
    """Best wall time of `MapSampler.sample` (value and both gradients) for random points on a 1' grid of 10 x 10 degrees
    (601 x 601 nodes); compilation is done before timing.

    Parameters
    ----------
    n : int, optional
        Number of points.
    repeats : int, optional
        Timed calls; the best is reported.
    seed : int, optional
        Seed of the points.

    Returns
    -------
    float
        Wall time, s.
    """
    rng = np.random.default_rng(seed)
    lat = np.linspace(10.0, 20.0, 601)
    lon = np.linspace(125.0, 135.0, 601)
    da = xr.DataArray(rng.normal(0.0, 30.0, (lat.size, lon.size)), dims=("lat", "lon"),
                      coords={"lat": lat, "lon": lon}, attrs={"units": "mGal"})
    s = MapSampler.from_dataarray(da, name="benchmark")
    qlat = np.radians(rng.uniform(10.0, 20.0, n))
    qlon = np.radians(rng.uniform(125.0, 135.0, n))
    s.sample(qlat[:10], qlon[:10])
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        s.sample(qlat, qlon)
        best = min(best, time.perf_counter() - t0)
    return best
