"""Paired statistics of an experiment: the paper's Table 4 and Table 5, and our extra rows.

Input: lists of metrics dicts, as ``metrics.json`` holds them (:mod:`services.recorder.metrics`).
Two arms are paired run by run: by ``meta.layout`` and ``meta.seed`` where every run names
them, else by position. Per row and pair the difference is ``proposed - baseline``; pairs where
either value is missing (``null``) are left out of that row and counted.

Tests, all two-sided:

- sign test: wins (d > 0) against losses (d < 0), ties (d = 0) dropped, exact binomial
  p-value ``scipy.stats.binomtest(wins, wins + losses, 0.5)``; ``None`` without any non-tie;
- Wilcoxon signed-rank: ``scipy.stats.wilcoxon(d, zero_method="wilcox", method="auto")``:
  zero differences are dropped; exact null distribution for up to 50 differences without
  ties, else scipy's choice (permutations up to 13, the normal approximation beyond);
  ``None`` when every difference is zero;
- bootstrap: percentile 95 % interval of the mean paired difference over ``n_boot``
  resamples of the pairs with replacement, from a seeded ``numpy.random.Generator``.

T90 of a run that never reaches 90 % coverage is set to the run's window length
(``window_s`` of its metrics, else the ``window_s`` argument) and flagged as censored.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

WILCOXON_MODE = "zero_method=wilcox (zero differences dropped), method=auto"
SIGN_MODE = "exact binomial, ties dropped"


@dataclass(frozen=True)
class Row:
    """One row of a table: a metrics.json key and how to show it."""

    key: str
    label: str
    group: str = "ours"  # "paper" | "ours"
    count: bool = False  # a 0/1 outcome shown as k/N (normal terminations)
    censor_at_window: bool = False  # None means "not reached": the window length, flagged


PAPER_ROWS = (
    Row("normal_termination", "Normal terminations", "paper", count=True),
    Row("activation_ratio", "Activation ratio", "paper"),
    Row("verified_observations", "Verified observations per run", "paper"),
    Row("semantic_updates", "Semantic-cell updates per run", "paper"),
    Row("completed_goals", "Completed goals per run", "paper"),
)
OUR_ROWS = (
    Row("coverage_final", "Coverage at the end"),
    Row("t90_s", "T90 (s) to 90 % coverage", censor_at_window=True),
    Row("path_length_m", "Path length (m)"),
    Row("goals_aborted", "Aborted goals"),
    Row("collisions", "Collisions"),
    Row("anchor_precision_final", "Anchor precision (end)"),
    Row("anchor_recall_final", "Anchor recall (end)"),
    Row("anchor_precision_mean", "Anchor precision (time mean)"),
    Row("anchor_recall_mean", "Anchor recall (time mean)"),
)
TABLE4_ROWS = PAPER_ROWS + OUR_ROWS
TABLE5_ROWS = PAPER_ROWS + OUR_ROWS[:3]


# ---------------------------------------------------------------------------- values
def row_values(runs: list[dict], row: Row,
               window_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(values, censored)``: float64 ``(n,)`` (NaN where missing) and bool ``(n,)``."""
    vals = np.full(len(runs), np.nan)
    censored = np.zeros(len(runs), bool)
    for i, run in enumerate(runs):
        if not isinstance(run, dict):
            raise ValueError(f"run {i} is {type(run).__name__}, not a metrics dict")
        v = run.get(row.key)
        if v is None and row.censor_at_window:
            w = run.get("window_s") if run.get("window_s") is not None else window_s
            if w is not None:
                vals[i], censored[i] = float(w), True
            continue
        if v is None:
            continue
        if isinstance(v, bool) or isinstance(v, (int, float)):
            vals[i] = float(v)
        else:
            raise ValueError(f"run {i}: {row.key} is {v!r}, not a number")
    return vals, censored


