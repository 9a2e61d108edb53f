"""Fault injection (a research feature): blunders in the navigation map and outliers in the gravimeter readings.

The truth stays clean; only what the navigator carries (the map) or reads (the processed gravimeter output) is
corrupted, from the run's own random streams ("map_faults", "gravimeter_faults"), so a faulty run and its clean twin share every other draw.

- map blunders: a fraction `map_blunder_fraction` of the map's nodes, each off by +-`map_blunder_mgal` (random
  sign), as a bad survey line crossing or a gridding error would leave them;
- gravimeter outliers: a fraction `gravimeter_outlier_fraction` of the processed readings (the fusion's input) off
  by +-`gravimeter_outlier_mgal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FaultConfig:
    """The `[faults]` table.

    Attributes
    ----------
    map_blunder_fraction : float
        Fraction of the map's finite nodes off by a blunder (0..1).
    map_blunder_mgal : float
        Size of a blunder, mGal (random sign).
    gravimeter_outlier_fraction : float
        Fraction of the processed readings off by an outlier (0..1).
    gravimeter_outlier_mgal : float
        Size of an outlier, mGal (random sign).
    """

    map_blunder_fraction: float = 0.0
    map_blunder_mgal: float = 20.0
    gravimeter_outlier_fraction: float = 0.0
    gravimeter_outlier_mgal: float = 20.0

    @property
    def any(self) -> bool:
        """Whether any fault is injected (a fraction above zero)."""
        return self.map_blunder_fraction > 0 or self.gravimeter_outlier_fraction > 0


def blunder_map(values: np.ndarray, fraction: float, mgal: float, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray]:
    """Map values with a random fraction of the finite nodes off by +-`mgal` (random sign).

    Parameters
    ----------
    values : ndarray
        Map values, mGal, any shape.
    fraction : float
        Probability of a finite node being a blunder, 0..1.
    mgal : float
        Size of a blunder, mGal.
    rng : numpy.random.Generator
        The run's `map_faults` stream.

    Returns
    -------
    corrupted : ndarray
        A corrupted copy, mGal.
    mask : ndarray of bool
        True at the blunder nodes.
    """
    hit = (rng.random(values.shape) < fraction) & np.isfinite(values)
    sign = np.where(rng.random(values.shape) < 0.5, -1.0, 1.0)
    return values + np.where(hit, sign * mgal, 0.0), hit


def outlier_readings(dg_mgal: np.ndarray, fraction: float, mgal: float, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Processed gravimeter readings with a random fraction of them off by +-`mgal` (random sign).

    Parameters
    ----------
    dg_mgal : ndarray, shape (M,)
        Processed readings, mGal.
    fraction : float
        Probability of a reading being an outlier, 0..1.
    mgal : float
        Size of an outlier, mGal.
    rng : numpy.random.Generator
        The run's `gravimeter_faults` stream (two draws per reading, in time order, so a prefix of the readings gets
        the same outliers).

    Returns
    -------
    corrupted : ndarray, shape (M,)
        A corrupted copy, mGal.
    mask : ndarray of bool, shape (M,)
        True at the outliers.
    """
    u = rng.random(dg_mgal.shape + (2,))  # two draws per reading, in time order: a prefix of the readings is the same
    hit = u[..., 0] < fraction
    sign = np.where(u[..., 1] < 0.5, -1.0, 1.0)
    return dg_mgal + np.where(hit, sign * mgal, 0.0), hit
