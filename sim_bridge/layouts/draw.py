"""Top-down drawing of a layout (matplotlib, Agg backend): walls, numbered doorways coloured by
style, furniture, distractors, start poses and, optionally, the reachable free area."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from sim_bridge.layouts import ground_truth as gtm  # noqa: E402
from sim_bridge.layouts.families import FAMILIES  # noqa: E402
from sim_bridge.layouts.model import Box, Layout  # noqa: E402

logger = logging.getLogger(__name__)

STYLE_COLORS = {"open": "tab:green", "framed": "tab:blue", "leaf": "tab:red"}
DISTRACTOR_COLOR = "tab:purple"
FURNITURE_COLOR = "0.55"
WALL_COLOR = "0.1"
REACHABLE_COLOR = (0.55, 0.8, 1.0)
START_COLOR = "tab:orange"


def _corners(cx: float, cy: float, sx: float, sy: float, yaw: float) -> list[tuple[float, float]]:
    c, s = math.cos(yaw), math.sin(yaw)
    pts = []
    for u, v in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)):
        x, y = u * sx, v * sy
        pts.append((cx + c * x - s * y, cy + s * x + c * y))
    return pts


def _box_patch(b: Box, **kw) -> Polygon:
    return Polygon(_corners(b.cx, b.cy, b.sx_m, b.sy_m, b.yaw_rad), closed=True, **kw)


def draw_layout(
    layout: Layout,
    out_png: str | Path,
    show_ground_truth: bool = True,
    params: gtm.GroundTruthParams | None = None,
    dpi: int = 110,
) -> Path:
    """Write a top-down PNG of ``layout`` to ``out_png`` and return its path.

    With ``show_ground_truth`` the reachable free area for the robot (grown from the first start
    pose, see :mod:`ground_truth`) is shaded; a layout without start poses is drawn without it.
    """
    out_png = Path(out_png)
    xmin, ymin, xmax, ymax = layout.bounds_m()
    w, h = xmax - xmin, ymax - ymin
    scale = 9.0 / max(w, h, 1.0)
    fig, ax = plt.subplots(figsize=(max(4.0, w * scale + 1.5), max(3.5, h * scale + 1.2)))
    if show_ground_truth and layout.start_poses:
        truth = gtm.compute(layout, params)
        x0, y0, x1, y1 = truth.spec.bounds_m
        shade = (truth.reachable[..., None] * (*REACHABLE_COLOR, 0.55)).astype(float)
        ax.imshow(shade, origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest", zorder=0)
    elif show_ground_truth:
        logger.warning("layout %r has no start pose: reachable area not drawn", layout.name)
    for wall in layout.walls:
        length = math.hypot(wall.x1 - wall.x0, wall.y1 - wall.y0)
        yaw = math.atan2(wall.y1 - wall.y0, wall.x1 - wall.x0)
        pts = _corners(0.5 * (wall.x0 + wall.x1), 0.5 * (wall.y0 + wall.y1), length, wall.thickness_m, yaw)
        ax.add_patch(Polygon(pts, closed=True, facecolor=WALL_COLOR, edgecolor="none", zorder=3))
    robot_h = (params or gtm.GroundTruthParams()).robot_height_m
    for b in layout.furniture:
        if b.z_m >= robot_h:
            # Above the robot (lintels, table tops): outline only, it is no obstacle.
            ax.add_patch(_box_patch(b, facecolor="none", edgecolor="0.45", lw=0.6, ls="--", zorder=2))
        else:
            ax.add_patch(_box_patch(b, facecolor=FURNITURE_COLOR, edgecolor="0.3", lw=0.5, alpha=0.9, zorder=2))
    for c in layout.cylinders:
        ax.add_patch(Circle((c.cx, c.cy), c.radius_m, facecolor=FURNITURE_COLOR, edgecolor="0.3", lw=0.5, zorder=2))
    for b in layout.distractors:
        lifted = b.z_m > 0
        ax.add_patch(
            _box_patch(b, facecolor=DISTRACTOR_COLOR, edgecolor=DISTRACTOR_COLOR, lw=1.2 if lifted else 0.5,
                       alpha=0.9 if lifted else 0.6, zorder=4 if lifted else 2)
        )
    for i, d in enumerate(layout.doorways):
        color = STYLE_COLORS.get(d.style, "k")
        for part in d.frame_boxes():
            if part.z_m == 0:
                ax.add_patch(_box_patch(part, facecolor=color, edgecolor="none", zorder=4))
        leaf = d.leaf_box()
        if leaf is not None:
            ax.add_patch(_box_patch(leaf, facecolor=color, edgecolor="none", zorder=4))
        dx, dy = 0.5 * d.width_m * math.cos(d.direction_rad), 0.5 * d.width_m * math.sin(d.direction_rad)
        ax.plot([d.cx - dx, d.cx + dx], [d.cy - dy, d.cy + dy], color=color, lw=2.0, ls=":", zorder=5)
        ax.annotate(str(i), (d.cx, d.cy), color=color, fontsize=7, fontweight="bold", ha="center",
                    va="center", zorder=6,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": color, "lw": 0.6})
    for k, (x, y, yaw) in enumerate(layout.start_poses):
        ax.annotate("", (x + 0.45 * math.cos(yaw), y + 0.45 * math.sin(yaw)), (x, y),
                    arrowprops={"arrowstyle": "-|>", "color": START_COLOR, "lw": 1.8}, zorder=7)
        ax.plot([x], [y], "o", color=START_COLOR, ms=4, zorder=7)
        ax.annotate(f"s{k}", (x, y), xytext=(4, -9), textcoords="offset points", fontsize=7, color=START_COLOR,
                    zorder=7)
    handles = [plt.Line2D([], [], color=c, lw=3, label=f"doorway: {s}") for s, c in STYLE_COLORS.items()]
    handles += [
        plt.Line2D([], [], color=DISTRACTOR_COLOR, lw=5, label="distractor"),
        plt.Line2D([], [], color=FURNITURE_COLOR, lw=5, label="furniture"),
        plt.Line2D([], [], color=START_COLOR, marker="o", lw=0, label="start pose"),
    ]
    if show_ground_truth and layout.start_poses:
        handles.append(plt.Line2D([], [], color=REACHABLE_COLOR, lw=5, label="reachable"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    title = f"{layout.family} seed {layout.seed}" if layout.family in FAMILIES else layout.name
    ax.set_title(f"{title}: {len(layout.doorways)} doorways, {w:.1f} x {h:.1f} m", fontsize=9)
    ax.set_xlim(xmin - 0.3, xmax + 0.3)
    ax.set_ylim(ymin - 0.3, ymax + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.4)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png
