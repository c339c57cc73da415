"""The paired experiment: plan the episodes, run what is not finished, summarise the results.

An experiment folder holds one episode folder per (variant, layout, seed):
``<root>/<variant>/<layout slug>/seed-<seed>/`` with the recorder's ``metrics.json`` and
``coverage.csv``. An episode whose ``metrics.json`` is present and valid is finished and is
never run again, so an interrupted experiment resumes where it stopped.

The episode itself is run by a function passed in (``run_episode(episode, folder)``, the
runner's), so that this module knows nothing of the stack and tests can pass a fake.
Pair ``i`` of a layout runs seed ``first_seed + i`` (start pose and noise) in every arm.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.experiment import figures, stats
from services.recorder import episode_files as ef
from services.recorder.metrics import INTERRUPTED_END_REASON, METRICS_SCHEMA

log = logging.getLogger(__name__)

DEFAULT_ARMS = ("baseline", "proposed")


@dataclass(frozen=True)
class PlannedEpisode:
    """One episode of an experiment.

    ``layout`` is ``"<family>:<layout seed>"`` (a procedural layout) or a layout file path;
    ``seed`` seeds the start pose and the sensor noise; ``pair`` is the pair (or run) index.
    """

    variant: str
    layout: str
    seed: int
    pair: int


EpisodeFn = Callable[[PlannedEpisode, Path], Any]


def family_layouts(families: Iterable[str], layouts: int, first: int = 1) -> list[str]:
    """``layouts`` procedural layouts per family: ``["house:1", "house:2", ...]``."""
    if layouts < 1:
        raise ValueError(f"layouts per family must be >= 1, got {layouts}")
    return [f"{f}:{k}" for f in families for k in range(first, first + layouts)]


def plan_pairs(layouts: Iterable[str], pairs: int, arms: Iterable[str] = DEFAULT_ARMS,
               first_seed: int = 1) -> list[PlannedEpisode]:
    """Every arm on every layout for seeds ``first_seed .. first_seed + pairs - 1``, ordered
    pair by pair (all arms of a pair next to each other) so that a partial run has whole pairs."""
    arms = list(arms)
    layouts = list(layouts)
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs}")
    if len(set(arms)) != len(arms) or not arms:
        raise ValueError(f"arms must be distinct and not empty, got {arms}")
    if not layouts:
        raise ValueError("no layouts to run")
    return [PlannedEpisode(arm, layout, first_seed + i, i)
            for layout in layouts for i in range(pairs) for arm in arms]


def layout_slug(layout: str) -> str:
    """A folder name for a layout reference: ``house:3`` -> ``house-3``, a file -> its stem."""
    p = Path(layout)
    name = p.stem if p.suffix else layout
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-")
    if not slug:
        raise ValueError(f"layout {layout!r} gives no usable folder name")
    return slug


def episode_dir(root: str | Path, variant: str, layout: str, seed: int) -> Path:
    """``<root>/<variant>/<layout slug>/seed-<seed>``."""
    return Path(root) / layout_slug(variant) / layout_slug(layout) / f"seed-{int(seed):03d}"


def read_metrics(folder: str | Path) -> dict | None:
    """The folder's metrics dict, or None when absent or not a valid metrics file."""
    p = Path(folder) / ef.METRICS_FILE
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("schema") != METRICS_SCHEMA or "end_reason" not in m:
        return None
    return m


def is_finished(folder: str | Path) -> bool:
    """An episode folder with a valid ``metrics.json`` of an episode that was not interrupted
    (a resumed experiment runs an interrupted one again)."""
    m = read_metrics(folder)
    return m is not None and m.get("end_reason") != INTERRUPTED_END_REASON


@dataclass
class RunReport:
    ran: list[PlannedEpisode] = field(default_factory=list)
    skipped: list[PlannedEpisode] = field(default_factory=list)
    failed: list[tuple[PlannedEpisode, str]] = field(default_factory=list)


def run_plan(plan: list[PlannedEpisode], root: str | Path, run_episode: EpisodeFn, *,
             progress: Callable[[int, int, PlannedEpisode, str], None] | None = None,
             keep_going: bool = True) -> RunReport:
    """Run every planned episode whose folder is not finished; ``progress(i, n, episode,
    outcome)`` is called after each (outcome: ran, skipped, failed). A failed episode (an
    exception, or no valid metrics.json afterwards) is reported and, with ``keep_going``,
    the rest still run."""
    report = RunReport()
    for i, ep in enumerate(plan):
        folder = episode_dir(root, ep.variant, ep.layout, ep.seed)
        if is_finished(folder):
            report.skipped.append(ep)
            outcome = "skipped"
        else:
            folder.mkdir(parents=True, exist_ok=True)
            try:
                run_episode(ep, folder)
                error = None if is_finished(folder) else f"no valid {ef.METRICS_FILE} in {folder}"
            except Exception as exc:
                if not keep_going:
                    raise
                log.exception("episode %s failed", ep)
                error = repr(exc)
            if error is None:
                report.ran.append(ep)
                outcome = "ran"
            else:
                report.failed.append((ep, error))
                outcome = "failed"
        if progress is not None:
            progress(i + 1, len(plan), ep, outcome)
    return report