def summary(values: np.ndarray) -> dict:
    """n, mean, SD (n - 1), median, min, max of the finite values (None where undefined)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    return {"n": n,
            "mean": float(x.mean()) if n else None,
            "sd": float(x.std(ddof=1)) if n > 1 else None,
            "median": float(np.median(x)) if n else None,
            "min": float(x.min()) if n else None,
            "max": float(x.max()) if n else None,
            "sum": float(x.sum()) if n else 0.0}


def sign_test(d: np.ndarray) -> dict:
    """Wins, losses, ties of the differences ``d`` and the two-sided exact sign-test p."""
    d = np.asarray(d, dtype=np.float64)
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    ties = int((d == 0).sum())
    p = float(stats.binomtest(wins, wins + losses, 0.5).pvalue) if wins + losses else None
    return {"wins": wins, "losses": losses, "ties": ties, "sign_p": p}


def wilcoxon_p(d: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p of the differences (see the module docstring)."""
    d = np.asarray(d, dtype=np.float64)
    if not np.any(d != 0):
        return None
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided",
                                method="auto").pvalue)


def bootstrap_ci(d: np.ndarray, rng: np.random.Generator, n_boot: int,
                 level: float = 0.95) -> tuple[float, float] | None:
    """Percentile interval of the mean of ``d`` over ``n_boot`` resamples with replacement."""
    d = np.asarray(d, dtype=np.float64)
    if d.size == 0:
        return None
    idx = rng.integers(0, d.size, size=(n_boot, d.size))
    means = d[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def paired(baseline: np.ndarray, proposed: np.ndarray, rng: np.random.Generator,
           n_boot: int) -> dict:
    """Paired statistics of ``proposed - baseline`` over pairs where both are finite."""
    b = np.asarray(baseline, dtype=np.float64)
    p = np.asarray(proposed, dtype=np.float64)
    ok = np.isfinite(b) & np.isfinite(p)
    d = p[ok] - b[ok]
    ci = bootstrap_ci(d, rng, n_boot)
    return {"n": int(d.size), "dropped": int((~ok).sum()),
            "mean_diff": float(d.mean()) if d.size else None,
            "sd_diff": float(d.std(ddof=1)) if d.size > 1 else None,
            "median_diff": float(np.median(d)) if d.size else None,
            **sign_test(d), "wilcoxon_p": wilcoxon_p(d),
            "ci95": list(ci) if ci is not None else None,
            "differences": [float(v) for v in d]}


# ---------------------------------------------------------------------------- pairing
def pair_key(run: dict) -> tuple[str, int] | None:
    meta = run.get("meta") or {}
    if "layout" in meta and "seed" in meta:
        return str(meta["layout"]), int(meta["seed"])
    return None


def pair_runs(a: list[dict], b: list[dict]) -> tuple[list[dict], list[dict], list]:
    """Runs of two arms in matching order, and their pair keys.

    By ``(meta.layout, meta.seed)`` when every run names them (runs without a partner are left
    out), else by position (then both lists must be equally long).
    """
    ka, kb = [pair_key(r) for r in a], [pair_key(r) for r in b]
    if all(k is not None for k in ka + kb):
        da, db = dict(zip(ka, a)), dict(zip(kb, b))
        if len(da) != len(a) or len(db) != len(b):
            raise ValueError("two runs of one arm share a (layout, seed)")
        keys = sorted(set(da) & set(db))
        return [da[k] for k in keys], [db[k] for k in keys], [list(k) for k in keys]
    if len(a) != len(b):
        raise ValueError(f"cannot pair {len(a)} runs with {len(b)} runs without meta.layout/seed")
    return list(a), list(b), list(range(len(a)))


# ---------------------------------------------------------------------------- tables
def paired_table(baseline: list[dict], proposed: list[dict], *,
                 arms: tuple[str, str] = ("baseline", "proposed"), window_s: float | None = None,
                 seed: int = 0, n_boot: int = 10_000, rows: tuple[Row, ...] = TABLE4_ROWS) -> dict:
    """Table 4: per arm summaries and paired statistics of every row (JSON-ready)."""
    b_runs, p_runs, keys = pair_runs(baseline, proposed)
    if not keys:
        raise ValueError("no pairs: the arms share no (layout, seed)")
    rng = np.random.default_rng(seed)
    out_rows = []
    for row in rows:
        bv, bc = row_values(b_runs, row, window_s)
        pv, pc = row_values(p_runs, row, window_s)
        out_rows.append({
            "key": row.key, "label": row.label, "group": row.group, "count": row.count,
            "arms": {arms[0]: summary(bv), arms[1]: summary(pv)},
            "censored": {arms[0]: int(bc.sum()), arms[1]: int(pc.sum())},
            "paired": paired(bv, pv, rng, n_boot),
        })
    return {"kind": "table4", "arms": list(arms), "n_pairs": len(keys), "pairs": keys,
            "unpaired": {arms[0]: len(baseline) - len(keys), arms[1]: len(proposed) - len(keys)},
            "settings": {"bootstrap_resamples": n_boot, "bootstrap_seed": seed,
                         "sign_test": SIGN_MODE, "wilcoxon": WILCOXON_MODE,
                         "difference": f"{arms[1]} - {arms[0]}"},
            "rows": out_rows}


def variants_table(runs: dict[str, list[dict]], *, baseline: str = "baseline",
                   window_s: float | None = None, seed: int = 0, n_boot: int = 10_000,
                   rows: tuple[Row, ...] = TABLE5_ROWS) -> dict:
    """Table 5: mean and SD per variant, and each variant's paired difference to ``baseline``
    (over the runs it shares with the baseline)."""
    if baseline not in runs:
        raise ValueError(f"no runs of the baseline variant {baseline!r}; have {sorted(runs)}")
    rng = np.random.default_rng(seed)
    variants = {}
    for name, vruns in runs.items():
        entry: dict[str, Any] = {"runs": len(vruns), "rows": {}}
        b_runs, v_runs, keys = pair_runs(runs[baseline], vruns)
        for row in rows:
            v, c = row_values(vruns, row, window_s)
            cell: dict[str, Any] = {**summary(v), "censored": int(c.sum())}
            if name != baseline:
                bv, _ = row_values(b_runs, row, window_s)
                pv, _ = row_values(v_runs, row, window_s)
                pr = paired(bv, pv, rng, n_boot)
                keep = ("n", "mean_diff", "ci95", "wins", "losses", "ties", "sign_p", "wilcoxon_p")
                cell["vs_baseline"] = {k: pr[k] for k in keep}
            entry["rows"][row.key] = cell
        entry["pairs_with_baseline"] = len(keys)
        variants[name] = entry
    return {"kind": "table5", "baseline": baseline, "variants": variants,
            "rows": [{"key": r.key, "label": r.label, "count": r.count} for r in rows],
            "settings": {"bootstrap_resamples": n_boot, "bootstrap_seed": seed,
                         "sign_test": SIGN_MODE, "wilcoxon": WILCOXON_MODE}}


# ---------------------------------------------------------------------------- output
def fmt(x: float | None, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if abs(x) >= 1000:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"


def fmt_p(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.3g}"


def _mean_sd(s: dict) -> str:
    return f"{fmt(s['mean'])} ± {fmt(s['sd'])}" if s["sd"] is not None else fmt(s["mean"])


def _count(s: dict) -> str:
    return f"{int(round(s['sum']))}/{s['n']}"


def to_markdown(table: dict) -> str:
    """A table of :func:`paired_table` or :func:`variants_table` as Markdown."""
    if table["kind"] == "table4":
        return _table4_md(table)
    if table["kind"] == "table5":
        return _table5_md(table)
    raise ValueError(f"unknown table kind {table.get('kind')!r}")


def _table4_md(t: dict) -> str:
    a, b = t["arms"]
    rows = {r["key"]: r for r in t["rows"]}
    lines = [f"## Table 4: {a} vs {b}, {t['n_pairs']} pairs", "",
             f"| | {a} | {b} |", "|---|---|---|"]
    if "normal_termination" in rows:
        r = rows["normal_termination"]
        lines.append(f"| Normal terminations | {_count(r['arms'][a])} | {_count(r['arms'][b])} |")
    act = rows.get("activation_ratio")
    if act is not None:
        for what, key in (("mean", "mean"), ("SD", "sd"), ("median", "median")):
            lines.append(f"| Activation ratio, {what} | {fmt(act['arms'][a][key])} | "
                         f"{fmt(act['arms'][b][key])} |")
    for key in ("verified_observations", "semantic_updates", "completed_goals"):
        if key in rows:
            r = rows[key]
            lines.append(f"| {r['label']} | {fmt(r['arms'][a]['mean'])} | "
                         f"{fmt(r['arms'][b]['mean'])} |")
    if act is not None:
        pr = act["paired"]
        lines += [
            f"| Paired mean difference ({b} - {a}) | {fmt(pr['mean_diff'])} | |",
            f"| Winning pairs ({b} > {a}) | {pr['wins']}/{pr['n']} (ties {pr['ties']}) | |",
            f"| Two-sided exact sign test | p = {fmt_p(pr['sign_p'])} | |",
        ]
    lines += ["", f"### Every row, paired ({t['settings']['difference']})", "",
              f"| Metric | {a} | {b} | mean diff [95 % bootstrap CI] | wins/ties/losses "
              "| sign test p | Wilcoxon p |", "|---|---|---|---|---|---|---|"]
    for r in t["rows"]:
        pr = r["paired"]
        cells = [_count(r["arms"][x]) if r["count"] else _mean_sd(r["arms"][x]) for x in (a, b)]
        cens = r["censored"]
        if cens[a] or cens[b]:
            cells = [f"{c} ({cens[x]} not reached)" for c, x in zip(cells, (a, b))]
        ci = pr["ci95"]
        diff = fmt(pr["mean_diff"]) + (f" [{fmt(ci[0])}, {fmt(ci[1])}]" if ci else "")
        lines.append(f"| {r['label']} | {cells[0]} | {cells[1]} | {diff} | "
                     f"{pr['wins']}/{pr['ties']}/{pr['losses']} | {fmt_p(pr['sign_p'])} | "
                     f"{fmt_p(pr['wilcoxon_p'])} |")
    s = t["settings"]
    lines += ["", f"Sign test: {s['sign_test']}. Wilcoxon signed-rank: {s['wilcoxon']}. "
              f"Bootstrap: {s['bootstrap_resamples']} resamples of the pairs, seed "
              f"{s['bootstrap_seed']}. T90 of a run that never reaches 90 % counts as its window "
              "length.", ""]
    return "\n".join(lines)


def _table5_md(t: dict) -> str:
    names = list(t["variants"])
    rows = t["rows"]
    head = "| Variant | runs | " + " | ".join(r["label"] for r in rows) + " |"
    lines = ["## Table 5: variants (mean ± SD)", "", head,
             "|---|---|" + "---|" * len(rows)]
    for n in names:
        v = t["variants"][n]
        cells = [_count(v["rows"][r["key"]]) if r["count"] else _mean_sd(v["rows"][r["key"]])
                 for r in rows]
        lines.append(f"| {n} | {v['runs']} | " + " | ".join(cells) + " |")
    lines += ["", f"### Paired difference to {t['baseline']} (mean diff, sign test p)", "",
              "| Variant | pairs | " + " | ".join(r["label"] for r in rows) + " |",
              "|---|---|" + "---|" * len(rows)]
    for n in names:
        if n == t["baseline"]:
            continue
        v = t["variants"][n]
        cells = []
        for r in rows:
            vs = v["rows"][r["key"]]["vs_baseline"]
            cells.append(f"{fmt(vs['mean_diff'])} (p {fmt_p(vs['sign_p'])})")
        lines.append(f"| {n} | {v['pairs_with_baseline']} | " + " | ".join(cells) + " |")
    return "\n".join(lines + [""])


def to_json(table: dict) -> str:
    return json.dumps(table, indent=1, sort_keys=False, allow_nan=False) + "\n"
