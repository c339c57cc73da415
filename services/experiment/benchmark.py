"""The exploration benchmark: every strategy on every layout of a suite, a failure label per
episode, summary tables, paired comparisons and one figure.

Pure (no Zenoh): planning, labels, tables and the figure. The episodes are run by a function
passed in (the runner's, ``doorway benchmark``), as in :mod:`services.experiment.experiment`,
whose folder layout this module keeps, so that its ``summarise`` (Table 4) reads a benchmark:

- ``<root>/plan.json``: what was asked (variants, layouts, window, episode seed, ``--set``);
- ``<root>/<variant>/<layout slug>/seed-NNN/``: the recorder's ``metrics.json`` and
  ``coverage.csv``, and ``benchmark.json`` (this module's label and its reason);
- ``<root>/benchmark.md``, ``benchmark.json``, ``benchmark.png``: the summary;
- ``<root>/table4.*``, ``fig4.png``, ``coverage.png``: Table 4 when baseline and proposed ran.

Every variant runs the same episode seed (start pose and noise) on each layout, so episodes
pair by (layout, seed). The plan is ordered layout by layout, all variants of a layout next
to each other, so that an interrupted benchmark holds whole pairs.

Labels (:func:`label_episode`), first match wins, in this precedence:

1. ``crashed``: no valid ``metrics.json`` (the episode failed), ``normal_termination`` false
   (it ended neither by its window nor by "done"), or ``complete`` false (some stage never
   reached the final tick);
2. ``ok``: coverage reached ``success_coverage`` (0.9) of the reachable area within the window
   (``t90_s`` is not null);
3. ``early_done``: the scheduler ended the episode ("done": no frontier left) below 0.9;
4. ``stalled``: at some point the best coverage so far then rose by less than
   ``stall_min_gain`` (0.005, absolute) for ``stall_s`` (60 s) of sim time or longer, within
   the episode (the stretch may run up to its end); :func:`longest_stall`;
5. ``aborts``: more than ``abort_fraction`` (half) of the issued goals aborted;
6. ``window``: none of these: still gaining coverage when the window ended.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from services.experiment import experiment as ex
from services.experiment import stats
from services.recorder import episode_files as ef
from services.recorder.metrics import threshold_key, time_to_coverage
from shared.config import REPO_ROOT
from shared.params import Params, param

FAMILIES = ("house", "apartment", "compact")  # sim_bridge.layouts.families.FAMILIES (tested)
TB3_HOUSE = REPO_ROOT.parent / "shared" / "layouts" / "turtlebot3_house" / "model.sdf"
DEFAULT_VARIANTS = ("nearest", "explore_lite", "baseline", "proposed")
DEFAULT_WINDOW_S = 600.0
DEFAULT_EPISODE_SEED = 1
LABELS = ("crashed", "ok", "early_done", "stalled", "aborts", "window")  # precedence order
PLAN_FILE = "plan.json"
LABEL_FILE = "benchmark.json"  # in each episode folder
SUMMARY_MD, SUMMARY_JSON, FIGURE = "benchmark.md", "benchmark.json", "benchmark.png"
PLAN_SCHEMA, LABEL_SCHEMA, SUMMARY_SCHEMA = "benchmark-plan@1", "benchmark-label@1", "benchmark@1"
ALL = "all"  # the family of the overall rows
# metrics.json's localization and map accuracy keys each episode row carries
EPISODE_LOCALIZATION = ("ate_rmse_m", "rpe_trans_m", "rpe_rot_rad", "odom_ate_rmse_m",
                        "odom_rpe_trans_m", "odom_rpe_rot_rad", "map_precision", "map_recall")


class BenchmarkInputError(ValueError):
    """A benchmark request that cannot be run; the message says what was wrong."""


# ---------------------------------------------------------------------------- suites
@dataclass(frozen=True)
class Suite:
    """A named set of layouts: ``layout_seeds`` of each family, plus the TurtleBot3 house."""

    name: str
    families: tuple[str, ...]
    layout_seeds: tuple[int, ...]
    tb3_house: bool
    window_s: float
    help: str


SUITES: dict[str, Suite] = {s.name: s for s in (
    Suite("report", FAMILIES, tuple(range(1000, 1010)), True, DEFAULT_WINDOW_S,
          "the reported benchmark: layout seeds 1000-1009 of each family and the TurtleBot3 house"),
    Suite("tune", FAMILIES, tuple(range(100, 105)), True, DEFAULT_WINDOW_S,
          "for tuning, apart from the report's layouts: seeds 100-104 of each family and the "
          "TurtleBot3 house"),
    Suite("smoke", FAMILIES, (1,), False, 120.0, "does it run: seed 1 of each family"),
)}


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"1000-1009"``, ``"7"`` or ``"1,3,5-7"`` -> seeds in the order given, duplicates dropped."""
    out: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None:
            raise BenchmarkInputError(f"malformed --seeds {text!r}: give A-B, A or A,B,C-D "
                                      "(non-negative integers)")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise BenchmarkInputError(f"malformed --seeds {text!r}: {a}-{b} runs backwards")
        out += [s for s in range(a, b + 1) if s not in out]
    return tuple(out)


def parse_window(text: str | float) -> float:
    try:
        w = float(text)
    except (TypeError, ValueError):
        raise BenchmarkInputError(f"--window must be a number of sim seconds, got {text!r}") from None
    if not (math.isfinite(w) and w > 0):
        raise BenchmarkInputError(f"--window must be > 0 sim seconds, got {text!r}")
    return w


def layout_family(layout: str) -> str:
    """``house:1000`` -> ``house``; a file -> its stem, or its folder's name for a Gazebo
    ``model.sdf`` (``.../turtlebot3_house/model.sdf`` -> ``turtlebot3_house``)."""
    family, sep, seed = layout.partition(":")
    if sep and seed.isdigit() and not Path(layout).exists():
        return family
    p = Path(layout)
    return p.parent.name if p.stem == "model" and p.parent.name else p.stem


def slug_family(slug: str) -> str:
    """The family of a layout folder name when no plan says it: ``house-3`` -> ``house``."""
    m = re.fullmatch(r"(.+)-\d+", slug)
    return m.group(1) if m and m.group(1) in FAMILIES else slug


@dataclass(frozen=True)
class Request:
    """A resolved benchmark: which layouts, variants, window, episode seed, reference."""

    suite: str | None
    layouts: tuple[str, ...]
    variants: tuple[str, ...]
    window_s: float
    episode_seed: int
    reference: str  # a variant, or "all" (every pair of variants)
    warnings: tuple[str, ...] = ()


