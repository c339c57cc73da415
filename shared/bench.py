"""Timing and the printed report of the benchmark modules (``python -m <package>.bench``).

Every bench prints the same shape (:func:`print_report`): a title line, the machine's load, any
notes, a table whose first column names the figure, and as its last line one JSON object of the
figures, which scripts read.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np


@dataclass(frozen=True)
class Timing:
    """Milliseconds per call over the repeats: median and fastest wall time, median CPU time."""

    median_ms: float
    min_ms: float
    cpu_median_ms: float


def measure_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> Timing:
    """Time ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    wall = np.empty(repeats)
    cpu = np.empty(repeats)
    for i in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall[i] = time.perf_counter() - t0
        cpu[i] = time.process_time() - c0
    return Timing(float(np.median(wall) * 1e3), float(wall.min() * 1e3), float(np.median(cpu) * 1e3))


def seeded_args(doc: str, argv: list[str] | None, repeats: int) -> tuple[argparse.Namespace, np.random.Generator]:
    """The arguments of a bench on seeded synthetic data (``--repeats``, ``--seed``) and the
    generator of that seed."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=repeats, help="timed calls per figure")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic data")
    args = ap.parse_args(argv)
    return args, np.random.default_rng(args.seed)


def _cell(value: Any, width: int) -> str:
    if value is None:
        return f"{'n/a':>{width}}"
    if isinstance(value, float):
        return f"{value:>{width}.3f}"
    if isinstance(value, bool) or not isinstance(value, int):
        return f"{value!s:>{width}}"
    return f"{value:>{width}d}"


def print_report(title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]],
                 figures: Mapping[str, Any], notes: Sequence[str] = (),
                 file: IO[str] | None = None) -> dict[str, Any]:
    """Print a bench's report: ``title``, the load average, ``notes``, the table of ``rows``
    (each a name, then one value per ``columns``: floats to 3 decimals, None as n/a), and last
    ``figures`` as one JSON line, with the 1-minute load average added. Returns those figures."""
    out = file or sys.stdout
    rows = [list(r) for r in rows]
    load = os.getloadavg()[0]
    # Timings on a shared machine depend on its load: it is printed, and kept, beside them.
    print(title, file=out)
    print(f"load average {load:.2f} on {os.cpu_count()} CPUs", file=out)
    for note in notes:
        print(note, file=out)
    name_w = max([len("figure"), *(len(str(r[0])) for r in rows)]) + 2
    widths = [max(10, len(c) + 2) for c in columns]
    print(f"{'figure':<{name_w}}" + "".join(f"{c:>{w}}" for c, w in zip(columns, widths)), file=out)
    for name, *cells in rows:
        print(f"{name!s:<{name_w}}" + "".join(_cell(v, w) for v, w in zip(cells, widths)), file=out)
    figures = {**figures, "load_average_1min": round(load, 2)}
    print(json.dumps(figures), file=out)
    return figures