@dataclass(frozen=True)
class EpisodeResult:
    layout: str  # the layout's folder name
    seed: int
    folder: Path
    metrics: dict
    curve: tuple[Any, Any] | None  # (t_s, coverage) arrays, None without coverage.csv


def load_arm(root: str | Path, variant: str) -> list[EpisodeResult]:
    """Every finished episode of a variant, sorted by layout and seed; the metrics' ``meta``
    gets the layout and seed of its folder, so that arms pair by folder."""
    base = Path(root) / layout_slug(variant)
    out = []
    for folder in sorted(base.glob("*/seed-*")):
        m = read_metrics(folder)
        if m is None:
            continue
        seed = int(folder.name.split("-", 1)[1])
        m = {**m, "meta": {**(m.get("meta") or {}), "layout": folder.parent.name, "seed": seed}}
        cov = folder / ef.COVERAGE_FILE
        curve = ef.read_coverage_csv(cov) if cov.exists() else None
        out.append(EpisodeResult(folder.parent.name, seed, folder, m, curve))
    return sorted(out, key=lambda r: (r.layout, r.seed))


def summarise(root: str | Path, arms: tuple[str, str] = DEFAULT_ARMS, *,
              out_dir: str | Path | None = None, window_s: float | None = None, seed: int = 0,
              n_boot: int = 10_000) -> dict[str, Path]:
    """Table 4 (``table4.md``, ``table4.json``), ``fig4.png`` and ``coverage.png`` of the
    finished episodes of two arms under ``root``; returns the written paths."""
    out = Path(out_dir) if out_dir is not None else Path(root)
    out.mkdir(parents=True, exist_ok=True)
    results = {arm: load_arm(root, arm) for arm in arms}
    for arm, res in results.items():
        if not res:
            raise ValueError(f"no finished episodes of {arm!r} under {root}")
    runs = {arm: [r.metrics for r in res] for arm, res in results.items()}
    table = stats.paired_table(runs[arms[0]], runs[arms[1]], arms=arms, window_s=window_s,
                               seed=seed, n_boot=n_boot)
    written = {"table4.md": out / "table4.md", "table4.json": out / "table4.json"}
    written["table4.md"].write_text(stats.to_markdown(table))
    written["table4.json"].write_text(stats.to_json(table))
    b_runs, p_runs, _ = stats.pair_runs(runs[arms[0]], runs[arms[1]])
    act = next(r for r in stats.TABLE4_ROWS if r.key == "activation_ratio")
    bv, _ = stats.row_values(b_runs, act)
    pv, _ = stats.row_values(p_runs, act)
    written["fig4.png"] = figures.fig4(bv, pv, out / "fig4.png", arms=arms)
    curves = {arm: [r.curve for r in res if r.curve is not None] for arm, res in results.items()}
    written["coverage.png"] = figures.coverage_plot(curves, out / "coverage.png")
    return written


def summarise_variants(root: str | Path, variants: Iterable[str], baseline: str = "baseline", *,
                       out_dir: str | Path | None = None, window_s: float | None = None,
                       seed: int = 0, n_boot: int = 10_000) -> dict[str, Path]:
    """Table 5 (``table5.md``, ``table5.json``) and ``coverage_variants.png`` of several
    variants' finished episodes, each compared with ``baseline``."""
    out = Path(out_dir) if out_dir is not None else Path(root)
    out.mkdir(parents=True, exist_ok=True)
    variants = list(variants)
    if baseline not in variants:
        variants = [baseline, *variants]
    results = {v: load_arm(root, v) for v in variants}
    empty = [v for v, r in results.items() if not r]
    if empty:
        raise ValueError(f"no finished episodes of {empty} under {root}")
    table = stats.variants_table({v: [r.metrics for r in res] for v, res in results.items()},
                                 baseline=baseline, window_s=window_s, seed=seed, n_boot=n_boot)
    written = {"table5.md": out / "table5.md", "table5.json": out / "table5.json"}
    written["table5.md"].write_text(stats.to_markdown(table))
    written["table5.json"].write_text(stats.to_json(table))
    curves = {v: [r.curve for r in res if r.curve is not None] for v, res in results.items()}
    written["coverage_variants.png"] = figures.coverage_plot(curves, out / "coverage_variants.png")
    return written
