"""Experiment figures (matplotlib, Agg backend, PNG).

- :func:`fig4`: the paper's Figure 4: run-wise activation ratios of two arms as paired dots
  joined by one line per pair, beside the paired differences.
- :func:`coverage_plot`: coverage curves over sim time, the mean and a band per arm.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

Z_95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
ARM_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def fig4(baseline: np.ndarray, proposed: np.ndarray, path: str | Path, *,
         arms: tuple[str, str] = ("baseline", "proposed"),
         ylabel: str = "semantic-support activation ratio") -> Path:
    """Paired dots (left) and paired differences ``proposed - baseline`` (right), one per pair;
    ``baseline`` and ``proposed`` are ``(n,)`` values in pair order. Returns the PNG path."""
    b = np.asarray(baseline, dtype=np.float64).reshape(-1)
    p = np.asarray(proposed, dtype=np.float64).reshape(-1)
    if b.shape != p.shape or b.size == 0:
        raise ValueError(f"fig4 needs equally many values per arm, got {b.size} and {p.size}")
    d = p - b
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [1, 1.4]})
    for i in range(b.size):
        ax0.plot([0, 1], [b[i], p[i]], color="0.6", lw=1, zorder=1)
    ax0.scatter(np.zeros(b.size), b, color=ARM_COLOURS[0], zorder=2, label=arms[0])
    ax0.scatter(np.ones(p.size), p, color=ARM_COLOURS[1], zorder=2, label=arms[1])
    ax0.set_xticks([0, 1], list(arms))
    ax0.set_xlim(-0.4, 1.4)
    ax0.set_ylabel(ylabel)
    ax0.set_title("run-wise values (pairs joined)")
    idx = np.arange(1, d.size + 1)
    colours = np.where(d > 0, ARM_COLOURS[1], np.where(d < 0, ARM_COLOURS[0], "0.5"))
    ax1.bar(idx, d, color=colours)
    ax1.axhline(0.0, color="k", lw=0.8)
    ax1.axhline(d.mean(), color="k", ls="--", lw=1, label=f"mean {d.mean():.4g}")
    ax1.set_xticks(idx)
    ax1.set_xlabel("pair")
    ax1.set_ylabel(f"{arms[1]} - {arms[0]}")
    ax1.set_title("paired differences")
    ax1.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def resample_curve(t_s: np.ndarray, coverage: np.ndarray, grid_s: np.ndarray) -> np.ndarray:
    """A coverage curve on ``grid_s`` (s): linear between samples, 0 before the first,
    held at its last value after the last (a run that ended keeps what it covered)."""
    t = np.asarray(t_s, dtype=np.float64)
    c = np.asarray(coverage, dtype=np.float64)
    if t.size == 0:
        return np.zeros_like(grid_s, dtype=np.float64)
    return np.interp(grid_s, t, c, left=0.0, right=c[-1])


def coverage_plot(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], path: str | Path, *,
                  band: str = "minmax", step_s: float = 1.0) -> Path:
    """Coverage over sim time: per arm the mean over runs and a band (``"minmax"``, or
    ``"ci95"``: the normal 95 % interval of the mean). ``curves`` maps arm -> list of
    ``(t_s, coverage)`` arrays; curves are resampled every ``step_s`` of sim time."""
    if band not in ("minmax", "ci95"):
        raise ValueError(f"band must be 'minmax' or 'ci95', got {band!r}")
    ends = [float(np.max(t)) for runs in curves.values() for t, _ in runs if len(t)]
    if not ends:
        raise ValueError("coverage_plot needs at least one non-empty curve")
    grid = np.arange(0.0, max(ends) + step_s, step_s)
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (arm, runs) in enumerate(curves.items()):
        if not runs:
            continue
        ys = np.stack([resample_curve(t, c, grid) for t, c in runs])
        mean = ys.mean(axis=0)
        if band == "minmax" or len(runs) < 2:
            lo, hi = ys.min(axis=0), ys.max(axis=0)
        else:
            se = ys.std(axis=0, ddof=1) / np.sqrt(len(runs))
            lo, hi = mean - Z_95 * se, mean + Z_95 * se
        colour = ARM_COLOURS[i % len(ARM_COLOURS)]
        ax.plot(grid, mean, color=colour, label=f"{arm} (n={len(runs)})")
        ax.fill_between(grid, lo, hi, color=colour, alpha=0.2, lw=0)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("coverage of the reachable free area")
    ax.set_ylim(0.0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title("coverage over time: mean and "
                 + ("min-max" if band == "minmax" else "95 % interval"))
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
