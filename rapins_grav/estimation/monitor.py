"""Consistency monitor: a windowed normalized-innovation test with its chi-square threshold, and the adaptation rule.

Statistic. Innovations nu_j (measured minus predicted, whitened by sigma_j) and their variances S_j (whitened:
H P_pred H^T / sigma^2 + 1) come from a forward filter (`estimation.forward`). They are summed over blocks of
`block_s` (u_b = sum nu_j, v_b = sum S_j): the processed gravimeter noise is correlated over ~5 min while the model
treats it as white with an inflated variance, which is right for sums over many correlation times but not for a
single innovation, so the test works on block sums of about twice that time. Under the model each u_b ~ N(0, v_b)
and the blocks are independent, so over a window of W blocks T = sum u_b^2 / v_b ~ chi-square(W). The window fails
(an alert) when T exceeds the chi-square quantile 1 - `false_alarm`.

Adaptation (documented rule). After each window that fails, and after each window while lambda > 1, the factor
lambda on every measurement variance becomes max(1, lambda x (T / (W g))^0.5): T / W is the observed ratio of the
innovations' power to the model's (already scaled by lambda), g its geometric mean under the model (0.84 for 6
blocks) and the square root halves the step's scatter, so lambda settles where the ratio is 1 and returns to 1 once
the innovations no longer need it; after a change, the next one waits for a full window of blocks taken
with the new lambda (why, and the alternatives that failed: docs/consistency.md). The online solution applies lambda
causally to the following measurements; the batch
solution applies each alert's factor to the measurements of its time span, is solved again, and repeats the test
on the new solution (at most 3 times). Both report the alerts (time span, ratio) and per-epoch flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


ADAPT_GAIN = 0.5      # lambda moves by the square root of the observed ratio per window: halves its scatter


def _geometric_mean_chi2(w: int) -> float:
    """exp E[log(chi2_w / w)]: the ratio's geometric mean under the model (0.84 for w = 6), so that lambda's
    multiplicative updates settle on the true ratio rather than 16 % below it."""
    from scipy.special import digamma

    return float(math.exp(digamma(w / 2.0) + math.log(2.0 / w)))


@dataclass(frozen=True)
class MonitorConfig:
    """The consistency monitor's settings.

    Attributes
    ----------
    block_s : float
        Length of a block of innovations summed, s (>= 2 x the gravimeter noise correlation time).
    window_blocks : int
        W, blocks per test window.
    false_alarm : float
        Probability of a failed window under the model (0..1).
    adapt : bool
        Scale the measurement variances after failed windows (the adaptation rule of the module docstring).
    """

    block_s: float = 600.0        # block of innovations summed (>= 2 x the gravimeter noise correlation time)
    window_blocks: int = 6        # W: blocks per window (1 h with 10 min blocks)
    false_alarm: float = 0.01     # per window, under the model
    adapt: bool = True

    @property
    def threshold(self) -> float:
        """The window statistic's alert threshold: the chi-square quantile at 1 - false_alarm, as scipy.stats.chi2.ppf
        computes it (2 P^-1(w/2, q), the inverse regularized incomplete gamma function) without importing
        scipy.stats (half a second of start-up)."""
        from scipy.special import gammaincinv

        return float(2 * gammaincinv(self.window_blocks / 2, 1.0 - self.false_alarm))


@dataclass
class Monitor:
    """Causal state of the test: feed (time, nu, S) in time order with `add`, then `finish`.

    Attributes
    ----------
    cfg : MonitorConfig
    t0 : float
        Start of the first block, s.
    scale : float
        lambda, the current factor on the measurement variances (>= 1).
    blocks : list of (start s, u, v)
        Closed blocks: sums of whitened innovations and of their variances.
    windows : list of (end s, T, failed)
        Tested windows: the statistic T and whether it exceeded `cfg.threshold`.
    alerts : list of [start s, end s, ratio]
        Merged spans of failed windows, with the largest max(1, T / W) among them.
    """

    cfg: MonitorConfig = field(default_factory=MonitorConfig)
    t0: float = 0.0
    scale: float = 1.0
    _block: int = -1
    _u: float = 0.0
    _v: float = 0.0
    _fresh: int = 10**9                               # blocks since lambda last changed
    blocks: list = field(default_factory=list)      # (block start s, u, v)
    windows: list = field(default_factory=list)     # (window end s, T, failed)
    alerts: list = field(default_factory=list)      # [start s, end s, max lambda]

    def add(self, t_s: float, nu: float, s: float) -> float:
        """Add one innovation; a block that ends closes and may end a window (and change lambda).

        Parameters
        ----------
        t_s : float
            Time of the measurement, s (non-decreasing over calls).
        nu : float
            Its whitened innovation nu_j (dimensionless); a non-finite value is skipped.
        s : float
            Its whitened innovation variance S_j (dimensionless, > 0).

        Returns
        -------
        float
            lambda, the factor on the variances of the measurements that follow.
        """
        b = int(math.floor((t_s - self.t0) / self.cfg.block_s))
        if b != self._block:
            self._close_block()
            self._block = b
        if math.isfinite(nu) and math.isfinite(s) and s > 0:
            self._u += nu
            self._v += s
        return self.scale

    def _close_block(self):
        if self._block < 0 or self._v <= 0:
            self._u = self._v = 0.0
            return
        start = self.t0 + self._block * self.cfg.block_s
        self.blocks.append((start, self._u, self._v))
        self._u = self._v = 0.0
        W = self.cfg.window_blocks
        if len(self.blocks) < W:
            return
        win = self.blocks[-W:]
        T = float(sum(u * u / v for _, u, v in win))
        failed = T > self.cfg.threshold
        end = start + self.cfg.block_s
        self.windows.append((end, T, failed))
        if failed:
            lam = max(1.0, T / W)
            if self.alerts and self.alerts[-1][1] >= win[0][0] - 1e-9:
                self.alerts[-1][1] = end
                self.alerts[-1][2] = max(self.alerts[-1][2], lam)
            else:
                self.alerts.append([win[0][0], end, lam])
        self._fresh += 1
        if self.cfg.adapt and (failed or self.scale > 1.0) and self._fresh >= W:
            new = max(1.0, self.scale * (T / (W * _geometric_mean_chi2(W))) ** ADAPT_GAIN)
            if new != self.scale:
                self.scale = new
                self._fresh = 0      # the next change waits for a window of blocks taken with this lambda

    def finish(self):
        """Close the last block and window (end of the data)."""
        self._close_block()
        self._block = -1

    def epoch_flags(self, epoch_time_s: np.ndarray) -> np.ndarray:
        """Per-epoch alert flags.

        Parameters
        ----------
        epoch_time_s : np.ndarray (K,)
            Epoch times, s.

        Returns
        -------
        np.ndarray (K,) of int8
            1 at the epochs inside an alert's time span [start, end), else 0.
        """
        flag = np.zeros(epoch_time_s.size, dtype=np.int8)
        for a, b, _ in self.alerts:
            flag[(epoch_time_s >= a) & (epoch_time_s < b)] = 1
        return flag

    def summary(self) -> dict:
        """The monitor's summary for summary.json: windows tested, failed, the alerts (times in s)."""
        n_win = len(self.windows)
        n_fail = int(sum(f for _, _, f in self.windows))
        return {"windows": n_win, "failed_windows": n_fail,
                "failed_fraction": (n_fail / n_win) if n_win else None,
                "design_false_alarm": self.cfg.false_alarm, "threshold": self.cfg.threshold,
                "window_blocks": self.cfg.window_blocks, "block_s": self.cfg.block_s,
                "mean_statistic_per_block": (float(np.mean([T for _, T, _ in self.windows])) / self.cfg.window_blocks
                                             if n_win else None),
                "alerts": [{"start_s": a, "end_s": b, "ratio": lam} for a, b, lam in self.alerts]}