def resolve_request(*, suite: str | None = None, families: str | None = None,
                    seeds: str | None = None, layouts: Iterable[str] = (), tb3: bool = False,
                    variants: str | None = None, window: str | float | None = None,
                    episode_seed: str | int | None = None, reference: str | None = None,
                    known_variants: Iterable[str] = ()) -> Request:
    """Check a benchmark request and resolve it; raises :class:`BenchmarkInputError`."""
    warnings: list[str] = []
    names = tuple(v.strip() for v in (variants or ",".join(DEFAULT_VARIANTS)).split(","))
    known = set(known_variants)
    if any(not v for v in names):
        raise BenchmarkInputError(f"--variants {variants!r} has an empty name")
    unknown = [v for v in names if v not in known]
    if unknown:
        raise BenchmarkInputError(f"unknown variant {unknown[0]!r}; choose from "
                                  f"{', '.join(sorted(known))}")
    if len(set(names)) != len(names):
        raise BenchmarkInputError(f"--variants {variants!r} names a variant twice")
    ref = reference if reference is not None else names[-1]
    if ref != ALL and ref not in names:
        raise BenchmarkInputError(f"--reference {ref!r} is not one of the variants "
                                  f"({', '.join(names)}) nor 'all'")
    if suite is not None and (families is not None or seeds is not None):
        raise BenchmarkInputError("give --suite or --families/--seeds, not both")
    refs: list[str] = []
    want_tb3 = tb3
    window_default = DEFAULT_WINDOW_S
    if suite is not None:
        if suite not in SUITES:
            raise BenchmarkInputError(f"unknown suite {suite!r}; choose one of "
                                      f"{', '.join(SUITES)}")
        s = SUITES[suite]
        refs += [f"{f}:{k}" for k in s.layout_seeds for f in s.families]
        want_tb3 = want_tb3 or s.tb3_house
        window_default = s.window_s
    elif families is not None or seeds is not None:
        fams = tuple(f.strip() for f in (families or ",".join(FAMILIES)).split(","))
        bad = [f for f in fams if f not in FAMILIES]
        if bad:
            raise BenchmarkInputError(f"unknown family {bad[0]!r}; choose from {', '.join(FAMILIES)}")
        if seeds is None:
            raise BenchmarkInputError("--families needs --seeds (e.g. --seeds 1000-1009)")
        refs += [f"{f}:{k}" for k in parse_seeds(seeds) for f in fams]
    if want_tb3:
        if TB3_HOUSE.is_file():
            refs.append(str(TB3_HOUSE))
        else:
            warnings.append(f"warning: the TurtleBot3 house {TB3_HOUSE} is absent; skipped")
    for lay in layouts:
        family, sep, seed = lay.partition(":")
        if sep and seed.isdigit() and not Path(lay).exists():
            if family not in FAMILIES:
                raise BenchmarkInputError(f"unknown family {family!r} in --layout {lay!r}")
            refs.append(lay)
            continue
        p = Path(lay)
        if not p.is_file():
            raise BenchmarkInputError(f"layout file {lay} does not exist")
        refs.append(str(p.resolve()))
    refs = list(dict.fromkeys(refs))
    if not refs:
        raise BenchmarkInputError("nothing to run: give --suite, --families with --seeds, "
                                  "or --layout")
    _check_slugs(refs)
    w = parse_window(window) if window is not None else window_default
    try:
        eseed = int(episode_seed) if episode_seed is not None else DEFAULT_EPISODE_SEED
    except (TypeError, ValueError):
        raise BenchmarkInputError(f"--episode-seed must be an integer, got {episode_seed!r}") from None
    if eseed < 0:
        raise BenchmarkInputError(f"--episode-seed must be >= 0, got {eseed}")
    return Request(suite, tuple(refs), names, w, eseed, ref, tuple(warnings))


def _check_slugs(layouts: list[str]) -> None:
    seen: dict[str, str] = {}
    for lay in layouts:
        slug = ex.layout_slug(lay)
        if slug in seen:
            raise BenchmarkInputError(f"layouts {seen[slug]} and {lay} share the folder name "
                                      f"{slug!r}; rename one")
        seen[slug] = lay


def plan_benchmark(layouts: Iterable[str], variants: Iterable[str],
                   episode_seed: int = DEFAULT_EPISODE_SEED) -> list[ex.PlannedEpisode]:
    """Every variant on every layout with one episode seed, layout by layout (all variants of
    a layout next to each other, in the order given)."""
    layouts, variants = list(layouts), list(variants)
    if not variants or len(set(variants)) != len(variants):
        raise ValueError(f"variants must be distinct and not empty, got {variants}")
    if not layouts:
        raise ValueError("no layouts to run")
    return [ex.PlannedEpisode(v, lay, int(episode_seed), 0) for lay in layouts for v in variants]


# ---------------------------------------------------------------------------- plan file
def plan_record(req: Request, sets: Iterable[str]) -> dict:
    return {"schema": PLAN_SCHEMA, "suite": req.suite, "variants": list(req.variants),
            "layouts": [{"layout": lay, "slug": ex.layout_slug(lay), "family": layout_family(lay)}
                        for lay in req.layouts],
            "episode_seed": req.episode_seed, "window_s": req.window_s,
            "reference": req.reference, "sets": list(sets)}


def read_plan(root: str | Path) -> dict | None:
    try:
        plan = json.loads((Path(root) / PLAN_FILE).read_text())
    except (OSError, ValueError):
        return None
    return plan if isinstance(plan, dict) and plan.get("schema") == PLAN_SCHEMA else None


def merge_plan(old: dict | None, new: dict) -> dict:
    """The plan to write when ``new`` runs in a folder holding ``old``: the same window,
    episode seed and ``--set`` (else :class:`BenchmarkInputError`), variants and layouts united."""
    if old is None:
        return new
    for key, what in (("window_s", "window"), ("episode_seed", "episode seed"), ("sets", "--set")):
        if old.get(key) != new[key]:
            raise BenchmarkInputError(
                f"the folder holds a benchmark with {what} {old.get(key)!r}, not {new[key]!r}: "
                "give the same settings to resume it, or another --out")
    variants = list(dict.fromkeys([*old.get("variants", []), *new["variants"]]))
    layouts = {e["layout"]: e for e in [*old.get("layouts", []), *new["layouts"]]}
    return {**new, "variants": variants, "layouts": list(layouts.values()),
            "suite": new["suite"] if new["suite"] == old.get("suite") else None}


