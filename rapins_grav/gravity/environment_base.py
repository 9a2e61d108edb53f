"""What the two kinds of gravity environment share: the environment of a run as a value (GravityEnvironment) and
the corridor around a track that a real field's truth, residual and map product cover."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

    from rapins_grav.gravity.interp import MapSampler

MAP_CROP_NODES = 4_000_000      # real grids larger than this are cut to the track's region (+ MAP_CROP_MARGIN_DEG)
MAP_CROP_MARGIN_DEG = 3.0
PRODUCT_TRUTH_MAX_SPACING_M = 1000.0   # the truth grid a real field's product is made from: at most 1 km and a
                                       # quarter of the product's spacing (the residual's own grids are 250 m-1 km)
PRODUCT_SHARED_ARCMIN = 5.0            # products up to this spacing share one corridor (the same residual draw)
PRODUCT_DRIFT_KM = 25.0                # how far the navigator's track may stray beyond the true track's box and
                                       # still read the product: twice the largest INS-alone error of the 24 h
                                       # real-field missions (12.4 km, docs/integrity.md), and small enough that
                                       # the shipped transit (49 km inside its model region) takes products to 5'


@dataclass(frozen=True)
class GravityEnvironment:
    """The truth the vehicle moves through and the map the navigator carries.

    Attributes
    ----------
    truth_dg : MapSampler or SumSampler
        The true anomaly, mGal (a real grid plus its residual: a SumSampler).
    truth_xi, truth_eta : sampler or None
        The true deflections of the vertical, arcsec (None: the INS is not forced by deflections).
    map : xarray.Dataset
        The navigator's map (dg, mGal) and its attributes.
    map_sampler : MapSampler
        The map's bicubic sampler.
    map_sigma_mgal : float
        The total 1-sigma of map - truth at a point (map error, interpolation, omission), mGal.
    description : str
        What the field and the map are, in words.
    residual : gravity.residual.ResidualStats or None
        The statistics of a real grid's residual.
    source : dict
        What the field is made of (summary.json).
    """

    truth_dg: object                 # MapSampler, or SumSampler (a real grid + its residual)
    truth_xi: object | None
    truth_eta: object | None
    map: xr.Dataset
    map_sampler: MapSampler
    map_sigma_mgal: float       # total 1-sigma of map - truth at a point: map error, interpolation, omission
    description: str
    residual: object = None      # gravity.residual.ResidualStats of a real grid's residual, or None
    source: dict = None          # what the field is made of (summary.json)


def product_margin_km(resolution_arcmin: float) -> float:
    """The corridor margin of the truth a real field's map product is made from.

    PRODUCT_DRIFT_KM for the navigator's drift, plus the product's filter margin (4 sigma of the anti-alias kernel and
    the 2-node bicubic stencil of the truth grid), plus one product spacing (the nodes sit at multiples of it), plus
    1 km for rounding. Products up to PRODUCT_SHARED_ARCMIN use that spacing's margin, so that they see the same
    residual realization at a given seed.

    Parameters
    ----------
    resolution_arcmin : float
        The product's node spacing, arcmin.

    Returns
    -------
    float
        The margin beyond the track's bounding box, km.
    """
    from rapins_grav.gravity.maps import FILTER_TRUNCATE, SIGMA_PER_SPACING

    d_km = 1.852 * max(float(resolution_arcmin), PRODUCT_SHARED_ARCMIN)
    return PRODUCT_DRIFT_KM + d_km * (1.0 + FILTER_TRUNCATE * SIGMA_PER_SPACING) + \
        2.0 * PRODUCT_TRUTH_MAX_SPACING_M / 1e3 + 1.0


def product_box_deg(lat_deg, lon_deg, resolution_arcmin: float) -> tuple[float, float, float, float]:
    """The box of the truth a real field's product is made from.

    The bounding box of the track plus `product_margin_km`, as gravity.residual widens its corridor.

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        The track, degrees (longitudes are unwrapped).
    resolution_arcmin : float
        The product's node spacing, arcmin.

    Returns
    -------
    tuple of 4 floats
        (lat0, lat1, lon0, lon1), degrees.
    """
    from rapins_grav.ins.earth import radii

    lat = np.asarray(lat_deg, float).ravel()
    lon = np.unwrap(np.asarray(lon_deg, float).ravel(), period=360.0)
    lat0 = math.radians(0.5 * (lat.min() + lat.max()))
    r_m, r_n = radii(lat0)
    m_km = product_margin_km(resolution_arcmin)
    dlat = math.degrees(m_km * 1e3 / float(r_m))
    dlon = math.degrees(m_km * 1e3 / (float(r_n) * math.cos(lat0)))
    return lat.min() - dlat, lat.max() + dlat, lon.min() - dlon, lon.max() + dlon
