"""The files an episode leaves in its folder, and how to read them back.

``metrics.json`` (deterministic: sim-time quantities only, see
:mod:`services.recorder.metrics`), ``coverage.csv`` (the coverage curve), ``runtime.json``
(wall-clock figures: per-stage latency, real-time factor) and ``episode.mcap`` (in segments
while a restarted recorder records, :func:`segments`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from services.recorder.mcap_log import McapParams, concat_mcap, is_complete, recover_mcap

METRICS_FILE = "metrics.json"
COVERAGE_FILE = "coverage.csv"
RUNTIME_FILE = "runtime.json"
MCAP_FILE = "episode.mcap"
COVERAGE_HEADER = "sim_time_s,coverage"


def segment_path(out_dir: str | Path, index: int) -> Path:
    """Where segment ``index`` of an episode's log is written: ``episode.mcap`` first, then
    ``episode.seg<i>.mcap`` for a recorder that restarted mid-episode; ``finish`` joins them
    into ``episode.mcap``."""
    out = Path(out_dir)
    return out / MCAP_FILE if index == 0 else out / f"episode.seg{index}.mcap"


def segments(out_dir: str | Path) -> list[Path]:
    """The log segments of an episode folder that exist, in the order they were written."""
    paths: list[Path] = []
    while (p := segment_path(out_dir, len(paths))).exists():
        paths.append(p)
    return paths


def make_whole(path: Path, params: McapParams) -> None:
    """A segment its killed writer left without a summary, rewritten whole in place."""
    if not is_complete(path):
        tmp = path.with_name(path.name + ".recovering")
        recover_mcap(path, tmp, params)
        os.replace(tmp, path)


def join_segments(out_dir: Path, segs: list[Path], params: McapParams) -> Path:
    """One ``episode.mcap`` from the segments of a recorder that restarted; the segments are
    removed once it is written (a kill meanwhile leaves them as they were)."""
    dest = Path(out_dir) / MCAP_FILE
    tmp = dest.with_name(dest.name + ".joining")
    concat_mcap(segs, tmp, params)
    os.replace(tmp, dest)
    for seg in segs[1:]:
        seg.unlink()
    return dest


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as sorted, indented JSON (byte-identical for equal content)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n")
    return p


def write_coverage_csv(path: str | Path, t_s: np.ndarray, coverage: np.ndarray) -> Path:
    """The coverage curve, one ``sim_time_s,coverage`` row per sample, floats written exactly."""
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    c = np.asarray(coverage, dtype=np.float64).reshape(-1)
    if t.shape != c.shape:
        raise ValueError(f"t_s {t.shape} and coverage {c.shape} differ in length")
    rows = [COVERAGE_HEADER, *(f"{a!r},{b!r}" for a, b in zip(t.tolist(), c.tolist()))]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(rows) + "\n")
    return p


def read_coverage_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, coverage)`` float64 arrays of a file written by :func:`write_coverage_csv`."""
    lines = Path(path).read_text().splitlines()
    if not lines or lines[0].strip() != COVERAGE_HEADER:
        raise ValueError(f"{path} is not a coverage curve (expected header {COVERAGE_HEADER!r})")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:] if ln.strip()],
                    dtype=np.float64).reshape(-1, 2)
    return data[:, 0], data[:, 1]