def write_plan(root: str | Path, plan: dict) -> Path:
    return ef.write_json(Path(root) / PLAN_FILE, plan)


# ---------------------------------------------------------------------------- labels
@dataclass(frozen=True)
class LabelParams(Params):
    """How an episode is labelled (see the module docstring for the precedence)."""

    success_coverage: float = param(
        0.9, "coverage of the reachable free area that counts as explored (ok); its time is "
        "the metrics' t90_s", source="doorway-explorer (the metrics' T90)", gt=0, le=1)
    stall_s: float = param(
        60.0, "sim time without coverage gain that counts as a stall", source="doorway-explorer",
        gt=0)
    stall_min_gain: float = param(
        0.005, "absolute coverage gain below which a stretch counts as no gain",
        source="doorway-explorer", gt=0, lt=1)
    abort_fraction: float = param(
        0.5, "more than this fraction of the issued goals aborted: aborts",
        source="doorway-explorer", ge=0, lt=1)


@dataclass(frozen=True)
class Label:
    label: str
    reason: str
    details: dict = field(default_factory=dict)


def longest_stall(t_s: np.ndarray, coverage: np.ndarray, end_s: float | None = None,
                  min_gain: float = LabelParams().stall_min_gain) -> tuple[float, float] | None:
    """``(duration_s, start_s)`` of the longest stretch over which the best coverage so far
    rose by less than ``min_gain`` (absolute): from a sample ``i`` to the first later sample
    whose best coverage is at least ``min_gain`` above sample ``i``'s, or to ``end_s`` (the
    episode's end; the last sample when None) when none is. None without samples."""
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    c = np.asarray(coverage, dtype=np.float64).reshape(-1)
    if t.size == 0:
        return None
    best = np.maximum.accumulate(c)
    # Tolerance: 0.300 + 0.005 is 0.30500000000000005 in floating point, not above 0.305.
    j = np.searchsorted(best, best + min_gain - 1e-12, side="left")
    end = max(float(end_s) if end_s is not None else float(t[-1]), float(t[-1]))
    until = np.where(j < t.size, t[np.minimum(j, t.size - 1)], end)
    dur = until - t
    k = int(np.argmax(dur))
    return float(dur[k]), float(t[k])


def success_time(metrics: dict, curve: tuple[np.ndarray, np.ndarray] | None,
                 threshold: float) -> float | None:
    """The metrics' time to ``threshold`` coverage (``t90_s`` for 0.9), else from the curve."""
    key = threshold_key(threshold)
    if key in metrics:
        v = metrics[key]
        return None if v is None else float(v)
    if curve is None or len(curve[0]) == 0:
        return None
    return time_to_coverage(curve[0], curve[1], threshold)


def label_episode(metrics: dict | None, curve: tuple[np.ndarray, np.ndarray] | None = None,
                  params: LabelParams = LabelParams(), error: str | None = None) -> Label:
    """The failure label of one episode (module docstring): its metrics.json dict (None when
    absent or invalid), its coverage curve ``(t_s, coverage)`` and why it failed, if known."""
    p = params
    if metrics is None:
        return Label("crashed", "no valid metrics.json" + (f": {error}" if error else ""))
    end = metrics.get("end_reason")
    if not metrics.get("normal_termination"):
        return Label("crashed", f"end_reason {end!r} is not a normal termination (window, done)")
    if metrics.get("complete") is False:
        return Label("crashed", "the recording is incomplete (complete false: some stage "
                     "never reached the final tick)")
    cov = float(metrics.get("coverage_final") or 0.0)
    sim_t = float(metrics.get("sim_time_s") or 0.0)
    t_ok = success_time(metrics, curve, p.success_coverage)
    stall = (longest_stall(curve[0], curve[1], sim_t, p.stall_min_gain)
             if curve is not None else None)
    issued = int(metrics.get("goals_issued") or 0)
    aborted = int(metrics.get("goals_aborted") or 0)
    details = {"coverage_final": cov, "sim_time_s": sim_t, "t_success_s": t_ok,
               "longest_stall_s": stall[0] if stall else None,
               "stall_from_s": stall[1] if stall else None,
               "goals_issued": issued, "goals_aborted": aborted}
    pct = f"{100 * p.success_coverage:g} %"
    if t_ok is not None:
        return Label("ok", f"{pct} coverage at {t_ok:.1f} s", details)
    if end == "done":
        return Label("early_done", f"exploration done at {sim_t:.1f} s with coverage "
                     f"{cov:.3f} < {p.success_coverage:g}", details)
    if stall is not None and stall[0] >= p.stall_s - 1e-6:
        return Label("stalled", f"coverage rose < {p.stall_min_gain:g} for {stall[0]:.1f} s "
                     f"from {stall[1]:.1f} s (>= {p.stall_s:g} s); final {cov:.3f}", details)
    if issued > 0 and aborted > p.abort_fraction * issued:
        return Label("aborts", f"{aborted} of {issued} issued goals aborted "
                     f"(> {p.abort_fraction:g}); final {cov:.3f}", details)
    why = (f"longest stretch without gain {stall[0]:.1f} s" if stall is not None
           else "no coverage curve")
    return Label("window", f"window ended at {sim_t:.1f} s with coverage {cov:.3f}, still "
                 f"gaining ({why})", details)


def write_label(folder: str | Path, label: Label, *, params: LabelParams | None = None,
                traceback: str | None = None, failed_run: bool = False) -> Path:
    """``benchmark.json`` beside metrics.json (never touching metrics.json); ``failed_run``
    marks the record of an episode that left no valid metrics.json."""
    rec: dict[str, Any] = {"schema": LABEL_SCHEMA, "label": label.label, "reason": label.reason,
                           "details": label.details, "failed_run": failed_run}
    if params is not None:
        rec["params"] = asdict(params)
    if traceback:
        rec["traceback"] = traceback
    return ef.write_json(Path(folder) / LABEL_FILE, rec)


def read_label(folder: str | Path) -> dict | None:
    try:
        rec = json.loads((Path(folder) / LABEL_FILE).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("schema") == LABEL_SCHEMA else None


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True)
class EpisodeRecord:
    """One labelled episode of a benchmark."""

    variant: str
    layout: str  # folder name (layout slug)
    family: str
    seed: int
    folder: Path
    metrics: dict | None
    curve: tuple[np.ndarray, np.ndarray] | None
    label: Label


