"""Timing for the benchmark modules (``python -m <package>.bench``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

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
