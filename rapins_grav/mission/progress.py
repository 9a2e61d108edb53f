"""A minimal progress bar on stderr (no dependency): stages of a run, or items of a sweep."""

from __future__ import annotations

import sys
import time


class Progress:
    """Progress over `total` units of work; `step(label, units)` advances and redraws one line on stderr."""

    def __init__(self, total: float, *, enabled: bool = True, width: int = 30, stream=None):
        self.total = max(float(total), 1e-9)
        self.done = 0.0
        self.enabled = enabled
        self.width = width
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()

    def step(self, label: str, units: float = 1.0) -> None:
        self.done = min(self.done + units, self.total)
        self.draw(label)

    def draw(self, label: str) -> None:
        if not self.enabled:
            return
        frac = self.done / self.total
        n = int(round(frac * self.width))
        el = time.perf_counter() - self.t0
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        tail = f" {el:6.1f} s" + (f", {eta:5.0f} s left" if 0 < frac < 1 else "")
        self.stream.write(f"\r[{'#' * n}{'.' * (self.width - n)}] {100 * frac:5.1f}% {label:<28}{tail}")
        if frac >= 1.0:
            self.stream.write("\n")
        self.stream.flush()

    def clear(self) -> None:
        """Erase the bar's line (before an error message is printed on stderr)."""
        if self.enabled and 0 < self.done < self.total:
            self.stream.write("\r" + " " * (self.width + 80) + "\r")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()