def _read_curve(folder: Path) -> tuple[np.ndarray, np.ndarray] | None:
    p = folder / ef.COVERAGE_FILE
    try:
        return ef.read_coverage_csv(p) if p.exists() else None
    except (OSError, ValueError):
        return None


def load_episode(folder: str | Path, variant: str, layout_slug: str, family: str, seed: int,
                 params: LabelParams = LabelParams(), *, write: bool = True) -> EpisodeRecord | None:
    """The labelled episode of a folder: from metrics.json when valid (the label is written to
    benchmark.json with ``write``), else a crash that benchmark.json recorded; None when the
    episode has not been run (to its end) yet."""
    folder = Path(folder)
    metrics = ex.read_metrics(folder)
    if metrics is None:
        rec = read_label(folder)
        if rec is None or rec.get("label") != "crashed" or not rec.get("failed_run"):
            return None
        return EpisodeRecord(variant, layout_slug, family, seed, folder, None, None,
                             Label("crashed", str(rec.get("reason", "")), rec.get("details") or {}))
    curve = _read_curve(folder)
    label = label_episode(metrics, curve, params)
    if write:
        write_label(folder, label, params=params)
    return EpisodeRecord(variant, layout_slug, family, seed, folder, metrics, curve, label)


def write_crash(folder: str | Path, error: str, traceback: str | None = None) -> Path:
    """Record a failed episode (no valid metrics.json) in its folder's benchmark.json."""
    return write_label(folder, label_episode(None, None, error=error), traceback=traceback,
                       failed_run=True)


def collect(root: str | Path, plan: dict | None = None,
            params: LabelParams = LabelParams(), *, write: bool = True
            ) -> tuple[list[EpisodeRecord], list[tuple[str, str, int]]]:
    """``(labelled episodes, pending (variant, layout slug, seed))`` of a benchmark folder:
    those its plan names, else every ``<variant>/<layout>/seed-NNN`` folder found."""
    root = Path(root)
    out: list[EpisodeRecord] = []
    pending: list[tuple[str, str, int]] = []
    if plan is not None:
        seed = int(plan["episode_seed"])
        for entry in plan["layouts"]:
            for v in plan["variants"]:
                folder = ex.episode_dir(root, v, entry["layout"], seed)
                r = load_episode(folder, v, entry["slug"], entry["family"], seed, params, write=write)
                (out.append(r) if r is not None else pending.append((v, entry["slug"], seed)))
        return out, pending
    for folder in sorted(root.glob("*/*/seed-*")):
        try:
            seed = int(folder.name.split("-", 1)[1])
        except ValueError:
            continue
        v, slug = folder.parent.parent.name, folder.parent.name
        r = load_episode(folder, v, slug, slug_family(slug), seed, params, write=write)
        (out.append(r) if r is not None else pending.append((v, slug, seed)))
    return out, pending


# ---------------------------------------------------------------------------- running
def run_benchmark(plan: list[ex.PlannedEpisode], root: str | Path,
                  run_episode: ex.EpisodeFn, params: LabelParams = LabelParams(), *,
                  families: dict[str, str] | None = None,
                  on_start: Callable[[ex.PlannedEpisode], None] | None = None,
                  on_done: Callable[[int, int, ex.PlannedEpisode, str, Label], None] | None = None
                  ) -> ex.RunReport:
    """Run the planned episodes not finished yet (:func:`experiment.run_plan`), label each
    (``benchmark.json`` in its folder) and call ``on_done(i, n, episode, outcome, label)``.
    An episode that raises is recorded as crashed, with its error, and the rest still run."""
    import traceback as tb

    errors: dict[Path, tuple[str, str]] = {}
    families = families or {}

    def one(ep: ex.PlannedEpisode, folder: Path) -> None:
        if on_start is not None:
            on_start(ep)
        (folder / LABEL_FILE).unlink(missing_ok=True)
        try:
            run_episode(ep, folder)
        except Exception as exc:  # noqa: BLE001 - any failure is a crashed episode
            errors[folder] = (f"{type(exc).__name__}: {exc}", tb.format_exc())

    def progress(i: int, n: int, ep: ex.PlannedEpisode, outcome: str) -> None:
        folder = ex.episode_dir(root, ep.variant, ep.layout, ep.seed)
        fam = families.get(ep.layout, layout_family(ep.layout))
        rec = None
        if outcome != "failed":
            rec = load_episode(folder, ep.variant, folder.parent.name, fam, ep.seed, params)
        if rec is None:
            err, trace = errors.get(folder, (f"no valid {ef.METRICS_FILE} after the episode", None))
            write_crash(folder, err, trace)
            label = label_episode(None, error=err)
        else:
            label = rec.label
        if on_done is not None:
            on_done(i, n, ep, outcome, label)

    return ex.run_plan(plan, root, one, progress=progress)


# ---------------------------------------------------------------------------- summaries
def _num(m: dict | None, key: str) -> float | None:
    v = (m or {}).get(key)
    if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def goal_switches_total(metrics: dict | None) -> int | None:
    """Sum of ``goal_switches`` (reason -> count) when the metrics carry it, else None."""
    g = (metrics or {}).get("goal_switches")
    if isinstance(g, dict):
        return int(sum(v for v in g.values() if isinstance(v, (int, float))))
    if isinstance(g, (int, float)) and not isinstance(g, bool):
        return int(g)
    return None


def censored_t90(rec: EpisodeRecord, window_s: float, params: LabelParams = LabelParams()
                 ) -> tuple[float, bool] | None:
    """``(T90, censored)``: the time to ``success_coverage``, or the episode's window length
    where it never got there; None without metrics."""
    if rec.metrics is None:
        return None
    t = success_time(rec.metrics, rec.curve, params.success_coverage)
    if t is not None:
        return t, False
    w = _num(rec.metrics, "window_s")
    return (w if w is not None else float(window_s)), True


