"""Progress of an episode, an experiment or a benchmark on stderr.

A terminal gets tqdm's bar, redrawn in place. Anything else (a log file, a CI job, a pipe) gets
one plain line each time another tenth of the total is done, and one at the end: a bar's
carriage-return redraws written to a file are noise, and tqdm writes each one twice there.
"""

from __future__ import annotations

import math
import sys
from typing import TextIO

STEP = 0.1  # a line per tenth of the total


class LineProgress:
    """The part of tqdm's interface the CLI uses, writing one line per :data:`STEP`."""

    def __init__(self, total: float, unit: str, desc: str = "", file: TextIO | None = None):
        self.total, self.unit, self.desc = float(total), unit, desc
        self.file = file if file is not None else sys.stderr
        self.n: float = 0
        self.postfix = ""
        self._printed = 0  # tenths of the total already reported
        self._last: tuple | None = None  # what the last line said
        self._closed = False

    def update(self, k: float = 1) -> None:
        self.n += k
        self.refresh()

    def set_description_str(self, desc: str) -> None:
        self.desc = desc

    def set_postfix_str(self, postfix: str) -> None:
        self.postfix = postfix

    def _tenths(self) -> int:
        if self.total <= 0:
            return 10
        return min(10, math.floor(10 * self.n / self.total + 1e-9))

    def _line(self) -> None:
        self._last = (self.n, self.postfix, self.desc)
        pct = 100.0 * self.n / self.total if self.total > 0 else 100.0
        head = f"{self.desc}: " if self.desc else ""
        tail = f" {self.postfix}" if self.postfix else ""
        print(f"{head}{pct:3.0f}% {self.n:g}/{self.total:g} {self.unit}{tail}", file=self.file,
              flush=True)

    def refresh(self) -> None:
        tenths = self._tenths()
        if tenths > self._printed:
            self._printed = tenths
            self._line()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._tenths() < 10 and self._last != (self.n, self.postfix, self.desc):
            self._line()  # stopped short (an early end, an interruption): where it was


def progress(total: float, unit: str, *, bar_format: str | None = None, file: TextIO | None = None):
    """tqdm on a terminal, :class:`LineProgress` elsewhere."""
    out = file if file is not None else sys.stderr
    if out.isatty():
        from tqdm import tqdm

        kw = {"bar_format": bar_format} if bar_format else {}
        return tqdm(total=total, unit=unit, dynamic_ncols=True, file=out, **kw)
    return LineProgress(total, unit, file=out)
