"""Many layouts in one scene, side by side, so that one SAPIEN scene renders them all.

On the CPU renderer (lavapipe) the first picture of every new scene costs seconds (its
pipelines are compiled then), while later pictures cost milliseconds. Rendering data from one
scene per layout would spend most of its time on those first pictures; an atlas lays the
layouts out along x with a gap wider than the renderer's far plane between their bounds, so a
camera inside one layout never sees another, and pays the start-up cost once.

Each layout keeps its own floor colour as a thin floor patch (a furniture box a few millimetres
high); the scene's own floor, in the atlas's colour, lies under the gaps. Each layout also gets
point lights of its own (``Scene(light_regions=...)``), as the simulator lights it: a scene's few
point lights spread over a whole atlas would leave most of its layouts lit by the sun and the
ambient light only. SAPIEN's shaders take few point lights per scene, which bounds the layouts
per atlas (:attr:`~training.detector.dataset.DataParams.atlas_layouts`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from shared.params import param
from sim_bridge.layouts.model import Box, Layout


@dataclass(frozen=True)
class AtlasParams:
    """Spacing of an atlas."""

    gap_m: float = param(
        25.0,
        "free distance between neighbouring layouts' bounds; more than the renderer's far "
        "plane (twice the camera's depth range)",
        source="sim_bridge.scene (camera far plane)",
    )
    floor_patch_m: float = param(
        0.004, "height of each layout's own floor patch", source="doorway-explorer"
    )
    floor_patch_margin_m: float = param(
        0.5, "floor patch reach beyond the layout bounds", source="doorway-explorer"
    )


@dataclass(frozen=True)
class AtlasEntry:
    """Where one layout sits in the atlas."""

    layout: Layout  # the layout shifted to its atlas place (world coordinates of the atlas)
    offset_x_m: float
    doorway_start: int  # index of its first doorway among the atlas's doorways


def shifted(layout: Layout, dx_m: float) -> Layout:
    """A copy of ``layout`` moved by ``dx_m`` along x."""
    out = copy.deepcopy(layout)
    for w in out.walls:
        w.x0 += dx_m
        w.x1 += dx_m
    for item in out.doorways + out.furniture + out.distractors + out.cylinders:
        item.cx += dx_m
    out.start_poses = [(x + dx_m, y, yaw) for x, y, yaw in out.start_poses]
    return out


def build_atlas(
    layouts: list[Layout], params: AtlasParams | None = None
) -> tuple[Layout, list[AtlasEntry]]:
    """One layout holding every layout of ``layouts`` side by side, and where each one went.

    The atlas's doorways are the layouts' doorways in order, so a scene built from it numbers
    ``doorway_actor_ids`` the same way (entry ``doorway_start`` onwards).
    """
    params = AtlasParams() if params is None else params
    if not layouts:
        raise ValueError("an atlas needs at least one layout")
    atlas = Layout(name="atlas:" + ",".join(lay.name for lay in layouts), family="atlas")
    entries: list[AtlasEntry] = []
    cursor = 0.0
    for lay in layouts:
        xmin, ymin, xmax, ymax = lay.bounds_m()
        dx = cursor - xmin
        moved = shifted(lay, dx)
        entries.append(AtlasEntry(moved, dx, len(atlas.doorways)))
        m = params.floor_patch_margin_m
        patch = Box(
            0.5 * (xmin + xmax) + dx,
            0.5 * (ymin + ymax),
            xmax - xmin + 2 * m,
            ymax - ymin + 2 * m,
            params.floor_patch_m,
            0.0,
            0.0,
            tuple(lay.floor_color),
            "floor",
        )
        atlas.walls += moved.walls
        atlas.doorways += moved.doorways
        atlas.furniture += [patch, *moved.furniture]
        atlas.cylinders += moved.cylinders
        atlas.distractors += moved.distractors
        atlas.start_poses += moved.start_poses
        cursor += (xmax - xmin) + params.gap_m
    atlas.floor_color = layouts[0].floor_color
    return atlas, entries