def quantiles(values: Iterable[float], censored: Iterable[bool] | None = None) -> dict:
    """n, median, 25th and 75th percentile (numpy's linear rule); with ``censored`` flags
    (censored values are the largest), which of the three are lower bounds."""
    x = np.asarray(list(values), dtype=np.float64)
    n = int(x.size)
    out: dict[str, Any] = {"n": n, "median": None, "q25": None, "q75": None}
    if not n:
        return out
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    out.update(median=float(med), q25=float(q25), q75=float(q75))
    if censored is not None:
        n_cens = int(np.sum(list(censored)))
        out["censored"] = n_cens
        # a quantile at position p of the sorted values reads sorted[ceil(p)]: censored when
        # that is one of the n_cens largest
        out["lower_bound"] = {k: bool(n_cens and math.ceil((n - 1) * q) >= n - n_cens)
                              for k, q in (("q25", 0.25), ("median", 0.5), ("q75", 0.75))}
    return out


def group_stats(records: list[EpisodeRecord], window_s: float,
                params: LabelParams = LabelParams()) -> dict:
    """The summary row of a group of episodes (one strategy, one family or all)."""
    n = len(records)
    counts = {lab: sum(r.label.label == lab for r in records) for lab in LABELS}
    with_m = [r for r in records if r.metrics is not None]
    t_ok = [censored_t90(r, window_s, params)[0] for r in records if r.label.label == "ok"]
    cens = [censored_t90(r, window_s, params) for r in with_m]
    cov = [v for v in (_num(r.metrics, "coverage_final") for r in with_m) if v is not None]
    path = [v for v in (_num(r.metrics, "path_length_m") for r in with_m) if v is not None]

    def mean(key: str) -> float | None:
        v = [x for x in (_num(r.metrics, key) for r in with_m) if x is not None]
        return float(np.mean(v)) if v else None

    def total(key: str) -> int:
        return int(sum(x for x in (_num(r.metrics, key) for r in with_m) if x is not None))

    def spread(key: str, *stats: str) -> dict[str, float | None]:
        """``<key>_<stat>`` of the episodes that have the metric (localization and map
        accuracy: null in an episode without SLAM or without a map)."""
        v = [x for x in (_num(r.metrics, key) for r in with_m) if x is not None]
        fns = {"median": np.median, "max": np.max, "mean": np.mean, "min": np.min}
        base, unit = (key[:-2], "_m") if key.endswith("_m") else (key, "")
        return {f"{base}_{st}{unit}": float(fns[st](v)) if v else None for st in stats}

    switches = [s for s in (goal_switches_total(r.metrics) for r in with_m) if s is not None]
    return {
        "episodes": n, "with_metrics": len(with_m), "ok": counts["ok"],
        "success_rate": counts["ok"] / n if n else None, "labels": counts,
        "t90_ok_s": quantiles(t_ok),
        "t90_censored_s": quantiles([c[0] for c in cens], [c[1] for c in cens]),
        "coverage_mean": float(np.mean(cov)) if cov else None,
        "coverage_min": float(np.min(cov)) if cov else None,
        "path_length_mean_m": float(np.mean(path)) if path else None,
        "goals_issued_mean": mean("goals_issued"), "goals_succeeded_mean": mean("goals_succeeded"),
        "goals_canceled_mean": mean("goals_canceled"), "goals_aborted_mean": mean("goals_aborted"),
        "collisions_sum": total("collisions"), "degraded_ticks_sum": total("degraded_ticks"),
        "goal_switches_mean": float(np.mean(switches)) if switches else None,
        "goal_switches_runs": len(switches),
        "slam_runs": sum(_num(r.metrics, "ate_rmse_m") is not None for r in with_m),
        **spread("ate_rmse_m", "median", "max"), **spread("odom_ate_rmse_m", "median", "max"),
        **spread("map_precision", "mean", "min"), **spread("map_recall", "mean", "min"),
    }


def summary_tables(records: list[EpisodeRecord], variants: Iterable[str],
                   families: Iterable[str], window_s: float,
                   params: LabelParams = LabelParams()) -> dict[str, dict[str, dict]]:
    """``{variant: {family or "all": group_stats}}`` (families with no episode left out)."""
    out: dict[str, dict[str, dict]] = {}
    for v in variants:
        rv = [r for r in records if r.variant == v]
        out[v] = {f: group_stats([r for r in rv if r.family == f], window_s, params)
                  for f in families if any(r.family == f for r in rv)}
        out[v][ALL] = group_stats(rv, window_s, params)
    return out


def compare(records: list[EpisodeRecord], a: str, b: str, window_s: float, *,
            family: str | None = None, rng: np.random.Generator, n_boot: int = 10_000,
            params: LabelParams = LabelParams()) -> dict:
    """Paired comparison of strategy ``b`` with ``a`` over the (layout, seed) pairs where both
    have metrics: T90 censored at the window (:func:`censored_t90`); ``d = T90_a - T90_b``, so
    a win is ``b`` faster; the geometric mean of the per-pair ratio ``T90_b / T90_a``
    (``exp`` of the mean log ratio) with the bootstrap interval of the mean log ratio mapped by
    ``exp``; the mean coverage difference ``b - a`` with its bootstrap interval."""
    def index(v: str) -> dict[tuple[str, int], EpisodeRecord]:
        return {(r.layout, r.seed): r for r in records if r.variant == v and r.metrics is not None
                and (family is None or r.family == family)}

    ia, ib = index(a), index(b)
    keys = sorted(set(ia) & set(ib))
    ta = np.array([censored_t90(ia[k], window_s, params)[0] for k in keys], dtype=np.float64)
    tb = np.array([censored_t90(ib[k], window_s, params)[0] for k in keys], dtype=np.float64)
    ca = np.array([_num(ia[k].metrics, "coverage_final") or 0.0 for k in keys])
    cb = np.array([_num(ib[k].metrics, "coverage_final") or 0.0 for k in keys])
    d = ta - tb
    pos = (ta > 0) & (tb > 0)
    log_r = np.log(tb[pos] / ta[pos])
    ci_r = stats.bootstrap_ci(log_r, rng, n_boot)
    dc = cb - ca
    ci_c = stats.bootstrap_ci(dc, rng, n_boot)
    st = stats.sign_test(d)
    return {"a": a, "b": b, "family": family or ALL, "n_pairs": len(keys),
            "pairs": [list(k) for k in keys],
            "b_faster": st["wins"], "a_faster": st["losses"], "ties": st["ties"],
            "sign_p": st["sign_p"], "wilcoxon_p": stats.wilcoxon_p(d) if d.size else None,
            "t90_ratio_geomean": float(np.exp(log_r.mean())) if log_r.size else None,
            "t90_ratio_median": float(np.median(tb[pos] / ta[pos])) if log_r.size else None,
            "t90_ratio_ci95": [math.exp(ci_r[0]), math.exp(ci_r[1])] if ci_r else None,
            "coverage_diff_mean": float(dc.mean()) if dc.size else None,
            "coverage_diff_ci95": list(ci_c) if ci_c else None}