def run_monitor(times_s: np.ndarray, nu: np.ndarray, s: np.ndarray, cfg: MonitorConfig | None = None,
                t0: float = 0.0) -> Monitor:
    """The test over a whole innovation sequence (non-causal use: the batch's check).

    Parameters
    ----------
    times_s : np.ndarray (M,)
        Measurement times, s.
    nu, s : np.ndarray (M,)
        Innovations and their variances (whitened: dimensionless).
    cfg : MonitorConfig, optional
    t0 : float
        Start of the first block, s.

    Returns
    -------
    Monitor (finished)
    """
    m = Monitor(cfg or MonitorConfig(), t0=t0)
    for t, a, b in zip(times_s, nu, s):
        m.add(float(t), float(a), float(b))
    m.finish()
    return m


def alert_step(m: Monitor, times_s: np.ndarray) -> np.ndarray:
    """The batch's adaptation step per measurement time: max(1, (ratio / g)^0.5) inside each alert's span (the same
    damped rule as the causal one, applied to the alert's ratio), 1 outside.

    Parameters
    ----------
    m : Monitor
        A finished monitor.
    times_s : np.ndarray (M,)
        Measurement times, s.

    Returns
    -------
    np.ndarray (M,)
        Factors (>= 1) on the measurement variances.
    """
    g = _geometric_mean_chi2(m.cfg.window_blocks)
    lam = np.ones(times_s.size)
    for a, b, r in m.alerts:
        sel = (times_s >= a) & (times_s < b)
        lam[sel] = np.maximum(lam[sel], max(1.0, (r / g) ** ADAPT_GAIN))
    return lam
