"""Recursive filters of the simulator as numba kernels: the first-order recursion of a Gauss-Markov process
(`ins.processes`) and the gravimeter's second-order sections (`gravity.gravimeter_filter`), each with the operations
of the scipy.signal function it replaces in their order, so the same bits, without importing scipy.signal (about a
second of a run's start-up; tests/test_recursive_filters.py compares them with scipy.signal)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def ar1(u, a):
    """The first-order recursion x_0 = u_0, x_k = a x_(k-1) + u_k, as scipy.signal.lfilter([1], [1, -a], u)
    computes it (its transposed direct form makes the state 0 u_(k-1) - (-a) x_(k-1) and adds 1 u_k: the same bits).

    Parameters
    ----------
    u : ndarray, shape (N,)
        The input, any unit.
    a : float
        The pole (dimensionless).

    Returns
    -------
    ndarray, shape (N,)
        x, in the unit of `u`.
    """
    x = np.empty_like(u)
    z = 0.0
    for k in range(u.size):
        x[k] = z + u[k]
        z = a * x[k]
    return x


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """The sections' steady-state initial conditions for a unit step, as `scipy.signal.sosfilt_zi` computes them.

    Parameters
    ----------
    sos : ndarray, shape (S, 6)
        Second-order sections with a0 = 1 (`filter_sos`).

    Returns
    -------
    ndarray, shape (S, 2)
        The initial state of each section, in the unit of the input (per unit of the first sample).
    """
    sos = np.asarray(sos, dtype=float)
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for k in range(sos.shape[0]):
        b, a = sos[k, :3], sos[k, 3:]
        if a[0] != 1.0:
            raise ValueError("sosfilt_zi: the sections must have a0 = 1")
        companion = np.zeros((2, 2))               # scipy.linalg.companion(a)
        companion[0, :] = -a[1:] / (1.0 * a[0:1])
        companion[1, 0] = 1
        zi[k, ...] = scale * np.linalg.solve(np.eye(2) - companion.T, b[1:] - a[1:] * b[0])
        scale *= np.sum(b) / np.sum(a)
    return zi


def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None) -> np.ndarray:
    """The cascade of second-order sections applied to a 1-D signal, as `scipy.signal.sosfilt` does (transposed
    direct form II, section by section per sample).

    Parameters
    ----------
    sos : ndarray, shape (S, 6)
        Second-order sections with a0 = 1.
    x : ndarray, shape (N,)
        The signal, any unit.
    zi : ndarray, shape (S, 2), optional
        The initial state (default zeros), in the unit of `x`.

    Returns
    -------
    ndarray, shape (N,)
        The filtered signal, in the unit of `x`.
    """
    sos = np.ascontiguousarray(sos, dtype=float)
    y = np.array(x, dtype=float, order="C")
    z = np.zeros((sos.shape[0], 2)) if zi is None else np.array(zi, dtype=float, order="C")
    _sosfilt(sos, y, z)
    return y


@njit(cache=True)
def _sosfilt(sos, x, zi):
    for n in range(x.size):
        x_cur = x[n]
        for s in range(sos.shape[0]):
            x_new = sos[s, 0] * x_cur + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        x[n] = x_cur


def warm() -> None:
    """Compile the kernels (or load them from numba's on-disk cache) with the argument types of a run (float64
    arrays, a Python float), so that the first run after installation does not pay the compilation (the Makefile's
    install step runs it)."""
    ar1(np.zeros(4), 0.5)
    sos = np.zeros((2, 6))
    sos[:, 0] = sos[:, 3] = 1.0
    sosfilt(sos, np.ones(4), sosfilt_zi(sos))