def faster_name(group: Iterable[str]) -> str:
    """The name of the arm :func:`faster_of` makes of ``group``."""
    return f"faster of {', '.join(group)}"


def check_faster_of(faster: Iterable[str], variants: Iterable[str]) -> None:
    """Raise :class:`BenchmarkInputError` unless ``faster`` names two or more of ``variants``."""
    faster, variants = tuple(faster), tuple(variants)
    if len(set(faster)) < 2 or not set(faster) <= set(variants):
        raise BenchmarkInputError(f"--faster-of needs two or more of the variants "
                                  f"{', '.join(variants)}, got {','.join(faster)!r}")


def faster_of(records: list[EpisodeRecord], group: tuple[str, ...], window_s: float,
              params: LabelParams = LabelParams()) -> list[EpisodeRecord]:
    """An arm that on every (layout, seed) where each variant of ``group`` has metrics takes
    the episode of the one with the least censored T90 (:func:`censored_t90`; a tie goes to
    the one listed first), named :func:`faster_name`: "the faster of baseline and
    proposed", against which a new strategy is judged pair by pair."""
    by: dict[tuple[str, int], dict[str, EpisodeRecord]] = {}
    for r in records:
        if r.variant in group and r.metrics is not None:
            by.setdefault((r.layout, r.seed), {})[r.variant] = r
    name = faster_name(group)
    out = []
    for key in sorted(by):
        found = by[key]
        if len(found) < len(group):
            continue
        best = min(group, key=lambda v: censored_t90(found[v], window_s, params)[0])
        out.append(replace(found[best], variant=name))
    return out


def comparison_pairs(variants: list[str], reference: str) -> list[tuple[str, str]]:
    """``(a, b)`` pairs: each variant against the reference (``b``), or every pair ("all")."""
    if reference == ALL:
        return [(variants[i], variants[j]) for i in range(len(variants))
                for j in range(i + 1, len(variants))]
    return [(v, reference) for v in variants if v != reference]


def summarise_records(records: list[EpisodeRecord], *, variants: list[str], families: list[str],
                      window_s: float, reference: str, pending: list | None = None,
                      params: LabelParams = LabelParams(), n_boot: int = 10_000,
                      seed: int = 0, faster: tuple[str, ...] = ()) -> dict:
    """Everything benchmark.json holds: settings, tables, comparisons, episodes. With
    ``faster`` (two or more of the variants), every other variant is also compared with
    :func:`faster_of` them."""
    rng = np.random.default_rng(seed)
    fams = [f for f in families if any(r.family == f for r in records)]
    pairs = comparison_pairs(variants, reference)
    compared = records
    if faster:
        check_faster_of(faster, variants)
        compared = records + faster_of(records, tuple(faster), window_s, params)
        pairs += [(faster_name(faster), v) for v in variants if v not in faster]
    comps = []
    for a, b in pairs:
        for fam in [None, *fams] if len(fams) > 1 else [None]:
            comps.append(compare(compared, a, b, window_s, family=fam, rng=rng, n_boot=n_boot,
                                 params=params))
    episodes = []
    for r in records:
        m = r.metrics or {}
        t = censored_t90(r, window_s, params)
        episodes.append({
            "variant": r.variant, "layout": r.layout, "family": r.family, "seed": r.seed,
            "folder": str(r.folder), "label": r.label.label, "reason": r.label.reason,
            "coverage_final": _num(m, "coverage_final"), "t90_s": t[0] if t and not t[1] else None,
            "path_length_m": _num(m, "path_length_m"),
            "goals": {k: m.get(f"goals_{k}") for k in ("issued", "succeeded", "canceled", "aborted")},
            "collisions": m.get("collisions"), "degraded_ticks": m.get("degraded_ticks"),
            "goal_switches": goal_switches_total(r.metrics), "end_reason": m.get("end_reason"),
            **{k: _num(m, k) for k in EPISODE_LOCALIZATION}})
    return {
        "schema": SUMMARY_SCHEMA, "variants": variants, "families": fams, "window_s": window_s,
        "reference": reference, "faster_of": list(faster),
        "label_params": asdict(params), "labels": list(LABELS),
        "episodes_labelled": len(records), "pending": [list(p) for p in (pending or [])],
        "tables": summary_tables(records, variants, fams, window_s, params),
        "comparisons": comps,
        "settings": {"bootstrap_resamples": n_boot, "bootstrap_seed": seed,
                     "sign_test": stats.SIGN_MODE, "wilcoxon": stats.WILCOXON_MODE,
                     "t90_censoring": "an episode that never reached the success coverage counts "
                                      "as its window length",
                     "t90_ratio": "geometric mean of per-pair T90_b / T90_a; bootstrap interval "
                                  "of the mean log ratio, exponentiated; and the median of the "
                                  "per-pair ratios",
                     "coverage_diff": "mean of per-pair coverage_final b - a"},
        "episodes": episodes,
    }


# ---------------------------------------------------------------------------- markdown
def _f(x: float | None, digits: int = 3) -> str:
    return stats.fmt(x, digits)


def _t(q: dict) -> str:
    if not q["n"]:
        return "n/a"
    lb = q.get("lower_bound") or {}

    def one(k: str) -> str:
        return ("≥" if lb.get(k) else "") + _f(q[k])

    return f"{one('median')} [{one('q25')}, {one('q75')}]"


LABEL_MEANINGS = {
    "crashed": "no valid metrics.json, normal_termination false, or complete false",
    "ok": "coverage reached {success} of the reachable area within the window (t90_s set)",
    "early_done": "ended by the scheduler's \"done\" (no frontier left) below {success}",
    "stalled": "best coverage rose < {gain} (absolute) for >= {stall} s of sim time, within the "
               "episode (up to its end)",
    "aborts": "more than {abort} of the issued goals aborted",
    "window": "none of the above: still gaining coverage when the window ended",
}


