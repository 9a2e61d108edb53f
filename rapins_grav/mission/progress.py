"""Progress on stderr that advances by work: the stages of a run weighted by their typical cost, or the items of
a sweep, with progress inside a stage (the smoothers' epochs, a sweep's in-flight runs).

Three outputs, chosen when the bar is made:

- a terminal (stderr is a TTY): one tqdm bar, redrawn in place at most every 0.1 s;
- anything else (a log file, a pipe, a CI log): ONE PLAIN LINE PER FINISHED STAGE (or item), never a '\\r' --
  progress inside a stage draws nothing there;
- a callback `sink(fraction)` (a sweep worker reports its run's progress to the sweep this way).

A `Progress` made with `stages=[(label, cost), ...]` puts each stage at its share of the summed cost:
`step(label)` finishes that stage (and every stage before it), `within(label, fraction)` moves inside it.
Without stages it counts items: `step(label)` adds one. The bar never moves back. An update costs far below 1 %
of a run (tests/test_progress.py bounds it).
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Sequence

try:  # a terminal bar; without tqdm the plain line mode is used everywhere
    import tqdm as _tqdm

    _tqdm.tqdm.monitor_interval = 0  # no monitor thread (sweep workers are forked from this process)
except ImportError:  # pragma: no cover - tqdm is a dependency
    _tqdm = None


class Progress:
    """Progress over `total` units (or over weighted `stages`), shown on `stream` (default stderr)."""

    def __init__(self, total: float = 1.0, *, enabled: bool = True, stream=None,
                 stages: Sequence[tuple[str, float]] | None = None, sink: Callable[[float], None] | None = None,
                 tty: bool | None = None, desc: str = ""):
        self.enabled = bool(enabled)
        self.stream = stream or sys.stderr
        self._start: dict[str, float] = {}
        self._width: dict[str, float] = {}
        if stages:
            acc = 0.0
            for label, cost in stages:
                cost = max(float(cost), 0.0)
                self._start[label] = acc
                self._width[label] = cost
                acc += cost
            total = acc
        self.total = max(float(total), 1e-12)
        self.done = 0.0
        self.label = ""
        self.sink = sink
        self.t0 = self._t_line = time.perf_counter()
        self._closed = False
        if tty is None:
            try:
                tty = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                tty = False
        self.tty = bool(tty) and _tqdm is not None and sink is None
        self._bar = None
        self._desc = desc

    # ---- updates
    def step(self, label: str, units: float | None = None, *, at: float | None = None) -> None:
        """Finish stage `label` (a weighted bar) or add `units` items (default 1), or put the bar `at` a value;
        a plain line per call."""
        if not self.enabled:
            return
        shown = label
        if at is not None:
            value = at
        elif label in self._start:
            value = self._start[label] + self._width[label]
            names = list(self._start)
            i = names.index(label) + 1
            while i < len(names) and self._width[names[i]] == 0:
                i += 1
            shown = names[i] if i < len(names) else label  # the terminal shows the stage now running
        elif self._start:
            value = self.done + (units or 0.0)
        else:
            value = self.done + (1.0 if units is None else units)
        self._move(value, shown)
        if not self.tty and self.sink is None:
            self._line(label)

    def within(self, label: str, fraction: float) -> None:
        """Progress inside stage `label` (0..1 of it); no line in plain mode."""
        if not self.enabled or label not in self._start:
            return
        f = min(max(float(fraction), 0.0), 1.0)
        self._move(self._start[label] + f * self._width[label], label, quiet=True)

    def set(self, value: float, label: str | None = None) -> None:
        """Put the bar at `value` units (e.g. finished runs plus the fractions of the runs in flight)."""
        if self.enabled:
            self._move(value, label if label is not None else self.label, quiet=True)

    def finish(self, label: str = "done") -> None:
        """Everything is done: the bar at 100 % (a last plain line) and closed."""
        if not self.enabled or self._closed:
            return
        last = self.done >= self.total
        self._move(self.total, label)
        if not self.tty and self.sink is None and not last:
            self._line(label)
        self.close()

    @property
    def fraction(self) -> float:
        return self.done / self.total

    # ---- output
    def _move(self, value: float, label: str, quiet: bool = False) -> None:
        value = min(max(value, self.done), self.total)
        self.done = value
        self.label = label
        if self.sink is not None:
            self.sink(self.done / self.total)
        elif self.tty:
            if self._bar is None:
                self._bar = _tqdm.tqdm(total=1000, file=self.stream, desc=self._desc or None, leave=True,
                                       dynamic_ncols=True, mininterval=0.1, unit="",
                                       bar_format="{l_bar}{bar}| {elapsed}<{remaining}{postfix}")
            self._bar.set_postfix_str(f" {label}", refresh=False)
            n = int(round(1000 * self.done / self.total))
            if n > self._bar.n:
                if quiet:
                    self._bar.update(n - self._bar.n)   # redrawn at most every mininterval
                else:
                    self._bar.n = n
            if not quiet:
                self._bar.refresh()                     # a finished stage is shown at once

    def _line(self, label: str) -> None:
        now = time.perf_counter()
        self.stream.write(f"[{100 * self.done / self.total:5.1f}%] {label}  ({now - self._t_line:.2f} s, "
                          f"{now - self.t0:.1f} s in all)\n")
        self.stream.flush()
        self._t_line = now

    def clear(self) -> None:
        """Erase the terminal bar (before an error message is printed on stderr); plain lines stay."""
        if self._bar is not None:
            self._bar.leave = False
            self._bar.close()
            self._bar = None
        self._closed = True

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._closed = True
