"""The run folder's pictures, drawn from what the recorder logged (``episode.mcap``) and the
sim's ground truth: ``report.png`` (final map, true path and, when ``slam/pose`` was recorded,
the estimated one, every anchor of the episode by its peak confidence, true doorways,
frontiers, goals) and ``coverage.png`` (coverage of the reachable area over sim time)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services.recorder.episode_files import COVERAGE_FILE, MCAP_FILE, read_coverage_csv  # noqa: E402
from services.recorder.mcap_log import read_mcap  # noqa: E402
from shared import codec  # noqa: E402
from shared.schema import decode  # noqa: E402

WANTED = ("map/occupancy", "sim/frame", "slam/pose", "anchors/state", "scheduler/frontiers",
          "scheduler/goal")


def episode_summary(mcap_path: Path) -> dict:
    """Last map and frontiers, the whole true path (``path``) and estimated one
    (``slam_path``, empty without ``slam/pose``), every goal and every anchor, from the log.

    ``anchors``: one row per anchor id seen in the episode, ``{"p_xy": (K, 2) last position,
    "q_peak": (K,) highest confidence, "was_active": (K,) bool}``. Anchors decay within seconds
    once out of view, so the last state alone rarely shows what the robot found.
    """
    last: dict = {}
    path: list[np.ndarray] = []
    slam_path: list[np.ndarray] = []
    goals: dict[int, tuple[float, float]] = {}
    anchors: dict[int, list] = {}  # id -> [x, y, q_peak, was_active]
    for m in read_mcap(mcap_path):
        if m.topic not in WANTED:
            continue
        if m.topic == "sim/frame":
            path.append(np.array(decode(m.data).pose_xyyaw[:2]))
        elif m.topic == "slam/pose":
            slam_path.append(np.array(decode(m.data).pose_xyyaw[:2]))
        elif m.topic == "scheduler/goal":
            g = decode(m.data)
            if g.state == "goal":
                goals[g.goal_id] = tuple(g.point_xy)
        elif m.topic == "anchors/state":
            a = decode(m.data)
            for i, (x, y), q, act in zip(a.ids, a.p_xy, a.q, a.active, strict=True):
                row = anchors.setdefault(int(i), [x, y, q, bool(act)])
                row[:4] = [x, y, max(row[2], q), row[3] or bool(act)]
        else:
            last[m.topic] = m.data
    rows = np.array(list(anchors.values()), dtype=np.float64).reshape(-1, 4)
    return {
        "map": decode(last["map/occupancy"]) if "map/occupancy" in last else None,
        "anchors": {"p_xy": rows[:, :2], "q_peak": rows[:, 2], "was_active": rows[:, 3] > 0},
        "frontiers": decode(last["scheduler/frontiers"]) if "scheduler/frontiers" in last else None,
        "path": np.array(path).reshape(-1, 2),
        "slam_path": np.array(slam_path).reshape(-1, 2),
        "goals": np.array(list(goals.values())).reshape(-1, 2),
    }


def draw_report(summary: dict, ground_truth: dict, out_png: Path, title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(10, 7), dpi=110)
    occ = summary["map"]
    if occ is not None:
        grid = np.asarray(occ.grid).astype(float)
        shade = np.where(grid < 0, 0.75, 1.0 - grid / 100.0)
        ox, oy = occ.origin_xy_m
        rows, cols = grid.shape
        ax.imshow(shade, cmap="gray", vmin=0, vmax=1, origin="lower",
                  extent=(ox, ox + cols * occ.resolution_m, oy, oy + rows * occ.resolution_m))
    p, q = summary["path"], summary.get("slam_path", np.zeros((0, 2)))
    if len(p):
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=1.2,
                label="true path" if len(q) else "path")
        ax.plot(*p[0], "o", color="tab:blue", ms=6)
    if len(q):
        ax.plot(q[:, 0], q[:, 1], "--", color="tab:purple", lw=1.0, label="estimated path (SLAM)")
    d = np.asarray(ground_truth["doorway_centres_xy"]).reshape(-1, 2)
    ax.plot(d[:, 0], d[:, 1], "x", color="tab:red", ms=9, mew=2, label="true doorways")
    f = summary["frontiers"]
    if f is not None and len(f.goals_xy):
        ax.plot(f.goals_xy[:, 0], f.goals_xy[:, 1], ".", color="tab:orange", ms=7, label="frontiers")
    g = summary["goals"]
    if len(g):
        ax.plot(g[:, 0], g[:, 1], "*", color="tab:green", ms=10, label="goals")
    a = summary["anchors"]
    if len(a["q_peak"]):
        sc = ax.scatter(a["p_xy"][:, 0], a["p_xy"][:, 1], c=a["q_peak"], cmap="viridis", vmin=0,
                        vmax=1, s=60, edgecolors=np.where(a["was_active"], "k", "none"),
                        label="anchors (edge: was active)")
        fig.colorbar(sc, ax=ax, shrink=0.7, label="anchor peak confidence q")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)


def draw_coverage(csv_path: Path, out_png: Path, title: str = "") -> None:
    t, cov = read_coverage_csv(csv_path)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    ax.plot(t, 100 * np.asarray(cov), color="tab:blue")
    ax.set_xlabel("sim time [s]")
    ax.set_ylabel("coverage of reachable area [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)


def write_report(out_dir: Path, ground_truth_bytes: bytes, title: str = "") -> None:
    out_dir = Path(out_dir)
    gt = codec.unpack(ground_truth_bytes)
    draw_report(episode_summary(out_dir / MCAP_FILE), gt, out_dir / "report.png", title)
    draw_coverage(out_dir / COVERAGE_FILE, out_dir / "coverage.png", title)
