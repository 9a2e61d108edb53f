"""Stochastic error processes of §2 of the seed paper, sampled on a uniform time grid.

Every sampler takes a `numpy.random.Generator` and returns a float64 array of `n` samples at step `dt_s`. Every
sampler is prefix-consistent: the first k samples of a draw of n > k from a generator in a given state equal a draw
of k from the same state (sample k uses only the generator's first draws, in time order), so a shorter mission is
the start of a longer one when each process has its own generator (docs/conventions.md, "Random streams").
The discretizations are exact (their statistics do not depend on the step):

- random constant:           x_k = x_0,                x_0 ~ N(0, sigma^2)
- Wiener (random walk):      x_{k+1} = x_k + q sqrt(dt) w_k        (q: rate, units per sqrt(s))
- first-order Gauss-Markov:  x' = -x/tau + sigma sqrt(2/tau) xi(t)  (the paper's delta^m with mu = 1/tau), sampled as
                             x_{k+1} = a x_k + sigma sqrt(1 - a^2) w_k, a = exp(-dt/tau), x_0 ~ N(0, sigma^2)
- white noise:               x_k ~ N(0, sigma^2) (sigma at the sampling step)
"""

from __future__ import annotations

import numpy as np


def random_constant(sigma: float, rng: np.random.Generator) -> float:
    """One draw of a random constant (a bias fixed for the whole mission).

    Parameters
    ----------
    sigma : float
        1-sigma of the constant, in the unit of the result; 0 (or less) gives exactly 0 and draws nothing.
    rng : numpy.random.Generator
        The process's own stream.

    Returns
    -------
    float
        The constant, in the unit of `sigma`.
    """
    return float(sigma * rng.standard_normal()) if sigma > 0.0 else 0.0


def wiener(rate: float, dt_s: float, n: int, rng: np.random.Generator, x0: float = 0.0) -> np.ndarray:
    """Wiener process (random walk) with exact discretization: x_{k+1} = x_k + rate sqrt(dt) w_k.

    Parameters
    ----------
    rate : float
        Diffusion, in units of the result per sqrt(s); 0 (or less) gives the constant x0.
    dt_s : float
        Sampling step, s.
    n : int
        Number of samples.
    rng : numpy.random.Generator
        The process's own stream.
    x0 : float, optional
        Value of the first sample.

    Returns
    -------
    ndarray, shape (n,)
        The samples, x[0] = x0.
    """
    if rate <= 0.0:
        return np.full(n, x0)
    steps = rate * np.sqrt(dt_s) * rng.standard_normal(n)
    steps[0] = 0.0
    return x0 + np.cumsum(steps)


def gauss_markov(sigma: float, tau_s: float, dt_s: float, n: int, rng: np.random.Generator,
                 x0: float | None = None) -> np.ndarray:
    """Stationary first-order Gauss-Markov process with exact discretization.

    x_{k+1} = a x_k + sigma sqrt(1 - a^2) w_k with a = exp(-dt / tau); prefix-consistent (the first draw is the initial
    state).

    Parameters
    ----------
    sigma : float
        Stationary 1-sigma, in the unit of the result; 0 (or less) gives zeros.
    tau_s : float
        Correlation time, s.
    dt_s : float
        Step between samples, s.
    n : int
        Sample count.
    rng : numpy.random.Generator
        The process's own random stream.
    x0 : float, optional
        Initial value; by default a draw from the stationary N(0, sigma^2), so the process is stationary from t = 0.

    Returns
    -------
    ndarray, shape (n,)
        The samples.
    """
    if sigma <= 0.0:
        return np.zeros(n)
    a = np.exp(-dt_s / tau_s)
    z = rng.standard_normal(n)
    u = sigma * np.sqrt(1.0 - a * a) * z
    u[0] = sigma * z[0] if x0 is None else x0  # the first draw is the initial state: prefix-consistent
    from rapins_grav.ins.recursive_filters import ar1

    return ar1(u, a)


def white(sigma: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """White Gaussian noise, sigma at the sampling step.

    Parameters
    ----------
    sigma : float
        1-sigma of each sample, in the unit of the result; 0 (or less) gives zeros.
    n : int
        Number of samples.
    rng : numpy.random.Generator
        The process's own stream.

    Returns
    -------
    ndarray, shape (n,)
        The samples.
    """
    return sigma * rng.standard_normal(n) if sigma > 0.0 else np.zeros(n)


def sinusoid(amplitude: float, period_s: float, time_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A sinusoid of random phase, e.g. the 12.42 h M2 tidal current.

    Parameters
    ----------
    amplitude : float
        Amplitude, in the unit of the result; 0 (or less) gives zeros.
    period_s : float
        Period, s.
    time_s : ndarray
        Sample times, s.
    rng : numpy.random.Generator
        The process's own stream (one uniform draw: the phase).

    Returns
    -------
    ndarray
        amplitude sin(2 pi t / period + phase), shaped like `time_s`.
    """
    if amplitude <= 0.0:
        return np.zeros_like(time_s)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    return amplitude * np.sin(2.0 * np.pi * time_s / period_s + phase)