def to_markdown(s: dict, *, title: str = "Exploration benchmark", table4_md: str | None = None,
                notes: Iterable[str] = ()) -> str:
    """benchmark.md of :func:`summarise_records`' output."""
    p = s["label_params"]
    fmt_args = {"success": f"{p['success_coverage']:g}", "gain": f"{p['stall_min_gain']:g}",
                "stall": f"{p['stall_s']:g}", "abort": f"{p['abort_fraction']:g}"}
    lines = [f"# {title}", "",
             f"Window {s['window_s']:g} s of sim time; variants {', '.join(s['variants'])}; "
             f"families {', '.join(s['families']) or 'none'}; {s['episodes_labelled']} episodes "
             f"labelled, {len(s['pending'])} not run yet.", *notes, "",
             "## Labels (first match wins, in this order)", "", "| label | meaning |", "|---|---|"]
    lines += [f"| `{lab}` | {LABEL_MEANINGS[lab].format(**fmt_args)} |" for lab in LABELS]
    lines += ["", "## Per strategy and family", "",
              "Success = ok / episodes. T90 (s): median [IQR]; *ok* over successful episodes "
              "only, *censored* over every episode with metrics, one that never reached "
              f"{fmt_args['success']} counting as its window length (≥: a lower bound, it "
              "involves censored episodes). Coverage: final coverage mean / min. Goals: mean "
              "issued / succeeded / canceled / aborted per episode. Collisions and degraded "
              "ticks: sums. Goal switches: mean per episode of the runs that report them. ATE: "
              "the SLAM estimate's absolute trajectory error RMSE, median / worst over the runs "
              "with SLAM (n), and the raw odometry's over every run; map precision / recall: "
              "mean / min (docs/architecture.md Metrics).", "",
              "| strategy | family | episodes | success | " + " | ".join(LABELS)
              + " | T90 ok | T90 censored | coverage | path (m) | goals i/s/c/a | collisions "
              "| degraded | goal switches | ATE (m) | odom ATE (m) | map precision | map recall |",
              "|---|---|---|---|" + "---|" * len(LABELS) + "---|" * 12]
    for v, fams in s["tables"].items():
        for fam, g in fams.items():
            if not g["episodes"]:
                continue
            goals = "/".join(_f(g[f"goals_{k}_mean"], 3)
                             for k in ("issued", "succeeded", "canceled", "aborted"))
            sr = f"{g['ok']}/{g['episodes']} ({100 * g['success_rate']:.0f} %)"
            gs = (f"{_f(g['goal_switches_mean'])} (n={g['goal_switches_runs']})"
                  if g["goal_switches_runs"] else "n/a")
            fam_cell = f"**{fam}**" if fam == ALL else fam
            lines.append(
                f"| {v} | {fam_cell} | {g['episodes']} | {sr} | "
                + " | ".join(str(g["labels"][lab]) for lab in LABELS)
                + f" | {_t(g['t90_ok_s'])} (n={g['t90_ok_s']['n']}) | {_t(g['t90_censored_s'])} "
                f"| {_f(g['coverage_mean'])} / {_f(g['coverage_min'])} "
                f"| {_f(g['path_length_mean_m'])} | {goals} | {g['collisions_sum']} "
                f"| {g['degraded_ticks_sum']} | {gs} "
                f"| {_f(g['ate_rmse_median_m'])} / {_f(g['ate_rmse_max_m'])} (n={g['slam_runs']}) "
                f"| {_f(g['odom_ate_rmse_median_m'])} / {_f(g['odom_ate_rmse_max_m'])} "
                f"| {_f(g['map_precision_mean'])} / {_f(g['map_precision_min'])} "
                f"| {_f(g['map_recall_mean'])} / {_f(g['map_recall_min'])} |")
    comps = s["comparisons"]
    lines += ["", "## Paired comparisons", ""]
    if comps:
        st = s["settings"]
        lines += [f"Pairs: the same layout and episode seed, both with metrics. T90 censored at "
                  f"the window; *b faster* = wins of b. Sign test: {st['sign_test']}; Wilcoxon: "
                  f"{st['wilcoxon']}; on T90_a - T90_b. T90 ratio b/a: {st['t90_ratio']}. "
                  f"Δ coverage: {st['coverage_diff']}. 95 % bootstrap intervals, "
                  f"{st['bootstrap_resamples']} resamples of the pairs, seed "
                  f"{st['bootstrap_seed']}.", "",
                  "| a | b | family | pairs | b faster / a faster / ties | sign p | Wilcoxon p "
                  "| T90 ratio b/a [95 % CI] | T90 ratio b/a, median | Δ coverage b − a [95 % CI] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in comps:
            r, rc = c["t90_ratio_ci95"], c["coverage_diff_ci95"]
            ratio = _f(c["t90_ratio_geomean"]) + (f" [{_f(r[0])}, {_f(r[1])}]" if r else "")
            dcov = _f(c["coverage_diff_mean"]) + (f" [{_f(rc[0])}, {_f(rc[1])}]" if rc else "")
            fam = f"**{c['family']}**" if c["family"] == ALL else c["family"]
            lines.append(f"| {c['a']} | {c['b']} | {fam} | {c['n_pairs']} | {c['b_faster']} / "
                         f"{c['a_faster']} / {c['ties']} | {stats.fmt_p(c['sign_p'])} | "
                         f"{stats.fmt_p(c['wilcoxon_p'])} | {ratio} | "
                         f"{_f(c.get('t90_ratio_median'))} | {dcov} |")
    else:
        lines.append("One strategy only: nothing to compare.")
    if table4_md:
        lines += ["", table4_md.replace("## Table 4", "## Table 4 (experiment.summarise)", 1)
                  .replace("\n### ", "\n#### ").rstrip()]
    lines += ["", "## Episodes", "",
              "| layout | family | variant | label | coverage | T90 (s) | goals i/s/c/a "
              "| collisions | goal switches | ATE (m) | odom ATE (m) | map P / R | reason |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    fam_order = {f: i for i, f in enumerate(s["families"])}
    var_order = {v: i for i, v in enumerate(s["variants"])}
    for e in sorted(s["episodes"], key=lambda e: (fam_order.get(e["family"], 99), e["layout"],
                                                  e["seed"], var_order.get(e["variant"], 99))):
        g = e["goals"]
        goals = "/".join("-" if g[k] is None else str(g[k])
                         for k in ("issued", "succeeded", "canceled", "aborted"))
        gs = "-" if e["goal_switches"] is None else str(e["goal_switches"])
        reason = e["reason"].replace("|", "/").replace("\n", " ")
        reason = reason if len(reason) <= 200 else reason[:199] + "…"
        lines.append(f"| {e['layout']} | {e['family']} | {e['variant']} | `{e['label']}` "
                     f"| {_f(e['coverage_final'])} | {_f(e['t90_s'], 4)} | {goals} "
                     f"| {'-' if e['collisions'] is None else e['collisions']} | {gs} "
                     f"| {_f(e.get('ate_rmse_m'))} | {_f(e.get('odom_ate_rmse_m'))} "
                     f"| {_f(e.get('map_precision'))} / {_f(e.get('map_recall'))} | {reason} |")
    if s["pending"]:
        lines += ["", "Not run yet: " + ", ".join(f"{v}/{lay}/seed-{sd:03d}"
                                                  for v, lay, sd in s["pending"])]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- figure
def figure(records: list[EpisodeRecord], summary: dict, path: str | Path,
           step_s: float | None = None) -> Path:
    """benchmark.png: coverage over sim time per family (and all), the median and the
    interquartile band per strategy; below, success rates per strategy and family."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.experiment.figures import ARM_COLOURS, resample_curve

    variants, window = summary["variants"], float(summary["window_s"])
    fams = [*summary["families"], ALL] if len(summary["families"]) > 1 else [ALL]
    step = step_s or max(window / 300.0, 0.1)
    grid = np.arange(0.0, window + step / 2, step)
    fig = plt.figure(figsize=(max(8.0, 3.6 * len(fams)), 7.5))
    gs = fig.add_gridspec(2, len(fams), height_ratios=[1.3, 1.0])
    colour = {v: ARM_COLOURS[i % len(ARM_COLOURS)] for i, v in enumerate(variants)}
    for j, fam in enumerate(fams):
        ax = fig.add_subplot(gs[0, j])
        for v in variants:
            curves = [r.curve for r in records if r.variant == v and r.curve is not None
                      and len(r.curve[0]) and (fam == ALL or r.family == fam)]
            if not curves:
                continue
            ys = np.stack([resample_curve(t, c, grid) for t, c in curves])
            q25, med, q75 = np.percentile(ys, [25, 50, 75], axis=0)
            ax.plot(grid, med, color=colour[v], label=f"{v} (n={len(curves)})")
            ax.fill_between(grid, q25, q75, color=colour[v], alpha=0.2, lw=0)
        ax.axhline(summary["label_params"]["success_coverage"], color="0.5", ls=":", lw=1)
        ax.set_title(fam)
        ax.set_xlim(0.0, window)
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("sim time (s)")
        if j == 0:
            ax.set_ylabel("coverage (median, IQR band)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=7)
    ax = fig.add_subplot(gs[1, :])
    width = 0.8 / max(len(variants), 1)
    x = np.arange(len(fams))
    for i, v in enumerate(variants):
        rates = [(summary["tables"].get(v, {}).get(f) or {}).get("success_rate") for f in fams]
        h = [r if r is not None else 0.0 for r in rates]
        bars = ax.bar(x + (i - (len(variants) - 1) / 2) * width, h, width, color=colour[v], label=v)
        for b, r in zip(bars, rates):
            if r is None:
                b.set_hatch("//")
                b.set_alpha(0.3)
    ax.set_xticks(x, fams)
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel(f"success rate (coverage ≥ {summary['label_params']['success_coverage']:g})")
    ax.legend(loc="upper right", fontsize=8, ncol=len(variants))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


# ---------------------------------------------------------------------------- all of it
def summarise_benchmark(root: str | Path, *, variants: list[str] | None = None,
                        reference: str | None = None, window_s: float | None = None,
                        params: LabelParams = LabelParams(), n_boot: int = 10_000, seed: int = 0,
                        table4: bool = True, notes: Iterable[str] = (),
                        faster: tuple[str, ...] = ()) -> dict[str, Path]:
    """Label every episode of a benchmark folder and write benchmark.md, benchmark.json and
    benchmark.png (and Table 4 when baseline and proposed both have episodes); returns the
    written paths. The plan file, when present, names variants, layouts and the window."""
    root = Path(root)
    plan = read_plan(root)
    records, pending = collect(root, plan, params)
    asked = reference
    if plan is not None:
        variants = variants or list(plan["variants"])
        window = float(window_s if window_s is not None else plan["window_s"])
        families = list(dict.fromkeys(e["family"] for e in plan["layouts"]))
        reference = reference or plan.get("reference") or variants[-1]
        title = f"Exploration benchmark: suite {plan['suite']}" if plan.get("suite") \
            else "Exploration benchmark"
    else:
        found = list(dict.fromkeys(r.variant for r in records))
        variants = variants or found
        if not variants:
            raise ValueError(f"no benchmark episodes under {root}")
        ws = [_num(r.metrics, "window_s") for r in records]
        ws = [w for w in ws if w is not None]
        window = float(window_s if window_s is not None else (max(ws) if ws else DEFAULT_WINDOW_S))
        families = list(dict.fromkeys([*FAMILIES, *(r.family for r in records)]))
        reference = reference or variants[-1]
        title = "Exploration benchmark"
    if reference != ALL and reference not in variants:
        if asked is not None:
            raise ValueError(f"reference {reference!r} is not one of {variants}")
        # The plan's reference is another run's (a folder two runs filled): take the last.
        reference = variants[-1]
    records = [r for r in records if r.variant in variants]
    s = summarise_records(records, variants=list(variants), families=families, window_s=window,
                          reference=reference, pending=pending, params=params, n_boot=n_boot,
                          seed=seed, faster=tuple(faster))
    written: dict[str, Path] = {}
    t4_md = None
    arms = ("baseline", "proposed")
    if table4 and all(a in variants and any(r.variant == a and r.metrics is not None
                                            for r in records) for a in arms):
        try:
            t4 = ex.summarise(root, arms, window_s=window, seed=seed, n_boot=n_boot)
            written.update(t4)
            t4_md = t4["table4.md"].read_text()
            s["table4"] = {k: str(v) for k, v in t4.items()}
        except ValueError as exc:
            t4_md = f"## Table 4\n\nnot written: {exc}\n"
    written[SUMMARY_JSON] = root / SUMMARY_JSON
    written[SUMMARY_JSON].write_text(json.dumps(s, indent=1, allow_nan=False) + "\n")
    written[SUMMARY_MD] = root / SUMMARY_MD
    written[SUMMARY_MD].write_text(to_markdown(s, title=title, table4_md=t4_md, notes=notes))
    written[FIGURE] = figure(records, s, root / FIGURE)
    return written
