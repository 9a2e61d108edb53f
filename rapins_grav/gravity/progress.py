"""The gravity layer's progress report for long stages (a coefficient recovery, a grid synthesis).

`mission.progress` is above this layer; this is the gravity layer's own primitive.
"""

from __future__ import annotations

import math
import sys
import time


class EtaProgress:
    """Progress of a long stage of this layer (a coefficient recovery, a grid synthesis).

    The share done, what it counts, the time spent and the time left estimated from the rate so far. A terminal gets
    one line redrawn in place (at most every 0.5 s); anything else one plain line per 10 % (never a '\\r').

    Parameters
    ----------
    label : str
        Shown first, in brackets (e.g. the model's name).
    stage : str
        What is being done.
    total : float
        The units of work in all.
    unit : str
        What a unit is (shown with the count when given).
    stream : file-like, optional
        Where to write (default stderr).
    tty : bool, optional
        Redraw in place (default: whether the stream is a terminal).
    """

    def __init__(self, label: str, stage: str, total: float, *, unit: str = "", stream=None,
                 tty: bool | None = None):
        self.label, self.stage, self.unit = label, stage, unit
        self.total = max(float(total), 1e-12)
        self.stream = stream if stream is not None else sys.stderr
        if tty is None:
            try:
                tty = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                tty = False
        self.tty = tty
        self.t0 = self._t_draw = time.perf_counter()
        self.done = 0.0
        self._decile = 0

    def line(self, done: float) -> str:
        """The progress text after `done` units.

        Parameters
        ----------
        done : float
            Units finished.

        Returns
        -------
        str
            Percent, units done (when named), time spent (s) and time left (s).
        """
        spent = time.perf_counter() - self.t0
        left = spent * (self.total - done) / done if done > 0 else float("nan")
        eta = f"about {left:.0f} s left" if math.isfinite(left) else "time left not yet known"
        what = f" ({done:.0f} of {self.total:.0f} {self.unit})" if self.unit else ""
        return f"[{self.label}] {self.stage} {100.0 * done / self.total:5.1f} %{what}, {spent:.0f} s spent, {eta}"

    def update(self, done: float) -> None:
        """Report `done` units finished (the count never moves back).

        Parameters
        ----------
        done : float
            Units finished.
        """
        done = min(max(float(done), self.done), self.total)
        self.done = done
        now = time.perf_counter()
        if self.tty:
            if done >= self.total or now - self._t_draw >= 0.5:
                self.stream.write("\r" + self.line(done) + ("\n" if done >= self.total else ""))
                self.stream.flush()
                self._t_draw = now
        else:
            decile = int((10 * done) // self.total)
            if decile > self._decile:
                self._decile = decile
                self.stream.write(self.line(done) + "\n")
                self.stream.flush()
